"""evaluate_classical.py merge: the rows of another evaluation join the table in order."""

import csv
import json

import pytest

from _recipes import load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED

ec = load_recipe("evaluate_classical")


def _row(group, case, controller, success, ref=None):
    return {"group": group, "case": case, "controller": controller, "success_rate": success,
            "success_rate_stderr": 0.0, "steps_mean": 40.0, "steps_std": 1.0, "return_mean": 90.0,
            "us_per_decision": 100.0, "episodes": 100, "seed": HELD_OUT_SEED, "wall_s": 6.0,
            "bsac_ref_success": ref, "bsac_ref_steps": None if ref is None else 60.0}


def _folder(path, rows):
    path.mkdir()
    ec.write_csv(path / "classical.csv", rows, ec.CSV_COLUMNS)
    (path / "tuning.json").write_text(json.dumps({"command": "tune", "gains": {}}))
    return path


def _merge(tmp_path, *extra):
    ec.main(["merge", "--from", str(tmp_path / "new"), "--out", str(tmp_path / "out"),
             "--command-of-out", "a", "--command-of-from", "b", *extra])
    return list(csv.DictReader(open(tmp_path / "out" / "classical.csv")))


@pytest.mark.parametrize("replace", [False, True])
def test_merge_adds_missing_rows_and_replaces_only_when_asked(tmp_path, replace):
    _folder(tmp_path / "out", [_row("robustness", "III: 30", "jacobian", 1.0),
                               _row("fig5", "r-2", "jacobian", 1.0),
                               _row("fig5", "c-2", "jacobian", 1.0)])
    _folder(tmp_path / "new", [_row("fig5", "c-2", "jacobian", 0.5, ref=0.97),
                               _row("fig5", "c-4", "predictive", 1.0, ref=1.0),
                               _row("robustness", "nominal (60 kg, no noise)", "jacobian", 1.0)])
    rows = _merge(tmp_path, *(["--replace"] if replace else []))
    # fig5 first in scenario order, then the robustness cases in table order (nominal first)
    assert [(r["group"], r["case"]) for r in rows] == [
        ("fig5", "c-2"), ("fig5", "c-4"), ("fig5", "r-2"), ("robustness", "nominal (60 kg, no noise)"),
        ("robustness", "III: 30")]
    c2 = rows[0]
    assert (float(c2["success_rate"]), c2["bsac_ref_success"]) == ((0.5, "0.97") if replace else (1.0, ""))
    md = (tmp_path / "out" / "classical.md").read_text()
    assert "merged by" in md and ("| c-2 | 0.50 / 40.0" in md) == replace
