"""Files: atomic writes (a reader sees the old file or the new one, never half of one; the
result follows the umask) and the provenance a result records (:func:`git_commit`,
:func:`repo_relative`).

Example:
    >>> import tempfile, pathlib, json
    >>> from torchrl_teleop.files import atomic_write_json
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.json"
    >>> atomic_write_json({"x": 1}, p)
    >>> json.loads(p.read_text())
    {'x': 1}
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import torch

def atomic_write_bytes(path, data: bytes, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` so that a reader never sees a half-written file; the file's
    permissions are ``mode`` (e.g. ``0o600`` for a secret), or follow the umask like ``open()``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates 0600 (a secret is never readable by others, not even for an instant)
        os.fchmod(fd, 0o666 & ~_umask() if mode is None else mode)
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


def labelled_file(flag: str, spec: str) -> tuple[str, Path]:
    """A ``LABEL=PATH`` command-line value naming an existing file; the label may itself
    contain ``=`` (the last one separates the path)."""
    label, sep, path = spec.rpartition("=")
    if not sep or not label:
        raise ValueError(f"{flag} {spec!r}: expected LABEL=PATH")
    if not Path(path).is_file():
        raise ValueError(f"{flag} {spec!r}: {path!r} is not a file")
    return label, Path(path)


def figure_png(fig, dpi: int = 110, **savefig_kwargs) -> bytes:
    """A matplotlib figure as PNG bytes (for :func:`atomic_write_bytes`); the figure is closed."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, **savefig_kwargs)
    finally:
        plt.close(fig)
    return buf.getvalue()


def atomic_write_json(obj, path) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


#: The checkout this package is imported from (its ``git_commit`` is the provenance of results).
ROOT = Path(__file__).resolve().parents[1]


def repo_relative(path) -> str:
    """``path`` relative to the git checkout that holds it (the folder with ``.git``), so that a
    result names its files the same on every machine; unchanged when it is relative already or
    lies outside any checkout.

    >>> repo_relative(ROOT / "results" / "long_delay")
    'results/long_delay'
    >>> repo_relative("results/x.pt"), repo_relative("/nonexistent/x.pt")
    ('results/x.pt', '/nonexistent/x.pt')
    """
    p = Path(path)
    if not p.is_absolute():
        return str(path)
    for parent in p.parents:
        if (parent / ".git").exists():
            return p.relative_to(parent).as_posix()
    return str(path)


def git_commit(*paths: str) -> str:
    """HEAD's short hash, with ``" (<paths> modified since)"`` when the named paths
    (default: the library, ``torchrl_teleop``) differ from HEAD in the work tree;
    ``"unknown"`` outside a git checkout."""
    paths = paths or ("torchrl_teleop",)
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *paths], capture_output=True, text=True,
                               cwd=ROOT, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    what = "library" if paths == ("torchrl_teleop",) else ", ".join(paths)
    return head + (f" ({what} modified since)" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` knows: the machine a
    benchmark's table was measured on."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


#: The episodes per cell of the committed evaluations (``results/``): fewer is a quick check.
PUBLISHED_EPISODES = 100


def tracked(path) -> bool:
    """Whether ``path`` (a file, or a folder holding files) is tracked by the checkout's git."""
    p = Path(path).resolve()
    try:
        rel = p.relative_to(ROOT)
    except ValueError:
        return False
    try:
        out = subprocess.run(["git", "ls-files", "--", str(rel)], capture_output=True, text=True, cwd=ROOT, check=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    return bool(out.stdout.strip())


def refuse_quick_into_tracked(episodes: int, *paths, published: int = PUBLISHED_EPISODES, flag: str = "--out") -> None:
    """A quick check (``episodes`` below the committed protocol's ``published``) never writes into
    committed results: a SystemExit, before anything runs, when one of ``paths`` is a tracked file
    or a folder of tracked files.

    Example:
        >>> refuse_quick_into_tracked(5, "runs/quick")            # not tracked: nothing to say
        >>> refuse_quick_into_tracked(100, "results/classical")   # the committed protocol: allowed
        >>> refuse_quick_into_tracked(5, "results/classical")
        Traceback (most recent call last):
        ...
        SystemExit: --episodes 5 is a quick check and results/classical holds committed results (100 episodes per cell): give the check an output of its own (--out runs/...)
    """
    if episodes >= published:
        return
    for path in paths:
        if path is not None and tracked(path):
            raise SystemExit(f"--episodes {episodes} is a quick check and {path} holds committed results ({published} "
                             f"episodes per cell): give the check an output of its own ({flag} runs/...)")
