"""Predictive BSAC's input: AugmentState(forecast=NominalForecast(delay)) appends the
nominal-model prediction of the state at which the new command acts, on x_t and on the
decision states, and make_env("pbsac") builds it."""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_teleop.modules.controllers import NominalForecast, PredictiveController
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.transforms import AugmentState

N_OBS = 37


def _rollout(algorithm, delay, steps=14, seed=0):
    env = make_env(algorithm, delay, num_envs=2, seed=seed)
    torch.manual_seed(seed)  # the same random actions in both envs
    return env, env.rollout(steps, break_when_any_done=False)


def test_the_forecast_is_the_true_state_when_the_command_acts_on_the_nominal_robot():
    # constant link d_o = d_a = 3: the held o_{t-3} advanced under a_{t-6} .. a_{t-1} is the state at
    # t + 3, exactly what the nominal robot (no fault) will be in when a_t acts
    delay = DelayConfig(delay=6)
    env, td = _rollout("pbsac", delay)
    x, belief = td["augmented"], td["belief"]
    n_x = x.shape[-1] - N_OBS
    f = x[..., n_x:]
    assert not f[:, :3].any()  # nothing received before step d_o
    t = torch.arange(3, x.shape[1] - 3)
    torch.testing.assert_close(f[:, t], belief[:, t + 3], atol=2e-4, rtol=0)
    assert not torch.allclose(f[:, t], belief[:, t], atol=1e-3)  # a prediction, not the current state


def test_the_raw_part_is_bsacs_augmented_state_and_the_decision_states_carry_their_own_forecast():
    delay = DelayConfig(delay=6, obs_jitter=3)  # r-6: random ages
    env, td = _rollout("pbsac", delay, seed=1)
    _, ref = _rollout("bsac", delay, seed=1)
    n_x = ref["augmented"].shape[-1]
    assert td["augmented"].shape[-1] == n_x + N_OBS
    for key in ("augmented", ("next", "augmented"), ("next", "decision_augmented"), ("next", "decision_next_augmented")):
        torch.testing.assert_close(td[key][..., :n_x], ref[key], atol=0, rtol=0)
        raw = td[key][..., :n_x].reshape(-1, n_x).double().numpy()
        want = PredictiveController(delay).forecast(raw)
        np.testing.assert_allclose(td[key][..., n_x:].reshape(-1, N_OBS).double().numpy(), want, atol=1e-5)
    check_env_specs(env)
    assert env.observation_spec["decision_augmented"].shape[-1] == n_x + N_OBS


def test_nominal_forecast_shapes_and_bad_uses():
    delay = DelayConfig(delay=4)
    f = NominalForecast(delay)
    assert f.width == N_OBS and "NominalForecast(constant delay 4" in repr(f)
    x = torch.zeros(2, 3, 37 + 4 * 3 + 1)
    assert f(x).shape == (2, 3, N_OBS) and not f(x).any()  # nothing received: zeros
    with pytest.raises(ValueError, match="augmented state has 10 values"):
        f(torch.zeros(1, 10))
    with pytest.raises(TypeError, match="forecast=.*callable with an integer attribute width"):
        AugmentState(forecast=lambda x: x)
    with pytest.raises(ValueError, match="algorithm='pbsac' forecasts with a model of the FreeFloating robot"):
        make_env("pbsac", delay, env_name="gym", env_id="Pendulum-v1")
    with pytest.raises(ValueError, match="age_scale='link'"):
        make_env("pbsac", DelayConfig(delay=4, age_scale="history"))
