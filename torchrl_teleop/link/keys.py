"""The run's secret key: made per run, never sent on the wire.

:func:`~torchrl_teleop.link.run_live` makes a fresh key (:func:`new_key`) and
hands it to the robot, the relay and the agent as a start argument (through
the ``spawn`` pipe of ``multiprocessing``, never a socket). When the three
processes run apart (on different hosts), each reads the same key from a file
(:func:`write_key_file`, read back by :func:`resolve_key`) or from the
environment variable :data:`KEY_ENV`: 64 hex digits (32 bytes).

A missing or malformed key is a ValueError at start that names every place
the key was looked for.

Example:
    >>> import os, tempfile
    >>> from torchrl_teleop.link.keys import new_key, resolve_key, write_key_file
    >>> path = os.path.join(tempfile.mkdtemp(), "link.key")
    >>> key = new_key()
    >>> write_key_file(path, key)
    >>> resolve_key(key_file=path, environ={}) == (key, f"the key file {path}")
    True
    >>> oct(os.stat(path).st_mode & 0o777)
    '0o600'
    >>> resolve_key(environ={})
    Traceback (most recent call last):
    ...
    ValueError: no link key: none given, no key file given, and $TELEOP_LINK_KEY is not set; ...
"""

from __future__ import annotations

import os
import secrets

from .packets import KEY_SIZE

__all__ = ["KEY_ENV", "key_from_text", "new_key", "resolve_key", "write_key_file"]

#: The environment variable a process reads its key from (64 hex digits).
KEY_ENV = "TELEOP_LINK_KEY"
#: A key file is read only up to this size.
_MAX_FILE = 4096


def new_key() -> bytes:
    """A fresh random key (32 bytes from :mod:`secrets`)."""
    return secrets.token_bytes(KEY_SIZE)


def key_from_text(text: str, where: str) -> bytes:
    """The key written as ``2 * KEY_SIZE`` hex digits in ``text`` (surrounding
    whitespace ignored); else a ValueError naming ``where``."""
    t = text.strip()
    try:
        key = bytes.fromhex(t)
    except ValueError:
        key = b""
    if len(key) != KEY_SIZE or len(t) != 2 * KEY_SIZE:
        raise ValueError(f"{where} does not hold a link key: expected {2 * KEY_SIZE} hex digits "
                         f"({KEY_SIZE} bytes), got {len(t)} characters")
    return key


def write_key_file(path, key: bytes) -> None:
    """Writes ``key`` as hex to ``path`` atomically, readable by its owner only (mode 0600)."""
    if not isinstance(key, bytes) or len(key) != KEY_SIZE:
        raise ValueError(f"key must be {KEY_SIZE} bytes")
    from torchrl_teleop.files import atomic_write_bytes

    atomic_write_bytes(path, (key.hex() + "\n").encode(), mode=0o600)


def resolve_key(key: bytes | None = None, key_file=None, environ=None) -> tuple[bytes, str]:
    """``(key, where it came from)``: ``key`` if given, else the file
    ``key_file`` if given, else ``$TELEOP_LINK_KEY``. A ValueError naming the
    places looked at when none holds a key, or naming the one that holds a
    malformed key."""
    environ = os.environ if environ is None else environ
    if key is not None:
        if not isinstance(key, bytes) or len(key) != KEY_SIZE:
            raise ValueError(f"key must be {KEY_SIZE} bytes, got {type(key).__name__} "
                             f"{'of length ' + str(len(key)) if isinstance(key, bytes) else ''}".rstrip())
        return key, "the key given"
    if key_file is not None:
        where = f"the key file {key_file}"
        try:
            with open(key_file, "rb") as f:
                data = f.read(_MAX_FILE + 1)
        except OSError as e:
            raise ValueError(f"{where} cannot be read ({e.strerror or type(e).__name__}); make one with "
                             "torchrl_teleop.link.keys.write_key_file") from None
        if len(data) > _MAX_FILE:
            raise ValueError(f"{where} does not hold a link key: it is larger than {_MAX_FILE} bytes")
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"{where} does not hold a link key: it is not text (expected "
                             f"{2 * KEY_SIZE} hex digits)") from None
        return key_from_text(text, where), where
    if KEY_ENV in environ:
        where = f"${KEY_ENV}"
        return key_from_text(environ[KEY_ENV], where), where
    raise ValueError(f"no link key: none given, no key file given, and ${KEY_ENV} is not set; run_live makes one "
                     f"per run, and processes started apart read the same key from a file (key_file=) or from "
                     f"${KEY_ENV} ({2 * KEY_SIZE} hex digits)")
