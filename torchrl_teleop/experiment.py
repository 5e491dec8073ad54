"""What every recipe shares, in one import: the env factory (:mod:`torchrl_teleop.env_factory`),
policy files (:mod:`torchrl_teleop.policies`), atomic writes (:mod:`torchrl_teleop.files`)
and batched deterministic evaluation (:mod:`torchrl_teleop.evaluation`). Each name lives in
one of those modules; this one only gathers them.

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

from torchrl_teleop.env_factory import (  # noqa: F401
    ALGORITHMS,
    INITIAL_COMMANDS,
    POLICY_KEY,
    DelayConfig,
    check_algorithm,
    delay_transforms,
    make_env,
)
from torchrl_teleop.evaluation import evaluate, run_episodes, summarize  # noqa: F401
from torchrl_teleop.files import atomic_torch_save, atomic_write_bytes, atomic_write_json, figure_png, labelled_file  # noqa: F401
from torchrl_teleop.policies import check_policy_covers, load_policy, policy_history, save_policy  # noqa: F401

__all__ = [
    "ALGORITHMS", "INITIAL_COMMANDS", "POLICY_KEY", "DelayConfig", "atomic_torch_save", "atomic_write_bytes", "figure_png", "labelled_file",
    "atomic_write_json", "check_algorithm", "check_policy_covers", "delay_transforms", "evaluate", "load_policy",
    "make_env", "policy_history", "run_episodes", "save_policy", "summarize",
]
