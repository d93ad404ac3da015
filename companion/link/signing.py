"""MAVLink 2 signing keys on disk: read (strictly), write (safely), fingerprint.

A key file holds exactly the 32 raw bytes of the secret key, nothing else.
It must be a regular file that neither group nor others may read or write
(``st_mode & 0o077 == 0``): a key anybody on the computer can read signs
for anybody.  Every refusal raises ``ConfigError`` naming the config file,
the config key and the key file.

What the bytes mean on the wire (who signs, what is rejected) is in
``companion.link.codec``; this module knows nothing about MAVLink.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
from pathlib import Path

from companion.errors import ConfigError

KEY_BYTES = 32


def fingerprint(key: bytes) -> str:
    """A short public name for a key (first 8 bytes of its SHA-256, hex): safe to log and compare."""
    return hashlib.sha256(key).hexdigest()[:16]


def load_key(path: str | Path, config_file: str | Path, config_key: str) -> bytes:
    """The 32-byte key in ``path``; refuses a missing, short, long or group/other-accessible file."""
    path = Path(path)

    def refuse(why: str) -> ConfigError:
        return ConfigError(config_file, config_key, f"{path}: {why}")

    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOCTTY | os.O_NONBLOCK)
        problem = None
    except FileNotFoundError:
        problem = "key file not found (create one with `companion keygen PATH`)"
    except OSError as exc:
        problem = f"cannot open the key file: {exc.strerror or exc}"
    if problem is not None:
        raise refuse(problem)
    try:
        st = os.fstat(fd)  # of the file actually opened: no window between check and read
        if not stat.S_ISREG(st.st_mode):
            raise refuse("expected a regular file holding a 32-byte key")
        if st.st_mode & 0o077:
            raise refuse(
                f"key file is accessible by group or others (mode {stat.S_IMODE(st.st_mode):04o}); "
                f"expected mode 0600 or stricter: chmod 600 {path}"
            )
        data = os.read(fd, KEY_BYTES + 1)
    except OSError as exc:
        raise refuse(f"cannot read the key file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) != KEY_BYTES:
        size = f"{len(data)} bytes" if len(data) <= KEY_BYTES else f"more than {KEY_BYTES} bytes"
        raise refuse(f"expected exactly {KEY_BYTES} raw bytes, the file has {size} (create one with `companion keygen PATH`)")
    return data


def write_key(path: str | Path, force: bool = False) -> bytes:
    """Write a fresh random key to ``path`` with mode 0600; returns it.

    Without ``force`` an existing file is never touched (``FileExistsError``).
    With it, the new key goes to a temporary file (created 0600, O_EXCL) in
    the same directory that then replaces ``path`` atomically, so no reader
    ever sees a half-written key or a moment of wider permissions.
    """
    path = Path(path)
    key = secrets.token_bytes(KEY_BYTES)
    target = path if not force else path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
    try:
        os.fchmod(fd, 0o600)  # whatever the umask left
        view = memoryview(key)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        os.unlink(target)
        raise
    os.close(fd)
    if force:
        os.replace(target, path)
    return key
