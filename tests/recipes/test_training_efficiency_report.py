"""benchmarks/training_efficiency.py --report: the table's steps@0.95, relapse and the A/B
ratios against the paper's learner, computed from run folders written here (nothing trained)."""

from __future__ import annotations

import csv
import json

import pytest
from torchrl_teleop.scenarios import HELD_OUT_SEED


def _run(folder, wall, periodic, held_out):
    """A finished run: metrics.csv (wall clock and periodic success per 5k frames), one
    snapshot per held-out value with its cached held-out evaluation, and eval.json."""
    (folder / "snapshots").mkdir(parents=True)
    frames = [5000 * (i + 1) for i in range(len(wall))]
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "wall_s", "eval_success"])
        w.writerows(zip(frames, wall, periodic))
    with (folder / "snapshot_eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "success_rate", "seed"])
        for fr, s in zip(frames, held_out):
            w.writerow([fr, s, HELD_OUT_SEED])
            (folder / "snapshots" / f"policy_{fr:08d}.pt").write_bytes(b"")
    (folder / "eval.json").write_text("{}")


@pytest.fixture
def report(tmp_path):
    from _recipes import load_benchmark

    main = load_benchmark("training_efficiency").main

    # paper: first held-out 0.95 at 15k (wall 300 s), run 400 s; periodic dips to 0.85 after 0.95
    _run(tmp_path / "paper" / "c-6" / "bsac-s0", [100, 200, 300, 400], [0.5, 0.95, 0.85, 1.0], [0.5, 0.9, 0.96, 0.97])
    # crossq: held-out 0.95 at 10k (wall 60 s), run 160 s; no dip below 0.90
    _run(tmp_path / "crossq" / "c-6" / "bsac-s0", [30, 60, 110, 160], [0.7, 0.95, 0.9, 1.0], [0.8, 0.95, 0.92, 0.99])
    return main(["--out", str(tmp_path), "--report", "--variants", "paper", "crossq", "--scenarios", "c-6",
                 "--seeds", "0"]), tmp_path


def test_report_reads_steps_wall_and_relapse(report):
    result, out = report
    paper, cq = result["runs"]["paper"]["c-6"][0], result["runs"]["crossq"]["c-6"][0]
    assert (paper["steps_at_target"], paper["wall_at_target"], paper["relapse_min"]) == (15000, 300.0, 0.85)
    assert (cq["steps_at_target"], cq["wall_at_target"], cq["relapse_min"]) == (10000, 60.0, 0.9)
    assert (cq["final_held_out"], cq["final_frames"]) == (0.99, 20000)
    assert result["summary"]["paper"]["no_relapse"] is False and result["summary"]["crossq"]["no_relapse"] is True
    assert json.loads((out / "efficiency.json").read_text())["summary"]["crossq"]["worst_steps"] == 10000


def test_report_pairs_each_variant_with_the_paper_learner(report):
    result, out = report
    ab = result["summary"]["crossq"]["vs_paper"]
    assert ab["pairs"] == 1
    assert ab["wall_at_target_ratio"] == [pytest.approx(60 / 300)]
    assert ab["run_wall_ratio"] == [pytest.approx(160 / 400)]
    assert "vs_paper" not in result["summary"]["paper"]
    assert "| crossq | 1 | 0.20, 0.20 | 0.40, 0.40 |" in (out / "efficiency.md").read_text()
