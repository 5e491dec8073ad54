"""The in-process twin of a live run: the same initial states, the same link, one process.

:func:`in_process_evaluate` evaluates a controller (the names of
:func:`~torchrl_teleop.link.agent.make_controller`) on ``episodes`` robots of
one batch seeded with ``seed``, under the transforms that simulate the link
(:func:`~torchrl_teleop.link.model.in_process_transforms`), with
``torch.manual_seed(seed)`` before the first reset, exactly as
``evaluation.evaluate`` does; for a link that ``DelayConfig`` describes, its
result is ``evaluation.evaluate``'s (``tests/link/test_link_agent.py`` checks it).

The robot's command watchdog (:attr:`~torchrl_teleop.link.model.LinkConfig.watchdog`)
is modelled too: the uplink's ActionDelay applies zero torque while the
command it holds is older than ``link.command_limit`` steps, as the live robot
does, and the result counts those steps per episode (``"watchdog_steps"``).

A policy whose window ``K`` is shorter than the link needs (the shipped c-6
policy, ``K = 6``, under r-6, which needs 9) is refused by AugmentState. It can
still be run, as the live agent runs it: the augmented state is then built by
:class:`~torchrl_teleop.link.agent.AugmentedStateBuilder` from the held
observation and age of the downlink transform, with the policy's own ``K``
and the uplink's lag, so ages beyond the window are clipped (the age feature
reads 1), as under packet loss. The result says which way was used
(``"augmented_by"``).

Example:
    >>> from torchrl_teleop.link import LinkConfig
    >>> from torchrl_teleop.link.inprocess import in_process_evaluate
    >>> res = in_process_evaluate("zero", LinkConfig.named("c-4"), episodes=2, seed=0, max_steps=5)
    >>> res["episodes"], res["steps_mean"]
    (2, 5.0)
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, TransformedEnv

from .agent import AugmentedStateBuilder, make_controller
from .model import LinkConfig, in_process_transforms

__all__ = ["HeldStatePolicy", "in_process_env", "in_process_evaluate"]


class HeldStatePolicy(TensorDictModuleBase):
    """A policy that reads the augmented state, fed by an
    :class:`AugmentedStateBuilder` from ``"observation"`` and
    ``"observation_age"`` (what the downlink transform writes): the live
    agent's construction of ``x_t``, for a batch of robots in one process.
    Its first call starts the episode of every robot (one episode per robot,
    as ``evaluation.run_episodes`` runs them)."""

    def __init__(self, module, history: int, uplink_lag: int, age_scale: str, batch_size, in_key="augmented"):
        super().__init__()
        self.module = module
        self.in_key = in_key
        self.builder = AugmentedStateBuilder(history, uplink_lag, age_scale, batch_size=batch_size)
        self.in_keys = ["observation", "observation_age"]
        self.out_keys = ["action", in_key]
        self._last = None

    @torch.no_grad()
    def forward(self, td):
        obs, age = td["observation"], td["observation_age"]
        x = self.builder.reset(obs, age) if self._last is None else self.builder.step(self._last, obs, age)
        td.set(self.in_key, x)
        td = self.module(td)
        self._last = td["action"].clone()
        return td


def in_process_env(link: LinkConfig, episodes: int, seed: int, history: int | None, age_scale: str = "link",
                   env_kwargs: dict | None = None, augment: bool = True):
    """FreeFloatingEnv of ``episodes`` robots under the link's transforms (and
    ``AugmentState(history)`` if ``augment``), seeded as ``make_env`` seeds it."""
    from torchrl_teleop.envs import FreeFloatingEnv
    from torchrl_teleop.transforms import AugmentState

    ts = list(in_process_transforms(link))
    if augment:
        ts.append(AugmentState(history=history, age_scale=age_scale))
    env = TransformedEnv(FreeFloatingEnv(num_envs=episodes, seed=seed, **(env_kwargs or {})), Compose(*ts))
    env.set_seed(seed)
    return env


def in_process_evaluate(policy: str, link: LinkConfig, episodes: int = 20, seed: int = 0, max_steps: int = 250,
                        env_kwargs: dict | None = None) -> dict:
    """``evaluation.evaluate``'s summary of ``policy`` over ``link`` in one process
    (see the module docstring), plus ``"augmented_by"`` and per-episode results."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_teleop.evaluation import run_episodes, summarize

    ctrl = make_controller(policy, link)
    required = link.delay_config().required_history
    uplink_lag = link.uplink.step_range(link.T_m)[1]
    wrap = ctrl.in_key == "augmented" and ctrl.history < required
    env = in_process_env(link, episodes, seed, ctrl.history, ctrl.age_scale, env_kwargs,
                         augment=ctrl.in_key == "augmented" and not wrap)
    module = ctrl.module
    if wrap:
        module = HeldStatePolicy(ctrl.module, ctrl.history, uplink_lag, ctrl.age_scale, env.batch_size)
    dogs = [t for t in env.transform if getattr(t, "fired_log", False) is None]
    for t in dogs:
        t.fired_log = []
    try:
        torch.manual_seed(seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            res = run_episodes(module, env, max_steps=max_steps)
    finally:
        env.close()
    fired = torch.stack(dogs[0].fired_log) if dogs and dogs[0].fired_log else torch.zeros((0, episodes), dtype=torch.bool)
    # Robots that finished keep stepping with the batch: count each robot's own steps only.
    within = torch.arange(fired.shape[0]).unsqueeze(1) < res["steps"].unsqueeze(0)
    dog_steps = (fired & within).sum(0).tolist() if fired.numel() else [0] * episodes
    out = summarize(res, seed)
    out["augmented_by"] = ("AugmentedStateBuilder (the policy's window is shorter than the link's)" if wrap else
                           "AugmentState" if ctrl.in_key == "augmented" else "none (observation policy)")
    out["per_episode"] = [{"episode": i, "success": bool(s), "steps": int(n), "watchdog_steps": int(w),
                           "watchdog": int(w) > 0}
                          for i, (s, n, w) in enumerate(zip(res["success"], res["steps"], dog_steps))]
    out["watchdog"] = {"command_limit_steps": link.command_limit, "steps": int(sum(dog_steps)),
                       "episodes": [i for i, w in enumerate(dog_steps) if w > 0]}
    out["policy"] = policy
    out["history"] = ctrl.history
    return out
