"""User presets: scenarios saved by name on the server, one JSON file each (docs/storage.md
§User presets, docs/api.md §Scenarios).

    <data folder>/presets/NAME.json
    {"format": "quartercar-preset", "version": 1, "name": NAME, "description": "…",
     "scenario": {…}}                                    (the scenario of docs/physics.md §15)

Only the file logic is here (no HTTP, no validation of the scenario: the routes,
server/presetroutes.py, do that first). A name is 1 to MAX_NAME_CHARS characters of
[A-Za-z0-9._-], so it is a file name as it is (no folder, no hidden file: "." and ".." and
names starting with "." are refused). A write is atomic: the document goes to a temporary
file in the same folder, is flushed and fsynced, then os.replace puts it in place and the
folder is fsynced; a failure at any step (a full disk, a read-only folder) removes the
temporary file and leaves the old preset as it was. At most MAX_PRESETS presets are kept, each
at most MAX_DOCUMENT_BYTES (the request body bound of server/app.py).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import tempfile
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sim.validate import shown

FORMAT = "quartercar-preset"
VERSION = 1
FOLDER = "presets"
"""The presets' folder inside the data folder."""
MAX_NAME_CHARS = 100
MAX_DESCRIPTION_CHARS = 1000
MAX_PRESETS = 1000
MAX_DOCUMENT_BYTES = 8 * 1024 * 1024
NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}$"
"""1 to MAX_NAME_CHARS characters of [A-Za-z0-9._-], the first not a dot."""
_NAME = re.compile(NAME_PATTERN)
_SUFFIX = ".json"
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class PresetError(Exception):
    """Base of the refusals below; the text is the HTTP detail."""


class BadNameError(PresetError):
    """The name is not 1 to 100 characters of [A-Za-z0-9._-] (or starts with a dot)."""


class TooManyError(PresetError):
    """MAX_PRESETS presets are kept already and the name is a new one."""


class TooLargeError(PresetError):
    """The document would be larger than MAX_DOCUMENT_BYTES."""


class NoSpaceError(PresetError):
    """The disk (or the quota) is full: nothing was changed."""


class CannotWriteError(PresetError):
    """The folder cannot be written for another reason (read-only, permissions)."""


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot be a preset's name, or None."""
    if _NAME.fullmatch(name):
        return None
    return (f"must be 1 to {MAX_NAME_CHARS} characters of A-Z, a-z, 0-9, '.', '_', '-', the "
            f"first not '.', got {shown(name)}")


def document(name: str, description: str, scenario: dict[str, Any]) -> dict[str, Any]:
    """The stored document of a preset."""
    return {"format": FORMAT, "version": VERSION, "name": name, "description": description,
            "scenario": scenario}


@dataclass(frozen=True)
class Listed:
    """One row of the list: name, description, saved_at (ISO 8601 UTC, milliseconds)."""

    name: str
    description: str
    saved_at: str

    def to_mapping(self) -> dict[str, str]:
        return {"name": self.name, "description": self.description, "saved_at": self.saved_at}


def _iso(mtime_ns: int) -> str:
    when = datetime.fromtimestamp(mtime_ns / 1e9, UTC)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


class UserPresets:
    """The presets folder ``folder`` (made on the first save). Thread-safe: one lock around
    every change, so that the count bound holds under concurrent saves."""

    def __init__(self, folder: Path, max_presets: int = MAX_PRESETS,
                 max_bytes: int = MAX_DOCUMENT_BYTES) -> None:
        self.folder = folder
        self.max_presets = max_presets
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._descriptions: dict[str, tuple[int, int, str]] = {}
        """name -> (mtime_ns, size, description): a listing reads only changed files."""

    def path(self, name: str) -> Path:
        """The file of preset ``name``; BadNameError for a name that cannot be one."""
        problem = name_problem(name)
        if problem is not None:
            raise BadNameError(f"name {problem}")
        return self.folder / f"{name}{_SUFFIX}"

    def names(self) -> list[str]:
        """The names of the stored presets, sorted."""
        if not self.folder.is_dir():
            return []
        out = []
        for entry in os.scandir(self.folder):
            stem = entry.name[: -len(_SUFFIX)]
            if entry.name.endswith(_SUFFIX) and entry.is_file() and name_problem(stem) is None:
                out.append(stem)
        return sorted(out)

    def listing(self) -> list[Listed]:
        """Every preset: name, description, saved_at (the file's modification time)."""
        rows = []
        for name in self.names():
            try:
                st = self.path(name).stat()
            except FileNotFoundError:  # deleted meanwhile
                continue
            cached = self._descriptions.get(name)
            if cached is None or cached[:2] != (st.st_mtime_ns, st.st_size):
                doc = self.get(name)
                if doc is None:
                    continue
                text = doc.get("description", "")
                cached = (st.st_mtime_ns, st.st_size, text if isinstance(text, str) else "")
                self._descriptions[name] = cached
            rows.append(Listed(name, cached[2], _iso(st.st_mtime_ns)))
        return rows

    def get(self, name: str) -> dict[str, Any] | None:
        """The stored document of ``name``, or None if there is none (or the file is not a
        preset document: not JSON, or without the "format" of one)."""
        try:
            raw = self.path(name).read_bytes()
        except (FileNotFoundError, IsADirectoryError):
            return None
        try:
            doc = json.loads(raw)
        except ValueError:
            return None
        return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None

    def saved_at(self, name: str) -> str:
        return _iso(self.path(name).stat().st_mtime_ns)

    def put(self, name: str, description: str, scenario: dict[str, Any]) -> bool:
        """Store (or replace) preset ``name``, atomically; True if it is a new one.

        TooManyError, TooLargeError, NoSpaceError or CannotWriteError: nothing was changed."""
        path = self.path(name)
        body = json.dumps(document(name, description, scenario),
                          ensure_ascii=False).encode("utf-8") + b"\n"
        if len(body) > self.max_bytes:
            raise TooLargeError(f"the preset would be {len(body)} bytes; at most {self.max_bytes}")
        with self._lock:
            new = not path.exists()
            if new and len(self.names()) >= self.max_presets:
                raise TooManyError(f"at most {self.max_presets} user presets are kept; delete one "
                              f"first")
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                _write_atomically(path, body)
            except OSError as e:
                if e.errno in _NO_SPACE:
                    raise NoSpaceError(f"the disk is full: preset {name!r} was not saved "
                                  f"({e.strerror or e}); the old one, if any, is kept") from None
                raise CannotWriteError(f"the presets folder cannot be written: preset {name!r} was "
                                  f"not saved ({e.strerror or e})") from None
        return new

    def delete(self, name: str) -> bool:
        """Remove preset ``name``; False if there was none."""
        path = self.path(name)
        with self._lock:
            try:
                path.unlink()
            except FileNotFoundError:
                return False
            except OSError as e:
                raise CannotWriteError(f"preset {name!r} could not be deleted ({e.strerror or e})"
                                  ) from None
            self._descriptions.pop(name, None)
            _sync_folder(path.parent)
        return True


def _write_atomically(path: Path, body: bytes) -> None:
    """``body`` into ``path`` by a temporary file, fsync and os.replace; the temporary file
    is removed on any failure, leaving ``path`` as it was."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(body)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """fsync the folder, so that a rename or an unlink survives a power cut (POSIX)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)
