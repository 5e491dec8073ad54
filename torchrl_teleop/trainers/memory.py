"""Memory estimates, checked before anything is allocated or written: the networks, the
replay buffer and the delay stack's buffers against the machine's memory.

Example:
    >>> from torchrl_teleop.env_factory import DelayConfig
    >>> from torchrl_teleop.trainers.memory import link_bytes
    >>> link_bytes(DelayConfig(delay=6), obs_dim=37, act_dim=3, batch=4) < 2**20
    True
    >>> link_bytes(DelayConfig(delay=100_000), obs_dim=1, act_dim=1, batch=4) > 64 * 2**30
    True
"""

from __future__ import annotations

import math
import os

__all__ = ["buffer_bytes", "check_memory", "link_bytes", "machine_memory", "network_bytes"]


def machine_memory() -> int | None:
    """The machine's physical memory in bytes (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(what: str, need: int) -> None:
    """Refuses, before allocating, what needs more memory than the machine has: a
    ValueError naming ``what`` (the config keys that set the size)."""
    total = machine_memory()
    if total is not None and need > total:
        raise ValueError(f"{what} needs about {need / 2**30:.1f} GiB, more than the {total / 2**30:.1f} GiB of "
                         "memory of this machine; choose smaller values")


def network_bytes(hidden: int, in_dim: int, critic_in: int, act_dim: int) -> int:
    """About the bytes of the actor, the twin critics and their targets, with gradients
    and Adam's two moments (float32)."""
    def mlp(i, o):
        return i * hidden + hidden + hidden * hidden + hidden + hidden * o + o

    return 4 * 4 * (mlp(in_dim, 2 * act_dim) + 4 * mlp(critic_in, 1))


def link_bytes(delay, obs_dim: int, act_dim: int, batch: int) -> int:
    """About the bytes of the delay stack's buffers for ``batch`` envs on the link ``delay``
    (a :class:`~torchrl_teleop.env_factory.DelayConfig`), float32: AugmentState's ring of
    ``d_a + xi_a + 2`` augmented states of width ``obs + K * act + 1`` (quadratic in the
    delay) and its ``2 K`` command history, and the two channels' rings of
    ``delay + jitter + 1`` slots."""
    K = delay.effective_history
    max_age, max_lag = delay.obs_delay + delay.obs_jitter, delay.action_delay + delay.action_jitter
    width = obs_dim + K * act_dim + 1
    per_env = (max_lag + 2) * width + 2 * K * act_dim + (max_age + 1) * (obs_dim + 3) + (max_lag + 1) * (act_dim + 3)
    return 4 * batch * per_env


def buffer_bytes(size: int, specs: dict) -> int:
    """The bytes of ``size`` replay-buffer rows of ``specs`` (``{key: (shape, dtype)}``)."""
    return size * sum(math.prod(shape) * dtype.itemsize for shape, dtype in specs.values())
