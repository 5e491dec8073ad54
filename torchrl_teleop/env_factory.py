"""The env of each algorithm: the delay configuration (:class:`DelayConfig`), the
algorithm table and the delay transforms each algorithm needs, on FreeFloating or on any
Gymnasium or dm_control task (``env_name="gym"`` / ``"dm_control"``, see :func:`base_env`).

Example:
    >>> from torchrl_teleop.env_factory import DelayConfig, make_env
    >>> env = make_env("bsac", DelayConfig(delay=6, obs_jitter=2), num_envs=2, seed=0)
    >>> env.observation_spec["augmented"].shape
    torch.Size([2, 62])
    >>> env = make_env("bsac", DelayConfig(delay=9, obs_delay=5), num_envs=2, seed=0,
    ...                env_name="gym", env_id="InvertedPendulum-v5")
    >>> env.observation_spec["augmented"].shape  # 4 observed + 9 x 1 commands + age
    torch.Size([2, 14])
    >>> env_max_steps("gym", "InvertedPendulum-v5")
    1000
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from functools import partial

from torchrl.envs import Compose, TransformedEnv

from torchrl_teleop._compat import dm_control_step_limit
from torchrl_teleop.algorithms import (  # noqa: F401 (re-exported)
    ALGORITHMS,
    FORECAST_ALGORITHMS,
    POLICY_KEY,
    RESIDUAL_ALGORITHMS,
    check_algorithm,
)
from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.modules.controllers import PREDICTIVE_GAINS
from torchrl_teleop.transforms.augment_state import AGE_SCALES, window_layout

INITIAL_COMMANDS = ("zeros", "random")
#: The envs :func:`make_env` builds: FreeFloating (this library's simulator), any Gymnasium
#: id (torchrl's GymEnv) and any dm_control suite task (DMControlEnv, id ``domain/task``).
ENV_NAMES = ("freefloating", "gym", "dm_control")


@dataclass
class DelayConfig:
    """A teleoperation link: round-trip delay ``delay`` = d_o + d_a, split as
    ``obs_delay`` (d_o, default delay // 2 ... the paper's even split, the extra step on
    the uplink when d is odd), plus random extra delays uniform in 0..``obs_jitter`` on
    the downlink and 0..``action_jitter`` on the uplink, and the initial command
    (``"zeros"`` or ``"random"``)."""

    # The one schema of a link: the trainer's ``delay`` section (trainers.config.DelaySection)
    # and the Hydra ``delay_stack`` transform config (configs.DelayStackConfig) are built
    # from these fields (:func:`delay_fields`), so a new field reaches both.
    delay: int = 6  # round trip d = d_o + d_a, in control steps
    obs_delay: int | None = None  # d_o; None: delay // 2 (the paper's even split)
    obs_jitter: int = 0  # downlink extra delay, uniform in 0..obs_jitter
    action_jitter: int = 0  # uplink extra delay, uniform in 0..action_jitter
    initial: str = "zeros"  # the commands in flight at reset: "zeros" or "random"
    history: int | None = None  # K of AugmentState; None: the link's largest lag
    age_scale: str = "link"  # AugmentState's age feature: "link" (A + 1) or "history" (K + 1)

    def __post_init__(self):
        for name in ("delay", "obs_jitter", "action_jitter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name}={v!r} must be an integer >= 0 (control steps)")
        if self.obs_delay is None:
            self.obs_delay = self.delay // 2
        if isinstance(self.obs_delay, bool) or not isinstance(self.obs_delay, int) or not 0 <= self.obs_delay <= self.delay:
            raise ValueError(f"obs_delay={self.obs_delay!r} must be an integer in [0, delay={self.delay}]")
        if self.history is not None and (isinstance(self.history, bool) or not isinstance(self.history, int) or self.history < 1):
            raise ValueError(f"history={self.history!r} must be None or an integer >= 1 (commands in the augmented state)")
        if self.history is not None and self.history < self.required_history:
            raise ValueError(
                f"history={self.history} is too short for this link: it must cover d_o + xi_o + d_a + xi_a = "
                f"{self.required_history} commands; pass history >= {self.required_history} (or None)"
            )
        if self.age_scale not in AGE_SCALES:
            raise ValueError(f"age_scale={self.age_scale!r} is not supported; allowed values: {list(AGE_SCALES)}")
        if self.initial not in INITIAL_COMMANDS:
            raise ValueError(f"initial={self.initial!r} is not supported; allowed values: {list(INITIAL_COMMANDS)}")

    @property
    def action_delay(self) -> int:
        return self.delay - self.obs_delay

    def _layout(self) -> tuple[int, int, int]:
        return window_layout(self.obs_delay + self.obs_jitter, self.action_delay + self.action_jitter, self.history)

    @property
    def required_history(self) -> int:
        """The history K an augmented state needs on this link: the largest
        age plus the uplink lag, d_o + xi_o + d_a + xi_a."""
        return self._layout()[1]

    @property
    def effective_history(self) -> int:
        """The K that AugmentState uses: ``history``, else :attr:`required_history`."""
        return self._layout()[0]

    @property
    def age_cap(self) -> int:
        """A, the largest age the augmented state's feature tells apart: K - (d_a + xi_a)."""
        return self._layout()[2]

    def describe(self) -> str:
        kind = "random" if (self.obs_jitter or self.action_jitter) else "constant"
        return f"{kind} delay {self.delay} (d_o={self.obs_delay}, d_a={self.action_delay}, xi_o={self.obs_jitter}, xi_a={self.action_jitter})"


def delay_fields() -> list[tuple[str, object, object]]:
    """``(name, type, default)`` of each :class:`DelayConfig` field, in order: what the
    config schemas that describe a link are built from.

    Example:
        >>> [name for name, _, _ in delay_fields()][:3]
        ['delay', 'obs_delay', 'obs_jitter']
    """
    hints = typing.get_type_hints(DelayConfig)
    return [(f.name, hints[f.name], f.default) for f in dataclasses.fields(DelayConfig)]


#: The FreeFloatingEnv keyword arguments the nominal model of predictive BSAC copies
#: (``controllers.RobotModel``'s): the robot and its physics, never a fault.
FORECAST_MODEL_KWARGS = ("mode", "frame_skip", "timestep", "integrator")

#: The reaching law of residual predictive BSAC's base command: the predictive controller's
#: tuned gains (:data:`torchrl_teleop.modules.controllers.PREDICTIVE_GAINS`), the classical
#: contender of the long-delay tables.
RESIDUAL_BASE_GAINS = PREDICTIVE_GAINS


def delay_transforms(algorithm: str, delay: DelayConfig, env_kwargs: dict | None = None) -> list:
    """The delay transforms of ``algorithm``: none for delay-free SAC, the two channels
    for Mapping, the two channels and the augmented state for BSAC, SACAS, AD-SAC and
    VDPO, and for predictive BSAC (``"pbsac"``) the augmented state with the nominal-model
    forecast appended (:class:`~torchrl_teleop.modules.controllers.NominalForecast`, a model of the
    FreeFloating robot of ``env_kwargs``: its mode and physics settings); for residual
    predictive BSAC (``"rbsac"``) the forecast and the predictive controller's command from
    it (:data:`RESIDUAL_BASE_GAINS`), the base its residual actor starts from."""
    from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

    check_algorithm(algorithm)
    if algorithm == "sac":
        return []
    ts = [
        ObservationDelay(delay.obs_delay, jitter=delay.obs_jitter),
        ActionDelay(delay.action_delay, jitter=delay.action_jitter, initial=delay.initial),
    ]
    if POLICY_KEY[algorithm] == "augmented":
        forecast = None
        if algorithm in FORECAST_ALGORITHMS:
            from torchrl_teleop.modules.controllers import JacobianLaw, NominalForecast, RobotModel

            if delay.age_scale != "link":  # the forecast reads the age as the predictor does: over A + 1
                raise ValueError(f"algorithm={algorithm!r} needs the delay's age_scale='link' (its forecast decodes "
                                 f"the age over A + 1), got age_scale={delay.age_scale!r}")

            kw = {k: v for k, v in (env_kwargs or {}).items() if k in FORECAST_MODEL_KWARGS}
            if algorithm in RESIDUAL_ALGORITHMS:
                forecast = NominalForecast(delay, model=RobotModel(**kw), law=JacobianLaw(**RESIDUAL_BASE_GAINS),
                                           command=True)
            else:
                forecast = NominalForecast(delay, model=RobotModel(**kw))
        ts.append(AugmentState(history=delay.history, age_scale=delay.age_scale, forecast=forecast))
    return ts


def check_env(env_name: str, env_id: str | None = None) -> tuple[str, str | None]:
    """``(env_name, env_id)`` checked: a name of :data:`ENV_NAMES`; no id for FreeFloating;
    for ``gym`` an id Gymnasium knows (``module:Id`` ids are imported by ``gym.make``); for
    ``dm_control`` a suite task ``domain/task``. Raises a ValueError saying what to pass."""
    if env_name not in ENV_NAMES:
        raise ValueError(f"env.name={env_name!r} is not supported; allowed values: {list(ENV_NAMES)}")
    if env_name == "freefloating":
        if env_id:
            raise ValueError(f"env.id={env_id!r} names a Gymnasium or dm_control task; FreeFloating takes none "
                             "(pass env.name=gym or env.name=dm_control with it)")
        return env_name, None
    if not isinstance(env_id, str) or not env_id:
        example = "HalfCheetah-v5" if env_name == "gym" else "cartpole/swingup"
        raise ValueError(f"env.name={env_name} needs env.id (e.g. env.id={example})")
    if env_name == "gym":
        import gymnasium as gym

        if ":" not in env_id and env_id not in gym.registry:
            raise ValueError(f"env.id={env_id!r} is not a registered Gymnasium id (e.g. HalfCheetah-v5, "
                             "InvertedPendulum-v5; a 'module:Id' id registers its module's envs)")
        return env_name, env_id
    from dm_control import suite

    domain, _, task = env_id.partition("/")
    if (domain, task) not in suite.ALL_TASKS:
        raise ValueError(f"env.id={env_id!r} is not a dm_control suite task 'domain/task'; allowed values: "
                         f"{['/'.join(t) for t in suite.ALL_TASKS]}")
    return env_name, env_id


def _single_env(env_name: str, env_id: str, env_kwargs: dict, device):
    from torchrl.envs import DMControlEnv, GymEnv

    if env_name == "gym":
        return GymEnv(env_id, device=device, **env_kwargs)
    domain, _, task = env_id.partition("/")
    return DMControlEnv(domain, task, device=device, **env_kwargs)


def base_env(
    env_name: str = "freefloating",
    env_id: str | None = None,
    num_envs: int | None = None,
    seed: int | None = None,
    env_kwargs: dict | None = None,
    device="cpu",
) -> tuple:
    """The robot's side of the link: ``(env, transforms)``, the env and the transforms
    that adapt it to the delay stack.

    FreeFloating: :class:`FreeFloatingEnv` (``env_kwargs`` its keyword arguments), no
    transforms. ``gym``: torchrl's ``GymEnv(env_id, **env_kwargs)`` (``env_kwargs`` go to
    ``gym.make``; the env keeps its TimeLimit); ``dm_control``: ``DMControlEnv(domain,
    task, **env_kwargs)`` (``env_kwargs`` are the task's, e.g. ``time_limit``). Batched over
    ``num_envs`` with a ``SerialEnv`` (one process: the envs step in turn). Their
    transforms: ``DoubleToFloat`` (MuJoCo's float64 observations, and dm_control's
    float64 actions, as float32) and, where the env observes several keys (dm_control's
    ``position``, ``velocity``, ...), ``CatTensors`` into one ``"observation"``, which the
    delay stack delays and writes as the privileged ``"belief"``."""
    check_env(env_name, env_id)
    env_kwargs = dict(env_kwargs or {})
    if env_name == "freefloating":
        return FreeFloatingEnv(num_envs=num_envs, seed=seed, device=device, **env_kwargs), []
    from torchrl.envs import CatTensors, DoubleToFloat, SerialEnv

    make = partial(_single_env, env_name, env_id, env_kwargs, device)
    env = make() if num_envs is None else SerialEnv(num_envs, make, device=device)
    keys = list(env.observation_spec.keys(True, True))
    ts = [DoubleToFloat()]
    if keys != ["observation"]:
        ts.append(CatTensors(in_keys=keys, out_key="observation"))
    return env, ts


def env_action_spec(env_name: str = "freefloating", env_id: str | None = None, env_kwargs: dict | None = None):
    """The one-env action spec the networks of an env act in (after :func:`base_env`'s
    transforms: float32 on a dm_control task)."""
    env, adapt = base_env(env_name, env_id, env_kwargs=env_kwargs)
    try:
        return TransformedEnv(env, Compose(*adapt)).action_spec_unbatched.clone() if adapt else env.action_spec
    finally:
        env.close()


def env_max_steps(env_name: str = "freefloating", env_id: str | None = None, env_kwargs: dict | None = None) -> int:
    """The longest episode of the env, where it truncates: FreeFloating's
    ``max_episode_steps`` (250), a Gymnasium id's TimeLimit (``max_episode_steps`` of
    ``env_kwargs`` or of its registration: 1000 for HalfCheetah-v5), a dm_control task's
    step limit (its time limit over its control step: 1000 for cartpole/swingup)."""
    check_env(env_name, env_id)
    env_kwargs = dict(env_kwargs or {})
    if env_name == "freefloating":
        import inspect

        return int(env_kwargs.get("max_episode_steps",
                                  inspect.signature(FreeFloatingEnv.__init__).parameters["max_episode_steps"].default))
    if env_name == "gym":
        import gymnasium as gym

        n = env_kwargs.get("max_episode_steps")
        if n is None:
            n = gym.make(env_id, **env_kwargs).spec.max_episode_steps if ":" in env_id else gym.spec(env_id).max_episode_steps
        if n is None:
            raise ValueError(f"env.id={env_id!r} has no TimeLimit: pass env.kwargs.max_episode_steps=N")
        return int(n)
    env = _single_env(env_name, env_id, env_kwargs, "cpu")
    try:
        limit = dm_control_step_limit(env)
    finally:
        env.close()
    if not (limit < float("inf")):
        raise ValueError(f"env.id={env_id!r} has no time limit: pass env.kwargs.time_limit (seconds)")
    return int(limit)


def make_env(
    algorithm: str,
    delay: DelayConfig,
    num_envs: int | None = None,
    seed: int | None = None,
    env_kwargs: dict | None = None,
    transforms_before: tuple = (),
    transforms_after: tuple = (),
    device="cpu",
    env_name: str = "freefloating",
    env_id: str | None = None,
) -> TransformedEnv:
    """FreeFloatingEnv (or the Gymnasium / dm_control task ``env_id`` of ``env_name``,
    see :func:`base_env`) under ``delay`` with the transforms ``algorithm`` needs.

    ``transforms_before`` act between the robot and the link (e.g. joint faults,
    observation noise), ``transforms_after`` on the agent's side.
    """
    if algorithm in FORECAST_ALGORITHMS and env_name != "freefloating":
        raise ValueError(f"algorithm={algorithm!r} forecasts with a model of the FreeFloating robot; env_name={env_name!r} "
                         "has none (use algorithm='bsac' there, or env_name='freefloating')")
    base, adapt = base_env(env_name, env_id, num_envs=num_envs, seed=seed, env_kwargs=env_kwargs, device=device)
    ts = [*adapt, *transforms_before, *delay_transforms(algorithm, delay, env_kwargs), *transforms_after]
    env = TransformedEnv(base, Compose(*ts))
    if seed is not None:
        env.set_seed(seed)
    return env
