"""The shipped policies by name: the actor, and the exact env and delay stack it was trained with.

The policy files are ``results/<name>_policy.pt`` of a source checkout; the wheel ships
them, with their model cards, as the data package ``torchrl_teleop._results``. Each has a
model card ``results/model_cards/<name>.md`` with what it was trained on, the command
that trained it and its held-out results.

Example:
    >>> from torchrl_teleop.policies import pretrained
    >>> pretrained.list_policies()
    ['bsac_d6', 'bsac_d6_obstacle_avoidance', 'bsac_d6_obstacles', 'mapping_d6', 'sac_d6', 'sacas_d6']
    >>> policy = pretrained.load("bsac_d6")
    >>> env = policy.make_env(seed=0)           # FreeFloatingEnv + ObservationDelay(3), ActionDelay(3), AugmentState(6)
    >>> import torch
    >>> with torch.no_grad():
    ...     td = env.rollout(250, policy.actor)  # deterministic: the squashed mean
    >>> bool(td["next", "success"][-1])
    True
    >>> policy.evaluate(episodes=10, seed=0)["success_rate"]
    1.0
    >>> pretrained.check_env(policy, env)        # passes: the delay stack is the policy's
    >>> from torchrl_teleop.env_factory import DelayConfig, make_env
    >>> pretrained.check_env(policy, make_env("bsac", DelayConfig(delay=4)))
    Traceback (most recent call last):
    ...
    ValueError: the env's delay stack does not match policy 'bsac_d6': ...
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import InteractionType

from torchrl_teleop._data import data_dir
from torchrl_teleop.algorithms import POLICY_KEY
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.policies import load_policy

__all__ = ["PretrainedPolicy", "card", "check_env", "delay_stack", "list_policies", "load", "results_dir"]

#: Where the shipped files are, when not in ``results/`` beside the package.
RESULTS_ENV_VAR = "TORCHRL_TELEOP_RESULTS"
_SUFFIX = "_policy.pt"


def results_dir(root: str | os.PathLike | None = None) -> Path:
    """The folder that holds the shipped ``*_policy.pt`` files.

    ``root`` if given, else ``$TORCHRL_TELEOP_RESULTS``, else the package data
    ``torchrl_teleop._results`` (the wheel's copy; ``results/`` of a checkout, which
    pyproject.toml maps onto it, see :mod:`torchrl_teleop._data`). Raises FileNotFoundError (saying where it looked)
    when the folder has no policy file.
    """
    if root is not None:
        where, how = Path(root), "root="
    elif os.environ.get(RESULTS_ENV_VAR):
        where, how = Path(os.environ[RESULTS_ENV_VAR]), f"${RESULTS_ENV_VAR}"
    else:
        where = data_dir("torchrl_teleop._results", "results", f"*{_SUFFIX}")
        where, how = (where or Path(__file__).resolve().parents[1] / "_results"), "the package data torchrl_teleop._results"
    if not where.is_dir() or not any(where.glob(f"*{_SUFFIX}")):
        raise FileNotFoundError(
            f"no shipped policies (*{_SUFFIX}) in {where} (from {how}). They live in results/ of a source "
            f"checkout of torchrl-teleop and in its wheel (torchrl_teleop/_results): reinstall the package, "
            f"or point {RESULTS_ENV_VAR} (or root=) at a folder holding them."
        )
    return where


def list_policies(root=None) -> list[str]:
    """The names of the shipped policies, sorted (``results/<name>_policy.pt``)."""
    return sorted(p.name[: -len(_SUFFIX)] for p in results_dir(root).glob(f"*{_SUFFIX}"))


def _path(name: str, root=None) -> Path:
    names = list_policies(root)
    if name not in names:
        raise ValueError(f"name={name!r} is not a shipped policy; allowed values: {names}")
    return results_dir(root) / f"{name}{_SUFFIX}"


def card(name: str, root=None) -> str:
    """The model card of policy ``name`` (markdown): training, budget, seed, held-out results, limits."""
    _path(name, root)
    path = results_dir(root) / "model_cards" / f"{name}.md"
    if not path.exists():
        raise FileNotFoundError(f"policy {name!r} has no model card at {path}")
    return path.read_text()


# ---------------------------------------------------------------- delay stacks
def _expected_stack(algorithm: str, delay: DelayConfig) -> dict:
    """What :func:`delay_stack` reads on the env an ``algorithm`` policy was trained with."""
    if algorithm == "sac":
        return {"links": False}
    stack = {"links": True, "obs_delay": delay.obs_delay, "obs_jitter": delay.obs_jitter,
             "action_delay": delay.action_delay, "action_jitter": delay.action_jitter, "initial": delay.initial,
             "augmented": POLICY_KEY[algorithm] == "augmented"}
    if stack["augmented"]:
        stack["history"] = delay.effective_history
    return stack


def delay_stack(env) -> dict:
    """The delay stack of ``env``, read from its transforms' constructor arguments.

    ``env``: a TorchRL env (TransformedEnv, nested or not), a
    :class:`~torchrl_teleop.envs.wrappers.DelayWrapper` or another Gymnasium env. Returns
    ``{"links": False}`` without delay transforms, else the delays, jitters (largest
    extra delay), the initial commands, whether the augmented state is built and its
    history ``K``.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig, make_env
        >>> delay_stack(make_env("mapping", DelayConfig(delay=4, obs_jitter=1)))
        {'links': True, 'obs_delay': 2, 'obs_jitter': 1, 'action_delay': 2, 'action_jitter': 0, 'initial': 'zeros', 'augmented': False}
    """
    from torchrl.envs import TransformedEnv

    from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

    inner = getattr(env, "torchrl_env", None)  # a DelayWrapper, possibly under other wrappers
    if inner is None and hasattr(env, "get_wrapper_attr"):
        try:
            inner = env.get_wrapper_attr("torchrl_env")
        except AttributeError:
            inner = None
    env = inner if inner is not None else env
    transforms = []
    while isinstance(env, TransformedEnv):
        transforms = [*env.transform, *transforms]  # the innermost env's transforms come first
        env = env.base_env
    od = [t for t in transforms if isinstance(t, ObservationDelay)]
    ad = [t for t in transforms if isinstance(t, ActionDelay)]
    aug = [t for t in transforms if isinstance(t, AugmentState)]
    if not (od or ad or aug):
        return {"links": False}
    stack = {"links": True,
             "obs_delay": od[-1].delay if od else 0, "obs_jitter": od[-1].jitter.high if od else 0,
             "action_delay": ad[-1].delay if ad else 0, "action_jitter": ad[-1].jitter.high if ad else 0,
             "initial": ad[-1].initial if ad else "zeros", "augmented": bool(aug)}
    if aug:
        stack["history"] = aug[-1].history
    return stack


def check_env(policy, env) -> None:
    """Refuse an env that is not the one ``policy`` was trained for.

    Raises ValueError naming both delay stacks (and what differs) when the env's
    ObservationDelay / ActionDelay / AugmentState do not match the policy's training
    link, or when the policy's input has another size in the env. Faults and noise
    transforms, obstacles and physical parameters are allowed: they are the scenarios a
    policy is evaluated under.

    Args:
        policy: a :class:`PretrainedPolicy` or a shipped name.
        env: a TorchRL env or a Gymnasium env (see :func:`delay_stack`).
    """
    if isinstance(policy, str):
        policy = load(policy)
    want = policy.expected_stack
    got = delay_stack(env)
    if got != want:
        diff = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
        raise ValueError(
            f"the env's delay stack does not match policy {policy.name!r}: env {got}, policy {want} "
            f"(trained with {policy.delay.describe() if want['links'] else 'no delay'}); differing: {diff}. "
            f"Build the env with {policy.name!r}'s make_env() or make_gym_env()."
        )
    dim = _input_dim(env, policy.in_key)
    if dim is not None and dim != policy.in_dim:
        raise ValueError(f"policy {policy.name!r} reads {policy.in_key!r} of size {policy.in_dim}, the env gives "
                         f"size {dim} (another mode or observation?)")


def _input_dim(env, key) -> int | None:
    import gymnasium as gym

    if isinstance(env, gym.Env):
        shape = env.observation_space.shape
        return int(shape[-1]) if shape else None
    spec = env.observation_spec
    return int(spec[key].shape[-1]) if key in spec.keys(True, True) else None


# ---------------------------------------------------------------- the policy
@dataclass
class PretrainedPolicy:
    """A shipped policy: its actor (a torchrl ``ProbabilisticActor``) and what it was trained on.

    ``actor`` reads ``in_key`` (``"augmented"`` for BSAC and SACAS, ``"observation"`` for
    Mapping and delay-free SAC) and writes ``"action"``; it acts deterministically (the
    squashed mean) unless an exploration type says otherwise.
    """

    name: str
    path: Path
    actor: torch.nn.Module
    algorithm: str
    delay: DelayConfig
    env_kwargs: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def in_key(self) -> str:
        return POLICY_KEY[self.algorithm]

    @property
    def in_dim(self) -> int:
        return int(self.meta["in_dim"])

    @property
    def expected_stack(self) -> dict:
        """The delay stack it was trained with, as :func:`delay_stack` reads it."""
        return _expected_stack(self.algorithm, self.delay)

    def card(self) -> str:
        return card(self.name, self.path.parent)

    def make_env(self, num_envs: int | None = None, seed: int | None = None, transforms_before=(),
                 transforms_after=(), **env_overrides):
        """The TorchRL env it was trained with: FreeFloatingEnv (its training options,
        ``env_overrides`` on top, e.g. ``obstacles=True``) under its delay stack;
        ``transforms_before`` act on the robot side (faults), ``transforms_after`` on the
        agent side (see :func:`torchrl_teleop.env_factory.make_env`)."""
        return make_env(self.algorithm, self.delay, num_envs=num_envs, seed=seed,
                        env_kwargs={**self.env_kwargs, **env_overrides},
                        transforms_before=transforms_before, transforms_after=transforms_after)

    def make_gym_env(self, **env_overrides):
        """The same env for Gymnasium: ``FreeFloating-v0`` behind a
        :class:`~torchrl_teleop.envs.wrappers.DelayWrapper` with its delay stack (no wrapper
        for delay-free SAC); :meth:`act` maps its observations to actions."""
        import gymnasium as gym

        from torchrl_teleop.envs.wrappers import DelayWrapper

        env = gym.make("torchrl_teleop.envs:FreeFloating-v0", **{**self.env_kwargs, **env_overrides})
        if self.algorithm == "sac":
            return env
        d = self.delay
        return DelayWrapper(env, delay=d.delay, obs_delay=d.obs_delay, obs_jitter=d.obs_jitter,
                            action_jitter=d.action_jitter, initial=d.initial, history=d.history, age_scale=d.age_scale,
                            augment=self.in_key == "augmented")

    def evaluate(self, episodes: int = 100, seed: int = 0, transforms_before=(), transforms_after=(),
                 **env_overrides) -> dict:
        """Success rate, steps and return over ``episodes`` deterministic episodes in its
        training env (see :func:`torchrl_teleop.evaluation.evaluate`)."""
        from torchrl_teleop.evaluation import evaluate

        return evaluate(self.actor, self.delay, self.algorithm, episodes=episodes, seed=seed,
                        env_kwargs={**self.env_kwargs, **env_overrides},
                        transforms_before=transforms_before, transforms_after=transforms_after)

    @torch.no_grad()
    def act(self, observation: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions for NumPy observations of :meth:`make_gym_env` (one, or a batch)."""
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        if obs.shape[-1] != self.in_dim:
            raise ValueError(f"observation of size {obs.shape[-1]}: policy {self.name!r} reads {self.in_key!r} "
                             f"of size {self.in_dim}")
        mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            td = self.actor(TensorDict({self.in_key: obs}, batch_size=obs.shape[:-1]))
        return td["action"].numpy()

    def __repr__(self) -> str:
        link = self.delay.describe() if self.algorithm != "sac" else "no delay"
        return f"PretrainedPolicy({self.name!r}, {self.algorithm}, {link}, env_kwargs={self.env_kwargs})"


def load(name: str, root=None) -> PretrainedPolicy:
    """Load shipped policy ``name`` (see :func:`list_policies`), in eval mode."""
    path = _path(name, root)
    actor, meta = load_policy(path)
    actor.eval()
    # Deployment default: the squashed mean (a collector's RANDOM exploration type still samples).
    actor.module[-1].default_interaction_type = InteractionType.DETERMINISTIC
    return PretrainedPolicy(name=name, path=path, actor=actor, algorithm=meta["algorithm"],
                            delay=DelayConfig(**meta["delay"]), env_kwargs=dict(meta.get("env_kwargs") or {}),
                            meta=meta)


def _meta_summary(policy: PretrainedPolicy) -> dict:
    """The facts of the policy file that its model card states (checked by the tests)."""
    return {"file": f"results/{policy.path.name}", "algorithm": policy.algorithm, "env_steps": policy.meta.get("frames"),
            "seed": policy.meta.get("seed"), "delay": policy.meta["delay"] if policy.algorithm != "sac" else None,
            "env_kwargs": policy.env_kwargs}
