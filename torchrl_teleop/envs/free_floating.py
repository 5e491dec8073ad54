"""FreeFloatingEnv: the paper's free-floating space-robot capture task as a TorchRL env."""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ._sim import N_JOINTS, OBS_DIM, FreeFloatingSim, RewardWeights, SimConfig

#: Obstacle layouts of the obstacle task (Fig. 8): two solid spheres of radius 0.05 m near
#: the target, as (dx, dy, dz, radius) relative to it, placed at every reset.
#:
#: - ``"side"`` (the default): 0.12 m to either side of the target. An arm that comes
#:   straight at the target from the side hits them; an approach along the line between
#:   them stays clear. The obstacle-free delay-6 policy collides in about half of the
#:   episodes (see results/obstacles.md).
#: - ``"beyond"``: 0.11 m to either side and 0.09 m beyond the target (away from the base),
#:   where the folded arm's end effector often starts: reaching the target means passing a
#:   0.12 m gate between them. A harder variant.
#: (The table itself lives in the torch-free ``_obstacles`` module, which the Gymnasium
#: front end reads.)
from ._obstacles import DEFAULT_OBSTACLES, OBSTACLE_LAYOUTS  # noqa: E402

#: The settings' defaults (the keyword arguments' defaults below read them).
_DEFAULT = SimConfig()

_INFO_KEYS = ("distance", "r_task", "r_constraint", "r_terminal")
_FLAG_KEYS = ("success", "collision")


class FreeFloatingEnv(EnvBase):
    """A free-floating space robot that must bring its end effector to a target.

    Section IV-A of the BSAC paper: a 60 kg box base on a free joint with a three-link
    arm (Tables I-II), zero gravity, torque control (+/-0.5 N m per joint), a control step
    of 0.04 s (10 RK4 steps of 0.004 s), episodes of at most 250 steps (truncated), and
    success (terminated, reward +C) when the end effector comes within 0.05 m of the
    target. The MJCF files are ``envs/free_floating.xml``, ``envs/fixed_base.xml`` and
    ``envs/arm.xml``; their headers explain the geometry chosen where the paper is silent.

    Args:
        mode: ``"free-floating"`` (state of Eq. 6, 37 values) or ``"fixed-base"``
            (Eq. 5, 25 values, the base welded to the world).
        num_envs: number of robots simulated per call; ``None`` (default) gives an
            unbatched env (batch_size ``[]``), an int N gives batch_size ``[N]``.
        w1, w2, w3, w4, C, C_obs: reward weights of Eq. 7-10 (the paper's values by
            default). ``C_obs`` only acts when ``obstacles`` are present.
        w_time: a constant reward added at every step, the capture step included (0, the
            paper's reward). Negative values charge for time: each step a capture comes
            sooner then pays ``-w_time`` more than the discounted ``C`` alone; success and
            the capture step are measured as before.
        success_threshold: capture distance in metres (0.05).
        max_episode_steps: truncation horizon T (250).
        frame_skip, timestep, integrator: physics settings (10, 0.004 s, ``"RK4"``).
        target_center, target_half_range: the target is drawn uniformly in
            ``center +/- half_range`` at every reset.
        q_noise, qvel_noise: reset noise of the joint angles (U(-pi/6, pi/6) about
            q0 = 0) and velocities (U(-0.005, 0.005)).
        obstacles: ``True`` (the ``"side"`` layout) or a layout name of
            :data:`OBSTACLE_LAYOUTS` (``"side"``, ``"beyond"``) for the two spheres of the
            obstacle task, or a sequence of ``(dx, dy, dz, radius)`` relative to the target. They are solid (the robot's
            geoms collide with them, not with each other); contacts are flagged in
            ``"collision"`` and penalised by ``C_obs`` per step.
        obstacle_clearance: with obstacles, the smallest gap in metres (0.02) between
            the spheres and the robot at reset: an initial state (joint angles,
            velocities and target) whose spheres would touch the robot is redrawn, so
            that no episode starts in contact. ``None`` turns the check off.
        terminate_on_collision: with obstacles, end the episode at the first contact
            (``terminated``, no success; the step still pays ``C_obs``).
        physics_threads: threads that step the robots of a batch in parallel (MuJoCo
            releases the GIL while it steps); 1 steps them in the calling thread.
        seed: seed of the reset distribution.
        device: torch device of the output tensors (physics run on the CPU).

    Output keys: ``"observation"`` (the state, see :class:`FreeFloatingSim` for the
    layout and the orientation encoding), ``"reward"``, ``"done"``, ``"terminated"``,
    ``"truncated"``, and per step ``"distance"``, ``"success"``, ``"collision"`` and the
    reward terms ``"r_task"``, ``"r_constraint"``, ``"r_terminal"``.

    Physical parameters: :meth:`set_base_mass` changes the base mass (inertia scaled
    alike), per robot or for all, at any time, also inside an episode.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_teleop.envs import FreeFloatingEnv
        >>> env = FreeFloatingEnv(num_envs=4, seed=0)
        >>> check_env_specs(env)
        >>> td = env.rollout(10)
        >>> td["next", "observation"].shape
        torch.Size([4, 10, 37])
        >>> env.set_base_mass(30.0)  # Table III: inertia scales with the mass
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    # Every default but the TorchRL ones (num_envs, obstacles, seed, device) is SimConfig's.
    def __init__(
        self,
        mode: str = _DEFAULT.mode,
        num_envs: int | None = None,
        *,
        w1: float = _DEFAULT.reward.w1,
        w2: float = _DEFAULT.reward.w2,
        w3: float = _DEFAULT.reward.w3,
        w4: float = _DEFAULT.reward.w4,
        C: float = _DEFAULT.reward.C,
        C_obs: float = _DEFAULT.reward.C_obs,
        w_time: float = _DEFAULT.reward.w_time,
        success_threshold: float = _DEFAULT.success_threshold,
        max_episode_steps: int = _DEFAULT.max_episode_steps,
        frame_skip: int = _DEFAULT.frame_skip,
        timestep: float = _DEFAULT.timestep,
        integrator: str = _DEFAULT.integrator,
        target_center=_DEFAULT.target_center,
        target_half_range=_DEFAULT.target_half_range,
        q_noise: float = _DEFAULT.q_noise,
        qvel_noise: float = _DEFAULT.qvel_noise,
        obstacles=False,
        obstacle_clearance: float | None = _DEFAULT.obstacle_clearance,
        terminate_on_collision: bool = _DEFAULT.terminate_on_collision,
        physics_threads: int = _DEFAULT.physics_threads,
        seed: int | None = None,
        device="cpu",
    ):
        if num_envs is not None and not (isinstance(num_envs, int) and not isinstance(num_envs, bool) and num_envs >= 1):
            raise ValueError(f"num_envs={num_envs!r} must be None or an integer >= 1")
        if obstacles is True:
            obstacles = DEFAULT_OBSTACLES
        elif obstacles is False or obstacles is None:
            obstacles = ()
        elif isinstance(obstacles, str):
            if obstacles not in OBSTACLE_LAYOUTS:
                raise ValueError(f"obstacles={obstacles!r} is not a layout; allowed values: {list(OBSTACLE_LAYOUTS)}, "
                                 "True, False or a sequence of (dx, dy, dz, radius)")
            obstacles = OBSTACLE_LAYOUTS[obstacles]
        target_center = _finite_vector("target_center", target_center, 3)
        target_half_range = _finite_vector("target_half_range", target_half_range, 3)
        try:
            obstacles = tuple(_finite_vector("obstacles entry", o, 4) for o in obstacles)
        except TypeError:
            raise ValueError(f"obstacles={obstacles!r} must be True, False, a layout name of {list(OBSTACLE_LAYOUTS)} "
                             "or a sequence of (dx, dy, dz, radius)") from None
        self.cfg = SimConfig(
            mode=mode,
            num_envs=1 if num_envs is None else num_envs,
            frame_skip=frame_skip,
            timestep=timestep,
            integrator=integrator,
            max_episode_steps=max_episode_steps,
            success_threshold=success_threshold,
            target_center=tuple(target_center),
            target_half_range=tuple(target_half_range),
            q_noise=q_noise,
            qvel_noise=qvel_noise,
            obstacles=tuple(tuple(o) for o in obstacles),
            obstacle_clearance=obstacle_clearance,
            terminate_on_collision=bool(terminate_on_collision),
            physics_threads=physics_threads,
            reward=RewardWeights(w1, w2, w3, w4, C, C_obs, w_time),
        )
        self.cfg.validate()  # every argument is checked before the models are built
        batch_size = torch.Size([]) if num_envs is None else torch.Size([num_envs])
        super().__init__(device=device, batch_size=batch_size)
        self.mode = mode
        self.num_envs = self.cfg.num_envs
        self.sim = FreeFloatingSim(self.cfg, seed=seed)
        self._renderer = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self):
        B = self.batch_size
        dev = self.device
        obs = {"observation": Unbounded((*B, OBS_DIM[self.mode]), dtype=torch.float32, device=dev)}
        for k in _INFO_KEYS:
            obs[k] = Unbounded((*B, 1), dtype=torch.float32, device=dev)
        for k in _FLAG_KEYS:
            obs[k] = Categorical(2, (*B, 1), dtype=torch.bool, device=dev)
        self.observation_spec = Composite(obs, shape=B, device=dev)
        low = torch.as_tensor(self.sim.ctrl_low, dtype=torch.float32)
        high = torch.as_tensor(self.sim.ctrl_high, dtype=torch.float32)
        self.action_spec = Bounded(low.expand(*B, N_JOINTS), high.expand(*B, N_JOINTS), (*B, N_JOINTS), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded((*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, (*B, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, (*B, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, (*B, 1), dtype=torch.bool, device=dev),
            shape=B,
            device=dev,
        )

    # ------------------------------------------------------------------ helpers
    def _to_td(self, out: dict) -> TensorDict:
        """One float and one bool conversion per call; the keys are views of them."""
        B = self.batch_size
        n = self.num_envs
        has_reward = "reward" in out
        fkeys = ("observation", *_INFO_KEYS, *(("reward",) if has_reward else ()))
        floats = np.concatenate([np.asarray(out[k], dtype=np.float32).reshape(n, -1) for k in fkeys], axis=-1)
        bkeys = (*_FLAG_KEYS, *(("terminated", "truncated") if has_reward else ()))
        bools = np.stack([np.asarray(out[k], dtype=bool).reshape(n) for k in bkeys], axis=-1)
        ft = torch.from_numpy(floats).to(self.device).reshape(*B, floats.shape[-1])
        bt = torch.from_numpy(bools).to(self.device).reshape(*B, bools.shape[-1])
        d = OBS_DIM[self.mode]
        td = {"observation": ft[..., :d]}
        for j, k in enumerate(fkeys[1:]):
            td[k] = ft[..., d + j : d + j + 1]
        for j, k in enumerate(bkeys):
            td[k] = bt[..., j : j + 1]
        if has_reward:
            td["done"] = td["terminated"] | td["truncated"]
        return TensorDict(td, batch_size=B, device=self.device)

    def _reset_mask(self, tensordict):
        if tensordict is None:
            return None
        mask = tensordict.get("_reset", None)
        if mask is None:
            return None
        return _env_mask("_reset", mask, self.batch_size, self.num_envs)

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        obs = self.sim.reset(mask)
        sim = self.sim
        dist = obs[:, -1]
        zeros = np.zeros(self.num_envs)
        out = {
            "observation": obs,
            "distance": dist,
            "r_task": zeros,
            "r_constraint": zeros,
            "r_terminal": zeros,
            "success": dist <= sim.cfg.success_threshold,
            "collision": sim.collisions(),
        }
        td = self._to_td(out)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        td.set("done", false)
        td.set("terminated", false.clone())
        td.set("truncated", false.clone())
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().reshape(self.num_envs, N_JOINTS)
        step_mask = tensordict.get("_step", None)
        mask = None if step_mask is None else _env_mask("_step", step_mask, self.batch_size, self.num_envs)
        out = self.sim.step(action, mask)
        return self._to_td(out)

    def _set_seed(self, seed: int | None):
        self.sim.seed(seed)
        return seed

    # ------------------------------------------------------------------ physical parameters
    def set_base_mass(self, mass, env_ids=None, scale_inertia: bool = True) -> None:
        """Set the base mass in kg (Table III: 30-90 kg; Table X: a gradual reduction).

        Args:
            mass: a float, or one value per selected robot.
            env_ids: indices of the robots to change (all when None).
            scale_inertia: scale the base inertia by ``mass / 60`` as the paper does.

        Takes effect from the next physics step, also in the middle of an episode;
        :meth:`reset` does not restore it.
        """
        env_ids = check_env_ids(env_ids, self.num_envs)
        if env_ids is not None:
            n = np.size(mass)
            if n not in (1, len(env_ids)):
                raise ValueError(f"mass has {n} values for {len(env_ids)} env_ids; give one value or one per robot")
        elif np.size(mass) not in (1, self.num_envs):
            raise ValueError(f"mass has {np.size(mass)} values for {self.num_envs} robots; give one value or one per robot")
        self.sim.set_base_mass(mass, env_ids, scale_inertia)

    def base_mass(self) -> torch.Tensor:
        """The current base mass (kg) of every robot, shape ``(num_envs,)``."""
        return torch.as_tensor(self.sim.base_mass(), dtype=torch.float32)

    @property
    def models(self):
        """The compiled ``mujoco.MjModel`` of each robot (read them; change parameters
        through :meth:`set_base_mass`)."""
        return self.sim.models

    # ------------------------------------------------------------------ rendering
    def render(self, env_index: int = 0, camera: str = "top", width: int = 480, height: int = 480) -> np.ndarray:
        """An RGB frame (H, W, 3, uint8) of robot ``env_index``; works headless with
        ``MUJOCO_GL=egl``."""
        import mujoco

        if self._renderer is None or self._renderer_size != (height, width):
            self._renderer = mujoco.Renderer(self.sim.models[0], height=height, width=width)
            self._renderer_size = (height, width)
        self._renderer.update_scene(self.sim.datas[env_index], camera=camera)
        return self._renderer.render().copy()

    def close(self, *, raise_if_closed: bool = True):
        if self.sim._pool is not None:
            self.sim._pool.shutdown(wait=True)
            self.sim._pool = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:
            super().close()


def check_env_ids(env_ids, num_envs: int):
    """``env_ids`` as a list of robot indices in ``0..num_envs-1`` (None stays None); a
    ValueError names the bad indices and the allowed range."""
    if env_ids is None:
        return None
    if isinstance(env_ids, torch.Tensor):
        env_ids = env_ids.detach().cpu().numpy()
    arr = np.atleast_1d(np.asarray(env_ids))
    if arr.dtype == bool:
        if arr.shape != (num_envs,):
            raise ValueError(f"env_ids as a mask must have {num_envs} values, got shape {arr.shape}")
        return [int(i) for i in np.flatnonzero(arr)]
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"env_ids={env_ids!r} must be None or integer robot indices in 0..{num_envs - 1}")
    bad = [int(i) for i in arr if not 0 <= int(i) < num_envs]
    if bad:
        raise ValueError(f"env_ids {bad} are out of range: this env has {num_envs} robot(s), allowed indices "
                         f"0..{num_envs - 1}")
    return [int(i) for i in arr]


def _finite_vector(name: str, value, n: int) -> tuple:
    """``value`` as a tuple of ``n`` finite floats; a ValueError names the argument."""
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be {n} finite numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}={value!r} must be {n} finite numbers (no NaN or infinity)")
    return vals


def _env_mask(name: str, mask: torch.Tensor, batch_size, num_envs: int) -> np.ndarray:
    """A per-env bool mask (``"_reset"``, ``"_step"``) of the batch shape, or the batch
    shape with a trailing 1, as one flat array; any other shape is a ValueError."""
    allowed = (tuple(batch_size), (*batch_size, 1))
    if tuple(mask.shape) not in allowed:
        raise ValueError(f"the {name!r} mask has shape {tuple(mask.shape)}; this env of batch size "
                         f"{tuple(batch_size)} takes one of {list(allowed)} (one flag per robot)")
    return mask.reshape(num_envs).cpu().numpy()
