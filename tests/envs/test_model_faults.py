"""Model faults a nominal-model predictor lacks: weak actuators and joint friction.

Each is checked against physics it must reproduce exactly (a weak actuator under
command u is the nominal robot under fraction * u) and against the oracle model
copy that gets the same edit through ``apply_to``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_teleop.modules.controllers import RobotModel
from torchrl_teleop.envs import ActuatorGain, FreeFloatingEnv, JointFriction


def _rollout_obs(transform, command, steps=15, seed=3):
    env = FreeFloatingEnv(num_envs=2, seed=seed)
    env = TransformedEnv(env, transform) if transform is not None else env
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = torch.as_tensor(command, dtype=torch.float32).expand(2, 3).clone()
        td = env.step(td)
        out.append(td["next", "observation"].clone())
        td = td["next"]
    return torch.stack(out)


def test_weak_actuator_is_the_nominal_robot_under_a_scaled_command():
    u = np.array([0.3, -0.4, 0.2])
    weak = _rollout_obs(ActuatorGain(0.5), u)
    scaled = _rollout_obs(None, 0.5 * u)
    full = _rollout_obs(None, u)
    assert torch.allclose(weak, scaled, atol=1e-5)
    assert (weak - full).abs().max() > 1e-2  # the fault changes the motion


def test_weak_actuator_on_one_joint_only():
    env = TransformedEnv(FreeFloatingEnv(num_envs=3, seed=0), ActuatorGain(0.6, joints=[1]))
    env.reset()
    for m in env.base_env.sim.models:
        assert m.actuator_gear[:, 0].tolist() == pytest.approx([1.0, 0.6, 1.0])


def test_resets_do_not_compound_and_partial_resets_set_their_robots():
    env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), ActuatorGain(0.5))
    td = env.reset()
    for _ in range(3):
        td = env.reset()
    assert [m.actuator_gear[0, 0] for m in env.base_env.sim.models] == pytest.approx([0.5, 0.5])
    # a model edited behind the fault's back is set again at its own partial reset only
    env.base_env.sim.models[0].actuator_gear[:, 0] = 1.0
    env.base_env.sim.models[1].actuator_gear[:, 0] = 1.0
    td["_reset"] = torch.tensor([[False], [True]])
    env.reset(td)
    assert env.base_env.sim.models[0].actuator_gear[0, 0] == 1.0
    assert env.base_env.sim.models[1].actuator_gear[0, 0] == pytest.approx(0.5)


@pytest.mark.parametrize("fault", [ActuatorGain(0.6), JointFriction(frictionloss=0.1, damping=0.5)])
def test_oracle_model_copy_predicts_the_faulty_robot(fault):
    env = TransformedEnv(FreeFloatingEnv(num_envs=1, seed=5), fault)
    td = env.reset()
    nominal, oracle = RobotModel(), RobotModel()
    fault.apply_to(oracle.model)
    u = np.array([0.25, -0.3, 0.15])
    s0 = td["observation"][0].double().numpy()
    td["action"] = torch.as_tensor(u, dtype=torch.float32).reshape(1, 3)
    s1 = env.step(td)["next", "observation"][0].double().numpy()
    nominal.set_state(s0)
    oracle.set_state(s0)
    err_oracle = np.abs(oracle.step(u) - s1).max()
    err_nominal = np.abs(nominal.step(u) - s1).max()
    assert err_oracle < 1e-4  # float32 observations
    assert err_nominal > 10 * err_oracle


def test_friction_slows_the_joints():
    u = np.array([0.3, 0.3, 0.3])
    free = _rollout_obs(None, u, steps=10)
    damped = _rollout_obs(JointFriction(frictionloss=0.1, damping=0.5), u, steps=10)
    qd = slice(3, 6)  # joint velocities
    assert (damped[-1, :, qd].abs() < free[-1, :, qd].abs()).all()


def test_specs_and_refusals():
    check_env_specs(TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), JointFriction(0.05)))
    with pytest.raises(ValueError, match="fraction"):
        ActuatorGain(0.0)
    with pytest.raises(ValueError, match="fraction"):
        ActuatorGain(float("nan"))
    with pytest.raises(ValueError, match="frictionloss"):
        JointFriction(frictionloss=-1.0)
    with pytest.raises(ValueError, match="damping"):
        JointFriction(damping=float("inf"))
    with pytest.raises(ValueError, match="joints"):
        TransformedEnv(FreeFloatingEnv(seed=0), ActuatorGain(0.5, joints=[5])).reset()
    with pytest.raises(TypeError, match="inside each worker"):
        TransformedEnv(SerialEnv(2, lambda: FreeFloatingEnv(seed=0)), ActuatorGain(0.5)).reset()


# ------------------------------------------------------------------ domain randomisation
from torchrl_teleop.envs import FaultRandomization  # noqa: E402
from torchrl_teleop.transforms import PeriodicJointFailure  # noqa: E402


def _gears(env):
    return np.stack([m.actuator_gear[:, 0].copy() for m in env.base_env.sim.models])


def test_randomization_draws_each_robot_its_own_actuators():
    env = TransformedEnv(FreeFloatingEnv(num_envs=6, seed=0), FaultRandomization(weak_prob=1.0, weak_range=(0.4, 0.9),
                                                                                  failure_prob=0.0, seed=1))
    env.reset()
    g = _gears(env)
    assert ((g >= 0.4) & (g <= 0.9)).all() and len({tuple(r) for r in g.round(6)}) == 6
    env = TransformedEnv(FreeFloatingEnv(num_envs=3, seed=0), FaultRandomization(weak_prob=0.0, failure_prob=0.0))
    env.reset()
    assert (_gears(env) == 1.0).all()


def test_a_drawn_failure_is_the_periodic_joint_failure():
    # every robot draws joint 2 failing T1 = 5 of 20, nominal motors: the same physics as PeriodicJointFailure
    dr = FaultRandomization(weak_prob=0.0, failure_prob=1.0, failure_durations=(5, 5), joint_sets=[[1]], seed=0)
    a = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=3), dr)
    b = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=3), PeriodicJointFailure(5, period=20, joints=[1]))
    torch.manual_seed(0)
    actions = torch.rand(25, 2, 3) - 0.5
    tda, tdb = a.reset(), b.reset()
    failed = torch.zeros(3, dtype=torch.long)
    for t in range(25):
        tda["action"], tdb["action"] = actions[t].clone(), actions[t].clone()
        tda, tdb = a.step(tda), b.step(tdb)
        assert torch.equal(tda["next", "joint_failed"], tdb["next", "joint_failed"])
        assert torch.equal(tda["next", "observation"], tdb["next", "observation"])
        failed += tda["next", "joint_failed"].sum(0)
        tda, tdb = tda["next"], tdb["next"]
    assert failed.tolist() == [0, 2 * 10, 0]  # steps 0-4 and 20-24 of both robots


def test_partial_reset_redraws_only_the_reset_robot_and_a_seed_repeats():
    def make(seed):
        return TransformedEnv(FreeFloatingEnv(num_envs=3, seed=0), FaultRandomization(weak_prob=1.0, seed=seed))

    env = make(7)
    td = env.reset()
    before = _gears(env)
    td["_reset"] = torch.tensor([[False], [True], [False]])
    env.reset(td)
    after = _gears(env)
    assert np.array_equal(before[[0, 2]], after[[0, 2]]) and not np.array_equal(before[1], after[1])
    other = make(7)
    other.reset()
    assert np.array_equal(_gears(other), before)


def test_randomization_refuses_bad_arguments():
    for kwargs, name in (({"weak_prob": 1.5}, "weak_prob"), ({"weak_range": (0.0, 1.0)}, "weak_range"),
                         ({"failure_durations": (10, 5)}, "failure_durations"), ({"period": 0}, "period"),
                         ({"joint_sets": []}, "joint_sets"), ({"weak_range": 0.5}, "weak_range")):
        with pytest.raises(ValueError, match=name):
            FaultRandomization(**kwargs)


# ---------------------------------------------------------------- friction in the randomisation
def _friction(env):
    """(N, 3, 2): each robot's arm-joint dry friction and damping."""
    out = []
    for m in env.base_env.sim.models:
        dofs = [m.jnt_dofadr[j] for j in range(m.njnt) if m.jnt_type[j] == 3]  # the hinges: the arm's joints
        out.append(np.stack([m.dof_frictionloss[dofs], m.dof_damping[dofs]], -1))
    return np.stack(out)


def test_friction_draws_are_off_by_default_and_the_default_stream_is_unchanged():
    env = TransformedEnv(FreeFloatingEnv(num_envs=4, seed=0), FaultRandomization(seed=3))
    env.reset()
    assert np.all(_friction(env) == 0)  # the nominal robot has no joint friction, and none is drawn
    # the generator's stream as before the friction option (so bsac-dr runs repeat): per robot,
    # weak? -> 3 fractions, failure? -> a joint set and T1
    rng, gears, masks = np.random.default_rng(3), [], []
    for _ in range(4):
        gears.append(rng.uniform(0.5, 1.0, 3) if rng.random() < 0.5 else np.ones(3))
        mask = np.zeros(3, bool)
        if rng.random() < 0.5:
            mask[list(((0,), (1,), (2,), (0, 1, 2))[rng.integers(4)])] = True
            rng.integers(5, 16)
        masks.append(mask)
    assert np.allclose(_gears(env), np.stack(gears)) and np.array_equal(env.transform.fail_mask.numpy(), np.stack(masks))
    env = TransformedEnv(FreeFloatingEnv(num_envs=4, seed=0), FaultRandomization(seed=3, friction_prob=1.0))
    env.reset()
    f = _friction(env)
    assert np.all((f[..., 0] > 0) & (f[..., 0] <= 0.15)) and np.all((f[..., 1] > 0) & (f[..., 1] <= 0.75))
    assert len(np.unique(f[..., 0])) == f[..., 0].size  # each robot and joint its own draw


def test_friction_redraws_from_nominal_and_slows_the_arm():
    env = TransformedEnv(FreeFloatingEnv(num_envs=3, seed=0),
                         FaultRandomization(weak_prob=0.0, failure_prob=0.0, friction_prob=1.0,
                                            frictionloss_range=(0.1, 0.1), damping_range=(0.5, 0.5), seed=0))
    for _ in range(3):  # resets set nominal + draw, never add up
        env.reset()
        assert np.allclose(_friction(env), [0.1, 0.5])
    plain = TransformedEnv(FreeFloatingEnv(num_envs=3, seed=0), FaultRandomization(weak_prob=0.0, failure_prob=0.0, seed=0))
    plain.reset()
    push = torch.full((3, 3), 0.3)
    a = env.step(env.reset().set("action", push))["next", "observation"]
    b = plain.step(plain.reset().set("action", push))["next", "observation"]
    assert not torch.allclose(a, b)  # the same command moves the rubbing arm otherwise


def test_friction_arguments_are_checked():
    for kwargs, name in (({"friction_prob": 2.0}, "friction_prob"), ({"frictionloss_range": (0.2, 0.1)}, "frictionloss_range"),
                         ({"damping_range": (-1.0, 0.5)}, "damping_range"), ({"damping_range": "ab"}, "damping_range")):
        with pytest.raises(ValueError, match=name):
            FaultRandomization(**kwargs)
