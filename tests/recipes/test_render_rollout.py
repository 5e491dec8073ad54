"""recipes/render_rollout.py: any scenario (faults, obstacles), policies by file or by
shipped name, the old flags unchanged."""

from pathlib import Path

import imageio.v2 as imageio
import pytest
import torch

from torchrl_teleop.policies import pretrained
from torchrl_teleop.envs import BaseMass
from torchrl_teleop.transforms import CommInterruption, ObservationNoise, PacketLoss, PeriodicJointFailure
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
FAST = ["--steps", "6", "--every", "3", "--size", "48"]


def _recipe():
    return load_recipe("render_rollout")


@pytest.fixture(scope="module")
def recipe():
    return _recipe()


def test_a_shipped_policy_by_name_under_faults(recipe, tmp_path):
    out = tmp_path / "loss.gif"
    frames = recipe.main(["--name", "bsac_d6", "--packet-loss", "0.5", "--blackout", "5", "--base-mass", "30",
                          "--out", str(out), *FAST])
    assert len(frames) == 2 + 8  # t = 1, 4, then the last frame held
    assert out.exists() and len(imageio.mimread(out)) >= 2  # the GIF writer merges the held copies
    assert frames[0].shape == (48, 48, 3)


def test_the_scenario_env(recipe):
    args = recipe.parse_args(["--name", "bsac_d6", "--packet-loss", "0.5", "--blackout", "5", "--base-mass", "30",
                              "--joint-failure", "10", "--joints", "0,2", "--obs-noise", "0.01", "--out", "x.gif"])
    env, actor, label, scenario = recipe.build(args)
    ts = list(env.transform)
    kinds = [type(t) for t in ts]
    # robot-side faults before the link, downlink faults after it (as evaluate_robustness.py puts them)
    assert kinds[:3] == [BaseMass, PeriodicJointFailure, ObservationNoise]
    assert kinds[-2:] == [PacketLoss, CommInterruption]
    assert ts[-2].prob == 0.5 and ts[-1].duration == 5 and list(ts[1].joints) == [0, 2]
    pretrained.check_env("bsac_d6", env)  # the policy's own link
    env.reset()
    assert torch.allclose(env.base_env.base_mass(), torch.tensor(30.0))
    assert label == "bsac d=6" and "packet loss 0.5" in scenario and "blackout 5/20" in scenario


@pytest.mark.parametrize("flags, obstacles", [
    (["--name", "bsac_d6_obstacles"], "side"),  # as trained
    (["--name", "bsac_d6_obstacles", "--obstacles", "0"], False),
    (["--name", "bsac_d6_obstacles", "--obstacle-layout", "beyond"], "beyond"),
    (["--policy", "results/bsac_d6_policy.pt"], None),
    (["--policy", "results/bsac_d6_policy.pt", "--obstacles", "1"], True),  # the old flag: the side layout
])
def test_obstacle_flags(recipe, flags, obstacles):
    from torchrl_teleop.envs._obstacles import resolve_obstacles

    env, *_ = recipe.build(recipe.parse_args([*flags, "--out", "x.gif"]))
    assert env.base_env.cfg.obstacles == resolve_obstacles(obstacles)


def _gif_frames(path):
    import imageio.v3 as iio
    import numpy as np

    frames = iio.imread(path, index=None)
    assert frames.ndim == 4 and frames.shape[1:] == (48, 48, 3), frames.shape  # --size 48, RGB
    assert len(frames) >= 2 and any(np.any(f != frames[0]) for f in frames[1:]), "the robot never moved"
    return frames


def test_the_existing_flags_still_work(recipe, tmp_path):
    out = tmp_path / "scripted.gif"
    recipe.main(["--scripted", "--obstacles", "1", "--out", str(out), *FAST])
    scripted = _gif_frames(out)
    out = tmp_path / "policy.gif"
    recipe.main(["--policy", str(ROOT / "results" / "sac_d6_policy.pt"), "--seed", "3", "--out", str(out), *FAST])
    policy = _gif_frames(out)
    assert len(policy) != len(scripted) or (policy != scripted).any()  # another controller, another film


@pytest.mark.parametrize("flags, message", [
    (["--name", "bsac_d6", "--packet-loss", "1.5"], "prob=1.5"),
    (["--scripted", "--base-mass", "30"], "fault flags need a policy"),
    (["--name", "bsac_d6", "--joints", "first"], "--joints='first'"),
    (["--name", "bsac_d6", "--out", "x.png"], "must end in .gif or .mp4"),
])
def test_bad_flags(recipe, capsys, flags, message):
    argv = flags if "--out" in flags else [*flags, "--out", "x.gif"]
    with pytest.raises(SystemExit):
        recipe.parse_args(argv)
    assert message in capsys.readouterr().err


def test_unknown_name(recipe):
    with pytest.raises(SystemExit, match=r"--name: name='bsac_d9' is not a shipped policy; allowed values"):
        recipe.build(recipe.parse_args(["--name", "bsac_d9", "--out", "x.gif"]))


def test_mp4_without_ffmpeg_says_what_to_install(recipe, tmp_path):
    pytest.importorskip("PIL")
    try:
        import imageio_ffmpeg  # noqa: F401
        pytest.skip("imageio-ffmpeg is installed")
    except ImportError:
        pass
    with pytest.raises(SystemExit, match="imageio-ffmpeg"):
        recipe.main(["--name", "sac_d6", "--out", str(tmp_path / "a.mp4"), *FAST])
