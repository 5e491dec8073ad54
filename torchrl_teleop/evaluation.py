"""Batched deterministic evaluation: one episode per robot of a batch, seeded, with the
success rate (where the env defines success: FreeFloating), steps, return and collision
rate, on FreeFloating or on a Gymnasium / dm_control task (``env_name``, ``env_id``).

Example:
    >>> from torchrl_teleop.evaluation import evaluate
    >>> from torchrl_teleop.env_factory import DelayConfig
    >>> from torchrl_teleop.modules import make_actor
    >>> from torchrl_teleop.envs import FreeFloatingEnv
    >>> actor = make_actor("augmented", 56, FreeFloatingEnv().action_spec, hidden=(32, 32))
    >>> sorted(evaluate(actor, DelayConfig(delay=6), "bsac", episodes=4, seed=0, max_steps=20))[:4]
    ['collision_rate', 'episodes', 'return_mean', 'seed']
"""

from __future__ import annotations

import math
import time

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_teleop.algorithms import POLICY_KEY, check_algorithm
from torchrl_teleop.env_factory import DelayConfig, env_max_steps, make_env
from torchrl_teleop.policies import covering_delay, policy_in_dim, check_policy_covers
from torchrl_teleop.transforms.augment_state import augmented_width

@torch.no_grad()
def run_episodes(policy, env, max_steps: int = 250, deterministic: bool = True) -> dict:
    """Run one episode in every env of the batch; per env: success, steps, return.

    An episode ends at its first ``done``; robots that finished keep stepping (their
    later steps are ignored) so that the batch stays in lock-step. ``"defines_success"``
    says whether the env wrote a ``"success"`` flag (FreeFloating does; a Gymnasium or
    dm_control task does not, and its ``"success"`` stays all False).
    """
    n = max(1, env.batch_size.numel())
    td = env.reset()
    finished = torch.zeros(n, dtype=torch.bool)
    success = torch.zeros(n, dtype=torch.bool)
    collided = torch.zeros(n, dtype=torch.bool)
    steps = torch.full((n,), max_steps, dtype=torch.long)
    returns = torch.zeros(n)
    defines_success = defines_collision = False
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for t in range(max_steps):
            td = policy(td)
            td = env.step(td)
            nxt = td["next"]
            active = ~finished
            returns += nxt["reward"].reshape(n) * active
            if "collision" in nxt.keys():
                defines_collision = True
                collided |= nxt["collision"].reshape(n) & active
            done = nxt["done"].reshape(n)
            new = done & active
            if "success" in nxt.keys():
                defines_success = True
                success |= nxt["success"].reshape(n) & new
            steps[new] = t + 1
            finished |= done
            if finished.all():
                break
            td = step_mdp(td)
    return {"success": success, "steps": steps, "returns": returns, "collision": collided,
            "defines_success": defines_success, "defines_collision": defines_collision}


def summarize(res: dict, seed=None) -> dict:
    """The summary of :func:`run_episodes`; ``success_rate`` (and its stderr) is None where
    the env defines no success (``res["defines_success"]`` False), and ``collision_rate`` is
    left out where it defines no contact flag (``res["defines_collision"]`` False)."""
    steps = res["steps"].double()
    n = steps.numel()
    sr = res["success"].double().mean().item() if res.get("defines_success", True) else None
    return {
        "episodes": n,
        "seed": seed,
        "success_rate": sr,
        "success_rate_stderr": None if sr is None else math.sqrt(max(sr * (1 - sr), 0.0) / max(n, 1)),
        "steps_mean": steps.mean().item(),
        "steps_std": steps.std(unbiased=False).item() if n > 1 else 0.0,
        "return_mean": res["returns"].double().mean().item(),
        # a task without a contact flag (a Gymnasium or dm_control task) has no collision rate, not 0.0
        **({"collision_rate": res["collision"].double().mean().item()} if res.get("defines_collision", True) else {}),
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
    max_steps: int | None = None,
    deterministic: bool = True,
    meta: dict | None = None,
    env_name: str = "freefloating",
    env_id: str | None = None,
) -> dict:
    """Success rate, steps (mean, std) and mean return of ``policy`` over ``episodes``
    seeded episodes, simulated as one batch of robots.

    The env is FreeFloating (``env_kwargs`` its arguments) or the Gymnasium /
    dm_control task ``env_id`` of ``env_name`` (:func:`~torchrl_teleop.env_factory.make_env`).
    ``max_steps`` (None: the env's own episode length, :func:`env_max_steps`: 250 on
    FreeFloating, 1000 on HalfCheetah-v5) caps each episode; ``success_rate`` is None
    where the env defines no success.

    ``meta`` (a policy file's metadata, from :func:`load_policy`) checks at
    once that the policy's history covers ``delay`` and evaluates with it
    (:func:`check_policy_covers`). Without it, an augmented-state policy's
    history is read from its input width: a policy trained with a longer
    history than ``delay`` needs is evaluated with its own, and one that is
    too short raises the same ValueError.
    """
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    if max_steps is None:
        max_steps = env_max_steps(env_name, env_id, env_kwargs)
    if meta is not None:
        delay = check_policy_covers(meta, delay)

    def build(delay):
        return make_env(algorithm, delay, num_envs=episodes, seed=seed, env_kwargs=env_kwargs,
                        transforms_before=transforms_before, transforms_after=transforms_after,
                        env_name=env_name, env_id=env_id)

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
    width = policy_in_dim(policy)
    spec = env.observation_spec
    n_x = spec["augmented"].shape[-1]
    if width is None or width == n_x:
        return delay
    n_obs = spec["observation"].shape[-1]
    n_act = env.action_spec.shape[-1]
    k, rest = divmod(width - augmented_width(n_obs, 0, n_act), n_act)
    if rest or k < 1:
        env.close()
        raise ValueError(
            f"the policy reads {width} inputs, which is no augmented state of this env "
            f"({n_obs} observed + K x {n_act} commands + 1 age); is it a policy of another algorithm or env?"
        )
    try:
        return covering_delay(k, delay, f"read from its input width {width}", delay.age_scale)
    except ValueError:
        env.close()
        raise


class Timed(TensorDictModuleBase):
    """Wraps a policy and accumulates its wall time and the decisions it took (one per
    robot of a batch), for the cost of a decision beside an evaluation's numbers.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig
        >>> from torchrl_teleop.modules.controllers import classical_controller
        >>> timed = Timed(classical_controller("jacobian", DelayConfig(delay=6), {}))
        >>> _ = evaluate(timed, DelayConfig(delay=6), "bsac", episodes=2, seed=0, max_steps=5)
        >>> timed.decisions, timed.us_per_decision() > 0
        (10, True)
    """

    def __init__(self, policy):
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.seconds, self.decisions = 0.0, 0

    def forward(self, td):
        t0 = time.perf_counter()
        out = self.policy(td)
        self.seconds += time.perf_counter() - t0
        self.decisions += max(1, td.batch_size.numel())
        return out

    def us_per_decision(self) -> float:
        """Microseconds per decision so far."""
        return 1e6 * self.seconds / max(1, self.decisions)


def mean_over_seeds(rows: list[dict], by: tuple = ("scenario", "case", "contender")) -> dict:
    """The rows of evaluations (one per policy seed, as ``recipes/evaluate_long_delay.py``
    writes them: ``success_rate``, ``steps_mean``, ``policy_seed``, ``episodes``, ``seed``)
    grouped by ``by``, each group's mean over its policy seeds: ``{key: {"success", "steps",
    "min", "max", "per_seed": [(policy_seed, success, steps), ...], "episodes", "seed"}}``.

    Only evaluations of one protocol are averaged: a group whose rows differ in the number
    of episodes or in the evaluation seed, or that holds one policy seed twice, is a
    ValueError naming its rows (a 5-episode check is not a seed of a 100-episode result).

    Example:
        >>> r = lambda s, sr, n=100: {"scenario": "c-64", "case": "nominal", "contender": "bsac", "policy_seed": s,
        ...                           "success_rate": sr, "steps_mean": 100.0, "episodes": n, "seed": 7}
        >>> mean_over_seeds([r(0, 1.0), r(1, 0.9)])[("c-64", "nominal", "bsac")]["success"]
        0.95
        >>> mean_over_seeds([r(0, 1.0), r(1, 0.2, n=5)])
        Traceback (most recent call last):
        ...
        ValueError: c-64 nominal bsac: rows of different evaluations cannot be averaged as policy seeds: policy seed 0: 100 episodes, seed 7; policy seed 1: 5 episodes, seed 7
    """
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in by), []).append(r)
    out = {}
    for key, rs in groups.items():
        rs = sorted(rs, key=lambda r: str(r["policy_seed"]))
        protocols = {(int(r["episodes"]), int(r["seed"])) for r in rs}
        seeds = [str(r["policy_seed"]) for r in rs]
        if len(protocols) > 1 or len(set(seeds)) < len(seeds):
            what = "; ".join(f"policy seed {r['policy_seed'] if r['policy_seed'] != '' else '-'}: {r['episodes']} episodes, "
                             f"seed {r['seed']}" for r in rs)
            why = ("rows of different evaluations cannot be averaged as policy seeds" if len(protocols) > 1
                   else "one policy seed evaluated twice")
            raise ValueError(f"{' '.join(map(str, key))}: {why}: {what}")
        s = [float(r["success_rate"]) for r in rs]
        (episodes, seed), = protocols
        out[key] = {"success": sum(s) / len(s), "steps": sum(float(r["steps_mean"]) for r in rs) / len(rs),
                    "min": min(s), "max": max(s), "episodes": episodes, "seed": seed,
                    "per_seed": [(r["policy_seed"], float(r["success_rate"]), float(r["steps_mean"])) for r in rs]}
    return out
