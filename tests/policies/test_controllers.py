"""The classical controllers: state reconstruction, exact prediction, graceful faults."""

import doctest

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

import torchrl_teleop.modules.controllers
from torchrl_teleop.modules.controllers import (
    DelayedJacobianController,
    JacobianLaw,
    PredictiveController,
    PredictiveMPC,
    RobotModel,
    decode_augmented,
)
from torchrl_teleop.envs import FreeFloatingEnv, FreeFloatingSim, SimConfig
from torchrl_teleop.envs.scripted import scripted_action
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.transforms import CommInterruption, PacketLoss


def _rollout(env, ctrl, steps):
    """Per decision t: the controller's predicted state and the row's belief s_t."""
    td = env.reset()
    preds, beliefs, actions = [], [], []
    for _ in range(steps):
        td = ctrl(td)
        actions.append(td["action"].clone())
        if getattr(ctrl, "last_prediction", None) is not None:
            preds.append(ctrl.last_prediction.copy())
        beliefs.append(td["belief"].double().numpy().copy())
        td = step_mdp(env.step(td))
    return np.stack(preds) if preds else None, np.stack(beliefs), torch.stack(actions)


# ---------------------------------------------------------------- the model copy
def test_model_reconstructs_the_state_from_an_observation():
    """set_state(obs) then observe() gives obs back, and a step of the copy is the
    robot's step: the observation determines MuJoCo's state."""
    sim = FreeFloatingSim(SimConfig(num_envs=3), seed=1)
    rng = np.random.default_rng(0)
    for _ in range(40):  # move the base and the arm away from the reset state
        sim.step(rng.uniform(-0.5, 0.5, (3, 3)))
    obs = sim.observe()
    qpos = [d.qpos.copy() for d in sim.datas]
    qvel = [d.qvel.copy() for d in sim.datas]
    u = rng.uniform(-0.5, 0.5, (3, 3))
    nxt = sim.step(u)["observation"]
    model = RobotModel()
    for i in range(3):
        model.set_state(obs[i])
        np.testing.assert_allclose(model.observe(), obs[i], atol=1e-9)
        np.testing.assert_allclose(model.data.qpos, qpos[i], atol=1e-9)
        np.testing.assert_allclose(model.data.qvel, qvel[i], atol=1e-9)
        np.testing.assert_allclose(model.step(u[i]), nxt[i], atol=1e-8)


def test_fixed_base_model():
    sim = FreeFloatingSim(SimConfig(mode="fixed-base", num_envs=1), seed=0)
    obs = sim.observe()[0]
    model = RobotModel(mode="fixed-base")
    model.set_state(obs)
    np.testing.assert_allclose(model.observe(), obs, atol=1e-9)


def test_model_arguments_are_checked():
    with pytest.raises(ValueError, match="base_mass"):
        RobotModel(base_mass=-1.0)
    with pytest.raises(ValueError, match="mode"):
        RobotModel(mode="orbital")
    with pytest.raises(ValueError, match="obs has shape"):
        RobotModel().set_state(np.zeros(25))
    with pytest.raises(ValueError, match="kd"):
        JacobianLaw(kd=0.0)
    with pytest.raises(TypeError, match="delay"):
        PredictiveController(6)
    with pytest.raises(ValueError, match="history"):
        PredictiveController(DelayConfig(delay=0))
    with pytest.raises(TypeError, match="model"):
        PredictiveController(DelayConfig(delay=2), model=60.0)
    with pytest.raises(ValueError, match="horizon"):
        PredictiveMPC(DelayConfig(delay=2), horizon=0)


def test_mismatched_model_is_heavier():
    assert RobotModel(base_mass=90.0).model.body_mass[1] == pytest.approx(90.0)
    assert RobotModel().model.body_mass[1] == pytest.approx(60.0)


# ---------------------------------------------------------------- the naive controller
def test_naive_controller_is_the_scripted_law_on_the_true_state():
    """Without delay transforms the held observation is the true state, and the
    controller's command is scripted_action's on the robot itself."""
    env = FreeFloatingEnv(num_envs=3, seed=2)
    ctrl = DelayedJacobianController()
    td = env.reset()
    for _ in range(5):
        td = ctrl(td)
        expected = scripted_action(env.sim)
        np.testing.assert_allclose(td["action"].double().numpy(), expected, atol=1e-4)
        td = step_mdp(env.step(td))


def test_naive_controller_acts_on_the_late_observation():
    delay = DelayConfig(delay=6)
    env = make_env("bsac", delay, num_envs=2, seed=0)
    ctrl = DelayedJacobianController()
    td = env.reset()
    for t in range(delay.obs_delay + 1):
        td = ctrl(td)
        if t < delay.obs_delay:  # nothing has arrived: zero torque
            assert td["action"].abs().max() == 0
        td = step_mdp(env.step(td))
    with pytest.raises(ValueError, match="in_key"):
        DelayedJacobianController(in_key="augmented")(td)


# ---------------------------------------------------------------- exact prediction
@pytest.mark.parametrize("delay", [DelayConfig(delay=6), DelayConfig(delay=5), DelayConfig(delay=2, obs_delay=0),
                                   DelayConfig(delay=8, obs_jitter=4)],
                         ids=["c-6", "d5-split2-3", "d2-split0-2", "r-8"])
def test_exact_model_predicts_the_state_the_command_acts_on(delay):
    """With the exact model, the prediction at decision t is the true state s_{t+d_a}
    (the belief of row t + d_a), to the observation's float32 precision."""
    env = make_env("bsac", delay, num_envs=4, seed=3)
    ctrl = PredictiveController(delay)
    T = 45
    preds, beliefs, _ = _rollout(env, ctrl, T)
    da = delay.action_delay
    P, Bl = preds[: T - da], beliefs[da:]
    valid = ~np.isnan(P[..., 0])
    # Once telemetry arrives every decision is predicted (from t = d_o on for constant delays).
    assert valid[delay.obs_delay + delay.obs_jitter:].all()
    assert not valid[: delay.obs_delay].any()
    err = np.abs(P - Bl)[valid]
    assert err.max() < 1e-5, err.max()
    # and the prediction is not trivially the held observation: the arm has moved
    held = beliefs[: T - da]
    assert np.abs(held - Bl)[valid][:, :3].max() > 1e-2


def test_prediction_uses_the_given_model():
    """A wrong base mass makes the prediction wrong by far more than the exact
    model's rounding."""
    delay = DelayConfig(delay=8)
    env = make_env("bsac", delay, num_envs=2, seed=4)
    preds, beliefs, _ = _rollout(env, PredictiveController(delay, model=RobotModel(base_mass=20.0)), 60)
    da = delay.action_delay
    P, Bl = preds[: 60 - da], beliefs[da:]
    valid = ~np.isnan(P[..., 0])
    assert np.abs(P - Bl)[valid].max() > 1e-4


def test_controller_refuses_another_links_layout():
    env = make_env("bsac", DelayConfig(delay=6), num_envs=1, seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="history"):
        PredictiveController(DelayConfig(delay=4))(td)


def test_decode_and_commands_in_flight():
    delay = DelayConfig(delay=4)  # K = 4, d_a = 2, A = 2
    ctrl = PredictiveController(delay)
    window = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(ctrl.commands_in_flight(window, 2), window)
    np.testing.assert_array_equal(ctrl.commands_in_flight(window, 1), window[1:])
    clipped = ctrl.commands_in_flight(window, 3)  # older than the window: pad the oldest
    assert clipped.shape == (5, 3)
    np.testing.assert_array_equal(clipped[:2], window[[0, 0]])
    x = np.concatenate([np.ones(37), window.ravel(), [1.0]])[None]
    _, w, age = decode_augmented(x, 37, 4, 2)
    assert age.tolist() == [3]
    np.testing.assert_array_equal(w[0], window)


# ---------------------------------------------------------------- faults
@pytest.mark.parametrize("case", ["loss", "blackout", "jitter", "no-telemetry"])
@pytest.mark.parametrize("cls", [PredictiveController, PredictiveMPC, DelayedJacobianController])
def test_graceful_under_faults(case, cls):
    """Packet loss, blackouts and jitter: finite commands within the torque limits,
    every step; with no telemetry at all, zero torque."""
    torch.manual_seed(0)
    delay = DelayConfig(delay=6, obs_jitter=3) if case == "jitter" else DelayConfig(delay=6)
    after = {"loss": [PacketLoss(0.5)], "blackout": [CommInterruption(15, period=20)], "jitter": [],
             "no-telemetry": [PacketLoss(1.0)]}[case]
    env = make_env("bsac", delay, num_envs=3, seed=5, transforms_after=after)
    if cls is DelayedJacobianController:
        ctrl = cls()
    elif cls is PredictiveMPC:
        ctrl = cls(delay, horizon=2)
    else:
        ctrl = cls(delay)
    _, beliefs, actions = _rollout(env, ctrl, 50)
    assert torch.isfinite(actions).all()
    assert actions.abs().max() <= 0.5 + 1e-6
    if case == "no-telemetry":
        assert actions.abs().max() == 0
    else:
        assert actions.abs().max() > 0
    assert np.isfinite(beliefs).all()


def test_blackout_prediction_stays_finite_and_close():
    """During a blackout the age is clipped; the prediction pads the missing command
    and stays finite (and, the arm being slow, within centimetres of the truth)."""
    torch.manual_seed(1)
    delay = DelayConfig(delay=6)
    env = make_env("bsac", delay, num_envs=2, seed=6, transforms_after=[CommInterruption(10, period=20)])
    ctrl = PredictiveController(delay)
    preds, beliefs, _ = _rollout(env, ctrl, 60)
    da = delay.action_delay
    P, Bl = preds[: 60 - da], beliefs[da:]
    valid = ~np.isnan(P[..., 0])
    assert valid[20:].all()
    assert np.isfinite(P[valid]).all()
    assert np.abs(P - Bl)[valid][:, 6:9].max() < 0.1  # end-effector position, m


# ---------------------------------------------------------------- end to end
def test_predictor_beats_the_naive_law_under_a_long_delay():
    """c-8, 10 episodes, a stiff law: acting on the state 4 steps late makes it
    overshoot and miss half of the targets; predicting the commands in flight
    captures them all."""
    delay = DelayConfig(delay=8)
    law = dict(gain=6.0, vmax=0.5, kd=12.0)
    naive = evaluate(DelayedJacobianController(law=JacobianLaw(**law)), delay, "bsac", episodes=10, seed=0, max_steps=150)
    pred = evaluate(PredictiveController(delay, law=JacobianLaw(**law)), delay, "bsac", episodes=10, seed=0, max_steps=150)
    assert pred["success_rate"] == 1.0
    assert naive["success_rate"] <= 0.8


def test_docstring_examples():
    result = doctest.testmod(torchrl_teleop.modules.controllers, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0
    assert result.failed == 0
