"""FreeFloating's settings and their defaults: :class:`SimConfig` (with its
:class:`RewardWeights`) is the one place they are written.

Every front end reads its defaults here: the simulator (:class:`~torchrl_teleop.envs.FreeFloatingSim`),
the TorchRL env's keyword arguments (:class:`~torchrl_teleop.envs.FreeFloatingEnv`), the
Gymnasium env and its registered horizon, the Hydra config
(:class:`~torchrl_teleop.trainers.components.FreeFloatingEnvConfig`) and the controllers'
robot model. This module imports neither MuJoCo nor torch.

    >>> from torchrl_teleop.envs._config import SimConfig
    >>> cfg = SimConfig()
    >>> cfg.max_episode_steps, cfg.frame_skip, cfg.timestep, cfg.reward.C
    (250, 10, 0.004, 100.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from torchrl_teleop._checks import check_choice, check_positive

MODES = ("free-floating", "fixed-base")


@dataclass
class RewardWeights:
    """Weights of Eq. 7-10; the defaults are the paper's."""

    w1: float = -1.0
    w2: float = -0.1
    w3: float = -0.1
    w4: float = -0.1
    C: float = 100.0
    C_obs: float = -1.0
    # Not the paper's: a constant reward paid at every step (negative: a cost of time, so
    # that a sooner capture pays more than the discount alone makes it). 0: Eq. 7-10.
    w_time: float = 0.0


@dataclass
class SimConfig:
    """The simulator's settings, the defaults of every FreeFloating front end: the paper's
    task (Section IV-A) with one robot (``num_envs``) and the reward weights of Eq. 7-10
    (``reward``). :meth:`validate` checks every value.

    Example:
        >>> SimConfig(mode="fixed-base", num_envs=4).validate()
        >>> SimConfig(frame_skip=0).validate()
        Traceback (most recent call last):
        ...
        ValueError: frame_skip=0 must be an integer >= 1
    """

    mode: str = "free-floating"
    num_envs: int = 1
    frame_skip: int = 10
    timestep: float = 0.004
    integrator: str = "RK4"
    max_episode_steps: int = 250
    success_threshold: float = 0.05
    target_center: tuple = (-0.25, -0.75, 1.0)
    target_half_range: tuple = (0.15, 0.15, 0.0)
    q_noise: float = math.pi / 6
    qvel_noise: float = 0.005
    obstacles: tuple = ()  # ((dx, dy, dz, radius), ...): solid spheres placed relative to the target
    # Smallest gap (m) between the robot and any obstacle at reset: an initial state
    # (joint angles, velocities, target) whose spheres would touch the robot is redrawn.
    # None: no check.
    obstacle_clearance: float | None = 0.02
    # End the episode (terminated, no success) at the first contact with an obstacle.
    terminate_on_collision: bool = False
    physics_threads: int = 1  # threads stepping the robots (mj_step releases the GIL)
    reward: RewardWeights = field(default_factory=RewardWeights)

    def validate(self):
        """Raises a ValueError naming the first setting out of its range."""
        check_choice("mode", self.mode, MODES)
        check_choice("integrator", self.integrator, ("RK4", "Euler", "implicit", "implicitfast"))
        if not (isinstance(self.num_envs, int) and self.num_envs >= 1):
            raise ValueError(f"num_envs={self.num_envs!r} must be an integer >= 1")
        if not (isinstance(self.physics_threads, int) and self.physics_threads >= 1):
            raise ValueError(f"physics_threads={self.physics_threads!r} must be an integer >= 1")
        if not (isinstance(self.frame_skip, int) and self.frame_skip >= 1):
            raise ValueError(f"frame_skip={self.frame_skip!r} must be an integer >= 1")
        if not (isinstance(self.max_episode_steps, int) and self.max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps={self.max_episode_steps!r} must be an integer >= 1")
        for name, val in vars(self.reward).items():
            if isinstance(val, bool) or not (isinstance(val, (int, float)) and math.isfinite(val)):
                raise ValueError(f"{name}={val!r} must be a finite number")
        check_positive("timestep", self.timestep)
        check_positive("success_threshold", self.success_threshold)
        check_positive("q_noise", self.q_noise, strict=False)
        check_positive("qvel_noise", self.qvel_noise, strict=False)
        for name in ("target_center", "target_half_range"):
            v = getattr(self, name)
            if len(v) != 3:
                raise ValueError(f"{name}={v!r} must have 3 values (x, y, z)")
        if any(h < 0 for h in self.target_half_range):
            raise ValueError(f"target_half_range={self.target_half_range!r} must be non-negative")
        for o in self.obstacles:
            if len(o) != 4 or o[3] <= 0:
                raise ValueError(f"obstacles entry {o!r} must be (dx, dy, dz, radius) with radius > 0")
        if self.obstacle_clearance is not None:
            c = self.obstacle_clearance
            if isinstance(c, bool) or not (isinstance(c, (int, float)) and math.isfinite(c) and c >= 0):
                raise ValueError(f"obstacle_clearance={c!r} must be None or a finite number >= 0")
