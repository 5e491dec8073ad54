"""recipes/sb3_sac_delayed.py: SB3's SAC trains on FreeFloating-v0 through DelayWrapper,
saves, reloads and evaluates."""

import json
from pathlib import Path

import numpy as np
import pytest
from _recipes import load_recipe

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[2]


def _recipe():
    return load_recipe("sb3_sac_delayed")


@pytest.mark.slow
def test_trains_saves_and_reloads(tmp_path):
    from stable_baselines3 import SAC

    recipe = _recipe()
    out = tmp_path / "run"
    path = recipe.main(["--total-steps", "1500", "--learning-starts", "500", "--batch-size", "64",
                        "--net-arch", "32,32", "--delay", "4", "--obs-jitter", "1", "--initial", "random",
                        "--eval-episodes", "1", "--out", str(out)])
    assert path == out / "model.zip" and path.exists()
    model = SAC.load(path, device="cpu")
    assert model.num_timesteps == 1500
    assert model.observation_space.shape == (37 + 5 * 3 + 1,)  # history K = d_o + xi_o + d_a = 5
    cfg = recipe.Config(**json.loads((out / "config.json").read_text()))
    env = recipe.make_env(cfg)
    obs, _ = env.reset(seed=0)
    trained = SAC.load(path, device="cpu")
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = trained.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    assert env.action_space.contains(a1.astype(np.float32))
    # it learned something: the weights moved from a fresh model's
    fresh = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")
    assert not np.allclose(fresh.policy.actor.mu.weight.detach().numpy(), model.policy.actor.mu.weight.detach().numpy())
    result = recipe.main(["--evaluate", str(path), "--episodes", "1", "--seed", "3"])
    assert result["episodes"] == 1 and 1 <= result["steps_mean"] <= 250
    assert json.loads((out / "eval.json").read_text())["env_steps"] == 1500


def test_bad_flags_name_themselves(capsys):
    recipe = _recipe()
    with pytest.raises(SystemExit):
        recipe.parse_args(["--net-arch", "wide"])
    assert "--net-arch='wide'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        recipe.parse_args(["--initial", "last"])
    assert "invalid choice: 'last'" in capsys.readouterr().err
