"""The rig key: the one secret the server and its rig agents share (docs/rig-protocol.md §Key).

One file of 64 hex digits (32 random bytes) and a newline, readable by its owner only
(mode 0600). Its default place is ``$XDG_CONFIG_HOME/quartercar/rig.key``, or
``~/.config/quartercar/rig.key`` when XDG_CONFIG_HOME is unset or not absolute; the first
``quartercar serve --rig udp://…`` or ``quartercar agent`` that finds no file there creates
it (written under a temporary name with mode 0600, then linked to its name: never over
another one, never half-written, never readable by others even for an instant). So on
one machine nothing needs configuring; for an agent on another machine, copy the file
there (same path, or ``--key FILE``).

A file named explicitly (``--rig-key``, QUARTERCAR_RIG_KEY_FILE, ``--key``) must exist: a
mistyped path must not quietly make a new key that no agent knows. A key file that group or
others may access, or whose content is not 64 hex digits, is refused with RigKeyError (a
ValueError) naming the file and what to do.
"""

from __future__ import annotations

import os
import re
import secrets
import stat
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

KEY_BYTES = 32
FILE_NAME = Path("quartercar") / "rig.key"
_HEX = re.compile(r"[0-9a-fA-F]{64}")


class RigKeyError(ValueError):
    """A key file that cannot be used: missing, unreadable, too open or malformed."""


def default_path(environ: Mapping[str, str] | None = None, home: Path | None = None) -> Path:
    """$XDG_CONFIG_HOME/quartercar/rig.key, else ~/.config/quartercar/rig.key."""
    env = os.environ if environ is None else environ
    config = env.get("XDG_CONFIG_HOME", "")
    if config and Path(config).is_absolute():
        return Path(config) / FILE_NAME
    return (Path.home() if home is None else home) / ".config" / FILE_NAME


def create(path: Path) -> bytes:
    """Write a fresh key to ``path`` (which must not exist), mode 0600; the key.

    The folder is made (mode 0700) if missing. FileExistsError if the file exists.
    """
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = secrets.token_bytes(KEY_BYTES)
    # written whole under a temporary name (mkstemp: O_EXCL, mode 0600), then linked to its
    # name, which fails if that exists: a serve and an agent starting at the same instant
    # never read a half-written file, and neither overwrites the other's key
    fd, temporary = tempfile.mkstemp(prefix=".rig.key-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as out:
            out.write(key.hex() + "\n")
            out.flush()
            os.fsync(out.fileno())
        os.link(temporary, path)
    finally:
        os.unlink(temporary)
    return key


def read(path: Path) -> bytes:
    """The key in ``path``; RigKeyError naming the file when it cannot be used."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        raise RigKeyError(f"{path}: no such key file (copy the rig key of the server here, "
                          "docs/rig-protocol.md §Key)") from None
    except OSError as exc:
        raise RigKeyError(f"{path}: cannot read the key file: {exc.strerror or exc}") from None
    try:  # the checks on the file opened, not on a name that could change meanwhile
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise RigKeyError(f"{path}: a key file must be a regular file")
        if info.st_mode & 0o077:
            raise RigKeyError(f"{path}: the key file may be read or changed by group or others "
                              f"(mode {stat.S_IMODE(info.st_mode):04o}): chmod 600 it")
        raw = os.read(fd, 1024)
    finally:
        os.close(fd)
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        text = ""
    if _HEX.fullmatch(text) is None:
        raise RigKeyError(f"{path}: a key file holds 64 hex digits (32 bytes) on one line; "
                          "this one does not")
    return bytes.fromhex(text)


def load(path: Path | str | None,
         on_create: Callable[[Path], None] | None = None) -> bytes:
    """The key of ``path``, or of the default path when None (creating it on first use, then
    calling ``on_create`` with its path)."""
    if path is not None:
        return read(Path(path))
    where = default_path()
    try:
        key = create(where)
    except FileExistsError:
        return read(where)
    except OSError as exc:
        raise RigKeyError(f"{where}: cannot create the key file: {exc.strerror or exc}"
                          ) from None
    if on_create is not None:
        on_create(where)
    return key
