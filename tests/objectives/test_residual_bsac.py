"""Residual predictive BSAC (algorithm=rbsac): the forecast also carries the predictive
controller's command, and the actor is a residual policy over it (modules.ResidualBox), so
that an untrained actor acts as the predictor and the loss trains it unchanged."""

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor
from torch import nn
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

from torchrl_teleop.modules.controllers import JacobianLaw, NominalForecast, PredictiveController
from torchrl_teleop.env_factory import RESIDUAL_BASE_GAINS
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.policies import load_policy, save_policy
from torchrl_teleop.modules import ResidualBox, make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss, bsac_keys
from torchrl_teleop.objectives.bsac import sample_tanh_gaussian

ROOT = Path(__file__).resolve().parents[2]
N_OBS = 37


def _zero_last_layer(actor):
    """An actor whose network outputs loc = 0: its squashed mean is the box's centre."""
    last = [m for m in actor.module[0].module.modules() if isinstance(m, nn.Linear)][-1]
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    return actor


def test_the_base_law_is_the_tuned_predictive_controllers():
    tuned = json.loads((ROOT / "results/classical/tuning.json").read_text())["gains"]["predictive"]
    assert RESIDUAL_BASE_GAINS == {k: float(v) for k, v in tuned.items()}


def test_the_forecast_appends_the_predictors_command_to_the_forecast_state():
    delay = DelayConfig(delay=6, obs_jitter=3)
    env = make_env("rbsac", delay, num_envs=2, seed=3)
    check_env_specs(env)
    torch.manual_seed(3)
    td = env.rollout(12, break_when_any_done=False)
    x = td["augmented"]
    n_raw = make_env("bsac", delay).observation_spec["augmented"].shape[-1]  # BSAC's x_t
    assert x.shape[-1] == n_raw + N_OBS + 3
    raw = x[..., :n_raw]
    state_only = NominalForecast(delay)(raw)
    torch.testing.assert_close(x[..., n_raw:n_raw + N_OBS], state_only)
    predictor = PredictiveController(delay, law=JacobianLaw(**RESIDUAL_BASE_GAINS))
    command = predictor(TensorDict({"augmented": raw}, raw.shape[:-1]))["action"]
    torch.testing.assert_close(x[..., -3:], command, atol=1e-6, rtol=0)
    assert x[:, 5:, -3:].abs().sum() > 0  # the predictor acts once observations arrive


def test_an_untrained_residual_actor_acts_as_the_predictor():
    delay = DelayConfig(delay=4)
    env = make_env("rbsac", delay, num_envs=2, seed=0)
    n_x = env.observation_spec["augmented"].shape[-1]
    actor = _zero_last_layer(make_actor("augmented", n_x, env.action_spec, hidden=(16, 16), residual=True))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(15, actor, break_when_any_done=False)
    base = td["augmented"][..., -3:]
    # the deterministic action is the base command
    torch.testing.assert_close(td["action"], base, atol=1e-6, rtol=0)
    assert (base.abs() > 0.45).any() and (base.abs() < 0.4).any()  # saturated and not
    # sampled actions stay within the radius (0.25) of it; a plain actor on the same input does not follow it
    td = env.rollout(15, actor, break_when_any_done=False)
    assert ((td["action"] - td["augmented"][..., -3:]).abs() <= 0.25 + 1e-6).all()
    plain = _zero_last_layer(make_actor("augmented", n_x, env.action_spec, hidden=(16, 16)))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        a = plain(TensorDict({"augmented": td["augmented"]}, td.batch_size))["action"]
    assert (a - td["augmented"][..., -3:]).abs().max() > 0.05


def test_the_loss_fast_path_samples_the_residual_actors_own_distribution():
    torch.manual_seed(0)
    spec = make_env("bsac", DelayConfig(delay=2)).action_spec_unbatched
    actor = make_actor("augmented", 20, spec, hidden=(16, 16), residual=True)
    loss = BSACLoss(actor, make_critic(N_OBS, 3, hidden=(16, 16)), action_spec=spec)
    loss.set_keys(**bsac_keys("rbsac"))
    assert loss._policy_net is actor.module[0].module.net  # the tensor-only path, not get_dist
    x = torch.randn(64, 20)
    x[:, -3:] = torch.rand(64, 3) - 0.5  # base commands inside the box
    noise = torch.randn(64, 3)
    a, logp = loss._sample(x, noise)
    dist = actor.get_dist(TensorDict({"augmented": x}, [64]))
    torch.testing.assert_close(logp, dist.log_prob(a), atol=2e-4, rtol=1e-4)
    loc, scale = actor.module[0].module.net(x)
    torch.testing.assert_close(a, x[:, -3:] + 0.25 * torch.tanh(loc + scale * noise), atol=1e-6, rtol=0)
    # the log-prob is that of the residual alone: the box's centre does not enter it
    _, logp_centred = sample_tanh_gaussian(loc, scale, torch.zeros(3), 0.25 * torch.ones(3), noise)
    torch.testing.assert_close(logp, logp_centred)


def test_the_policy_file_round_trips_the_residual_actor(tmp_path):
    delay = DelayConfig(delay=4)
    env = make_env("rbsac", delay, num_envs=1, seed=0)
    n_x = env.observation_spec["augmented"].shape[-1]
    actor = make_actor("augmented", n_x, env.action_spec, hidden=(16, 16), residual=True)
    actor.module[0].module.radius.fill_(0.1)  # another box than the default: the file keeps it
    save_policy(tmp_path / "p.pt", actor, algorithm="rbsac", delay=delay, hidden=(16, 16), in_dim=n_x)
    loaded, meta = load_policy(tmp_path / "p.pt")
    assert isinstance(loaded.module[0].module, ResidualBox)
    assert float(loaded.module[0].module.radius[0]) == pytest.approx(0.1)
    x = torch.randn(5, n_x)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        want = actor(TensorDict({"augmented": x}, [5]))["action"]
        got = loaded(TensorDict({"augmented": x}, [5]))["action"]
    torch.testing.assert_close(got, want)


def test_bad_residual_arguments_are_named():
    spec = make_env("bsac", DelayConfig(delay=2)).action_spec_unbatched
    with pytest.raises(ValueError, match="residual=True reads the base command from the input's last 3 values; in_dim=3"):
        make_actor("augmented", 3, spec, residual=True)
    with pytest.raises(TypeError, match="residual='yes' must be a bool"):
        make_actor("augmented", 20, spec, residual="yes")
    net = nn.Sequential(nn.Linear(5, 4), NormalParamExtractor())
    with pytest.raises(ValueError, match="radius=0.0 must be a finite number > 0"):
        ResidualBox(net, 2, radius=0.0)
    with pytest.raises(TypeError, match="command=1 must be a bool"):
        NominalForecast(DelayConfig(delay=2), command=1)
    with pytest.raises(ValueError, match="algorithm='rbsac' forecasts with a model of the FreeFloating robot"):
        make_env("rbsac", DelayConfig(delay=2), env_name="gym", env_id="Pendulum-v1")
