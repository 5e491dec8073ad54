"""The trainer's checkpoint: one owner of its format, its writing and its checks.

A checkpoint (``checkpoint.pt`` of a run folder, :data:`CHECKPOINT_FORMAT`) is a plain dict
of tensors and numbers, so that it loads with ``weights_only=True`` (a crafted file cannot run
code): the loss's and the optimizer's state, the counters, the replay buffer's filled rows
(slot for slot, with the write cursor), torch's RNG state, and the hooks' own states (the
Polyak actor's ``actor_polyak``). It is written atomically (a kill leaves the old one).

Example:
    >>> import tempfile, pathlib, torch
    >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
    >>> from torchrl_teleop.trainers.checkpoint import load_checkpoint, save_checkpoint
    >>> net = torch.nn.Linear(2, 1)
    >>> opt = torch.optim.Adam(net.parameters())
    >>> rb = ReplayBuffer(storage=LazyTensorStorage(10))
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "checkpoint.pt"
    >>> save_checkpoint(path, loss=net, optimizer=opt, rb=rb, frames=0, updates=0, elapsed=0.0)
    >>> load_checkpoint(path)["frames"]
    0
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_teleop.policies import check_tensors
from torchrl_teleop.trainers.memory import buffer_bytes, check_memory

__all__ = ["CHECKPOINT_FORMAT", "apply_checkpoint", "export_reference_policy", "is_checkpoint", "load_checkpoint", "row_specs", "save_checkpoint"]

#: The ``format`` field of every checkpoint this trainer writes and reads.
CHECKPOINT_FORMAT = "torchrl-teleop-checkpoint/2"


def save_checkpoint(path, *, loss, optimizer, rb, frames: int, updates: int, elapsed: float, extra: dict | None = None) -> None:
    """Writes the checkpoint atomically: ``loss`` and ``optimizer`` states, the counters,
    the filled rows of ``rb`` with its write cursor, torch's RNG state and ``extra`` (the
    hooks' states, e.g. ``{"actor_polyak": ...}``)."""
    from torchrl_teleop.files import atomic_torch_save

    # Only the filled rows, copied: a slice of the storage is a view, and saving a view
    # would write the whole preallocated buffer (buffer.size rows).
    # The rows are kept slot for slot with the write cursor (the oldest row once the
    # buffer has wrapped), so that a resume evicts the oldest rows first.
    buf = rb.storage[: len(rb)].cpu().clone().to_dict() if len(rb) else None
    atomic_torch_save({"format": CHECKPOINT_FORMAT, "loss": loss.state_dict(), "optimizer": optimizer.state_dict(),
                       "frames": frames, "updates": updates, "elapsed": elapsed, "buffer": buf,
                       "buffer_cursor": int(rb.writer.state_dict()["_cursor"]), "torch_rng": torch.get_rng_state(),
                       **(extra or {})}, path)


def is_checkpoint(path) -> bool:
    """Whether ``path`` holds a checkpoint of this trainer (of any format version): a file a
    user may pass where a policy file is expected."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        return False
    return isinstance(blob, dict) and str(blob.get("format", "")).startswith(CHECKPOINT_FORMAT.rpartition("/")[0])


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by this recipe (weights_only: a crafted file cannot run code)."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path} is not a readable checkpoint of this recipe ({type(e).__name__}: {str(e)[:200]}); "
                         f"remove it to start the run again") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a checkpoint of this trainer (format {CHECKPOINT_FORMAT})")
    missing = [k for k in ("loss", "optimizer", "frames", "updates", "elapsed", "buffer", "torch_rng") if k not in ckpt]
    if missing:
        raise ValueError(f"{path} is not a whole checkpoint of this recipe: it lacks {missing}")
    for k in ("frames", "updates"):
        v = ckpt[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{path}: {k}={v!r} must be an integer >= 0")
    el = ckpt["elapsed"]
    if isinstance(el, bool) or not isinstance(el, (int, float)) or not (math.isfinite(el) and el >= 0):
        raise ValueError(f"{path}: elapsed={el!r} must be a finite number of seconds >= 0")
    rng, ref = ckpt["torch_rng"], torch.get_rng_state()
    if not (isinstance(rng, torch.Tensor) and rng.dtype == ref.dtype and rng.shape == ref.shape and rng.device.type == "cpu"):
        raise ValueError(f"{path}: torch_rng must be torch's CPU RNG state (a uint8 tensor of shape {tuple(ref.shape)})")
    if not isinstance(ckpt["loss"], dict):
        raise ValueError(f"{path}: loss must be the loss module's state_dict")
    check_tensors(ckpt["loss"], path, "loss")
    opt = ckpt["optimizer"]
    if not (isinstance(opt, dict) and isinstance(opt.get("state"), dict) and isinstance(opt.get("param_groups"), list)):
        raise ValueError(f"{path}: optimizer must be an optimizer's state_dict (state and param_groups)")
    if ckpt["buffer"] is not None:
        if not isinstance(ckpt["buffer"], dict) or not ckpt["buffer"]:
            raise ValueError(f"{path}: buffer must be None or a dict of tensors (the replay buffer's rows)")
        check_tensors(ckpt["buffer"], path, "buffer")
    if "actor_polyak" in ckpt:
        if not isinstance(ckpt["actor_polyak"], dict):
            raise ValueError(f"{path}: actor_polyak must be the averaged actor's state_dict")
        check_tensors(ckpt["actor_polyak"], path, "actor_polyak")
    cur = ckpt.get("buffer_cursor")
    if cur is not None and (isinstance(cur, bool) or not isinstance(cur, int) or cur < 0):
        raise ValueError(f"{path}: buffer_cursor={cur!r} must be an integer >= 0")
    return ckpt


def _flat_keys(tree, prefix=()) -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flat_keys(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def row_specs(env, keys) -> dict:
    """``{key: (shape, dtype)}`` of one replay-buffer row for each stored key, from the
    env's specs (without its batch dimensions); keys the specs do not name are left out."""
    nb = len(env.batch_size)
    comps = (env.full_observation_spec, env.full_action_spec, env.full_reward_spec, env.full_done_spec,
             env.full_state_spec)
    out = {}
    for key in keys:
        key = key if isinstance(key, tuple) else (key,)
        inner = key[1:] if key[0] == "next" and len(key) > 1 else key
        inner = inner[0] if len(inner) == 1 else inner
        for comp in comps:
            if inner in comp.keys(True, True):
                spec = comp[inner]
                out[key] = (tuple(spec.shape[nb:]), spec.dtype)
                break
    return out


def apply_checkpoint(ckpt: dict, path: Path, *, loss, optimizer, rb, specs: dict, buffer_size: int, device="cpu") -> None:
    """Loads the loss, optimizer and replay buffer of ``ckpt`` after checking each part
    against this run (one ValueError naming ``path``), so that a wrong file fails before
    training starts, not at its first update."""
    try:
        loss.load_state_dict(ckpt["loss"])
    except Exception as e:
        raise ValueError(f"{path}: its loss state does not fit this run's networks ({type(e).__name__}: "
                         f"{str(e)[:300]})") from None
    try:
        optimizer.load_state_dict(ckpt["optimizer"])
    except Exception as e:
        raise ValueError(f"{path}: its optimizer state does not fit this run ({type(e).__name__}: {str(e)[:300]})") from None
    for group in optimizer.param_groups:
        for p in group["params"]:
            for k, v in optimizer.state.get(p, {}).items():
                if isinstance(v, torch.Tensor) and v.device.type == "meta":
                    raise ValueError(f"{path}: the optimizer's {k} is a tensor on the 'meta' device, which holds no values")
                if isinstance(v, torch.Tensor) and k != "step" and v.shape != p.shape:
                    raise ValueError(f"{path}: the optimizer's {k} has shape {tuple(v.shape)} for a parameter of shape "
                                     f"{tuple(p.shape)}")
    frames = ckpt["frames"]
    buf = ckpt["buffer"]
    if buf is None:
        if frames:
            raise ValueError(f"{path}: {frames} frames but no replay buffer")
        return
    flat = _flat_keys(buf)
    if set(flat) != set(specs):
        raise ValueError(f"{path}: the replay buffer holds the keys {sorted(flat)}, this run stores {sorted(specs)}")
    rows = {v.shape[0] if v.ndim else -1 for v in flat.values()}
    if len(rows) != 1:
        raise ValueError(f"{path}: the replay buffer's tensors have different numbers of rows {sorted(rows)}")
    n = rows.pop()
    if n != min(frames, buffer_size):
        raise ValueError(f"{path}: the replay buffer holds {n} rows; {frames} frames with buffer.size={buffer_size} "
                         f"keep {min(frames, buffer_size)}")
    for key, v in flat.items():
        shape, dtype = specs[key]
        if tuple(v.shape[1:]) != shape or v.dtype != dtype:
            raise ValueError(f"{path}: the replay buffer's {key} is {v.dtype} of shape {tuple(v.shape)}; this run stores "
                             f"{dtype} rows of shape {shape}")
    cursor = ckpt.get("buffer_cursor", n % buffer_size)
    if not (0 <= cursor < buffer_size and (n == buffer_size or cursor == n)):
        raise ValueError(f"{path}: buffer_cursor={cursor} does not fit a buffer of {n} rows (buffer.size={buffer_size})")
    check_memory(f"buffer.size={buffer_size}", buffer_bytes(buffer_size, specs))
    rows_td = TensorDict(buf, batch_size=[]).auto_batch_size_(batch_dims=1)
    rb.extend(rows_td.to(device))
    # The storage is restored slot for slot; the write cursor says which row is the oldest,
    # so that the next rows overwrite the oldest ones (first in, first out) as they would have.
    state = rb.writer.state_dict()
    state["_cursor"] = cursor
    rb.writer.load_state_dict(state)


#: The checkpoint key prefix of VDPO's reference actor (``VDPOLoss.reference_actor_network``).
_REFERENCE_PREFIX = "reference_sac.actor_network."


def export_reference_policy(run, out=None):
    """Writes VDPO's reference policy, held in a training checkpoint, as a delay-free policy file.

    VDPO (:class:`~torchrl_teleop.objectives.VDPOLoss`) learns two policies: the
    delayed one, shipped as the run's ``policy.pt``, and a reference SAC policy on the
    true current state, which the delayed one is cloned onto. The reference lives only in
    ``checkpoint.pt``. This writes it as a ``"sac"`` policy file (no delay, the
    env's own state as input; the env, network and seed of the run's ``policy.pt``), so
    that :func:`load_policy`, :func:`~torchrl_teleop.evaluation.evaluate` and
    ``recipes/evaluate.py`` measure it: a delayed policy that fails while its
    reference succeeds failed to follow it; one whose reference fails too followed a
    reference that failed.

    Args:
        run: a VDPO run folder of ``recipes/bsac_freefloating.py`` (its ``checkpoint.pt``
            and ``policy.pt``), or the path of its ``checkpoint.pt``.
        out: the file to write (atomically). None: ``reference_policy.pt`` in the run folder.

    Returns:
        The path written (a :class:`pathlib.Path`).

    Raises:
        ValueError: the folder lacks either file, or the run is not VDPO's (the other
            algorithms keep no reference policy).

    Example:
        >>> import tempfile
        >>> from torchrl_teleop.trainers.checkpoint import export_reference_policy
        >>> export_reference_policy(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: run=...: no policy.pt; pass a VDPO run folder of recipes/bsac_freefloating.py (its checkpoint.pt and policy.pt)
    """
    from torchrl_teleop.env_factory import DelayConfig, env_action_spec
    from torchrl_teleop.modules import make_actor
    from torchrl_teleop.algorithms import POLICY_KEY
    from torchrl_teleop.policies import load_policy, policy_env, save_policy
    from torchrl_teleop.trainers.run_folder import CHECKPOINT_FILE, POLICY_FILE

    run = Path(run)
    if run.is_file() and run.name == CHECKPOINT_FILE:
        run = run.parent
    ckpt_path, policy_path = run / CHECKPOINT_FILE, run / POLICY_FILE
    missing = "pass a VDPO run folder of recipes/bsac_freefloating.py (its checkpoint.pt and policy.pt)"
    if not policy_path.is_file():
        raise ValueError(f"run={run}: no policy.pt; {missing}")
    _, meta = load_policy(policy_path)
    if meta["algorithm"] != "vdpo":
        raise ValueError(f"run={run}: its policy is {meta['algorithm']!r}; only a 'vdpo' run keeps a reference "
                         "policy (allowed values: ['vdpo'])")
    if not ckpt_path.is_file():
        raise ValueError(f"run={run}: no checkpoint.pt; {missing}")
    try:
        blob = load_checkpoint(ckpt_path)
    except ValueError as e:
        raise ValueError(f"run={run}: {ckpt_path.name} is not a readable training checkpoint ({str(e)[:300]})") from None
    loss_state = blob["loss"]
    state = {k[len(_REFERENCE_PREFIX):]: v for k, v in (loss_state or {}).items() if k.startswith(_REFERENCE_PREFIX)}
    if not state:
        raise ValueError(f"run={run}: {ckpt_path.name} holds no VDPO reference actor ({_REFERENCE_PREFIX}*)")
    env = policy_env(meta, policy_path)
    spec = env_action_spec(env["name"], env["id"], env["kwargs"] if env["name"] != "freefloating" else None)
    # the first layer's width (the state dict lists the layers in order, as check_policy_meta reads them)
    in_dim = int(next(v for k, v in state.items() if k.endswith("weight") and v.ndim == 2).shape[1])
    actor = make_actor(POLICY_KEY["sac"], in_dim, spec, hidden=tuple(meta["hidden"]))
    actor.load_state_dict(state)
    out = run / "reference_policy.pt" if out is None else Path(out)
    extra = {k: meta[k] for k in ("seed", "env_kwargs") if k in meta}
    extra.update(frames=int(blob.get("frames", meta.get("frames", 0))), reference_of="vdpo")
    save_policy(out, actor, algorithm="sac", delay=DelayConfig(0), hidden=meta["hidden"], in_dim=in_dim,
                extra=extra, env=meta.get("env"))
    return out
