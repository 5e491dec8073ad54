"""recipes/evaluate_long_delay.py's files: two processes on one --out lose no row, a last row
cut short is recovered, and a garbage file is refused naming it."""

from __future__ import annotations

from pathlib import Path

import pytest
from _recipes import load_recipe

ld = load_recipe("evaluate_long_delay")
ROOT = Path(__file__).resolve().parents[2]
GAINS = str(ROOT / "results" / "classical" / "tuning.json")


def _args(out, policies, cases, contenders="jacobian"):
    return ["evaluate", "--scenarios", "c-16", "--cases", cases, "--contenders", contenders, "--episodes", "2",
            "--gains", GAINS, "--policies", str(policies), "--out", str(out)]


def _fake(result=0.5):
    def evaluate(policy, delay, run_as, episodes, seed, meta=None, **faults):
        return {"success_rate": result, "success_rate_stderr": 0.1, "steps_mean": 100.0, "steps_std": 1.0,
                "return_mean": -1.0}
    return evaluate


def test_two_processes_on_one_folder_lose_no_row(tmp_path, monkeypatch):
    """A second evaluate process writes the same evaluation.csv while the first is busy: the
    first one's next write merges with the file as it is then, under the folder's lock."""
    out, pol = tmp_path / "out", tmp_path / "grid"
    pol.mkdir()
    other = []

    def first_evaluate(*a, **k):
        if not other:  # while the first process evaluates its first row, the second one runs
            other.append(1)
            monkeypatch.setattr(ld, "evaluate", _fake(0.25))
            ld.main(_args(out, pol, "friction,weak0.6"))
            monkeypatch.setattr(ld, "evaluate", first_evaluate)
        return _fake(0.5)(*a, **k)

    monkeypatch.setattr(ld, "evaluate", first_evaluate)
    ld.main(_args(out, pol, "nominal,base30"))
    rows = ld.read_rows(out / "evaluation.csv")
    assert sorted(r["case"] for r in rows) == ["base30", "friction", "nominal", "weak0.6"]
    assert {r["case"]: r["success_rate"] for r in rows} == {"nominal": 0.5, "base30": 0.5, "friction": 0.25,
                                                            "weak0.6": 0.25}


def test_a_row_another_process_finished_is_not_evaluated_again(tmp_path, monkeypatch):
    out, pol = tmp_path / "out", tmp_path / "grid"
    pol.mkdir()
    calls = []

    def first_evaluate(*a, **k):
        calls.append(k.get("transforms_before"))
        if len(calls) == 1:
            monkeypatch.setattr(ld, "evaluate", _fake(0.25))
            ld.main(_args(out, pol, "nominal,base30") + ["--csv", "evaluation_b.csv"])
            monkeypatch.setattr(ld, "evaluate", first_evaluate)
        return _fake(0.5)(*a, **k)

    monkeypatch.setattr(ld, "evaluate", first_evaluate)
    ld.main(_args(out, pol, "nominal,base30"))
    assert len(calls) == 1  # base30 was in evaluation_b.csv by the time the first process came to it
    assert len(ld.all_rows(out)) == 2


def test_the_folder_lock_is_exclusive(tmp_path):
    import fcntl
    import os

    with ld.folder_lock(tmp_path):
        fd = os.open(tmp_path / ".evaluation.lock", os.O_RDWR)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / ".evaluation.lock").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match=r"\.evaluation\.lock cannot be opened"):
        with ld.folder_lock(tmp_path / "x"):
            pass
    assert not (tmp_path / "elsewhere").exists()


def test_a_last_row_cut_short_is_recovered(tmp_path, monkeypatch, capsys):
    out, pol = tmp_path / "out", tmp_path / "grid"
    pol.mkdir()
    monkeypatch.setattr(ld, "evaluate", _fake())
    ld.main(_args(out, pol, "nominal,base30"))
    path = out / "evaluation.csv"
    text = path.read_text()
    for cut in (len(text) - 1, len(text) - 20, text.rindex("\n", 0, len(text) - 1) + 5):
        path.write_text(text[:cut])
        rows = ld.read_rows(path)
        assert [r["case"] for r in rows] == ["nominal"], cut
        assert "the last row (line 3) is cut short" in capsys.readouterr().err
    calls = []
    monkeypatch.setattr(ld, "evaluate", lambda *a, **k: calls.append(1) or _fake()(*a, **k))
    rows = ld.main(_args(out, pol, "nominal,base30"))  # resumes: the cut row is evaluated again
    assert len(calls) == 1 and [r["case"] for r in rows] == ["nominal", "base30"]
    assert [r["case"] for r in ld.read_rows(path)] == ["nominal", "base30"]


@pytest.mark.parametrize("content", [b"\xff\xfe garbage \x00\x81", b"not,a,header\n1,2,3\n", b"\x00" * 100])
def test_a_garbage_file_is_refused_naming_it(tmp_path, monkeypatch, content):
    out, pol = tmp_path / "out", tmp_path / "grid"
    pol.mkdir()
    out.mkdir()
    (out / "evaluation_old.csv").write_bytes(content)
    monkeypatch.setattr(ld, "evaluate", _fake())
    with pytest.raises(ValueError, match=r"evaluation_old\.csv is not an evaluation CSV"):
        ld.main(_args(out, pol, "nominal"))
    with pytest.raises(ValueError, match=r"evaluation_old\.csv is not an evaluation CSV"):
        ld.main(["report", "--out", str(out)])


def test_a_bad_row_before_the_last_is_refused_naming_the_line(tmp_path, monkeypatch):
    out, pol = tmp_path / "out", tmp_path / "grid"
    pol.mkdir()
    monkeypatch.setattr(ld, "evaluate", _fake())
    ld.main(_args(out, pol, "nominal,base30"))
    path = out / "evaluation.csv"
    lines = path.read_text().splitlines(keepends=True)
    lines[1] = lines[1].replace("0.5", "half", 1)
    path.write_text("".join(lines))
    with pytest.raises(ValueError, match=r"evaluation\.csv: line 2 is not an evaluation row"):
        ld.read_rows(path)
