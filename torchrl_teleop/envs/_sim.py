"""The FreeFloating simulator core: N MuJoCo robots stepped together, in NumPy.

Both front ends (the TorchRL :class:`~torchrl_teleop.envs.FreeFloatingEnv` and the
Gymnasium ``FreeFloating-v0``) sit on :class:`FreeFloatingSim`, so they share one
definition of the state, the reward and the reset distribution.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from torchrl_teleop._data import data_dir

from ._config import MODES, RewardWeights, SimConfig  # noqa: F401 (the simulator's config, re-exported)

MODEL_FILES = {"free-floating": "free_floating.xml", "fixed-base": "fixed_base.xml"}
N_JOINTS = 3
#: Length of the state vector per mode: Eq. 6 (2n + 31) and Eq. 5 (2n + 19) with n = 3.
OBS_DIM = {"free-floating": 2 * N_JOINTS + 31, "fixed-base": 2 * N_JOINTS + 19}


def model_dir() -> Path:
    """The folder holding the MJCF files (``envs/`` in a checkout, package data in a wheel)."""
    path = data_dir("torchrl_teleop._mjcf", "envs", "free_floating.xml")
    if path is None:
        raise FileNotFoundError("FreeFloating MJCF files not found (in the package data torchrl_teleop._mjcf or "
                                f"{Path(__file__).resolve().parents[2] / 'envs'})")
    return path


def rotmat_to_rpy(mat: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (Z-Y-X Tait-Bryan: R = Rz(yaw) Ry(pitch) Rx(roll)) of rotation matrices.

    ``mat`` has shape (..., 9) (MuJoCo's row-major xmat) or (..., 3, 3).
    """
    m = mat.reshape(*mat.shape[: -1 if mat.shape[-1] == 9 else -2], 3, 3)
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def _build_model(cfg: SimConfig) -> mujoco.MjModel:
    path = model_dir() / MODEL_FILES[cfg.mode]
    spec = mujoco.MjSpec.from_file(str(path))
    spec.option.timestep = cfg.timestep
    spec.option.integrator = {
        "Euler": mujoco.mjtIntegrator.mjINT_EULER,
        "RK4": mujoco.mjtIntegrator.mjINT_RK4,
        "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    }[cfg.integrator]
    if cfg.obstacles:
        # Obstacles are solid: the robot's geoms (contype 2) collide with them (conaffinity 2)
        # but still not with each other (their conaffinity stays 0). The base and the arm
        # can hit them; the target and the capture zone are drawn only.
        for body in spec.body("base").find_all(mujoco.mjtObj.mjOBJ_BODY) + [spec.body("base")]:
            for geom in body.geoms:
                geom.contype = 2
    # Mocap bodies: fixed in the world during an episode, moved with the target at reset.
    for i, (x, y, z, r) in enumerate(cfg.obstacles):
        body = spec.worldbody.add_body(name=f"obstacle{i}", pos=[x, y, z], mocap=True)
        body.add_geom(
            name=f"obstacle{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[r, 0, 0],
            rgba=[0.85, 0.2, 0.2, 0.6],
            contype=0,
            conaffinity=2,
        )
    return spec.compile()


class FreeFloatingSim:
    """``num_envs`` FreeFloating robots, each with its own MjModel (so that physical
    parameters can differ per robot) and MjData.

    State layout (``obs``), per robot, all in the world frame:

    ===================== ======= =====================================================
    field                 size    content
    ===================== ======= =====================================================
    q                     3       joint angles (rad)
    q_dot                 3       joint velocities (rad/s)
    p_e                   6       end-effector position (m) and orientation (roll, pitch, yaw)
    v_e                   6       end-effector linear (m/s) and angular (rad/s) velocity
    p_b (free-floating)   6       base position and orientation (roll, pitch, yaw)
    v_b (free-floating)   6       base linear and angular velocity
    p_target              6       target position and orientation (always zero angles)
    d                     1       end-effector-to-target distance (m)
    ===================== ======= =====================================================

    Orientations are Z-Y-X Tait-Bryan angles (R = Rz(yaw) Ry(pitch) Rx(roll)) in radians,
    each in (-pi, pi]; the arm moves in a plane, so the angle that changes is the yaw, and
    roll and pitch stay near zero (away from the pitch = +/-pi/2 singularity).
    """

    def __init__(self, cfg: SimConfig, seed: int | None = None):
        cfg.validate()
        self.cfg = cfg
        self.n = cfg.num_envs
        self.models = [_build_model(cfg) for _ in range(self.n)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        m = self.models[0]
        self.free = cfg.mode == "free-floating"
        self.obs_dim = OBS_DIM[cfg.mode]
        self.base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
        self.ee_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self.ee_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "end_effector")
        self.joint_qpos = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i + 1}")] for i in range(N_JOINTS)])
        self.joint_qvel = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i + 1}")] for i in range(N_JOINTS)])
        self.ctrl_low = m.actuator_ctrlrange[:, 0].copy()
        self.ctrl_high = m.actuator_ctrlrange[:, 1].copy()
        self.nominal_base_mass = float(m.body_mass[self.base_id])
        self.nominal_base_inertia = m.body_inertia[self.base_id].copy()
        self.init_qpos = m.qpos0.copy()
        # The robot's own geoms, for collision checks against obstacles.
        self.robot_geoms = np.array([g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == self.base_id], dtype=int)
        self.obstacle_geoms = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{i}") for i in range(len(cfg.obstacles))], dtype=int)
        self.target_pos = np.zeros((self.n, 3))
        self.prev_action = np.zeros((self.n, N_JOINTS))
        self.steps = np.zeros(self.n, dtype=np.int64)
        # Preallocated per-robot buffers that observe() fills (no per-step allocations there).
        self._q, self._qd = np.zeros((self.n, N_JOINTS)), np.zeros((self.n, N_JOINTS))
        self._ee_pos, self._ee_mat, self._ee_vel = np.zeros((self.n, 3)), np.zeros((self.n, 9)), np.zeros((self.n, 6))
        self._b_pos, self._b_mat, self._b_vel = np.zeros((self.n, 3)), np.zeros((self.n, 9)), np.zeros((self.n, 6))
        self._pool = None
        if cfg.physics_threads > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(cfg.physics_threads, thread_name_prefix="freefloating-physics")
        self.rng = np.random.default_rng(seed)
        self.reset()
        # The first reset() after construction draws from the fresh seed, like
        # Gymnasium's reset(seed=...), so both front ends agree for one seed.
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ seeding, reset
    def seed(self, seed: int | None):
        self.rng = np.random.default_rng(seed)

    def reset(self, mask: np.ndarray | None = None, target_pos: np.ndarray | None = None):
        """Reset the robots where ``mask`` is True (all when None); returns the full state batch."""
        idx = np.arange(self.n) if mask is None else np.flatnonzero(mask)
        cfg = self.cfg
        center = np.asarray(cfg.target_center)
        half = np.asarray(cfg.target_half_range)
        redraw = bool(cfg.obstacles) and cfg.obstacle_clearance is not None and target_pos is None
        for i in idx:
            m, d = self.models[i], self.datas[i]
            for _ in range(self.MAX_RESET_DRAWS):
                mujoco.mj_resetData(m, d)
                d.qpos[self.joint_qpos] += self.rng.uniform(-cfg.q_noise, cfg.q_noise, N_JOINTS)
                d.qvel[self.joint_qvel] = self.rng.uniform(-cfg.qvel_noise, cfg.qvel_noise, N_JOINTS)
                tgt = center + self.rng.uniform(-1.0, 1.0, 3) * half if target_pos is None else np.asarray(target_pos)[i]
                self.target_pos[i] = tgt
                d.mocap_pos[0] = tgt
                for k, (dx, dy, dz, _) in enumerate(cfg.obstacles):
                    d.mocap_pos[1 + k] = tgt + (dx, dy, dz)
                mujoco.mj_forward(m, d)
                if not redraw or self.obstacle_gap(i) >= cfg.obstacle_clearance:
                    break
            else:
                raise RuntimeError(
                    f"no initial state (joint noise q_noise, target in target_center +/- target_half_range) leaves obstacle_clearance="
                    f"{cfg.obstacle_clearance} m between the obstacles and the robot after {self.MAX_RESET_DRAWS} "
                    "draws; move the obstacles, widen the target range, or pass obstacle_clearance=None")
            self.prev_action[i] = 0.0
            self.steps[i] = 0
        return self.observe()

    # ------------------------------------------------------------------ physics
    def step(self, action: np.ndarray, mask: np.ndarray | None = None):
        """Apply ``action`` (num_envs, 3) for one control step; returns a dict of batches.

        Commands are clipped to the torque limits (the motors cannot exceed them).
        A NaN or infinite command of a robot that steps raises a ValueError:
        MuJoCo would replace it by zero torque with a warning on stderr only.
        """
        action = np.asarray(action, dtype=np.float64).reshape(self.n, N_JOINTS)
        idx = range(self.n) if mask is None else np.flatnonzero(mask)
        stepped = action if mask is None else action[idx]
        if not np.isfinite(stepped).all():
            bad = sorted({int(i) for i in np.flatnonzero(~np.isfinite(action).all(-1)) if mask is None or mask[i]})
            raise ValueError(
                f"action holds NaN or infinite values for robots {bad}; commands must be finite "
                f"torques (they are clipped to [{self.ctrl_low.min()}, {self.ctrl_high.max()}] N m)"
            )
        action = np.clip(action, self.ctrl_low, self.ctrl_high)
        if self._pool is not None and len(idx) >= 2 * self.cfg.physics_threads:
            # Robots are independent: chunks of them step in parallel threads.
            chunks = np.array_split(np.asarray(idx), self.cfg.physics_threads)
            list(self._pool.map(lambda c: self._physics(c, action), chunks))
        else:
            self._physics(idx, action)
        self.steps[list(idx)] += 1
        obs = self.observe()
        out = self.reward(obs, action)
        self.prev_action[list(idx)] = action[list(idx)]
        out["observation"] = obs
        out["truncated"] = (self.steps >= self.cfg.max_episode_steps) & ~out["success"]
        out["terminated"] = out["success"].copy()
        if self.cfg.terminate_on_collision:
            out["terminated"] |= out["collision"]
            out["truncated"] &= ~out["terminated"]
        return out

    def _physics(self, idx, action):
        fs = self.cfg.frame_skip
        models, datas = self.models, self.datas
        for i in idx:
            d = datas[i]
            d.ctrl[:] = action[i]
            mujoco.mj_step(models[i], d, fs)

    def observe(self) -> np.ndarray:
        """The state batch (num_envs, obs_dim). One pass over the robots copies the raw
        MuJoCo quantities into preallocated arrays; the rest is batched NumPy."""
        n = self.n
        q, qd = self._q, self._qd
        ee_pos, ee_mat, ee_vel = self._ee_pos, self._ee_mat, self._ee_vel
        b_pos, b_mat, b_vel = self._b_pos, self._b_mat, self._b_vel
        site, base, jq, jv = self.ee_site, self.base_id, self.joint_qpos, self.joint_qvel
        obj_vel = mujoco.mj_objectVelocity
        SITE, BODY = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_BODY
        for i, (m, d) in enumerate(zip(self.models, self.datas)):
            q[i] = d.qpos[jq]
            qd[i] = d.qvel[jv]
            ee_pos[i] = d.site_xpos[site]
            ee_mat[i] = d.site_xmat[site]
            obj_vel(m, d, SITE, site, ee_vel[i], 0)  # [angular, linear], world frame
            if self.free:
                b_pos[i] = d.xpos[base]
                b_mat[i] = d.xmat[base]
                obj_vel(m, d, BODY, base, b_vel[i], 0)
        parts = [q, qd, ee_pos, rotmat_to_rpy(ee_mat), ee_vel[:, 3:], ee_vel[:, :3]]
        if self.free:
            parts += [b_pos, rotmat_to_rpy(b_mat), b_vel[:, 3:], b_vel[:, :3]]
        dist = np.linalg.norm(ee_pos - self.target_pos, axis=-1, keepdims=True)
        parts += [self.target_pos, np.zeros((n, 3)), dist]
        return np.concatenate(parts, axis=-1)

    #: Initial-state draws per reset before the obstacle clearance is declared unsatisfiable.
    MAX_RESET_DRAWS = 1000

    def obstacle_gap(self, i: int, distmax: float = 1.0) -> float:
        """Smallest distance (m) between robot ``i``'s geoms and the obstacles (negative
        when they overlap; capped at ``distmax``; ``inf`` without obstacles)."""
        if len(self.obstacle_geoms) == 0:
            return math.inf
        m, d = self.models[i], self.datas[i]
        return min(mujoco.mj_geomDistance(m, d, int(rg), int(og), distmax, None)
                   for og in self.obstacle_geoms for rg in self.robot_geoms)

    def collisions(self) -> np.ndarray:
        """Whether any robot geom overlaps an obstacle sphere, per robot."""
        if len(self.obstacle_geoms) == 0:
            return np.zeros(self.n, dtype=bool)
        # A small distmax lets MuJoCo skip the exact distance of pairs that are far apart.
        return np.array([self.obstacle_gap(i, distmax=0.05) < 0 for i in range(self.n)])

    def reward(self, obs: np.ndarray, action: np.ndarray) -> dict:
        """Eq. 7-10 from the state after the step and the applied command."""
        w = self.cfg.reward
        dist = obs[:, -1]
        v_e = np.linalg.norm(obs[:, 12:18], axis=-1)
        v_b = np.linalg.norm(obs[:, 24:30], axis=-1) if self.free else np.zeros(self.n)
        collision = self.collisions()
        success = dist <= self.cfg.success_threshold
        r_task = w.w1 * dist + w.w2 * np.log(dist + 1e-6)
        r_constraint = w.w3 * np.linalg.norm(action - self.prev_action, axis=-1) + w.w4 * (v_e + v_b) + collision * w.C_obs
        r_terminal = (success & (self.steps <= self.cfg.max_episode_steps)) * w.C
        return {
            "reward": r_task + r_constraint + r_terminal + w.w_time,
            "r_task": r_task,
            "r_constraint": r_constraint,
            "r_terminal": r_terminal,
            "distance": dist,
            "success": success,
            "collision": collision,
        }

    # ------------------------------------------------------------------ physical parameters
    def set_base_mass(self, mass, env_ids=None, scale_inertia: bool = True):
        """Set the base mass (kg) of the given robots; the inertia scales alike by default."""
        ids = range(self.n) if env_ids is None else np.atleast_1d(env_ids)
        masses = np.broadcast_to(np.asarray(mass, dtype=float), (len(list(ids)),))
        for i, mval in zip(ids, masses):
            if not (math.isfinite(mval) and mval > 0):
                raise ValueError(f"mass={mval!r} must be a positive finite number (kg)")
            m = self.models[int(i)]
            m.body_mass[self.base_id] = mval
            if scale_inertia:
                m.body_inertia[self.base_id] = self.nominal_base_inertia * (mval / self.nominal_base_mass)
            # Derived constants (subtree masses etc.) follow the new mass. mj_setConst works
            # from qpos0 on the data it is given, so it gets a scratch MjData: the robot's live
            # state (mid-episode, or just after a reset) stays untouched.
            mujoco.mj_setConst(m, mujoco.MjData(m))

    def base_mass(self) -> np.ndarray:
        return np.array([m.body_mass[self.base_id] for m in self.models])

    def momentum(self, i: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Total linear and angular momentum (about the world origin) of robot ``i``."""
        m, d = self.models[i], self.datas[i]
        mujoco.mj_subtreeVel(m, d)
        total_mass = m.body_subtreemass[0]
        lin = d.subtree_linvel[0] * total_mass
        return lin.copy(), d.subtree_angmom[0].copy()
