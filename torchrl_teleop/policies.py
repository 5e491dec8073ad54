"""Policy files: a small self-describing file per policy (weights, algorithm, the link it
was trained under, the network), loaded safely, and the check that a policy's command
history covers a link.

Example:
    >>> from dataclasses import asdict
    >>> from torchrl_teleop.policies import check_policy_covers
    >>> from torchrl_teleop.env_factory import DelayConfig
    >>> check_policy_covers({"algorithm": "bsac", "delay": asdict(DelayConfig(8))}, DelayConfig(4)).history
    8
"""

from __future__ import annotations

from dataclasses import asdict, replace

import torch

from torchrl_teleop.env_factory import POLICY_KEY, DelayConfig, check_algorithm
from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.files import atomic_torch_save

def policy_history(meta: dict) -> int | None:
    """The history K of the policy described by ``meta`` (a policy file's
    metadata, see :func:`save_policy`): the ``history`` of its training delay,
    else the K that delay required; None for policies that read the
    observation only (Mapping, delay-free SAC), which any delay can feed."""
    algorithm = check_algorithm(meta["algorithm"])
    if POLICY_KEY[algorithm] != "augmented":
        return None
    return DelayConfig(**meta["delay"]).effective_history


def check_policy_covers(meta: dict, delay: DelayConfig) -> DelayConfig:
    """The delay configuration to evaluate the policy of ``meta`` under ``delay``.

    An augmented-state policy reads a window of K past commands; it can serve
    every link whose ``d_o + xi_o + d_a + xi_a`` is at most K, with its own K
    (the returned configuration is ``delay`` with ``history=K``). A link it
    cannot represent raises a ValueError naming the policy's history, the
    required one and how to get a policy that covers it, before any env is
    built. Observation policies (Mapping, SAC) are returned ``delay`` as is.

    Example:
        >>> from dataclasses import asdict
        >>> from torchrl_teleop.experiment import DelayConfig, check_policy_covers
        >>> meta = {"algorithm": "bsac", "delay": asdict(DelayConfig(6, obs_jitter=2, history=10))}
        >>> check_policy_covers(meta, DelayConfig(delay=8)).history
        10
        >>> check_policy_covers({"algorithm": "bsac", "delay": asdict(DelayConfig(6))}, DelayConfig(delay=8))
        Traceback (most recent call last):
        ...
        ValueError: the policy's history is K=6 commands (trained under constant delay 6 ...), but constant delay 8 (...) needs K >= d_o + xi_o + d_a + xi_a = 8. ...
    """
    k = policy_history(meta)
    if k is None:
        return delay
    trained = DelayConfig(**meta["delay"])
    return _covering(k, delay, f"trained under {trained.describe()}", trained.age_scale)


def _covering(k: int, delay: DelayConfig, origin: str, age_scale: str = "link") -> DelayConfig:
    if delay.history is not None and delay.history != k:
        raise ValueError(
            f"the policy's history is K={k} commands, but the delay configuration asks for history={delay.history}; "
            "leave history=None to evaluate with the policy's own K"
        )
    if delay.required_history > k:
        need = delay.required_history
        raise ValueError(
            f"the policy's history is K={k} commands ({origin}), but "
            f"{delay.describe()} needs K >= d_o + xi_o + d_a + xi_a = {need}. Evaluate it under a link with "
            f"d_o + xi_o + d_a + xi_a <= {k}, or train a policy that covers this one with a longer history: "
            f"DelayConfig(..., history={need}) (recipe: delay.history={need})."
        )
    return replace(delay, history=k, age_scale=age_scale)


def _policy_in_dim(policy) -> int | None:
    """The input width of the policy's first linear layer, if it has one."""
    for m in policy.modules():
        n = getattr(m, "in_features", None)
        if isinstance(n, int) and n > 0:
            return n
    return None


def save_policy(path, actor, *, algorithm: str, delay: DelayConfig, hidden, in_dim: int, extra: dict | None = None) -> None:
    """A small self-describing policy file: the actor's weights, the algorithm, the
    delay configuration it was trained under and how to rebuild the network."""
    meta = {"algorithm": algorithm, "delay": asdict(delay), "hidden": list(hidden), "in_dim": in_dim, **(extra or {})}
    atomic_torch_save({"format": "torchrl-teleop-policy/1", "meta": meta, "state_dict": actor.state_dict()}, path)


def load_policy(path, action_spec=None):
    """Returns ``(actor, meta)`` from a file written by :func:`save_policy`."""
    from torchrl_teleop.modules import make_actor

    try:
        # weights_only: a policy file is data; a crafted pickle cannot run code here.
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:
        raise ValueError(f"{path} is not a readable torchrl-teleop policy file ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(blob, dict) or blob.get("format") != "torchrl-teleop-policy/1":
        raise ValueError(f"{path} is not a torchrl-teleop policy file (format torchrl-teleop-policy/1)")
    meta = blob.get("meta")
    if not isinstance(meta, dict) or not {"algorithm", "in_dim", "hidden", "delay"} <= set(meta) or meta["algorithm"] not in POLICY_KEY:
        raise ValueError(f"{path}: the policy's metadata is incomplete (needs algorithm, in_dim, hidden, delay)")
    if action_spec is None:
        action_spec = FreeFloatingEnv().action_spec
    actor = make_actor(POLICY_KEY[meta["algorithm"]], meta["in_dim"], action_spec, hidden=tuple(meta["hidden"]))
    try:
        actor.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: the weights do not fit the network its metadata describes ({str(e)[:200]})") from None
    return actor, meta
