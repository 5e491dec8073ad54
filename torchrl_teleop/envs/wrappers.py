"""The delay model for Gymnasium users: a wrapper that runs the TorchRL delay transforms.

:class:`DelayWrapper` puts a Gymnasium env behind a teleoperation link. It does not
re-implement the link: the env goes into torchrl's ``GymWrapper``, the transforms of
:mod:`torchrl_teleop.transforms` (:class:`~torchrl_teleop.transforms.ObservationDelay`,
:class:`~torchrl_teleop.transforms.ActionDelay`,
:class:`~torchrl_teleop.transforms.AugmentState`, or any stack you pass) act on it in a
``TransformedEnv``, and the wrapper hands the result back as a ``gymnasium.Env``. What an
SB3 or CleanRL agent sees is therefore step for step what a TorchRL agent sees
(``tests/envs/test_gym_wrappers.py`` checks it on the same seeds).

For vector envs, wrap each sub-env: ``gym.make_vec(..., wrappers=[DelayWrapper])`` or
``gym.vector.SyncVectorEnv([lambda: DelayWrapper(gym.make(...)), ...])``; each sub-env
has its own link, seeded by ``reset(seed=...)`` like the env itself.
"""

from __future__ import annotations

import contextlib
import numbers
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch

import torchrl_teleop.envs  # noqa: F401  (registers FreeFloating-v0)

__all__ = ["DelayWrapper", "INFO_KEYS"]

#: What ``info`` carries besides the wrapped env's own info, from the TorchRL keys of
#: docs/keys.md: info name -> tensordict key.
INFO_KEYS = {
    "belief": "belief",  # the true current state s_t (privileged: for critics, not for the actor)
    "held_observation": "observation",  # o_t, the newest telemetry received (held)
    "observation_age": "observation_age",  # z_t, steps since o_t was measured
    "observation_received": "observation_received",  # a new packet arrived at this step
    "applied_action": "applied_action",  # u_t, the command the robot applied at this step
    "applied_lag": "applied_lag",  # t - j: u_t was issued j steps ago
    "applied_valid": "applied_valid",  # u_t came from the policy (not an initial command)
    "downlink_packets_lost": ("downlink", "packets_lost"),
    "downlink_packets_late": ("downlink", "packets_late"),
    "uplink_packets_lost": ("uplink", "packets_lost"),
    "uplink_packets_late": ("uplink", "packets_late"),
}


def _torch_seed(seed: int) -> int:
    """The torch generator seed of a Gymnasium seed: the seed itself where torch takes it
    (``-2**63 <= seed < 2**64``), else 64 bits drawn from it by NumPy's SeedSequence (which
    takes integers of any size, as Gymnasium's own seeding does)."""
    if -(2**63) <= seed < 2**64:
        return seed
    return int(np.random.SeedSequence(abs(seed)).generate_state(1, np.uint64)[0])


class _InfoTap(gym.Wrapper):
    """Keeps the wrapped env's last ``info`` (torchrl's GymWrapper drops it by default)."""

    last_info: dict = {}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.last_info = info
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last_info = info
        return obs, reward, terminated, truncated, info


def _as_info_value(t: torch.Tensor):
    t = t.detach().cpu()
    if t.numel() == 1 and t.dtype in (torch.bool, torch.int64, torch.int32):
        return t.reshape(()).item()
    return t.numpy().copy()


class DelayWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A Gymnasium env seen through a delayed teleoperation link.

    The downlink delays the env's observation by ``d_o`` (+ jitter uniform in
    ``0..obs_jitter``, packets lost with ``obs_loss_prob``; the agent holds the newest
    state received), the uplink delays the agent's command by ``d_a = delay - d_o``
    (+ ``action_jitter``, ``action_loss_prob``; the robot applies the newest command
    received, the ``initial`` commands before the first one arrives). The observation
    is the augmented state ``x_t = (o_t, a_{t-K}..a_{t-1}, age feature)`` of
    :class:`~torchrl_teleop.transforms.AugmentState` (``augment=True``), or the held
    observation ``o_t`` (``augment=False``). ``info`` adds, per step, the belief (the
    true current state), the held observation, its age, the applied command, its lag
    and the packet counters (see :data:`INFO_KEYS`) to the env's own info.

    Args:
        env: a Gymnasium env with a Box observation (e.g. ``gym.make("FreeFloating-v0")``).
        delay (int): the round trip ``d = d_o + d_a`` in control steps (6).
        obs_delay (int, optional): ``d_o``; defaults to ``delay // 2``.
        obs_jitter, action_jitter (int): the largest random extra delay on each link (0).
        initial (str): the commands applied before the first one arrives, ``"zeros"``
            or ``"random"`` (uniform in the action box, drawn at every reset).
        history (int, optional): ``K``; defaults to ``d_o + xi_o + d_a + xi_a``.
        age_scale (str): the age feature over ``A + 1`` (``"link"``) or ``K + 1``
            (``"history"``), see :class:`~torchrl_teleop.transforms.AugmentState`.
        obs_loss_prob, action_loss_prob (float): packet loss probability per link.
        augment (bool): observe the augmented state (True) or the held observation.
        transforms (sequence of torchrl Transforms, optional): the whole stack instead of
            the one the arguments above describe, e.g. with fault transforms; the
            observation is then ``"augmented"`` when an AugmentState is in it, else
            ``"observation"``. Pass either ``transforms`` or the link arguments. The
            wrapper uses copies of them (``Transform.clone()``).

    Randomness: the link's draws (jitter, loss, random initial commands) come from a
    torch generator of the wrapper's own, seeded by ``reset(seed=s)`` as
    ``torch.manual_seed(s)`` would seed them, so the global torch RNG is left alone and
    each sub-env of a vector env has its own stream.

    Examples:
        >>> import gymnasium as gym
        >>> from torchrl_teleop.envs.wrappers import DelayWrapper
        >>> env = DelayWrapper(gym.make("torchrl_teleop.envs:FreeFloating-v0"), delay=6)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape  # 37 held + 6 x 3 past commands + age feature
        (56,)
        >>> info["belief"].shape, info["observation_age"]
        ((37,), 1)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> info["applied_lag"], info["applied_valid"]  # the robot applies c_{-3}
        (3, False)
        >>> vec = gym.make_vec("torchrl_teleop.envs:FreeFloating-v0", num_envs=2, wrappers=[DelayWrapper])
        >>> vec.reset(seed=0)[0].shape
        (2, 56)
    """

    def __init__(
        self,
        env: gym.Env,
        delay: int = 6,
        *,
        obs_delay: int | None = None,
        obs_jitter: int = 0,
        action_jitter: int = 0,
        initial: str = "zeros",
        history: int | None = None,
        age_scale: str = "link",
        obs_loss_prob: float = 0.0,
        action_loss_prob: float = 0.0,
        augment: bool = True,
        transforms: Sequence | None = None,
    ):
        from torchrl.envs import Compose, GymWrapper, TransformedEnv

        from torchrl_teleop.env_factory import DelayConfig
        from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

        link_args = dict(delay=delay, obs_delay=obs_delay, obs_jitter=obs_jitter, action_jitter=action_jitter,
                         initial=initial, history=history, age_scale=age_scale, obs_loss_prob=obs_loss_prob,
                         action_loss_prob=action_loss_prob, augment=augment)
        # Recorded in env.spec, so that gym.make(env.spec) (and check_env) rebuild the wrapper.
        gym.utils.RecordConstructorArgs.__init__(self, **link_args, transforms=transforms)
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.observation_space, gym.spaces.Box):
            raise TypeError(f"DelayWrapper needs a Box observation space, got {env.observation_space!r}")
        if not isinstance(env.action_space, gym.spaces.Box) or len(env.action_space.shape) != 1:
            raise TypeError(
                f"DelayWrapper needs a continuous Box action space of shape (A,), got {env.action_space!r}: the "
                "uplink delays and holds real-valued commands and AugmentState stacks them. For a Discrete space, "
                "wrap the env to take a Box first (e.g. one score per action, argmax inside the wrapper), or use a "
                "continuous-control task")
        if not isinstance(augment, bool):
            raise ValueError(f"augment={augment!r} must be True or False")
        if transforms is not None:
            defaults = dict(delay=6, obs_delay=None, obs_jitter=0, action_jitter=0, initial="zeros", history=None, age_scale="link",
                            obs_loss_prob=0.0, action_loss_prob=0.0, augment=True)
            given = sorted(k for k, v in link_args.items() if v != defaults[k])
            if given:
                raise ValueError(f"pass either transforms= or the link arguments, not both (got transforms and {given})")
            # Copies: a transform holds the state of one env, and the spec may rebuild the wrapper.
            transforms = [t.clone() for t in transforms]
            self.delay_config = None
        else:
            cfg = DelayConfig(delay=delay, obs_delay=obs_delay, obs_jitter=obs_jitter, action_jitter=action_jitter,
                              initial=initial, history=history, age_scale=age_scale)
            self.delay_config = cfg
            transforms = [
                ObservationDelay(cfg.obs_delay, jitter=cfg.obs_jitter, loss_prob=obs_loss_prob),
                ActionDelay(cfg.action_delay, jitter=cfg.action_jitter, initial=cfg.initial, loss_prob=action_loss_prob),
            ]
            if augment:
                transforms.append(AugmentState(history=cfg.history, age_scale=cfg.age_scale))
        self._tap = _InfoTap(env)
        #: The TorchRL side: torchrl's GymWrapper around ``env`` and the delay stack.
        self.torchrl_env = TransformedEnv(GymWrapper(self._tap), Compose(*transforms))
        self._obs_key = "augmented" if any(isinstance(t, AugmentState) for t in transforms) else "observation"
        spec = self.torchrl_env.observation_spec[self._obs_key]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, tuple(spec.shape), dtype=np.float32)
        self._action_key = self.torchrl_env.action_key
        self._action_shape = tuple(self.torchrl_env.action_spec.shape)
        self._info_keys = {name: key for name, key in INFO_KEYS.items()
                           if key in self.torchrl_env.observation_spec.keys(True, True)}
        gen = torch.Generator()
        gen.seed()  # unseeded until reset(seed=...), as Gymnasium envs are
        self._rng_state = gen.get_state()
        self._td = None

    # ------------------------------------------------------------------ randomness
    @contextlib.contextmanager
    def _own_rng(self):
        """Run the transforms on this wrapper's torch generator state."""
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._rng_state)
            try:
                yield
            finally:
                self._rng_state = torch.get_rng_state()

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        kwargs = {}
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
                raise ValueError(f"seed={seed!r} must be None or an integer (got {type(seed).__name__})")
            seed = int(seed)
            gen = torch.Generator()
            gen.manual_seed(_torch_seed(seed))
            self._rng_state = gen.get_state()
            kwargs["seed"] = seed
        if options is not None:
            kwargs["options"] = options
        with self._own_rng():
            td = self.torchrl_env.reset(**kwargs)
        self._td = td
        return self._observation(td), self._info(td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("DelayWrapper.step() before reset(): call reset() first")
        from torchrl.envs.utils import step_mdp

        td = self._td
        td.set(self._action_key, torch.as_tensor(np.asarray(action, dtype=np.float32)).reshape(self._action_shape))
        with self._own_rng():
            td = self.torchrl_env.step(td)
        nxt = td.get("next")
        out = (
            self._observation(nxt),
            float(nxt.get("reward").item()),
            bool(nxt.get("terminated").item()),
            bool(nxt.get("truncated").item()),
            self._info(nxt),
        )
        self._td = step_mdp(td)
        return out

    def close(self):
        if not self.torchrl_env.is_closed:
            self.torchrl_env.close()  # closes the wrapped env too

    # ------------------------------------------------------------------ helpers
    def _observation(self, td) -> np.ndarray:
        return td.get(self._obs_key).detach().cpu().numpy().astype(np.float32, copy=True)

    def _info(self, td) -> dict:
        info = dict(self._tap.last_info)
        for name, key in self._info_keys.items():
            info[name] = _as_info_value(td.get(key))
        return info

    def __repr__(self) -> str:
        stack = ", ".join(repr(t) for t in self.torchrl_env.transform)
        return f"<DelayWrapper[{stack}]{self.env}>"
