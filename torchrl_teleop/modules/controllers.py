"""Classical teleoperation controllers under delay, as torchrl policies.

They read the keys a learned policy reads (docs/keys.md) and write ``"action"``,
so the same env, delay and fault transforms and the same evaluator
(:func:`torchrl_teleop.evaluation.evaluate`) serve them and the learned
policies alike:

- :class:`DelayedJacobianController`: a generalized-Jacobian reaching law
  (:func:`torchrl_teleop.envs.scripted.scripted_action`) acting on the held,
  late observation as if it were the present state. The naive baseline.
- :class:`PredictiveController`: a predictive-display ("virtual robot",
  Smith-predictor style) controller. From the augmented state
  ``x_t = (o_t, a_{t-K}..a_{t-1}, age)`` it rebuilds the robot's state at the
  time the held observation was measured, forward-simulates a copy of the
  robot under the commands that act on the robot until the new command does,
  and applies the same reaching law to that predicted state.
- :class:`PredictiveMPC`: the predictor followed by a short-horizon choice
  among a few candidate reaching gains, each rolled out on the model copy.

The model copy is a :class:`RobotModel`, a constructor argument: the nominal
robot by default (60 kg base, intact joints), or a mismatched one
(``RobotModel(base_mass=45.0)``).

State reconstruction. The FreeFloating observation (see
:class:`~torchrl_teleop.envs.FreeFloatingSim`) holds the joint angles and
velocities, the base position, orientation (roll, pitch, yaw) and its linear
and angular velocity, and the target. That determines MuJoCo's state
(``qpos``, ``qvel``, the target's mocap position): the base quaternion comes
from the Z-Y-X angles, the free joint's angular velocity is the observed
world-frame one rotated into the base frame, and its linear velocity is that
of the base's centre of mass moved to the body origin. The remaining fields
(end effector, distance) are functions of these. The only loss is the
observation's float32 rounding, so an exact model predicts the true state to
about 1e-6 (``tests/policies/test_controllers.py`` pins it).

Prediction timing (docs/keys.md, the delay model). At decision ``t`` the held
observation is ``s_{t-z}`` (age ``z``) and ``a_t`` first acts at robot step
``t + d_a``, starting from ``s_{t+d_a}``. In between the robot applied
``u_k = a_{k-d_a}`` for ``k = t-z .. t+d_a-1``, i.e. the last ``z + d_a``
commands of the window. The age is decoded from the augmented state's age
feature ``min(z, A+1) / (A+1)`` with ``A = K - (d_a + xi_a)``. When the feature
says "older than the window" (a blackout or lost packets, flagged as clipped),
the predictor takes ``z = A + 1`` and pads the one missing command with the
oldest one it has: it has no more information than a learned policy reading
the same key. With a random uplink (``xi_a > 0``) it assumes the nominal lag
``d_a``. Before any telemetry has arrived (the held observation is all zeros)
every controller sends zero torque.

Example:
    >>> import torch
    >>> from torchrl_teleop.env_factory import DelayConfig
    >>> from torchrl_teleop.evaluation import evaluate
    >>> from torchrl_teleop.modules.controllers import PredictiveController, RobotModel
    >>> delay = DelayConfig(delay=4)
    >>> ctrl = PredictiveController(delay, model=RobotModel(base_mass=60.0))
    >>> res = evaluate(ctrl, delay, "bsac", episodes=2, seed=0, max_steps=30)
    >>> res["episodes"], res["success_rate"] >= 0.0
    (2, True)
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase

from torchrl_teleop._checks import check_positive
from torchrl_teleop.envs import MODES, OBS_DIM, FreeFloatingSim, SimConfig
from torchrl_teleop.envs.scripted import scripted_action
from torchrl_teleop.transforms.augment_state import augmented_width

#: FreeFloating's settings (the robot model's and the capture distance's defaults read them).
_DEFAULT = SimConfig()

__all__ = [
    "CLASSICAL_CONTROLLERS",
    "PREDICTIVE_GAINS",
    "DelayedJacobianController",
    "JacobianLaw",
    "NominalForecast",
    "PredictiveController",
    "PredictiveMPC",
    "RobotModel",
    "classical_controller",
    "decode_augmented",
]


def _rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of Z-Y-X Tait-Bryan angles (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    hr, hp, hy = 0.5 * rpy[0], 0.5 * rpy[1], 0.5 * rpy[2]
    cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


# ================================================================ the model copy
class RobotModel:
    """A copy of the FreeFloating robot that a controller simulates: its own
    MuJoCo model and data, set from an observation vector, stepped with the
    env's control step (``frame_skip`` physics steps) and read back in the
    env's observation layout (the very :meth:`FreeFloatingSim.observe`).

    Args:
        mode: ``"free-floating"`` or ``"fixed-base"``, as the env.
        base_mass: the base mass (kg) the model believes in; 60 is the nominal
            robot. The base inertia scales alike (``scale_inertia``), as the
            env's :meth:`~torchrl_teleop.envs.FreeFloatingEnv.set_base_mass`.
        frame_skip, timestep, integrator: physics settings (the env's defaults).

    Example:
        >>> import numpy as np
        >>> from torchrl_teleop.envs import FreeFloatingSim, SimConfig
        >>> from torchrl_teleop.modules.controllers import RobotModel
        >>> sim = FreeFloatingSim(SimConfig(num_envs=1), seed=0)
        >>> s0 = sim.observe()[0]
        >>> s1 = sim.step(np.full((1, 3), 0.2))["observation"][0]
        >>> model = RobotModel()
        >>> model.set_state(s0)
        >>> pred = model.step(np.full(3, 0.2))
        >>> bool(np.abs(pred - s1).max() < 1e-9)
        True
    """

    def __init__(self, mode: str = _DEFAULT.mode, base_mass: float = 60.0, *, scale_inertia: bool = True,
                 frame_skip: int = _DEFAULT.frame_skip, timestep: float = _DEFAULT.timestep,
                 integrator: str = _DEFAULT.integrator):
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not supported; allowed values: {list(MODES)}")
        base_mass = check_positive("base_mass", base_mass)
        # The env's own simulator class with one robot: same MJCF, same observation code.
        self.sim = FreeFloatingSim(SimConfig(mode=mode, num_envs=1, frame_skip=frame_skip, timestep=timestep,
                                             integrator=integrator), seed=0)
        if mode == "free-floating" and base_mass != self.sim.nominal_base_mass:
            self.sim.set_base_mass(base_mass, scale_inertia=scale_inertia)
        self.mode = mode
        self.base_mass = base_mass if mode == "free-floating" else None
        self.model = self.sim.models[0]
        self.data = self.sim.datas[0]
        self.obs_dim = OBS_DIM[mode]
        self.frame_skip = frame_skip
        self.n_joints = len(self.sim.joint_qpos)
        self.ctrl_low, self.ctrl_high = self.sim.ctrl_low, self.sim.ctrl_high
        self._target = 30 if self.sim.free else 18  # index of p_target in the observation
        if self.sim.free:
            jnt = self.model.body_jntadr[self.sim.base_id]
            self._base_qpos = int(self.model.jnt_qposadr[jnt])
            self._base_qvel = int(self.model.jnt_dofadr[jnt])
        self._mat = np.zeros(9)

    def __repr__(self):
        mass = "" if self.base_mass is None else f", base_mass={self.base_mass:g}"
        return f"RobotModel(mode={self.mode!r}{mass})"

    def set_state(self, obs: np.ndarray) -> None:
        """Sets the model's state from one observation vector (``obs_dim`` values)."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"obs has shape {obs.shape}; a {self.mode} observation has shape ({self.obs_dim},)")
        m, d, sim = self.model, self.data, self.sim
        d.qpos[sim.joint_qpos] = obs[0:3]
        d.qvel[sim.joint_qvel] = obs[3:6]
        tgt = obs[self._target:self._target + 3]
        sim.target_pos[0] = tgt
        d.mocap_pos[0] = tgt
        if sim.free:
            p, v = self._base_qpos, self._base_qvel
            quat = _rpy_to_quat(obs[21:24])
            d.qpos[p:p + 3] = obs[18:21]
            d.qpos[p + 3:p + 7] = quat
            mujoco.mju_quat2Mat(self._mat, quat)
            rot = self._mat.reshape(3, 3)
            omega = obs[27:30]
            # The observed linear velocity is that of the base's centre of mass
            # (mj_objectVelocity of the body); the free joint's is that of the body origin.
            com_offset = rot @ m.body_ipos[sim.base_id]
            d.qvel[v:v + 3] = obs[24:27] - np.cross(omega, com_offset)
            d.qvel[v + 3:v + 6] = rot.T @ omega  # the free joint's angular velocity is in the body frame
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(m, d)

    def advance(self, commands: np.ndarray) -> None:
        """Applies ``commands`` (steps, n_joints), one per control step, clipped to
        the torque limits as the robot's motors are."""
        m, d, fs = self.model, self.data, self.frame_skip
        for u in np.clip(commands, self.ctrl_low, self.ctrl_high):
            d.ctrl[:] = u
            mujoco.mj_step(m, d, fs)
        # Derived quantities (site positions, mass matrix) of the final state, for the control law.
        mujoco.mj_forward(m, d)

    def step(self, command) -> np.ndarray:
        """One control step under ``command``; returns the new observation."""
        self.advance(np.asarray(command, dtype=np.float64).reshape(1, self.n_joints))
        return self.observe()

    def observe(self) -> np.ndarray:
        """The model's state in the env's observation layout."""
        return self.sim.observe()[0].copy()

    def distance(self) -> float:
        """End-effector-to-target distance (m)."""
        return float(np.linalg.norm(self.data.site_xpos[self.sim.ee_site] - self.sim.target_pos[0]))


# ================================================================ the control law
class JacobianLaw:
    """The generalized-Jacobian reaching law of
    :func:`torchrl_teleop.envs.scripted.scripted_action`: a desired end-effector
    velocity ``gain * error`` (saturated at ``vmax`` m/s), mapped to joint rates
    through the generalized Jacobian ``J_g = J_m - J_b H_b^-1 H_bm`` (Eq. 1-4,
    momentum conservation), and tracked by a torque ``kd * (qd_des - qd)``
    clipped to the torque limits.

    Example:
        >>> from torchrl_teleop.modules.controllers import JacobianLaw, RobotModel
        >>> law = JacobianLaw(gain=1.5, vmax=0.25, kd=3.0)
        >>> law(RobotModel()).shape
        (3,)
    """

    def __init__(self, gain: float = 1.5, vmax: float = 0.25, kd: float = 3.0):
        self.gain = check_positive("gain", gain)
        self.vmax = check_positive("vmax", vmax)
        self.kd = check_positive("kd", kd)

    def __call__(self, model: RobotModel) -> np.ndarray:
        return scripted_action(model.sim, gain=self.gain, vmax=self.vmax, kd=self.kd)[0]

    def params(self) -> dict:
        return {"gain": self.gain, "vmax": self.vmax, "kd": self.kd}

    def __repr__(self):
        return f"JacobianLaw(gain={self.gain:g}, vmax={self.vmax:g}, kd={self.kd:g})"


#: The predictive controller's reaching law as tuned on the training seeds 0-4
#: (``recipes/evaluate_classical.py tune``; ``results/classical/tuning.json`` holds the
#: choice under ``gains.predictive``): the gains of the classical contender of the
#: long-delay tables and the base law of residual predictive BSAC
#: (:data:`torchrl_teleop.env_factory.RESIDUAL_BASE_GAINS`). ``JacobianLaw(**PREDICTIVE_GAINS)``
#: builds it (see :class:`PredictiveController`'s example).
PREDICTIVE_GAINS = {"gain": 3.0, "vmax": 0.5, "kd": 6.0}


# ================================================================ the augmented state
def decode_augmented(x: np.ndarray, obs_dim: int, history: int, age_cap: int, n_act: int = 3):
    """Splits augmented states ``x`` (N, n_x) into the held observations (N, obs_dim),
    the command windows (N, history, n_act), oldest first, and the ages (N,) int,
    where ``age_cap + 1`` means "older than the window" (clipped).

    Example:
        >>> import numpy as np
        >>> from torchrl_teleop.modules.controllers import decode_augmented
        >>> x = np.concatenate([np.ones(37), np.arange(6.0), [0.5]])[None]   # K = 2, A = 1
        >>> obs, window, age = decode_augmented(x, 37, 2, 1)
        >>> window[0].tolist(), age.tolist()
        ([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]], [1])
    """
    n_x = augmented_width(obs_dim, history, n_act)
    if x.shape[-1] != n_x:
        raise ValueError(f"augmented state has {x.shape[-1]} values; obs_dim={obs_dim}, history={history} and "
                         f"{n_act} actions give {n_x} (is the controller's delay the env's?)")
    obs = x[:, :obs_dim]
    window = x[:, obs_dim:obs_dim + history * n_act].reshape(-1, history, n_act)
    age = np.rint(x[:, -1] * (age_cap + 1)).astype(np.int64)
    return obs, window, age


def _link_layout(delay):
    """(K, d_a, A) of the augmented state that make_env builds for ``delay``."""
    # Read through DelayConfig's attributes, not an isinstance check: env_factory builds the
    # forecast of predictive BSAC from this module, so this module does not import it.
    if not all(hasattr(delay, a) for a in ("effective_history", "action_delay", "age_cap", "describe")):
        raise TypeError(f"delay={delay!r} must be a torchrl_teleop.env_factory.DelayConfig (the env's link)")
    K = delay.effective_history
    if K < 1:
        raise ValueError(f"delay={delay.describe()} has no command window (history K = 0); a predictor needs a delay")
    return K, delay.action_delay, delay.age_cap


# ================================================================ policies
class _ModelController(TensorDictModuleBase):
    """Shared: batch handling, the model copy and the law."""

    def __init__(self, in_key, out_key, model, law):
        super().__init__()
        self.in_keys = [unravel_key(in_key)]
        self.out_keys = [unravel_key(out_key)]
        if model is None:
            model = RobotModel()
        if not isinstance(model, RobotModel):
            raise TypeError(f"model={model!r} must be a RobotModel (e.g. RobotModel(base_mass=60.0)) or None")
        if law is None:
            law = JacobianLaw()
        if not callable(law):
            raise TypeError(f"law={law!r} must be a JacobianLaw or a callable RobotModel -> torques")
        self.model = model
        self.law = law
        self.calls = 0  # decisions taken (robots x calls), for cost accounting

    def _act(self, x: np.ndarray) -> np.ndarray:  # (N, n_in) -> (N, n_joints)
        raise NotImplementedError

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.in_keys[0])
        batch = x.shape[:-1]
        flat = x.detach().reshape(-1, x.shape[-1]).cpu().double().numpy()
        act = self._act(flat)
        self.calls += flat.shape[0]
        out = torch.as_tensor(act, dtype=x.dtype if x.dtype.is_floating_point else torch.float32)
        tensordict.set(self.out_keys[0], out.reshape(*batch, act.shape[-1]).to(x.device))
        return tensordict

    def _control(self, obs_row: np.ndarray, commands: np.ndarray | None) -> np.ndarray:
        if not obs_row.any():  # nothing received yet: the held state is zeros
            return np.zeros(self.model.n_joints)
        self.model.set_state(obs_row)
        if commands is not None and len(commands):
            self.model.advance(commands)
        return np.clip(self.law(self.model), self.model.ctrl_low, self.model.ctrl_high)


class DelayedJacobianController(_ModelController):
    """The generalized-Jacobian law applied to the held, late observation as if
    it were the robot's present state: what a teleoperator's controller does
    without delay compensation. The naive baseline.

    Args:
        in_key: the held observation (``"observation"``, written by
            ObservationDelay; the Mapping baseline reads the same key).
        model: the :class:`RobotModel` whose Jacobian and mass matrix it uses
            (the nominal robot by default).
        law: the reaching law (:class:`JacobianLaw` with its defaults).

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig, make_env
        >>> from torchrl_teleop.modules.controllers import DelayedJacobianController
        >>> env = make_env("bsac", DelayConfig(delay=2), num_envs=3, seed=0)
        >>> td = env.rollout(5, DelayedJacobianController())
        >>> td["action"].shape
        torch.Size([3, 5, 3])
    """

    def __init__(self, in_key="observation", *, out_key="action", model: RobotModel | None = None, law=None):
        if not isinstance(in_key, (str, tuple)):
            # PredictiveController(delay, ...) takes the delay first; this one has none to take.
            raise TypeError(
                f"DelayedJacobianController(in_key={in_key!r}): its first argument is the key of the held "
                "observation (default 'observation'), not a delay: the naive controller ignores the delay. "
                "Call DelayedJacobianController() for the naive baseline, or PredictiveController(DelayConfig(delay)) "
                "for the one that compensates it"
            )
        super().__init__(in_key, out_key, model, law)

    def _act(self, x):
        if x.shape[-1] != self.model.obs_dim:
            raise ValueError(f"{self.in_keys[0]!r} has {x.shape[-1]} values; the {self.model.mode} observation "
                             f"has {self.model.obs_dim} (pass in_key= the held observation)")
        return np.stack([self._control(row, None) for row in x])

    def __repr__(self):
        return f"DelayedJacobianController(in_key={self.in_keys[0]!r}, model={self.model}, law={self.law})"


class PredictiveController(_ModelController):
    """Predictive ("virtual robot") control: forward-simulate the held state under
    the commands in flight to the moment the new command acts, and apply the
    reaching law to that predicted state.

    Args:
        delay: the link's :class:`~torchrl_teleop.env_factory.DelayConfig`; it fixes
            the augmented state's layout (history ``K``, the age cap) and the
            uplink delay ``d_a`` that the prediction spans. The same value that
            builds the env (``make_env(..., delay)``).
        in_key: the augmented state (``"augmented"``, as BSAC reads).
        model: the :class:`RobotModel` it simulates (nominal by default; a
            mismatched one, e.g. ``RobotModel(base_mass=45.0)``, for model error).
        law: the reaching law (:class:`JacobianLaw` with its defaults).

    The predicted state of the last call's robots is kept in ``last_prediction``
    (N, obs_dim; NaN where nothing had been received), for tests and plots.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig, make_env
        >>> from torchrl_teleop.modules.controllers import PredictiveController
        >>> delay = DelayConfig(delay=6, obs_jitter=3)            # the r-6 scenario
        >>> env = make_env("bsac", delay, num_envs=2, seed=0)
        >>> td = env.rollout(8, PredictiveController(delay))
        >>> bool(td["action"].abs().max() <= 0.5)
        True
        >>> from torchrl_teleop.modules.controllers import PREDICTIVE_GAINS, JacobianLaw
        >>> PredictiveController(delay, law=JacobianLaw(**PREDICTIVE_GAINS)).law  # the tuned gains
        JacobianLaw(gain=3, vmax=0.5, kd=6)
    """

    def __init__(self, delay, in_key="augmented", *, out_key="action", model: RobotModel | None = None, law=None):
        super().__init__(in_key, out_key, model, law)
        self.delay = delay
        self.history, self.action_delay, self.age_cap = _link_layout(delay)
        self.last_prediction = None

    def commands_in_flight(self, window: np.ndarray, age: int) -> np.ndarray:
        """The commands the robot applies from the held state's step until the new
        command acts: ``a_{t-z-d_a} .. a_{t-1}``, oldest first (``z + d_a`` rows)."""
        n = age + self.action_delay
        K = self.history
        if n <= K:
            return window[K - n:]
        # Older than the window (clipped age): pad with the oldest command known.
        return np.concatenate([np.repeat(window[:1], n - K, axis=0), window], axis=0)

    def _predict(self, obs_row, window, age):
        self.model.set_state(obs_row)
        self.model.advance(self.commands_in_flight(window, int(age)))

    def _act(self, x):
        obs, window, age = decode_augmented(x, self.model.obs_dim, self.history, self.age_cap, self.model.n_joints)
        act = np.zeros((x.shape[0], self.model.n_joints))
        pred = np.full((x.shape[0], self.model.obs_dim), np.nan)
        for i in range(x.shape[0]):
            if not obs[i].any():  # nothing received yet
                continue
            self._predict(obs[i], window[i], age[i])
            pred[i] = self.model.observe()
            act[i] = self._decide()
        self.last_prediction = pred
        return act

    def _decide(self) -> np.ndarray:
        return np.clip(self.law(self.model), self.model.ctrl_low, self.model.ctrl_high)

    def forecast(self, x: np.ndarray, command: bool = False) -> np.ndarray:
        """The predicted states (N, obs_dim) of augmented states ``x`` (N, n_x): the held
        observation advanced under the commands in flight to the step the new command acts
        (what :meth:`_act` applies the law to); zeros where nothing has been received yet.
        ``command=True`` appends the command the controller sends from that prediction
        (N, obs_dim + n_joints), zeros (no torque) where nothing has been received."""
        obs, window, age = decode_augmented(x, self.model.obs_dim, self.history, self.age_cap, self.model.n_joints)
        width = self.model.obs_dim + (self.model.n_joints if command else 0)
        out = np.zeros((x.shape[0], width))
        for i in range(x.shape[0]):
            if obs[i].any():
                self._predict(obs[i], window[i], age[i])
                out[i, :self.model.obs_dim] = self.model.observe()
                if command:
                    out[i, self.model.obs_dim:] = self._decide()
        return out

    def __repr__(self):
        return (f"{type(self).__name__}({self.delay.describe()}, K={self.history}, model={self.model}, "
                f"law={self.law})")


class NominalForecast:
    """The nominal-model forecast of the robot's state, as a feature of the augmented state:
    called on x_t (..., n_x), it returns the state (..., obs_dim) that a copy of the nominal
    robot predicts for the step at which the new command acts, the held observation advanced
    under the commands in flight (the very prediction :class:`PredictiveController` applies
    its law to); zeros before the first observation arrives.

    ``AugmentState(forecast=NominalForecast(delay))`` appends it to x_t (and so to the
    decision states), the input of predictive BSAC (``algorithm="pbsac"``): the actor reads
    the predictor's own output beside the window it came from, and can learn where the
    nominal model is wrong. The critic still reads the true state.

    ``NominalForecast(delay, law=..., command=True)`` also appends the command the
    predictive controller with that law sends from the forecast (``n_joints`` more values,
    width 40): the base command of residual predictive BSAC (``algorithm="rbsac"``), whose
    actor starts from it (:class:`~torchrl_teleop.modules.ResidualBox`).

    Args:
        delay: the link's :class:`~torchrl_teleop.env_factory.DelayConfig` (the env's); it
            fixes the layout of x_t and the uplink delay the forecast spans.
        model: the :class:`RobotModel` simulated (the nominal robot by default).
        law: the reaching law of the appended command (:class:`JacobianLaw` with its
            defaults); read only with ``command=True``.
        command: append the predictor's command to the forecast state.

    Example:
        >>> import torch
        >>> from torchrl_teleop.env_factory import DelayConfig, make_env
        >>> from torchrl_teleop.modules.controllers import NominalForecast
        >>> delay = DelayConfig(delay=4)
        >>> env = make_env("bsac", delay, num_envs=2, seed=0)
        >>> x = env.rollout(6)["next", "augmented"]          # (2, 6, 37 + 4 x 3 + 1)
        >>> f = NominalForecast(delay)
        >>> f(x).shape, f.width
        (torch.Size([2, 6, 37]), 37)
    """

    def __init__(self, delay, model: RobotModel | None = None, *, law=None, command: bool = False):
        if not isinstance(command, bool):
            raise TypeError(f"command={command!r} must be a bool (True: append the predictor's command)")
        self.predictor = PredictiveController(delay, model=model, law=law)
        self.command = command
        self.width = self.predictor.model.obs_dim + (self.predictor.model.n_joints if command else 0)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.detach().reshape(-1, x.shape[-1]).cpu().double().numpy()
        out = torch.as_tensor(self.predictor.forecast(flat, command=self.command), dtype=x.dtype)
        return out.reshape(*x.shape[:-1], self.width).to(x.device)

    def __repr__(self):
        extra = f", law={self.predictor.law}, command=True" if self.command else ""
        return f"NominalForecast({self.predictor.delay.describe()}, model={self.predictor.model}{extra})"


class PredictiveMPC(PredictiveController):
    """The predictor followed by a short-horizon choice: from the predicted state,
    each candidate reaching law (the base law with its gain scaled by each of
    ``gain_scales``) is rolled out in closed loop for ``horizon`` control steps
    on the model copy; the first command of the candidate with the smallest
    cost (sum of end-effector-to-target distances, a capture ends the sum) is sent.
    Its cost per decision is about ``len(gain_scales) * horizon`` model steps
    more than the predictor's.

    Args:
        delay, in_key, model, law: as :class:`PredictiveController`.
        horizon: control steps per rollout (>= 1).
        gain_scales: multipliers of the law's gain, one candidate each.
        success_threshold: the capture distance (m) that ends a rollout's cost.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig, make_env
        >>> from torchrl_teleop.modules.controllers import PredictiveMPC
        >>> delay = DelayConfig(delay=2)
        >>> env = make_env("bsac", delay, num_envs=1, seed=0)
        >>> td = env.rollout(3, PredictiveMPC(delay, horizon=2, gain_scales=(0.5, 1.0)))
        >>> td["action"].shape
        torch.Size([1, 3, 3])
    """

    def __init__(self, delay, in_key="augmented", *, out_key="action", model: RobotModel | None = None, law=None,
                 horizon: int = 5, gain_scales=(0.5, 1.0, 2.0), success_threshold: float = _DEFAULT.success_threshold):
        super().__init__(delay, in_key, out_key=out_key, model=model, law=law)
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon={horizon!r} must be an integer >= 1 (control steps)")
        scales = tuple(check_positive("gain_scales entry", s) for s in gain_scales)
        if not scales:
            raise ValueError("gain_scales=() must hold at least one multiplier")
        if not isinstance(self.law, JacobianLaw):
            raise TypeError(f"PredictiveMPC needs a JacobianLaw (its gain is scaled), got law={self.law!r}")
        self.horizon = horizon
        self.gain_scales = scales
        self.success_threshold = check_positive("success_threshold", success_threshold)
        self._candidates = [JacobianLaw(self.law.gain * s, self.law.vmax, self.law.kd) for s in scales]

    def _decide(self):
        m, d = self.model.model, self.model.data
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        best, best_cost = None, math.inf
        lo, hi = self.model.ctrl_low, self.model.ctrl_high
        for law in self._candidates:
            d.qpos[:], d.qvel[:] = qpos, qvel
            mujoco.mj_forward(m, d)
            first, cost = None, 0.0
            for _ in range(self.horizon):
                u = np.clip(law(self.model), lo, hi)
                if first is None:
                    first = u
                self.model.advance(u[None])
                dist = self.model.distance()
                cost += dist
                if dist <= self.success_threshold:
                    break
            if cost < best_cost:
                best, best_cost = first, cost
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(m, d)
        return best

    def __repr__(self):
        return (f"PredictiveMPC({self.delay.describe()}, K={self.history}, model={self.model}, law={self.law}, "
                f"horizon={self.horizon}, gain_scales={self.gain_scales})")


#: The classical controllers by name (:func:`classical_controller`), in the order of the tables.
CLASSICAL_CONTROLLERS = ("jacobian", "predictive", "mpc")


def classical_controller(name: str, delay, gains: dict):
    """A classical controller of :data:`CLASSICAL_CONTROLLERS` on the nominal robot (60 kg
    base, intact joints) with the gains ``gains`` (:class:`JacobianLaw`'s keyword arguments):
    ``jacobian`` the Jacobian law on the late state, ``predictive`` the law on the model's
    prediction of the current state, ``mpc`` the predictor with a 5-step MPC over the gain
    (x0.5, x1, x2). ``delay``: the link's
    :class:`~torchrl_teleop.env_factory.DelayConfig`.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig
        >>> classical_controller("predictive", DelayConfig(delay=6), {"gain": 3.0}).history
        6
        >>> classical_controller("pid", DelayConfig(delay=6), {})
        Traceback (most recent call last):
        ...
        ValueError: controller='pid' is not supported; allowed values: ['jacobian', 'predictive', 'mpc']
    """
    if name not in CLASSICAL_CONTROLLERS:
        raise ValueError(f"controller={name!r} is not supported; allowed values: {list(CLASSICAL_CONTROLLERS)}")
    law = JacobianLaw(**gains)
    model = RobotModel()  # the nominal robot: 60 kg base, intact joints
    if name == "jacobian":
        return DelayedJacobianController(model=model, law=law)
    if name == "predictive":
        return PredictiveController(delay, model=model, law=law)
    return PredictiveMPC(delay, model=model, law=law, horizon=5, gain_scales=(0.5, 1.0, 2.0))
