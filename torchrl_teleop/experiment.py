"""What every recipe shares: the delay configuration, the env factory of each
algorithm, policy files, atomic writes and batched deterministic evaluation.

The recipes (``recipes/*.py``) wire these together; nothing here imports a recipe.

Example:
    >>> from torchrl_teleop.experiment import DelayConfig, make_env, evaluate
    >>> from torchrl_teleop.modules import make_actor
    >>> env = make_env("bsac", DelayConfig(delay=6), num_envs=4, seed=0)
    >>> actor = make_actor("augmented", env.observation_spec["augmented"].shape[-1], env.action_spec, hidden=(32, 32))
    >>> result = evaluate(actor, DelayConfig(delay=6), "bsac", episodes=4, seed=0, max_steps=20)
    >>> sorted(result)[:4]
    ['collision_rate', 'episodes', 'return_mean', 'seed']
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_teleop.envs import FreeFloatingEnv

#: The algorithms of the comparison, trained by the same loss with other keys.
ALGORITHMS = ("bsac", "sacas", "mapping", "sac")
#: The key each algorithm's policy reads at deployment.
POLICY_KEY = {"bsac": "augmented", "sacas": "augmented", "mapping": "observation", "sac": "observation"}
INITIAL_COMMANDS = ("zeros", "random")


def check_algorithm(algorithm: str) -> str:
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm={algorithm!r} is not supported; allowed values: {list(ALGORITHMS)}")
    return algorithm


@dataclass
class DelayConfig:
    """A teleoperation link: round-trip delay ``delay`` = d_o + d_a, split as
    ``obs_delay`` (d_o, default delay // 2 ... the paper's even split, the extra step on
    the uplink when d is odd), plus random extra delays uniform in 0..``obs_jitter`` on
    the downlink and 0..``action_jitter`` on the uplink, and the initial command
    (``"zeros"`` or ``"random"``)."""

    delay: int = 6
    obs_delay: int | None = None
    obs_jitter: int = 0
    action_jitter: int = 0
    initial: str = "zeros"
    history: int | None = None  # K of AugmentState; None: the link's largest lag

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
        if self.initial not in INITIAL_COMMANDS:
            raise ValueError(f"initial={self.initial!r} is not supported; allowed values: {list(INITIAL_COMMANDS)}")

    @property
    def action_delay(self) -> int:
        return self.delay - self.obs_delay

    @property
    def required_history(self) -> int:
        """The history K an augmented state needs on this link: the largest
        age plus the uplink lag, d_o + xi_o + d_a + xi_a."""
        return self.delay + self.obs_jitter + self.action_jitter

    @property
    def effective_history(self) -> int:
        """The K that AugmentState uses: ``history``, else :attr:`required_history`."""
        return self.required_history if self.history is None else self.history

    def describe(self) -> str:
        kind = "random" if (self.obs_jitter or self.action_jitter) else "constant"
        return f"{kind} delay {self.delay} (d_o={self.obs_delay}, d_a={self.action_delay}, xi_o={self.obs_jitter}, xi_a={self.action_jitter})"


def delay_transforms(algorithm: str, delay: DelayConfig) -> list:
    """The delay transforms of ``algorithm``: none for delay-free SAC, the two channels
    for Mapping, the two channels and the augmented state for BSAC and SACAS."""
    from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

    check_algorithm(algorithm)
    if algorithm == "sac":
        return []
    ts = [
        ObservationDelay(delay.obs_delay, jitter=delay.obs_jitter),
        ActionDelay(delay.action_delay, jitter=delay.action_jitter, initial=delay.initial),
    ]
    if POLICY_KEY[algorithm] == "augmented":
        ts.append(AugmentState(history=delay.history))
    return ts


def make_env(
    algorithm: str,
    delay: DelayConfig,
    num_envs: int | None = None,
    seed: int | None = None,
    env_kwargs: dict | None = None,
    transforms_before: tuple = (),
    transforms_after: tuple = (),
    device="cpu",
) -> TransformedEnv:
    """FreeFloatingEnv under ``delay`` with the transforms ``algorithm`` needs.

    ``transforms_before`` act between the robot and the link (e.g. joint faults,
    observation noise), ``transforms_after`` on the agent's side.
    """
    base = FreeFloatingEnv(num_envs=num_envs, seed=seed, device=device, **(env_kwargs or {}))
    ts = [*transforms_before, *delay_transforms(algorithm, delay), *transforms_after]
    env = TransformedEnv(base, Compose(*ts))
    if seed is not None:
        env.set_seed(seed)
    return env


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
    return _covering(k, delay, f"trained under {DelayConfig(**meta['delay']).describe()}")


def _covering(k: int, delay: DelayConfig, origin: str) -> DelayConfig:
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
    return replace(delay, history=k)


def _policy_in_dim(policy) -> int | None:
    """The input width of the policy's first linear layer, if it has one."""
    for m in policy.modules():
        n = getattr(m, "in_features", None)
        if isinstance(n, int) and n > 0:
            return n
    return None


# ---------------------------------------------------------------- files
def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp creates 0600; the result follows the umask like open() does
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_torch_save(obj, path) -> None:
    import io

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_json(obj, path) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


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


# ---------------------------------------------------------------- evaluation
@torch.no_grad()
def run_episodes(policy, env, max_steps: int = 250, deterministic: bool = True) -> dict:
    """Run one episode in every env of the batch; per env: success, steps, return.

    An episode ends at its first ``done``; robots that finished keep stepping (their
    later steps are ignored) so that the batch stays in lock-step.
    """
    n = max(1, env.batch_size.numel())
    td = env.reset()
    finished = torch.zeros(n, dtype=torch.bool)
    success = torch.zeros(n, dtype=torch.bool)
    collided = torch.zeros(n, dtype=torch.bool)
    steps = torch.full((n,), max_steps, dtype=torch.long)
    returns = torch.zeros(n)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for t in range(max_steps):
            td = policy(td)
            td = env.step(td)
            nxt = td["next"]
            active = ~finished
            returns += nxt["reward"].reshape(n) * active
            if "collision" in nxt.keys():
                collided |= nxt["collision"].reshape(n) & active
            done = nxt["done"].reshape(n)
            new = done & active
            if "success" in nxt.keys():
                success |= nxt["success"].reshape(n) & new
            steps[new] = t + 1
            finished |= done
            if finished.all():
                break
            td = step_mdp(td)
    return {"success": success, "steps": steps, "returns": returns, "collision": collided}


def summarize(res: dict, seed=None) -> dict:
    steps = res["steps"].double()
    n = steps.numel()
    sr = res["success"].double().mean().item()
    return {
        "episodes": n,
        "seed": seed,
        "success_rate": sr,
        "success_rate_stderr": math.sqrt(max(sr * (1 - sr), 0.0) / max(n, 1)),
        "steps_mean": steps.mean().item(),
        "steps_std": steps.std(unbiased=False).item() if n > 1 else 0.0,
        "return_mean": res["returns"].double().mean().item(),
        "collision_rate": res["collision"].double().mean().item(),
    }


def evaluate(
    policy,
    delay: DelayConfig,
    algorithm: str,
    episodes: int = 100,
    seed: int = 0,
    env_kwargs: dict | None = None,
    transforms_before: tuple = (),
    transforms_after: tuple = (),
    max_steps: int = 250,
    deterministic: bool = True,
    meta: dict | None = None,
) -> dict:
    """Success rate and steps (mean, std) of ``policy`` over ``episodes`` seeded
    episodes, simulated as one batch of robots.

    ``meta`` (a policy file's metadata, from :func:`load_policy`) checks at
    once that the policy's history covers ``delay`` and evaluates with it
    (:func:`check_policy_covers`). Without it, an augmented-state policy's
    history is read from its input width: a policy trained with a longer
    history than ``delay`` needs is evaluated with its own, and one that is
    too short raises the same ValueError.
    """
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    if meta is not None:
        delay = check_policy_covers(meta, delay)

    def build(delay):
        return make_env(algorithm, delay, num_envs=episodes, seed=seed, env_kwargs=env_kwargs,
                        transforms_before=transforms_before, transforms_after=transforms_after)

    env = build(delay)
    if meta is None and POLICY_KEY[check_algorithm(algorithm)] == "augmented" and delay.history is None:
        covering = _history_from_width(policy, delay, env)
        if covering is not delay:
            env.close()
            env = build(covering)
    try:
        torch.manual_seed(seed)
        res = run_episodes(policy, env, max_steps=max_steps, deterministic=deterministic)
    finally:
        env.close()
    return summarize(res, seed)


def _history_from_width(policy, delay: DelayConfig, env) -> DelayConfig:
    """``delay`` with the history that the policy's input width encodes
    (``delay`` itself when ``env``'s augmented state already fits)."""
    width = _policy_in_dim(policy)
    spec = env.observation_spec
    n_x = spec["augmented"].shape[-1]
    if width is None or width == n_x:
        return delay
    n_obs = spec["observation"].shape[-1]
    n_act = env.action_spec.shape[-1]
    k, rest = divmod(width - n_obs - 1, n_act)
    if rest or k < 1:
        env.close()
        raise ValueError(
            f"the policy reads {width} inputs, which is no augmented state of this env "
            f"({n_obs} observed + K x {n_act} commands + 1 age); is it a policy of another algorithm or env?"
        )
    try:
        return _covering(k, delay, f"read from its input width {width}")
    except ValueError:
        env.close()
        raise
