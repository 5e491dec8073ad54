"""The wheel ships the policies and their model cards: built from the source tree, unpacked
into a fresh venv (its dependencies borrowed from this one, not the source checkout), and
``pretrained.load`` works there."""

import shutil
import subprocess
import sys
import sysconfig
import textwrap
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel of a copy of the sources (so that the build writes nothing into the checkout)."""
    src = tmp_path_factory.mktemp("src")
    for name in ("torchrl_teleop", "envs", "hydra_plugins"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    (src / "results" / "model_cards").mkdir(parents=True)
    for p in ROOT.glob("results/*_policy.pt"):
        shutil.copy(p, src / "results" / p.name)
    for p in ROOT.glob("results/model_cards/*.md"):
        shutil.copy(p, src / "results" / "model_cards" / p.name)
    (src / "results" / "not_shipped.md").write_text("results/ holds more than the policies")
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(src)],
                   check=True, capture_output=True, timeout=300)
    (whl,) = out.glob("torchrl_teleop-*.whl")
    return whl


def test_the_wheel_holds_the_policies_and_cards_only(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    policies = sorted(Path(n).name for n in names if n.startswith("torchrl_teleop/_results/") and n.endswith("_policy.pt"))
    cards = sorted(Path(n).name for n in names if n.startswith("torchrl_teleop/_results/model_cards/"))
    assert policies == sorted(p.name for p in ROOT.glob("results/*_policy.pt")) and len(policies) == 6
    assert cards == sorted(p.name for p in ROOT.glob("results/model_cards/*.md"))
    assert not any("not_shipped" in n or "/runs/" in n for n in names)


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """A fresh venv with the wheel unpacked into it (what pip install does for a pure
    wheel) and this venv's dependencies (torch, torchrl, ...) on its path: a plain path line
    in a .pth does not run this venv's own .pth files, so the checkout's editable install
    stays out."""
    env = tmp_path_factory.mktemp("venv")
    venv.create(env, with_pip=False)
    py = env / "bin" / "python"
    site = Path(subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    zipfile.ZipFile(wheel).extractall(site)
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return py, site


def _run(installed, code, cwd):
    py, _ = installed
    proc = subprocess.run([py, "-c", textwrap.dedent(code)], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={"PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl", "HOME": str(cwd)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.splitlines()


def test_the_installed_wheel_finds_its_policies_and_cards(installed, tmp_path):
    _, site = installed
    lines = _run(installed, """
        import torchrl_teleop
        from torchrl_teleop.policies import pretrained
        print(torchrl_teleop.__file__)
        print(pretrained.results_dir())
        print(pretrained.list_policies())
        print(pretrained.card("bsac_d6").splitlines()[0])
    """, tmp_path)
    assert lines[0].startswith(str(site)), "the package imported is the wheel's, not the checkout's"
    assert lines[1] == str(site / "torchrl_teleop" / "_results")
    assert lines[2].startswith("['bsac_d6', 'bsac_d6_obstacle_avoidance'")
    assert lines[3] == "# Model card: `bsac_d6`"


def test_pretrained_load_and_evaluate_from_an_installed_wheel(installed, tmp_path):
    _, site = installed
    lines = _run(installed, """
        from torchrl_teleop.policies import pretrained
        policy = pretrained.load("bsac_d6")
        print(policy.path)
        print(policy.evaluate(episodes=2, seed=0)["episodes"])
    """, tmp_path)
    assert lines == [str(site / "torchrl_teleop" / "_results" / "bsac_d6_policy.pt"), "2"]
