import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_teleop.envs import FreeFloatingEnv, FreeFloatingGymEnv, FreeFloatingSim, SimConfig, rotmat_to_rpy
from torchrl_teleop.envs.scripted import scripted_action
from torchrl_teleop.envs._sim import RewardWeights


def make_env(**kw):
    return FreeFloatingEnv(**kw)


def _make_seeded():
    return FreeFloatingEnv(seed=0)


# ---------------------------------------------------------------- the model matches the tables
def test_tables_read_back_from_mjmodel():
    env = FreeFloatingEnv()
    m = env.models[0]
    body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
    joint = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
    np.testing.assert_allclose(m.opt.gravity, 0.0)
    # Table I: masses and principal inertias.
    np.testing.assert_allclose(m.body_mass[body("base")], 60.0)
    np.testing.assert_allclose(m.body_inertia[body("base")], [10, 9, 11])
    for name, mass, inertia in (("link1", 6.6, (1, 1, 0.28)), ("link2", 2.456, (1, 1, 0.14)), ("link3", 0.96, (1, 1, 0.0068))):
        np.testing.assert_allclose(m.body_mass[body(name)], mass)
        np.testing.assert_allclose(m.body_inertia[body(name)], inertia)
    # Base: a 0.7 m box on a free joint at [0, 0, 1].
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "base")
    np.testing.assert_allclose(m.geom_size[g], [0.35, 0.35, 0.35])
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    np.testing.assert_allclose(m.qpos0[:3], [0, 0, 1])
    # Table II: joint ranges and torque limits.
    ranges = [(-math.pi / 2, math.pi / 2), (-math.pi, math.pi), (-math.pi, math.pi)]
    for i, (lo, hi) in enumerate(ranges):
        j = joint(f"joint{i + 1}")
        assert m.jnt_limited[j]
        np.testing.assert_allclose(m.jnt_range[j], [lo, hi], atol=1e-9)
        np.testing.assert_allclose(m.jnt_axis[j], [0, 0, 1])
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-0.5, 0.5]] * 3)
    assert m.actuator_ctrllimited.all()
    # End effector and target radii.
    ee = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "end_effector")
    tg = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "target")
    np.testing.assert_allclose(m.geom_size[ee][0], 0.0375)
    np.testing.assert_allclose(m.geom_size[tg][0], 0.01)
    # Control step: 10 physics steps of 0.004 s.
    assert env.cfg.frame_skip * m.opt.timestep == pytest.approx(0.04)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_action_spec_and_episode_length():
    env = FreeFloatingEnv(seed=0)
    torch.testing.assert_close(env.action_spec.space.low, torch.full((3,), -0.5))
    torch.testing.assert_close(env.action_spec.space.high, torch.full((3,), 0.5))
    env.reset()
    td = env.rollout(400, break_when_any_done=True, auto_reset=False, tensordict=env.reset())
    # Zero torque never reaches the target from most starts: the episode truncates at 250.
    n = td.shape[0]
    if not td["next", "terminated"].any():
        assert n == 250
        assert td["next", "truncated"][-1].item() and not td["next", "truncated"][:-1].any()


@pytest.mark.parametrize("mode,dim", [("free-floating", 37), ("fixed-base", 25)])
def test_specs(mode, dim):
    env = FreeFloatingEnv(mode=mode, seed=0)
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (dim,)
    benv = FreeFloatingEnv(mode=mode, num_envs=3, seed=0)
    check_env_specs(benv)
    assert benv.batch_size == (3,)
    assert benv.observation_spec["observation"].shape == (3, dim)


def test_specs_serial_parallel_transformed():
    check_env_specs(SerialEnv(2, _make_seeded))
    penv = ParallelEnv(2, _make_seeded, mp_start_method="spawn")
    try:
        check_env_specs(penv)
    finally:
        penv.close()
    check_env_specs(TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), StepCounter()))


# ---------------------------------------------------------------- reset distribution
def test_reset_distribution():
    sim = FreeFloatingSim(SimConfig(num_envs=200), seed=3)
    q = np.stack([d.qpos[sim.joint_qpos] for d in sim.datas])
    qd = np.stack([d.qvel[sim.joint_qvel] for d in sim.datas])
    assert np.all(np.abs(q) <= math.pi / 6) and np.abs(q).max() > 0.45
    assert np.all(np.abs(qd) <= 0.005) and np.abs(qd).max() > 0.004
    tgt = sim.target_pos
    np.testing.assert_array_less(np.abs(tgt[:, 0] + 0.25), 0.15 + 1e-12)
    np.testing.assert_array_less(np.abs(tgt[:, 1] + 0.75), 0.15 + 1e-12)
    np.testing.assert_allclose(tgt[:, 2], 1.0)
    assert tgt[:, 0].std() > 0.05 and tgt[:, 1].std() > 0.05
    base = np.stack([d.qpos[:3] for d in sim.datas])
    np.testing.assert_allclose(base, np.tile([0, 0, 1.0], (200, 1)))


def test_observation_layout():
    env = FreeFloatingEnv(seed=1)
    td = env.reset()
    obs = td["observation"].double().numpy()
    d = env.sim.datas[0]
    np.testing.assert_allclose(obs[0:3], d.qpos[env.sim.joint_qpos], atol=1e-6)
    np.testing.assert_allclose(obs[6:9], d.site_xpos[env.sim.ee_site], atol=1e-6)
    np.testing.assert_allclose(obs[18:21], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(obs[30:33], env.sim.target_pos[0], atol=1e-6)
    np.testing.assert_allclose(obs[33:36], 0.0)
    np.testing.assert_allclose(obs[36], np.linalg.norm(obs[6:9] - obs[30:33]), atol=1e-6)
    assert obs[36] == pytest.approx(td["distance"].item(), abs=1e-6)


def test_rpy_roundtrip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        r, p, y = rpy
        Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        mat = (Rz @ Ry @ Rx).reshape(9)
        np.testing.assert_allclose(rotmat_to_rpy(mat), rpy, atol=1e-9)


# ---------------------------------------------------------------- dynamics
def test_momentum_conserved_free_floating_and_base_moves():
    sim = FreeFloatingSim(SimConfig(num_envs=1, qvel_noise=0.0), seed=0)
    lin0, ang0 = sim.momentum()
    np.testing.assert_allclose(lin0, 0, atol=1e-12)
    np.testing.assert_allclose(ang0, 0, atol=1e-12)
    rng = np.random.default_rng(0)
    base0 = sim.datas[0].qpos[:7].copy()
    max_lin = max_ang = 0.0
    for _ in range(250):
        sim.step(rng.uniform(-0.5, 0.5, (1, 3)))
        lin, ang = sim.momentum()
        max_lin, max_ang = max(max_lin, np.abs(lin).max()), max(max_ang, np.abs(ang).max())
    assert max_lin < 1e-3 and max_ang < 1e-3
    # The coupling is real: the base translated and turned.
    moved = np.linalg.norm(sim.datas[0].qpos[:3] - base0[:3])
    turned = np.abs(sim.datas[0].qpos[3:7] - base0[3:7]).max()
    assert moved > 1e-3 and turned > 1e-3


def test_fixed_base_never_moves():
    env = FreeFloatingEnv(mode="fixed-base", seed=0)
    m, d = env.models[0], env.sim.datas[0]
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    env.reset()
    p0 = d.xpos[base].copy()
    r0 = d.xmat[base].copy()
    q0 = d.qpos.copy()
    torch.manual_seed(0)
    for _ in range(100):
        env.rand_step()
    np.testing.assert_array_equal(d.xpos[base], p0)
    np.testing.assert_array_equal(d.xmat[base], r0)
    assert np.abs(d.qpos - q0).max() > 1e-3  # while the arm does move


def test_scripted_controller_reaches_the_whole_target_region():
    """A delay-free resolved-rate law on the generalized Jacobian captures targets at the
    corners and the centre of the target region within 250 steps."""
    corners = np.array([[cx, cy, 1.0] for cx in (-0.40, -0.10) for cy in (-0.90, -0.60)] + [[-0.25, -0.75, 1.0]])
    sim = FreeFloatingSim(SimConfig(num_envs=len(corners)), seed=0)
    sim.reset(target_pos=corners)
    done = np.zeros(len(corners), bool)
    for _ in range(250):
        done |= sim.step(scripted_action(sim))["success"]
        if done.all():
            break
    assert done.all()


# ---------------------------------------------------------------- reward
def test_reward_matches_equations_by_hand():
    w = dict(w1=-1.0, w2=-0.1, w3=-0.1, w4=-0.1, C=100.0)
    env = FreeFloatingEnv(num_envs=2, seed=5, **w)
    env.reset()
    a1 = torch.tensor([[0.3, -0.2, 0.1], [-0.5, 0.5, 0.0]])
    a2 = torch.tensor([[-0.1, 0.4, 0.2], [0.5, 0.5, -0.5]])
    td1 = env.step(TensorDictLike(a1, env))
    td2 = env.step(TensorDictLike(a2, env))
    for td, a, prev in ((td1, a1, torch.zeros(2, 3)), (td2, a2, a1)):
        obs = td["next", "observation"].double()
        dist = obs[:, 36]
        v_e = obs[:, 12:18].norm(dim=-1)
        v_b = obs[:, 24:30].norm(dim=-1)
        r_task = w["w1"] * dist + w["w2"] * torch.log(dist + 1e-6)
        r_con = w["w3"] * (a - prev).double().norm(dim=-1) + w["w4"] * (v_e + v_b)
        r_term = (dist <= 0.05).double() * w["C"]
        expected = r_task + r_con + r_term
        torch.testing.assert_close(td["next", "reward"].squeeze(-1).double(), expected, atol=1e-4, rtol=1e-5)
        torch.testing.assert_close(td["next", "r_task"].squeeze(-1).double(), r_task, atol=1e-4, rtol=1e-5)


def test_time_reward_shifts_every_step_and_nothing_else():
    """``w_time`` adds the same constant to every step's reward, the capture step
    included; the physics, the reward terms and the capture are those of the paper's env."""
    plain, timed = FreeFloatingEnv(num_envs=2, seed=3), FreeFloatingEnv(num_envs=2, seed=3, w_time=-0.7)
    plain.reset(), timed.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        a = torch.rand(2, 3, generator=gen) - 0.5
        p, t = plain.step(TensorDictLike(a, plain))["next"], timed.step(TensorDictLike(a, timed))["next"]
        torch.testing.assert_close(t["observation"], p["observation"], rtol=0, atol=0)
        for key in ("r_task", "r_constraint", "r_terminal", "success"):
            torch.testing.assert_close(t[key], p[key], rtol=0, atol=0)
        torch.testing.assert_close(t["reward"] - p["reward"], torch.full_like(p["reward"], -0.7), rtol=0, atol=1e-5)
    sim = FreeFloatingSim(SimConfig(num_envs=1, reward=RewardWeights(w_time=-2.0)), seed=0)
    sim.reset()
    for _ in range(250):  # the capture step pays C and the time reward together
        out = sim.step(scripted_action(sim))
        if out["success"].all():
            break
    assert out["success"].all()
    assert out["reward"][0] == pytest.approx(out["r_task"][0] + out["r_constraint"][0] + 100.0 - 2.0)
    with pytest.raises(ValueError, match="w_time"):
        FreeFloatingEnv(w_time=float("nan"))


def TensorDictLike(action, env):
    from tensordict import TensorDict

    return TensorDict({"action": action}, batch_size=env.batch_size)


def test_success_terminates_with_bonus():
    sim = FreeFloatingSim(SimConfig(num_envs=1), seed=0)
    sim.reset()
    # Put the target on the end effector: the next step is a success.
    ee = sim.datas[0].site_xpos[sim.ee_site].copy()
    sim.target_pos[0] = ee
    sim.datas[0].mocap_pos[0] = ee
    out = sim.step(np.zeros((1, 3)))
    assert out["success"][0] and out["terminated"][0] and not out["truncated"][0]
    assert out["r_terminal"][0] == 100.0
    assert out["reward"][0] > 50


def test_collision_penalty_only_with_obstacles():
    free = FreeFloatingSim(SimConfig(num_envs=1), seed=0)
    assert not free.collisions().any()
    # An obstacle placed on the end effector collides.
    fixed_target = dict(num_envs=1, q_noise=0.0, qvel_noise=0.0, target_half_range=(0.0, 0.0, 0.0))
    no_obs = FreeFloatingSim(SimConfig(**fixed_target), seed=0)
    offset = no_obs.datas[0].site_xpos[no_obs.ee_site] - no_obs.target_pos[0]
    sim = FreeFloatingSim(SimConfig(**fixed_target, obstacles=((*offset, 0.05),), obstacle_clearance=None), seed=0)
    assert sim.collisions()[0]
    out = sim.step(np.zeros((1, 3)))
    assert out["collision"][0]
    obs = out["observation"][0]
    by_hand = -0.1 * (np.linalg.norm(obs[12:18]) + np.linalg.norm(obs[24:30])) - 1.0
    assert out["r_constraint"][0] == pytest.approx(by_hand, abs=1e-9)
    out2 = no_obs.step(np.zeros((1, 3)))
    assert not out2["collision"][0]
    obs2 = out2["observation"][0]
    assert out2["r_constraint"][0] == pytest.approx(-0.1 * (np.linalg.norm(obs2[12:18]) + np.linalg.norm(obs2[24:30])), abs=1e-9)


def test_obstacles_are_solid_and_follow_the_target():
    from torchrl_teleop.envs import DEFAULT_OBSTACLES

    sim = FreeFloatingSim(SimConfig(num_envs=2, obstacles=DEFAULT_OBSTACLES), seed=0)
    for i, d in enumerate(sim.datas):
        for k, (dx, dy, dz, _) in enumerate(DEFAULT_OBSTACLES):
            np.testing.assert_allclose(d.mocap_pos[1 + k], sim.target_pos[i] + (dx, dy, dz))
    # Drive the end effector at the centre of an obstacle: it stops outside the sphere.
    centre = sim.target_pos[0] + DEFAULT_OBSTACLES[0][:3]
    sim.target_pos[:] = centre
    closest = np.inf
    for _ in range(150):
        sim.step(scripted_action(sim))
        closest = min(closest, np.linalg.norm(sim.datas[0].site_xpos[sim.ee_site] - centre))
    assert closest > DEFAULT_OBSTACLES[0][3]
    # Without obstacles the same controller reaches that point.
    free = FreeFloatingSim(SimConfig(num_envs=1), seed=0)
    free.target_pos[0] = centre
    for _ in range(150):
        free.step(scripted_action(free))
    assert np.linalg.norm(free.datas[0].site_xpos[free.ee_site] - centre) < 0.01


def test_no_episode_starts_in_contact_with_the_obstacles():
    from torchrl_teleop.envs import DEFAULT_OBSTACLES

    # Without the clearance check some initial states put a sphere inside the arm ...
    loose = FreeFloatingSim(SimConfig(num_envs=64, obstacles=DEFAULT_OBSTACLES, obstacle_clearance=None), seed=3)
    assert loose.collisions().any()
    # ... with it (the default, 0.02 m) none does, at full and at partial resets.
    env = FreeFloatingEnv(num_envs=64, obstacles=True, seed=3)
    for mask in (None, np.arange(64) % 3 == 0, None):
        if mask is None:
            env.reset()
        else:
            env.sim.reset(mask)
        gaps = np.array([env.sim.obstacle_gap(i) for i in range(64)])
        assert (gaps >= 0.02).all() and not env.sim.collisions().any()
        for i, d in enumerate(env.sim.datas):  # the spheres still sit where the layout puts them
            for k, (dx, dy, dz, _) in enumerate(DEFAULT_OBSTACLES):
                np.testing.assert_allclose(d.mocap_pos[1 + k], env.sim.target_pos[i] + (dx, dy, dz))
    # The targets are still spread over the target region (not collapsed to a corner).
    tp = env.sim.target_pos
    assert np.ptp(tp[:, 0]) > 0.15 and np.ptp(tp[:, 1]) > 0.15
    # Without obstacles nothing is redrawn: the same seed gives the same initial states.
    a = FreeFloatingSim(SimConfig(num_envs=4), seed=5)
    b = FreeFloatingSim(SimConfig(num_envs=4, obstacle_clearance=None), seed=5)
    np.testing.assert_array_equal(a.target_pos, b.target_pos)


@pytest.mark.parametrize("layout", ["side", "beyond"])
def test_obstacle_layouts_by_name(layout):
    from torchrl_teleop.envs import OBSTACLE_LAYOUTS

    env = FreeFloatingEnv(num_envs=3, obstacles=layout, seed=1)
    assert env.cfg.obstacles == OBSTACLE_LAYOUTS[layout]
    for i, d in enumerate(env.sim.datas):
        for k, (dx, dy, dz, _) in enumerate(OBSTACLE_LAYOUTS[layout]):
            np.testing.assert_allclose(d.mocap_pos[1 + k], env.sim.target_pos[i] + (dx, dy, dz))
    assert FreeFloatingEnv(obstacles=True).cfg.obstacles == OBSTACLE_LAYOUTS["side"]


def test_unsatisfiable_obstacle_clearance_is_a_clear_error():
    # A sphere of radius 0.6 m around the target always reaches the arm.
    with pytest.raises(RuntimeError, match="obstacle_clearance"):
        FreeFloatingEnv(obstacles=[(0.0, 0.0, 0.0, 0.6)])


# ---------------------------------------------------------------- reproducibility, batching
def test_same_seed_same_rollout():
    def run():
        env = FreeFloatingEnv(num_envs=2, seed=7)
        torch.manual_seed(0)
        return env.rollout(60, break_when_any_done=False)

    a, b = run(), run()
    torch.testing.assert_close(a["next", "observation"], b["next", "observation"], rtol=0, atol=0)
    torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)
    c = FreeFloatingEnv(num_envs=2, seed=8).reset()
    assert not torch.equal(a["observation"][:, 0], c["observation"])


def test_partial_reset_only_resets_masked_envs():
    env = FreeFloatingEnv(num_envs=3, seed=0)
    env.reset()
    for _ in range(5):
        env.rand_step()
    before = env.sim.observe().copy()
    from tensordict import TensorDict

    td = TensorDict({"_reset": torch.tensor([[False], [True], [False]])}, batch_size=[3])
    out = env.reset(td)
    after = env.sim.observe()
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    np.testing.assert_allclose(out["observation"][1].double().numpy(), after[1], atol=1e-6)
    assert env.sim.steps.tolist() == [5, 0, 5]
    assert np.abs(after[1] - before[1]).max() > 1e-3


def test_batched_equals_single_physics():
    """Robot i of a batch follows exactly the physics of a single robot with its state."""
    batch = FreeFloatingSim(SimConfig(num_envs=3), seed=0)
    single = FreeFloatingSim(SimConfig(num_envs=1), seed=123)
    for dst, src in ((single.datas[0], batch.datas[2]),):
        dst.qpos[:] = src.qpos
        dst.qvel[:] = src.qvel
    single.target_pos[0] = batch.target_pos[2]
    single.datas[0].mocap_pos[0] = batch.target_pos[2]
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.5, 0.5, (3, 3))
        ob = batch.step(a)["observation"][2]
        os_ = single.step(a[2:3])["observation"][0]
    np.testing.assert_allclose(ob, os_, atol=1e-12)


def test_threaded_physics_equals_serial():
    a = FreeFloatingSim(SimConfig(num_envs=6), seed=2)
    b = FreeFloatingSim(SimConfig(num_envs=6, physics_threads=3), seed=2)
    rng = np.random.default_rng(0)
    for _ in range(10):
        act = rng.uniform(-0.5, 0.5, (6, 3))
        oa, ob = a.step(act)["observation"], b.step(act)["observation"]
    np.testing.assert_array_equal(oa, ob)


# ---------------------------------------------------------------- physical parameters
def test_set_base_mass_scales_inertia():
    env = FreeFloatingEnv(num_envs=2)
    m = env.models
    base = env.sim.base_id
    env.set_base_mass(30.0, env_ids=[1])
    np.testing.assert_allclose(env.base_mass().numpy(), [60.0, 30.0])
    np.testing.assert_allclose(m[1].body_inertia[base], [5.0, 4.5, 5.5])
    np.testing.assert_allclose(m[0].body_inertia[base], [10, 9, 11])
    env.set_base_mass(90.0)
    np.testing.assert_allclose(m[0].body_inertia[base], [15, 13.5, 16.5])
    with pytest.raises(ValueError, match="mass"):
        env.set_base_mass(-1.0)


def test_set_base_mass_keeps_the_live_state():
    sim = FreeFloatingSim(SimConfig(num_envs=2), seed=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        sim.step(rng.uniform(-0.5, 0.5, (2, 3)))
    qpos = [d.qpos.copy() for d in sim.datas]
    qvel = [d.qvel.copy() for d in sim.datas]
    sim.set_base_mass(45.0)
    for d, q, v in zip(sim.datas, qpos, qvel):
        np.testing.assert_array_equal(d.qpos, q)
        np.testing.assert_array_equal(d.qvel, v)


def test_lighter_base_moves_more():
    def base_travel(mass):
        sim = FreeFloatingSim(SimConfig(num_envs=1, q_noise=0, qvel_noise=0), seed=0)
        sim.set_base_mass(mass)
        for _ in range(50):
            sim.step(np.full((1, 3), 0.5))
        return np.linalg.norm(sim.datas[0].qpos[:2] - [0, 0])

    assert base_travel(30.0) > 1.5 * base_travel(90.0)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs,name",
    [
        (dict(mode="floating"), "mode"),
        (dict(num_envs=0), "num_envs"),
        (dict(num_envs=2.5), "num_envs"),
        (dict(frame_skip=0), "frame_skip"),
        (dict(physics_threads=0), "physics_threads"),
        (dict(timestep=-0.1), "timestep"),
        (dict(integrator="rk45"), "integrator"),
        (dict(max_episode_steps=0), "max_episode_steps"),
        (dict(success_threshold=0), "success_threshold"),
        (dict(w1=float("nan")), "w1"),
        (dict(target_half_range=(0.1, -0.1, 0)), "target_half_range"),
        (dict(q_noise=-1.0), "q_noise"),
        (dict(obstacles=[(0, 0, 1)]), "obstacles"),
        (dict(obstacles=True, obstacle_clearance=-0.01), "obstacle_clearance"),
        (dict(obstacles="ring"), "obstacles"),
        (dict(obstacles=True, obstacle_clearance=float("inf")), "obstacle_clearance"),
    ],
)
def test_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FreeFloatingEnv(**kwargs)


def test_mode_error_lists_allowed_values():
    with pytest.raises(ValueError, match="free-floating.*fixed-base"):
        FreeFloatingEnv(mode="bogus")


# ---------------------------------------------------------------- gymnasium
def test_gymnasium_registration_and_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("FreeFloating-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (37,)
    obs2, _ = gym.make("FreeFloating-v0").reset(seed=0)
    np.testing.assert_array_equal(obs, obs2)
    fixed = FreeFloatingGymEnv(mode="fixed-base")
    assert fixed.reset(seed=0)[0].shape == (25,)


def test_gym_and_torchrl_agree():
    genv = FreeFloatingGymEnv()
    obs_g, _ = genv.reset(seed=11)
    tenv = FreeFloatingEnv(seed=11)
    obs_t = tenv.reset()["observation"].numpy()
    np.testing.assert_allclose(obs_g, obs_t, atol=1e-6)


# ---------------------------------------------------------------- rendering
def test_render_rgb_headless():
    env = FreeFloatingEnv(seed=0)
    env.reset()
    try:
        frame = env.render(width=64, height=64)
    except Exception as err:  # no GL backend on this machine
        pytest.skip(f"no headless GL: {err}")
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0


def test_terminate_on_collision_ends_the_episode_at_the_first_contact():
    from torchrl_teleop.envs import FreeFloatingSim, SimConfig

    # A layout towards the base, checked off at reset: about a third of the robots start in contact.
    layout = ((-0.11, 0.09, 0, 0.05), (0.11, 0.09, 0, 0.05))
    outs = {}
    for flag in (False, True):
        sim = FreeFloatingSim(SimConfig(num_envs=64, obstacles=layout, obstacle_clearance=None,
                                        terminate_on_collision=flag), seed=3)
        outs[flag] = sim.step(np.zeros((64, 3)))
    hit = outs[True]["collision"]
    assert hit.any() and not hit.all()
    assert not (outs[False]["terminated"] & ~outs[False]["success"]).any()
    assert (outs[True]["terminated"] == (outs[True]["success"] | hit)).all()
    assert not (outs[True]["truncated"] & outs[True]["terminated"]).any()
    np.testing.assert_array_equal(outs[True]["reward"], outs[False]["reward"])  # the same step, the same penalty


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_action_raises(bad):
    env = FreeFloatingEnv(num_envs=2, seed=0)
    td = env.reset()
    action = torch.zeros(2, 3)
    action[1, 2] = bad
    td["action"] = action
    with pytest.raises(ValueError, match=r"action holds NaN or infinite values for robots \[1\]"):
        env.step(td)
    # a robot that does not step may hold anything
    sim = env.sim
    out = sim.step(action.numpy(), mask=np.array([True, False]))
    assert np.isfinite(out["observation"]).all()
