"""recipes/paper/plot_grid.py: the grid's table, its reading beside the paper's, and the figures."""

import csv
import json

import pytest

from _recipes import load_recipe
from torchrl_teleop.algorithms import ALGORITHM_SPECS, display_label

pg = load_recipe("paper/plot_grid")


def _cell(root, scenario, algorithm, seed, success, wall_s=700.0):
    d = root / scenario / f"{algorithm}-s{seed}"
    d.mkdir(parents=True)
    (d / "eval.json").write_text(json.dumps({"success_rate": success, "steps_mean": 60.0, "return_mean": 50.0,
                                             "frames": 70000, "wall_s": wall_s}))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "eval_return", "eval_success"])
        for i, frames in enumerate((10000, 20000, 30000)):
            w.writerow([frames, -100 + 50 * i, success * i / 2])


@pytest.fixture
def grid(tmp_path):
    root = tmp_path / "grid"
    for sc, rates in {"c-2": (0.9, 0.5, 0.4), "r-2": (0.6, 0.8, 0.05)}.items():
        for a, r in zip(pg.ALGORITHMS, rates):
            _cell(root, sc, a, 0, r)
    _cell(root, "c-2", "bsac", 1, 1.0)  # c-2 BSAC: seeds 0.9 and 1.0, mean 0.95
    _cell(root, "c-4", "bsac", 0, 0.7)  # a scenario without the other two algorithms
    _cell(root, "none", "sac", 0, 0.8)
    return root


def test_table_means_over_seeds_and_our_reading(grid):
    pg.main(["--root", str(grid), "--out", str(grid)])
    rows = {(r["scenario"], r["algorithm"]): r for r in csv.DictReader(open(grid / "grid.csv"))}
    assert rows["c-2", "bsac"]["seeds"] == "2" and float(rows["c-2", "bsac"]["success_mean"]) == pytest.approx(0.95)
    assert rows["c-2", "bsac"]["success_per_seed"] == "0.90 1.00"
    md = (grid / "grid.md").read_text()
    assert "| c-2 | **0.95** (0.90 / 1.00) | **0.50** (1 seed) | **0.40** (1 seed) |" in md
    ours = {}
    for line in md.splitlines():
        cols = line.strip("| ").split(" | ")
        if len(cols) == 3 and cols[0] in {display_label(a) for a in ALGORITHM_SPECS}:
            ours[cols[0]] = cols[2]
    # BSAC: means 0.95 (c-2), 0.7 (c-4) constant; 0.6 (r-2) random; best in c-2 only of the two full
    # scenarios; SAC is 0.8, so BSAC is at or above it in c-2 only
    assert ours["BSAC"] == ("constant 0.82, random 0.60; range 0.60-0.95; best in 1 of 2 scenarios (c-2); "
                            "at or above delay-free SAC in 1 of 3")
    assert ours["SACAS"] == "constant 0.50, random 0.80; range 0.50-0.80; best in 1 of 2 scenarios (r-2)"
    assert ours["Mapping"].startswith("constant 0.40, random 0.05") and "best in 0 of 2" in ours["Mapping"]
    assert "-2 to " not in ours["Mapping"]  # no trend: neither kind has both d = 2 and d = 8
    assert ours["SAC (delay-free)"] == "0.80 (1 seed)"
    for png in ("fig5.png", "fig6.png"):
        assert (grid / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reading_gives_the_trend_from_the_shortest_to_the_longest_delay(tmp_path):
    root = tmp_path / "grid"
    for sc, r in (("c-2", 0.9), ("c-8", 0.6), ("r-2", 0.8), ("r-4", 0.7)):
        _cell(root, sc, "bsac", 0, r)
    assert pg.reading(pg.by_cell(pg.load_cells(root)))["bsac"] == "constant 0.75, random 0.75; range 0.60-0.90; c-2 to c-8: 0.90 to 0.60"


def test_an_algorithm_that_never_learns_is_read_as_failing(tmp_path):
    root = tmp_path / "grid"
    for a, r in zip(pg.ALGORITHMS, (0.9, 0.5, 0.02)):
        _cell(root, "c-6", a, 0, r)
    _, md = pg.table(pg.load_cells(root))
    mapping = next(line for line in md.splitlines() if line.startswith("| Mapping |"))
    assert "| fails to learn; constant 0.02; range 0.02-0.02; best in 0 of 1 scenarios |" in mapping


def test_no_finished_cell_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no finished cell"):
        pg.main(["--root", str(tmp_path)])
