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
from torchrl.data import Composite

from torchrl_teleop.algorithms import POLICY_KEY, RESIDUAL_ALGORITHMS, check_algorithm
from torchrl_teleop.env_factory import ENV_NAMES, DelayConfig, check_env, env_action_spec
from torchrl_teleop.files import atomic_torch_save
from torchrl_teleop.transforms.augment_state import augmented_width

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
        >>> from torchrl_teleop.env_factory import DelayConfig
        >>> from torchrl_teleop.policies import check_policy_covers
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
    return covering_delay(k, delay, f"trained under {trained.describe()}", trained.age_scale)


def covering_delay(k: int, delay: DelayConfig, origin: str, age_scale: str = "link") -> DelayConfig:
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


def policy_in_dim(policy) -> int | None:
    """The input width of the policy's first linear layer, if it has one."""
    for m in policy.modules():
        n = getattr(m, "in_features", None)
        if isinstance(n, int) and n > 0:
            return n
    return None


def save_policy(path, actor, *, algorithm: str, delay: DelayConfig, hidden, in_dim: int, extra: dict | None = None,
                env: dict | None = None) -> None:
    """A small self-describing policy file: the actor's weights, the algorithm, the
    delay configuration it was trained under and how to rebuild the network; ``env``
    (``{"name", "id", "kwargs"}``, see :func:`policy_env`) the env it acts in, which
    :func:`load_policy` reads its action spec from (none: FreeFloating)."""
    meta = {"algorithm": algorithm, "delay": asdict(delay), "hidden": list(hidden), "in_dim": in_dim, **(extra or {})}
    if env is not None:
        meta["env"] = {"name": env["name"], "id": env.get("id"), "kwargs": dict(env.get("kwargs") or {})}
    atomic_torch_save({"format": "torchrl-teleop-policy/1", "meta": meta, "state_dict": actor.state_dict()}, path)


#: The largest delay, jitter or history (control steps) a policy file may declare: the
#: link's queues and the augmented state grow with them, and a file must not be able to
#: ask for gigabytes (the paper's links are at most 64 steps; an episode is 250).
MAX_LINK_STEPS = 10_000


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_tensors(tree, path, what: str) -> None:
    """Every leaf of ``tree`` (nested dicts) is a dense tensor with data (not on the
    ``meta`` device, which holds none); else a ValueError naming ``path``."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            if not isinstance(k, str):
                raise ValueError(f"{path}: {what} has a key {k!r} that is not a string")
            check_tensors(v, path, f"{what}[{k!r}]")
        return
    if not isinstance(tree, torch.Tensor):
        raise ValueError(f"{path}: {what} is a {type(tree).__name__}, not a tensor")
    if tree.device.type == "meta":
        raise ValueError(f"{path}: {what} is a tensor on the 'meta' device, which holds no values; save the "
                         "tensors from the CPU or a GPU")
    if tree.layout != torch.strided:
        raise ValueError(f"{path}: {what} is a {tree.layout} tensor; only dense (strided) tensors are read")


def check_weights_present(state_dict: dict, path) -> None:
    """Every tensor of a policy's ``state_dict`` holds its own values: it spans
    no more elements than its storage has (an expanded, stride-0 tensor of a
    few bytes can declare gigabytes), all of them together no more bytes than
    their storages (tensors sharing one storage), and every floating-point
    value is finite. Else a ValueError naming ``path`` and the tensor."""
    storages, declared = {}, 0
    for k, v in state_dict.items():
        st = v.untyped_storage()
        nbytes = v.numel() * v.element_size()
        if v.numel() and (v.storage_offset() * v.element_size() + nbytes > st.nbytes()
                          or any(stride == 0 and size > 1 for size, stride in zip(v.shape, v.stride()))
                          or not v.is_contiguous()):
            raise ValueError(f"{path}: the tensor {k!r} of shape {tuple(v.shape)} (strides {tuple(v.stride())}) "
                             f"does not hold its own values ({st.nbytes()} bytes stored for {nbytes}); a policy "
                             "file's weights must be dense, contiguous tensors (save them with save_policy)")
        storages[st.data_ptr()] = st.nbytes()
        declared += nbytes
        if v.is_floating_point() and v.numel() and not bool(torch.isfinite(v).all()):
            bad = int((~torch.isfinite(v)).sum())
            raise ValueError(f"{path}: the tensor {k!r} holds {bad} non-finite value(s) (NaN or infinite); "
                             "a policy must have finite weights and buffers")
    if declared > sum(storages.values()):
        raise ValueError(f"{path}: the weights declare {declared} bytes but the file stores {sum(storages.values())} "
                         "(tensors share storage); a policy file's weights must each hold their own values")


def check_policy_meta(meta, state_dict, path, act_dim: int) -> None:
    """Checks a policy file's metadata and weights before any network is built: the
    types and ranges of every field, and that the weights are exactly the network the
    metadata describes (so the network built is no larger than the file's own weights).
    Raises one ValueError naming ``path`` and what is wrong."""
    need = ("algorithm", "in_dim", "hidden", "delay")
    if not isinstance(meta, dict) or not set(need) <= set(meta):
        raise ValueError(f"{path}: the policy's metadata is incomplete (needs {', '.join(need)})")
    alg = meta["algorithm"]
    if not isinstance(alg, str) or alg not in POLICY_KEY:
        raise ValueError(f"{path}: the policy's algorithm {alg!r} is not supported; allowed values: {sorted(POLICY_KEY)}")
    in_dim, hidden = meta["in_dim"], meta["hidden"]
    if not (_is_int(in_dim) and in_dim >= 1):
        raise ValueError(f"{path}: the policy's in_dim={in_dim!r} must be an integer >= 1")
    if not (isinstance(hidden, (list, tuple)) and hidden and all(_is_int(h) and h >= 1 for h in hidden)):
        raise ValueError(f"{path}: the policy's hidden={hidden!r} must be a non-empty list of integers >= 1 (layer widths)")
    delay = meta["delay"]
    fields = set(DelayConfig.__dataclass_fields__)
    if delay is not None:
        if not isinstance(delay, dict) or not set(delay) <= fields:
            raise ValueError(f"{path}: the policy's delay={delay!r} must be null or a mapping with keys among {sorted(fields)}")
        for k in ("delay", "obs_delay", "obs_jitter", "action_jitter", "history"):
            v = delay.get(k)
            if v is not None and not (_is_int(v) and 0 <= v <= MAX_LINK_STEPS):
                raise ValueError(f"{path}: the policy's delay.{k}={v!r} must be an integer in [0, {MAX_LINK_STEPS}] "
                                 "(control steps)")
        try:
            cfg = DelayConfig(**delay)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: the policy's delay is not a valid link ({e})") from None
        if cfg.effective_history > MAX_LINK_STEPS:
            raise ValueError(f"{path}: the policy's history K={cfg.effective_history} exceeds {MAX_LINK_STEPS} commands")
        if POLICY_KEY[alg] == "augmented" and in_dim - augmented_width(0, cfg.effective_history, act_dim) < 1:
            raise ValueError(f"{path}: the policy reads {in_dim} values, too few for an augmented state with history "
                             f"K={cfg.effective_history} ({act_dim} values per command, one age feature and the "
                             "observation): its metadata does not fit its weights")
    elif POLICY_KEY[alg] == "augmented":
        raise ValueError(f"{path}: a {alg} policy must record its delay (got null)")
    if not isinstance(state_dict, dict) or not state_dict:
        raise ValueError(f"{path}: the policy's state_dict is missing or empty")
    check_tensors(state_dict, path, "state_dict")
    check_weights_present(state_dict, path)
    weights = [tuple(v.shape) for k, v in state_dict.items() if k.endswith("weight") and v.ndim == 2]
    dims = [in_dim, *hidden, 2 * act_dim]
    expected = [(b, a) for a, b in zip(dims[:-1], dims[1:])]
    if weights != expected:
        raise ValueError(f"{path}: the weights do not fit the network its metadata describes (layer shapes "
                         f"{weights[:6]}, metadata in_dim={in_dim}, hidden={list(hidden)} with {act_dim} actions "
                         f"expects {expected[:6]})")


#: The values a policy file's env kwargs may hold (plain data: numbers, strings, lists).
_PLAIN = (bool, int, float, str, type(None))


def _plain(v, depth=0) -> bool:
    if isinstance(v, _PLAIN):
        return not isinstance(v, str) or len(v) <= 1000
    if isinstance(v, (list, tuple)) and depth < 2:
        return len(v) <= 1000 and all(_plain(x, depth + 1) for x in v)
    return False


def policy_env(meta, path="<policy>") -> dict:
    """The env a policy file's metadata records, ``{"name", "id", "kwargs"}``: its
    ``"env"`` entry, checked, or FreeFloating with the file's ``env_kwargs`` for files
    that record none (written before the Gymnasium and dm_control envs). A Gymnasium id
    must be registered already: a file never makes ``gym.make`` import a module
    (``module:Id``); import the module that registers it first."""
    env = meta.get("env") if isinstance(meta, dict) else None
    if env is None:
        kwargs = meta.get("env_kwargs") if isinstance(meta, dict) else None
        return {"name": "freefloating", "id": None, "kwargs": dict(kwargs) if isinstance(kwargs, dict) else {}}
    if not isinstance(env, dict) or set(env) - {"name", "id", "kwargs"} or "name" not in env:
        raise ValueError(f"{path}: the policy's env={env!r} must be a mapping with name, id and kwargs")
    name, env_id, kwargs = env["name"], env.get("id"), env.get("kwargs") or {}
    if name not in ENV_NAMES:
        raise ValueError(f"{path}: the policy's env name {name!r} is not supported; allowed values: {list(ENV_NAMES)}")
    if env_id is not None and not (isinstance(env_id, str) and len(env_id) <= 200):
        raise ValueError(f"{path}: the policy's env id {env_id!r} must be null or a string")
    if not (isinstance(kwargs, dict) and len(kwargs) <= 100 and all(isinstance(k, str) and _plain(v) for k, v in kwargs.items())):
        raise ValueError(f"{path}: the policy's env kwargs must be a mapping of names to plain values (numbers, strings, "
                         f"lists), got {kwargs!r}"[:400])
    if name == "gym" and isinstance(env_id, str) and ":" in env_id:
        import gymnasium as gym

        if env_id.split(":", 1)[1] not in gym.registry:
            raise ValueError(f"{path}: the policy's Gymnasium id {env_id!r} names a module to import; a policy file "
                             "never imports code: import that module (it registers the id) before loading the policy")
    try:
        check_env(name, env_id)
    except ValueError as e:
        raise ValueError(f"{path}: the policy's env: {e}") from None
    return {"name": name, "id": env_id, "kwargs": dict(kwargs)}


def load_policy(path, action_spec=None):
    """Returns ``(actor, meta)`` from a file written by :func:`save_policy`.

    The action spec (None: the one of the env the file records, :func:`policy_env`;
    FreeFloating's for a file that records none) bounds the actor's actions.

    Everything read from the file is checked before anything is built (see
    :func:`check_policy_meta`): a crafted file gets one ValueError naming it, never a
    network larger than its own weights or a link longer than :data:`MAX_LINK_STEPS`."""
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
    if action_spec is None:
        env = policy_env(meta, path)
        action_spec = env_action_spec(env["name"], env["id"], env["kwargs"] if env["name"] != "freefloating" else None)
    leaf = action_spec["action"] if isinstance(action_spec, Composite) and "action" in action_spec.keys() else action_spec
    act_dim = int(leaf.shape[-1]) if len(leaf.shape) else 0
    check_policy_meta(meta, blob.get("state_dict"), path, act_dim)
    actor = make_actor(POLICY_KEY[meta["algorithm"]], meta["in_dim"], action_spec, hidden=tuple(meta["hidden"]),
                       residual=meta["algorithm"] in RESIDUAL_ALGORITHMS)
    try:
        actor.load_state_dict(blob["state_dict"])
    except ValueError as e:  # a constructor's check, re-run on the loaded state (ResidualBox's radius)
        raise ValueError(f"{path}: {str(e)[:300]}") from None
    except Exception as e:
        raise ValueError(f"{path}: the weights do not fit the network its metadata describes ({str(e)[:200]})") from None
    return actor, meta
