"""Robot-side faults of FreeFloatingEnv as TorchRL transforms: the base mass and
its decay (the BSAC paper's Tables III and X), and two faults of a real robot
that a nominal-model predictor lacks: weak actuators (:class:`ActuatorGain`)
and joint friction (:class:`JointFriction`).

They change the simulated robot's physics, so they live beside the env they
act on: the base env must have ``set_base_mass`` (and ``base_mass`` for the
decay), as :class:`~torchrl_teleop.envs.FreeFloatingEnv` has.

Example (Table III, a 30 kg base under delay 6)::

    >>> from torchrl_teleop.envs import BaseMass
    >>> from torchrl_teleop.env_factory import DelayConfig, make_env
    >>> env = make_env("bsac", DelayConfig(delay=6), num_envs=2, seed=0, transforms_before=[BaseMass(30.0)])
    >>> _ = env.reset()
    >>> env.base_env.base_mass().tolist()
    [30.0, 30.0]
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs.batched_envs import BatchedEnvBase
from torchrl.envs.transforms import Transform, TransformedEnv

from torchrl_teleop._checks import check_float, check_int, check_joints
from torchrl_teleop.transforms.fault_base import ClockMixin, JointFailureBase, reset_ids

__all__ = ["ActuatorGain", "BaseMass", "BaseMassDecay", "FaultRandomization", "JointFriction", "MIN_MASS_FRACTION"]

#: BaseMassDecay's default floor, as a fraction of the nominal mass.
MIN_MASS_FRACTION = 0.1


def _robot_env(transform: Transform):
    """The innermost env under the transform's TransformedEnv (the robot)."""
    env = transform.container if transform.__dict__.get("_container") is not None else None
    if env is None:
        raise RuntimeError(
            f"{type(transform).__name__} changes the robot's physics: use it in a TransformedEnv "
            "whose base env has set_base_mass (e.g. FreeFloatingEnv)."
        )
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def _set_base_mass(robot, mass, env_ids, scale_inertia: bool) -> None:
    """``robot.set_base_mass`` that leaves the robots' physical state alone.

    FreeFloatingEnv's set_base_mass recomputes the model constants with
    ``mj_setConst``, which leaves each changed robot's mjData at ``qpos0``: the
    joints jump to zero, at reset (the reset noise is lost) and in the middle
    of an episode. The state (``mjSTATE_INTEGRATION``: time, qpos, qvel, act,
    ctrl, mocap, ...) is saved before the call and restored after it, so only
    the mass and inertia change. Envs without per-robot MuJoCo data
    (``SerialEnv`` dispatch) are called as they are.
    """
    sim = getattr(robot, "sim", None)
    models, datas = getattr(sim, "models", None), getattr(sim, "datas", None)
    if models is None or datas is None:
        robot.set_base_mass(mass, env_ids, scale_inertia)
        return
    import mujoco

    from torchrl_teleop.envs.free_floating import check_env_ids

    ids = list(range(len(datas))) if env_ids is None else check_env_ids(env_ids, len(datas))
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    saved = []
    for i in ids:
        m, d = models[i], datas[i]
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        saved.append(state)
    robot.set_base_mass(mass, env_ids=env_ids, scale_inertia=scale_inertia)
    for i, state in zip(ids, saved):
        m, d = models[i], datas[i]
        mujoco.mj_setState(m, d, state, spec)
        mujoco.mj_forward(m, d)  # positions, contacts etc. of the restored state


# ================================================================ base mass
class BaseMass(Transform):
    """Sets the robot's base mass (kg) at every reset; the base inertia scales
    alike (Table III: 30, 45, 60 (nominal), 75, 90 kg).

    The base env must have ``set_base_mass(mass, env_ids=None, scale_inertia=True)``
    (:class:`~torchrl_teleop.envs.FreeFloatingEnv`, batched with ``num_envs``);
    with ``SerialEnv``/``ParallelEnv`` put the transform inside each worker's
    env. Only the mass and inertia change: the robots' state is kept. The mass is set at reset rather than at construction because a
    transform meets its env only there (``experiment.make_env`` builds the robot).
    The data pass through unchanged.

    Args:
        mass (float): the base mass in kg, > 0.
        scale_inertia (bool, optional): scale the base inertia by the same ratio
            as the mass (the paper's "corresponding changes to inertia").
            Defaults to ``True``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import FreeFloatingEnv
        >>> from torchrl_teleop.envs import BaseMass
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), BaseMass(30.0))
        >>> _ = env.reset()
        >>> env.base_env.base_mass().tolist()
        [30.0, 30.0]
    """

    def __init__(self, mass: float, scale_inertia: bool = True):
        super().__init__()
        self.mass = check_float("mass", mass, 0.0, low_open=True)
        if not isinstance(scale_inertia, bool):
            raise ValueError(f"scale_inertia={scale_inertia!r} must be True or False")
        self.scale_inertia = scale_inertia

    def _robot(self):
        robot = _robot_env(self)
        if isinstance(robot, BatchedEnvBase):
            # The robots' state must be kept across set_base_mass (see
            # _set_base_mass), which needs their MuJoCo data in this process:
            # the transform belongs inside each worker.
            raise TypeError(
                f"BaseMass cannot set the mass of the robots of a {type(robot).__name__} from outside; put the "
                "transform inside each worker's env: ParallelEnv(n, lambda: TransformedEnv(robot, BaseMass(m)))."
            )
        if not hasattr(robot, "set_base_mass"):
            raise TypeError(
                f"BaseMass needs a base env with set_base_mass (e.g. FreeFloatingEnv); "
                f"got {type(robot).__name__}."
            )
        return robot

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        robot = self._robot()
        ids = reset_ids(self, tensordict, tensordict_reset.batch_size)
        _set_base_mass(robot, self.mass, ids, self.scale_inertia)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self._robot()  # a wrong base env fails when the env is built, before workers start
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mass={self.mass}, scale_inertia={self.scale_inertia})"


class BaseMassDecay(ClockMixin, Transform):
    """Reduces the base mass by ``percent`` % of its current value every
    ``every`` steps of an episode (Table X: m = 2, 4, 6 % every 10 steps, fuel
    consumption); the inertia scales alike. Each env restarts from the nominal
    mass at its reset (partial resets included).

    Robot steps ``0..every-1`` of an episode run at the nominal mass ``M``,
    steps ``k*every .. (k+1)*every - 1`` at ``max(M * (1 - percent/100)**k,
    min_mass)``: the decay stops at ``min_mass`` (a fuel tank empties; a base
    of almost no mass would make the simulation unstable). The
    transform keeps each robot's current mass (in float64, so that the k-th
    value is exactly k reductions of M) and sets it at every reduction.

    The base env must be a (non-batched-worker) env with ``set_base_mass`` and
    ``base_mass()`` (:class:`~torchrl_teleop.envs.FreeFloatingEnv`, batched
    with ``num_envs``); inside ``ParallelEnv`` put it in each worker's env.

    Written keys: ``clock_key`` (steps since reset, ``(*B, 1)`` int64) and, if
    ``mass_key`` is not None, the base mass in kg during the next robot step
    (``(*B, 1)`` float32).

    Args:
        percent (float): ``m``, the reduction per period in %, in ``[0, 100)``.
        every (int, optional): the period in control steps, ``>= 1``. Defaults to 10.

    Keyword Args:
        mass (float, optional): the nominal mass in kg. Defaults to ``None``: the
            mass each robot has at the env's first reset (60 kg for FreeFloatingEnv,
            or what a :class:`BaseMass` placed before this transform set).
        min_mass (float, optional): the mass (kg, > 0) at which the decay stops.
            Defaults to ``None``: ``MIN_MASS_FRACTION`` (10 %) of each robot's
            nominal mass (6 kg for FreeFloatingEnv; Table X's strongest decay
            reaches 21 % in a 250-step episode).
        scale_inertia (bool, optional): scale the inertia with the mass. Defaults to ``True``.
        clock_key (NestedKey, optional): the step counter. Defaults to ``"fault_clock"``.
        mass_key (NestedKey or None, optional): defaults to ``"base_mass"``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import FreeFloatingEnv
        >>> from torchrl_teleop.envs import BaseMassDecay
        >>> env = TransformedEnv(FreeFloatingEnv(seed=0), BaseMassDecay(99.0, every=2, min_mass=5.0))
        >>> [round(m, 4) for m in env.rollout(4)["next", "base_mass"][:, 0].tolist()]  # during steps 1..4
        [60.0, 5.0, 5.0, 5.0]
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), BaseMassDecay(2.0))
        >>> td = env.rollout(21)
        >>> [round(m, 4) for m in td["next", "base_mass"][0, 8:12, 0].tolist()]  # during steps 9..12
        [60.0, 58.8, 58.8, 58.8]
        >>> round(td["next", "base_mass"][0, -1, 0].item(), 4)  # during step 21
        57.624
    """

    def __init__(
        self,
        percent: float,
        every: int = 10,
        *,
        mass: float | None = None,
        min_mass: float | None = None,
        scale_inertia: bool = True,
        clock_key="fault_clock",
        mass_key="base_mass",
    ):
        super().__init__()
        self.percent = check_float("percent", percent, 0.0, 100.0)
        if self.percent >= 100.0:
            raise ValueError(f"percent={percent!r} must be a finite number in [0, 100) (a mass must stay > 0)")
        self.every = check_int("every", every, 1)
        self.mass = None if mass is None else check_float("mass", mass, 0.0, low_open=True)
        self.min_mass = None if min_mass is None else check_float("min_mass", min_mass, 0.0, low_open=True)
        if self.mass is not None and self.min_mass is not None and self.min_mass > self.mass:
            raise ValueError(f"min_mass={min_mass!r} must not exceed mass={mass!r}")
        if not isinstance(scale_inertia, bool):
            raise ValueError(f"scale_inertia={scale_inertia!r} must be True or False")
        self.scale_inertia = scale_inertia
        self.clock_key = unravel_key(clock_key)
        self.mass_key = None if mass_key is None else unravel_key(mass_key)
        self.factor = 1.0 - self.percent / 100.0
        # Per-robot nominal and current masses (float64), set at the first reset.
        self._nominal = None
        self._current = None

    def clone(self):
        out = super().clone()
        out._nominal = out._current = None
        return out

    def _robot(self):
        robot = _robot_env(self)
        if isinstance(robot, BatchedEnvBase) or not (hasattr(robot, "set_base_mass") and hasattr(robot, "base_mass")):
            raise TypeError(
                "BaseMassDecay needs a base env with set_base_mass and base_mass (e.g. FreeFloatingEnv "
                f"with num_envs=N), got {type(robot).__name__}; with SerialEnv/ParallelEnv put the "
                "transform inside each worker's env."
            )
        return robot

    def _write_mass(self, td: TensorDictBase) -> None:
        if self.mass_key is not None:
            B = td.batch_size
            td.set(self.mass_key, self._current.to(torch.float32).reshape(*B, 1).to(td.device))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        robot = self._robot()
        if self._nominal is None:
            current = robot.base_mass().to(torch.float64)
            self._nominal = current if self.mass is None else torch.full_like(current, self.mass)
            if self.min_mass is None:
                self._floor = self._nominal * MIN_MASS_FRACTION
            else:
                self._floor = torch.full_like(self._nominal, self.min_mass).minimum(self._nominal)
            self._current = self._nominal.clone()
            ids = None
        else:
            ids = reset_ids(self, tensordict, tensordict_reset.batch_size)
        if ids is None:
            self._current = self._nominal.clone()
        else:
            self._current[ids] = self._nominal[ids]
        nominal = self._nominal if ids is None else self._nominal[ids]
        _set_base_mass(robot, nominal.numpy(), ids, self.scale_inertia)
        self._clock_reset(tensordict, tensordict_reset)
        self._write_mass(tensordict_reset)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        robot = self._robot()
        clock = self._clock(tensordict) + 1
        next_tensordict.set(self.clock_key, clock)
        # Robot step ``clock`` is the first of a new period for these envs.
        hits = (clock.reshape(-1) % self.every == 0).nonzero().squeeze(-1).tolist()
        if hits and self.factor != 1.0:
            # The transform keeps the current masses in float64 (the env's
            # getter is float32): k reductions give exactly M * f**k.
            self._current[hits] = (self._current[hits] * self.factor).maximum(self._floor[hits])
            _set_base_mass(robot, self._current[hits].numpy(), hits, self.scale_inertia)
        self._write_mass(next_tensordict)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self._robot()  # a wrong base env fails when the env is built, before workers start
        self._clock_spec(observation_spec)
        if self.mass_key is not None:
            B = observation_spec.shape
            observation_spec[self.mass_key] = Unbounded((*B, 1), dtype=torch.float32, device=observation_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(percent={self.percent}, every={self.every}, mass={self.mass}, min_mass={self.min_mass})"


# ================================================================ model faults a nominal-model predictor lacks
def _robot_models(transform: Transform) -> list:
    """The MuJoCo models of the robots under ``transform`` (one per env of FreeFloatingEnv)."""
    robot = _robot_env(transform)
    models = getattr(getattr(robot, "sim", None), "models", None)
    if isinstance(robot, BatchedEnvBase) or models is None:
        raise TypeError(
            f"{type(transform).__name__} edits the robots' MuJoCo models and needs a base env that holds them "
            f"(FreeFloatingEnv with num_envs=N), got {type(robot).__name__}; with SerialEnv/ParallelEnv put the "
            "transform inside each worker's env."
        )
    return models


def _joint_ids(model, n_joints: int) -> list[int]:
    """The MuJoCo ids of the arm's joints ``joint1 .. joint<n>``."""
    import mujoco

    return [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"joint{j + 1}") for j in range(n_joints)]


class _ModelFault(Transform):
    """Edits each robot's MuJoCo model at every reset (partial resets included):
    a fault of the robot's physics that a controller's nominal model copy does
    not know. Values are set from each model's own nominal values (read the first
    time the fault meets that model), so repeated resets do not compound.

    :meth:`apply_to` makes the same edit on any ``mujoco.MjModel``, for example
    the model copy of a :class:`~torchrl_teleop.modules.controllers.RobotModel`, which
    gives a predictor the true model (an oracle).
    """

    def __init__(self, joints=None):
        super().__init__()
        self.joints = check_joints(joints)
        self._nominal: dict[int, dict[str, np.ndarray]] = {}

    def clone(self):
        out = super().clone()
        out._nominal = {}
        return out

    # the fields a subclass edits, and how
    FIELDS: tuple[str, ...] = ()

    def _edit(self, model, nominal: dict[str, np.ndarray], rows: np.ndarray) -> None:
        raise NotImplementedError

    def _rows(self, model) -> np.ndarray:
        """The rows of the edited fields that belong to ``joints`` (all arm joints when None)."""
        import mujoco

        n_joints = sum(1 for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE)
        for j in self.joints or ():
            if j >= n_joints:
                raise ValueError(f"joints={self.joints!r}: the robot has {n_joints} joints (0-based indices 0..{n_joints - 1})")
        ids = _joint_ids(model, n_joints)
        return np.array(ids if self.joints is None else [ids[j] for j in self.joints])

    def apply_to(self, model) -> None:
        """Applies the fault to one ``mujoco.MjModel`` (its values at the first call are the nominal ones)."""
        nominal = self._nominal.get(id(model))
        if nominal is None:
            nominal = self._nominal[id(model)] = {f: getattr(model, f).copy() for f in self.FIELDS}
        self._edit(model, nominal, self._rows(model))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        models = _robot_models(self)
        ids = reset_ids(self, tensordict, tensordict_reset.batch_size)
        for i in range(len(models)) if ids is None else ids:
            self.apply_to(models[i])
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        _robot_models(self)  # a wrong base env fails when the env is built
        return observation_spec


class ActuatorGain(_ModelFault):
    """A weak (or strong) actuator: the torque a joint receives is ``fraction``
    times the command (after the motors' clipping to their range), through the
    MuJoCo actuator's gear. A nominal-model predictor expects the full torque.

    Args:
        fraction (float): the torque per unit command, relative to the nominal
            actuator, > 0 (0.6: a motor that delivers 60 % of what it is told).
        joints (int or sequence of int, optional): 0-based joints whose actuators
            are weak. Defaults to ``None``: every joint.

    Examples:
        >>> import numpy as np
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import ActuatorGain, FreeFloatingEnv
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), ActuatorGain(0.6, joints=[1]))
        >>> _ = env.reset()
        >>> env.base_env.sim.models[1].actuator_gear[:, 0].tolist()
        [1.0, 0.6, 1.0]
    """

    FIELDS = ("actuator_gear",)

    def __init__(self, fraction: float, joints=None):
        super().__init__(joints)
        self.fraction = check_float("fraction", fraction, 0.0, low_open=True)

    def _rows(self, model) -> np.ndarray:
        joint_ids = super()._rows(model)
        return np.array([a for a in range(model.nu) if model.actuator_trnid[a, 0] in joint_ids])

    def _edit(self, model, nominal, rows) -> None:
        model.actuator_gear[rows, 0] = nominal["actuator_gear"][rows, 0] * self.fraction

    def __repr__(self) -> str:
        return f"{type(self).__name__}(fraction={self.fraction}, joints={self.joints})"


class JointFriction(_ModelFault):
    """Unmodelled joint friction: Coulomb friction ``frictionloss`` (N m, MuJoCo's
    dry-friction constraint) and viscous ``damping`` (N m s/rad) added to the
    arm's joints. The nominal robot has neither; the motors' range is +/-0.5 N m,
    so ``frictionloss=0.1`` takes a fifth of the strongest command.

    Args:
        frictionloss (float, optional): added dry friction per joint, >= 0. Defaults to 0.
        damping (float, optional): added viscous damping per joint, >= 0. Defaults to 0.
        joints (int or sequence of int, optional): 0-based joints. Defaults to ``None``: every joint.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import FreeFloatingEnv, JointFriction
        >>> env = TransformedEnv(FreeFloatingEnv(seed=0), JointFriction(frictionloss=0.1))
        >>> _ = env.reset()
        >>> [round(v, 3) for v in env.base_env.sim.models[0].dof_frictionloss[-3:].tolist()]
        [0.1, 0.1, 0.1]
    """

    FIELDS = ("dof_frictionloss", "dof_damping")

    def __init__(self, frictionloss: float = 0.0, damping: float = 0.0, joints=None):
        super().__init__(joints)
        self.frictionloss = check_float("frictionloss", frictionloss, 0.0)
        self.damping = check_float("damping", damping, 0.0)

    def _rows(self, model) -> np.ndarray:
        return np.array([model.jnt_dofadr[j] for j in super()._rows(model)])

    def _edit(self, model, nominal, rows) -> None:
        model.dof_frictionloss[rows] = nominal["dof_frictionloss"][rows] + self.frictionloss
        model.dof_damping[rows] = nominal["dof_damping"][rows] + self.damping

    def __repr__(self) -> str:
        return f"{type(self).__name__}(frictionloss={self.frictionloss}, damping={self.damping}, joints={self.joints})"


# ================================================================ domain randomisation over those faults
class FaultRandomization(ClockMixin, JointFailureBase):
    """Domain randomisation over the faults that break a nominal-model predictor:
    at every reset (partial resets included) each robot draws its own

    - **actuator strengths**: with probability ``weak_prob``, each joint's torque
      per unit command is uniform in ``weak_range`` (as :class:`ActuatorGain`);
      else the nominal motors;
    - **a periodic joint failure**: with probability ``failure_prob``, one of the
      joint sets ``joint_sets`` (default: joint 1, 2, 3 or all three, equally
      likely) applies zero torque during the first ``T1`` of every ``period`` steps
      (as :class:`~torchrl_teleop.transforms.PeriodicJointFailure`), ``T1`` uniform
      in ``failure_durations`` (inclusive);
    - **joint friction** (off by default): with probability ``friction_prob``, each
      joint gets dry friction uniform in ``frictionloss_range`` (N m) and viscous
      damping uniform in ``damping_range`` (N m s/rad) on top of its nominal values
      (as :class:`JointFriction`). With ``friction_prob=0`` (the default) nothing
      is drawn for it: the draws are those of the transform before the option.

    A policy trained under it (``env.randomize_faults=true`` in the recipe) meets,
    episode after episode, robots whose motion the nominal model does not predict.
    The faults are drawn from the transform's own generator (``seed``), so a run
    is reproducible and the draws do not consume the env's random stream.

    Written keys: ``clock_key`` (steps since reset) and ``failed_key`` (the joints
    that ignored the command, in ``"next"``), as PeriodicJointFailure.

    Args:
        weak_prob (float): probability that a robot's actuators are weakened, in [0, 1]. Default 0.5.
        weak_range (tuple of float): the torque fractions' range, ``0 < low <= high``. Default (0.5, 1.0).
        failure_prob (float): probability of a periodic joint failure, in [0, 1]. Default 0.5.
        failure_durations (tuple of int): ``T1``'s range, ``0 <= low <= high <= period``. Default (5, 15).
        period (int): ``T0``, >= 1. Default 20.
        joint_sets (sequence of sequences of int, optional): the sets that can fail
            (0-based joints). Default: ``((0,), (1,), (2,), (0, 1, 2))``.
        friction_prob (float): probability of added joint friction, in [0, 1]. Default 0.
        frictionloss_range (tuple of float): dry friction's range, ``0 <= low <= high``. Default (0.0, 0.15).
        damping_range (tuple of float): viscous damping's range, ``0 <= low <= high``. Default (0.0, 0.75).
        seed (int, optional): the generator's seed.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import FaultRandomization, FreeFloatingEnv
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=4, seed=0), FaultRandomization(weak_prob=1.0, seed=0))
        >>> td = env.rollout(3)
        >>> gears = [m.actuator_gear[:, 0] for m in env.base_env.sim.models]
        >>> all(((0.5 <= g) & (g <= 1.0)).all() for g in gears), td["next", "joint_failed"].shape
        (True, torch.Size([4, 3, 3]))
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), FaultRandomization(friction_prob=1.0, seed=0))
        >>> _ = env.reset()
        >>> all((m.dof_frictionloss[-3:] <= 0.15).all() and (m.dof_damping[-3:] > 0).all() for m in env.base_env.sim.models)
        True
    """

    def __init__(self, weak_prob: float = 0.5, weak_range=(0.5, 1.0), failure_prob: float = 0.5,
                 failure_durations=(5, 15), period: int = 20, joint_sets=None, seed: int | None = None, *,
                 friction_prob: float = 0.0, frictionloss_range=(0.0, 0.15), damping_range=(0.0, 0.75),
                 action_key="action", clock_key="fault_clock", failed_key="joint_failed"):
        super().__init__(None, action_key=action_key, failed_key=failed_key)
        self.weak_prob = check_float("weak_prob", weak_prob, 0.0, 1.0)
        self.failure_prob = check_float("failure_prob", failure_prob, 0.0, 1.0)
        lo, hi = self._pair("weak_range", weak_range)
        if not (lo > 0 and lo <= hi):
            raise ValueError(f"weak_range={weak_range!r} must be (low, high) with 0 < low <= high")
        self.weak_range = (float(lo), float(hi))
        self.period = check_int("period", period, 1)
        lo, hi = self._pair("failure_durations", failure_durations)
        self.failure_durations = (check_int("failure_durations[0]", lo, 0, self.period),
                                  check_int("failure_durations[1]", hi, 0, self.period))
        if self.failure_durations[0] > self.failure_durations[1]:
            raise ValueError(f"failure_durations={failure_durations!r} must be (low, high) with low <= high")
        sets = ((0,), (1,), (2,), (0, 1, 2)) if joint_sets is None else joint_sets
        if isinstance(sets, (str, bytes)) or not hasattr(sets, "__len__") or len(sets) == 0:
            raise ValueError(f"joint_sets={joint_sets!r} must be a non-empty sequence of joint sets")
        self.joint_sets = tuple(check_joints(s) for s in sets)
        self.friction_prob = check_float("friction_prob", friction_prob, 0.0, 1.0)
        self.frictionloss_range = self._range("frictionloss_range", frictionloss_range)
        self.damping_range = self._range("damping_range", damping_range)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.clock_key = unravel_key(clock_key)
        self._nominal_gear: dict[int, np.ndarray] = {}  # per model: its actuators' nominal gear
        self._nominal_friction: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per model: dof frictionloss, damping
        self.gains = self.fail_mask = self.durations = None  # (N, n_joints), (N, n_joints) bool, (N, 1)

    @staticmethod
    def _pair(name, value):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
            raise ValueError(f"{name}={value!r} must be a pair (low, high)")
        return value

    @classmethod
    def _range(cls, name, value):
        lo, hi = cls._pair(name, value)
        lo = check_float(f"{name}[0]", lo, 0.0)
        hi = check_float(f"{name}[1]", hi, lo)
        return (lo, hi)

    def clone(self):
        out = super().clone()
        out.rng = np.random.default_rng(self.seed)
        out._nominal_gear = {}
        out._nominal_friction = {}
        out.gains = out.fail_mask = out.durations = None
        return out

    def _draw(self, models, ids, n_joints: int) -> None:
        if self.gains is None:
            n = len(models)
            self.gains = np.ones((n, n_joints))
            self.fail_mask = torch.zeros((n, n_joints), dtype=torch.bool)
            self.durations = torch.zeros((n, 1), dtype=torch.int64)
        rng = self.rng
        for i in ids:
            weak = rng.random() < self.weak_prob
            self.gains[i] = rng.uniform(*self.weak_range, n_joints) if weak else 1.0
            self.fail_mask[i] = False
            self.durations[i] = 0
            if rng.random() < self.failure_prob:
                joints = self.joint_sets[rng.integers(len(self.joint_sets))]
                bad = [j for j in joints if j >= n_joints]
                if bad:
                    raise ValueError(f"joint_sets={self.joint_sets!r} names joints {bad}; the robot has {n_joints}")
                self.fail_mask[i, list(joints)] = True
                self.durations[i] = int(rng.integers(self.failure_durations[0], self.failure_durations[1] + 1))
            # the robot's actuators, each scaled by its joint's drawn fraction
            model = models[i]
            nominal = self._nominal_gear.get(id(model))
            if nominal is None:
                nominal = self._nominal_gear[id(model)] = model.actuator_gear[:, 0].copy()
            joints = _joint_ids(model, n_joints)
            for a in range(model.nu):
                model.actuator_gear[a, 0] = nominal[a] * self.gains[i, joints.index(int(model.actuator_trnid[a, 0]))]
            if self.friction_prob > 0:  # drawn only when asked: the other draws stay those of friction_prob=0
                base = self._nominal_friction.get(id(model))
                if base is None:
                    base = self._nominal_friction[id(model)] = (model.dof_frictionloss.copy(), model.dof_damping.copy())
                dofs = [int(model.jnt_dofadr[j]) for j in joints]
                model.dof_frictionloss[:] = base[0]
                model.dof_damping[:] = base[1]
                if rng.random() < self.friction_prob:
                    model.dof_frictionloss[dofs] += rng.uniform(*self.frictionloss_range, n_joints)
                    model.dof_damping[dofs] += rng.uniform(*self.damping_range, n_joints)

    def _failed(self, tensordict, action):
        clock = self._clock(tensordict)
        B = action.shape[:-1]
        on = (clock % self.period) < self.durations.to(clock.device).reshape(*B, 1)
        return on & self.fail_mask.to(action.device).reshape(*B, -1)

    def _reset(self, tensordict, tensordict_reset):
        models = _robot_models(self)
        ids = reset_ids(self, tensordict, tensordict_reset.batch_size)
        n_joints = self._action_shape(tensordict_reset)[-1]
        self._draw(models, range(len(models)) if ids is None or self.gains is None else ids, n_joints)
        self._clock_reset(tensordict, tensordict_reset)
        return super()._reset(tensordict, tensordict_reset)

    def _step(self, tensordict, next_tensordict):
        next_tensordict.set(self.clock_key, self._clock(tensordict) + 1)
        return super()._step(tensordict, next_tensordict)

    def transform_observation_spec(self, observation_spec):
        _robot_models(self)  # a wrong base env fails when the env is built
        self._clock_spec(observation_spec)
        return super().transform_observation_spec(observation_spec)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(weak_prob={self.weak_prob}, weak_range={self.weak_range}, "
                f"failure_prob={self.failure_prob}, failure_durations={self.failure_durations}, period={self.period}, "
                f"joint_sets={self.joint_sets}, friction_prob={self.friction_prob}, "
                f"frictionloss_range={self.frictionloss_range}, damping_range={self.damping_range}, seed={self.seed})")
