"""The headline numbers have one owner, results/headline.json: regenerating it from the
committed evaluations gives the committed file, the README's tables and the results pages'
generated tables are what it renders, and the README, the model cards and the results pages
state no number that disagrees with it."""

import copy
import json
import re
from pathlib import Path

import pytest
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
hl = load_recipe("paper/headline")
COMMITTED = json.loads((ROOT / "results" / "headline.json").read_text())


@pytest.fixture(scope="module")
def built():
    return hl.build()


def test_regenerating_gives_the_committed_file(built):
    assert COMMITTED["command"] == "python recipes/paper/headline.py" and COMMITTED["commit"]
    assert {k: v for k, v in built.items() if k != "commit"} == {k: v for k, v in COMMITTED.items() if k != "commit"}
    # every source is named with the hash of its bytes
    assert "results/long_delay/evaluation_learned.csv" in COMMITTED["sources"]
    assert all(re.fullmatch(r"[0-9a-f]{16}", h) for h in COMMITTED["sources"].values())


def test_the_generated_blocks_are_what_the_file_renders():
    assert hl.main(["--check"]) == 0
    for (path, name), render in hl.BLOCKS.items():
        got = hl.block((ROOT / path).read_text(), name)
        assert got is not None, f"{path} has no headline:{name} block"
        assert got == render(COMMITTED), f"{path} ({name}): run python recipes/paper/headline.py"


def test_check_fails_on_a_changed_number(tmp_path, monkeypatch):
    """A README whose table says 112 where the data say 97 is stale."""
    text = (ROOT / "README.md").read_text()
    row = next(line for line in hl.block(text, "decision").splitlines() if "`c-64`" in line and "model right" in line)
    bad = row.replace(" 1.00 / 97 |", " 1.00 / 112 |", 1)
    assert bad != row
    monkeypatch.setattr(hl, "ROOT", tmp_path)
    for path in {p for p, _ in hl.BLOCKS}:
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text((ROOT / path).read_text())
    (tmp_path / "README.md").write_text(text.replace(row, bad))
    monkeypatch.setattr(hl, "OUT", ROOT / "results" / "headline.json")
    monkeypatch.setattr(hl, "build", lambda: COMMITTED)
    assert hl.main(["--check"]) == 1


def test_the_readme_states_its_numbers_in_the_generated_tables_only():
    """Outside the generated blocks the README quotes no success / steps pair of its own (a
    copy that could drift), and every success rate it states is one the headline file holds."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    rest = re.sub(r"<!-- headline:(\w+) .*?<!-- /headline:\1 -->", "", text, flags=re.S)
    assert re.findall(r"\b[01]\.\d\d / \d+", rest) == []
    stated = set(re.findall(r"(?<![\d.])[01]\.\d\d(?![\d.])", rest))
    held = {f"{e['success']:.2f}" for r in COMMITTED["decision"] if r["measured"]
            for e in (r["recommended"], r["best_learned"], r["predictor"]) if e}
    held |= {f"{v['success']:.2f}" for v in COMMITTED["delay6"].values()}
    assert stated <= held, f"numbers the headline file does not hold: {sorted(stated - held)}"


@pytest.mark.parametrize("card, alg", [("bsac_d6", "bsac"), ("sacas_d6", "sacas"), ("mapping_d6", "mapping"),
                                       ("sac_d6", "sac")])
def test_model_cards_agree_with_the_headline_file(card, alg):
    text = (ROOT / "results" / "model_cards" / f"{card}.md").read_text()
    m = (re.search(r"^\| 31337 \| ([01]\.\d\d) \| (\d+(?:\.\d+)?)", text, re.M)
         or re.search(r"seed 31337[^:]*\):\s+success rate ([01]\.\d\d), (\d+(?:\.\d+)?) \+/-", text))
    assert m, f"{card}: no held-out row of seed 31337"
    want = COMMITTED["delay6"][alg]
    assert (float(m.group(1)), round(float(m.group(2)), 1)) == (want["success"], want["steps"])


def test_results_pages_agree_with_the_headline_file():
    """A results page that quotes a delay-6 policy's held-out success / steps at seed 31337
    quotes the headline file's (the classical page's BSAC column, the grid's import note)."""
    d6 = COMMITTED["delay6"]
    classical = (ROOT / "results" / "classical" / "README.md").read_text()
    for m in re.finditer(r"against BSAC's ([01]\.\d\d) / (\d+(?:\.\d+)?)", classical):
        assert (float(m.group(1)), float(m.group(2))) == (d6["bsac"]["success"], d6["bsac"]["steps"])
    grid = (ROOT / "results" / "README.md").read_text()
    m = re.search(r"\(([01]\.\d\d) / ([01]\.\d\d) / ([01]\.\d\d) / ([01]\.\d\d), the same as the table", grid)
    assert m and tuple(map(float, m.groups())) == tuple(d6[a]["success"] for a in ("bsac", "sacas", "mapping", "sac"))


def _summ(**cells):
    """(scenario, case, contender) -> mean_over_seeds-like entries from contender=(success, steps, seeds)."""
    return {("c-32", "nominal", c): {"success": s, "steps": n, "per_seed": [(k, s, n) for k in range(seeds)]}
            for c, (s, n, seeds) in cells.items()}


def test_the_decision_rule():
    # the highest success; a one-seed policy is never recommended, but is the best learned policy
    d = hl.decide(_summ(predictive=(0.72, 171, 0), jacobian=(0.46, 176, 0), pbsac=(0.95, 120, 2), rbsac=(0.99, 90, 1)),
                  "c-32", "nominal")
    assert d["recommended"]["contender"] == "pbsac" and d["best_learned"]["contender"] == "rbsac"
    assert d["recommended"]["command"].startswith("python recipes/bsac_freefloating.py -m +grid=long_delay algorithm=pbsac")
    # equal success to two decimals: the fewest steps; equal steps too: the controller
    d = hl.decide(_summ(predictive=(1.0, 66.0, 0), jacobian=(0.61, 138, 0), bsac=(0.996, 66.04, 3)), "c-32", "nominal")
    assert d["recommended"]["contender"] == "predictive"
    assert d["recommended"]["command"] == "python recipes/teleop_live.py --policy predictive --link c-32"
    d = hl.decide(_summ(predictive=(1.0, 70, 0), jacobian=(1.0, 69, 0), bsac=(1.0, 60, 3)), "c-32", "nominal")
    assert d["recommended"]["contender"] == "bsac"
    # the oracle needs the true model: never recommended
    s = _summ(predictive=(0.78, 176, 0), jacobian=(0.49, 171, 0))
    s[("c-32", "nominal", "oracle")] = {"success": 1.0, "steps": 100, "per_seed": [("", 1.0, 100)]}
    assert hl.decide(s, "c-32", "nominal")["recommended"]["contender"] == "predictive"
    with pytest.raises(KeyError, match="no training command"):
        hl.decide(_summ(predictive=(0.5, 200, 0), jacobian=(0.4, 200, 0), **{"rbsac-ent": (0.9, 100, 2)}), "c-32", "nominal")


def test_every_results_page_opens_with_a_short_in_short():
    for page in sorted(ROOT.glob("results/*/README.md")) + [ROOT / "results" / "README.md"]:
        lines = page.read_text().splitlines()
        heads = [i for i, line in enumerate(lines) if line.startswith("## ")]
        assert heads and lines[heads[0]] == "## In short", f"{page.relative_to(ROOT)} opens with {lines[heads[0]]!r}"
        end = heads[1] if len(heads) > 1 else len(lines)
        assert end - heads[0] - 1 <= 30, f"{page.relative_to(ROOT)}: its In short has {end - heads[0] - 1} lines"
    assert len((ROOT / "results" / "long_delay" / "README.md").read_text().splitlines()) <= 300


def test_the_variants_table_names_every_long_delay_contender_by_its_label():
    from torchrl_teleop.algorithms import display_label

    text = (ROOT / "results" / "long_delay" / "README.md").read_text()
    table = text[text.index("## The variants"):text.index("## What was run")]
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith("| `")]
    named = {f.strip("` ") for r in rows for f in r[0].strip("| ").split(", ")}
    labels = {r[0].strip("| "): r[1] for r in rows}
    contenders = {r["contender"] for p in (ROOT / "results" / "long_delay").glob("evaluation*.csv")
                  for r in __import__("csv").DictReader(p.open())} - {"jacobian", "predictive", "oracle"}
    assert contenders <= named, sorted(contenders - named)
    for folder, label in labels.items():
        names = [f.strip("`") for f in folder.split(", ")]
        assert label == ", ".join(display_label(n, long=True) for n in names) if len(names) > 1 else \
            label == display_label(names[0], long=True), (folder, label)
