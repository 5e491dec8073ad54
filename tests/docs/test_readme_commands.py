"""The README's shell commands run as written after its own set-up, in a shell without an
activated virtual environment: each ``make`` line is a target of the Makefile (dry-run, so
``make run``'s 14 minutes are not spent here), and each script line starts with that
interpreter path and is accepted by the script (the training's config composes through the
same command line, ``--cfg job``; an evaluator's flags parse), in the order the README gives."""

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"


def _commands():
    text = (ROOT / "README.md").read_text()
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            cmd = line.split("  #")[0].strip()
            if cmd:
                lines.append(cmd)
    return lines


def _bare_env():
    """The environment of a fresh shell: no virtual environment on PATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p and "venv" not in p)
    return env


def test_the_readme_sets_up_then_runs_its_scripts_through_the_venv():
    cmds = _commands()
    assert [c.split()[:2] for c in cmds[:2]] == [["make", "run"], ["make", "test"]]  # set-up first
    scripts = [c for c in cmds if not c.startswith("make ")]
    assert scripts, "the README shows how to run a script"
    bad = [c for c in scripts if not c.startswith(".venv/bin/python recipes/")]
    assert not bad, f"runs as written only in an activated shell: {bad}"


@pytest.mark.parametrize("cmd", _commands())
def test_each_readme_command_is_accepted_as_written(cmd):
    if not VENV_PYTHON.exists():
        pytest.skip(".venv has not been created (make install)")
    argv = shlex.split(cmd)
    if argv[0] == "make":
        r = subprocess.run(["make", "-n", *argv[1:]], cwd=ROOT, env=_bare_env(), capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        assert ".venv/bin/python" in r.stdout  # the target runs in the venv it makes
        return
    script = argv[1]
    extra = ["--cfg", "job"] if script.endswith("bsac_freefloating.py") else ["--help"]
    r = subprocess.run([*argv, *extra], cwd=ROOT, env=_bare_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    if extra == ["--cfg", "job"]:
        for override in argv[2:]:
            key, value = override.split("=", 1)
            if key == "delay":
                assert "total: 32" in r.stdout, r.stdout  # the c-32 scenario group
            else:
                assert f"{key}: {value}" in r.stdout, (key, r.stdout[:500])
    else:
        flags = [a for a in argv[2:] if a.startswith("--")]
        assert all(f in r.stdout for f in flags), (flags, r.stdout[:500])
