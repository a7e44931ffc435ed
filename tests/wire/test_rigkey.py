"""The rig key file (wire/rigkey.py) and the CLIs reading it: the default place, made on
first use with mode 0600, a named file must exist, open or malformed files refused with one
line naming the file (exit code 2). Every test has its own XDG_CONFIG_HOME (conftest)."""

from __future__ import annotations

import os
import stat
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from server.cli import main
from wire import rigkey


def test_the_default_place_follows_xdg_config_home(tmp_path: Path) -> None:
    home = tmp_path / "home"
    assert rigkey.default_path({"XDG_CONFIG_HOME": "/cfg"}, home) == Path(
        "/cfg/quartercar/rig.key")
    assert rigkey.default_path({}, home) == home / ".config" / "quartercar" / "rig.key"
    assert rigkey.default_path({"XDG_CONFIG_HOME": "relative"}, home) == (
        home / ".config" / "quartercar" / "rig.key")


def test_the_first_use_makes_the_default_key_with_mode_0600(_no_home_rig_key: Path) -> None:
    made: list[Path] = []
    key = rigkey.load(None, on_create=made.append)
    path = _no_home_rig_key / "quartercar" / "rig.key"
    assert made == [path] and len(key) == 32
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    assert path.read_text() == key.hex() + "\n"
    assert rigkey.load(None, on_create=made.append) == key and len(made) == 1  # read again
    assert rigkey.load(path) == key


def test_create_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "rig.key"
    first = rigkey.create(path)
    with pytest.raises(FileExistsError):
        rigkey.create(path)
    assert rigkey.read(path) == first


@pytest.mark.parametrize(("content", "mode", "message"), [
    (None, 0o600, "no such key file"),
    ("ab" * 32 + "\n", 0o644, r"group or others \(mode 0644\): chmod 600"),
    ("ab" * 32 + "\n", 0o620, "mode 0620"),
    ("ab" * 31 + "\n", 0o600, "64 hex digits"),
    ("xy" * 32 + "\n", 0o600, "64 hex digits"),
    ("ab" * 32 + "\nmore\n", 0o600, "64 hex digits"),
    ("", 0o600, "64 hex digits"),
])
def test_unusable_key_files_are_refused_naming_the_file(
        tmp_path: Path, content: str | None, mode: int, message: str) -> None:
    path = tmp_path / "rig.key"
    if content is not None:
        path.write_text(content)
        os.chmod(path, mode)
    with pytest.raises(rigkey.RigKeyError, match=message) as info:
        rigkey.load(path)
    assert str(info.value).startswith(str(path))
    with pytest.raises(rigkey.RigKeyError, match="regular file"):
        rigkey.read(tmp_path)


def test_a_named_missing_file_is_not_made(tmp_path: Path) -> None:
    with pytest.raises(rigkey.RigKeyError, match="no such key file"):
        rigkey.load(tmp_path / "typo.key")
    assert not (tmp_path / "typo.key").exists()


def test_whitespace_around_the_digits_is_fine(tmp_path: Path) -> None:
    path = tmp_path / "rig.key"
    path.write_text("  " + "0F" * 32 + "\r\n")
    os.chmod(path, 0o400)
    assert rigkey.read(path) == bytes([15]) * 32


@pytest.mark.parametrize("command", [
    ["serve", "--rig", "udp://127.0.0.1:9100", "--rig-key"],
    ["agent", "--virtual", "--key"],
])
def test_the_clis_end_with_one_line_naming_the_key_file(
        tmp_path: Path, command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    loose = tmp_path / "loose.key"
    loose.write_text("ab" * 32 + "\n")
    os.chmod(loose, 0o644)
    for path, message in ((tmp_path / "missing.key", "no such key file"),
                          (loose, "chmod 600")):
        assert main([*command, str(path)]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1
        assert err.startswith("quartercar: error: ") and str(path) in err and message in err
        assert ("rig_key_file: " if command[0] == "serve" else "key: ") in err


def test_serve_reads_the_key_from_the_environment(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("QUARTERCAR_RIG_KEY_FILE", str(tmp_path / "from-env.key"))
    assert main(["serve", "--rig", "udp://127.0.0.1:9100", "--data", str(tmp_path)]) == 2
    assert "from-env.key: no such key file" in capsys.readouterr().err



def test_many_first_uses_at_once_all_read_one_whole_key(_no_home_rig_key: Path) -> None:
    """A serve and an agent starting at the same instant: one of them makes the key, every
    one of them reads that same key, none sees a half-written file, no temporary is left."""
    start = threading.Barrier(16)

    def first_use() -> bytes:
        start.wait()
        return rigkey.load(None)

    with ThreadPoolExecutor(16) as pool:
        keys = list(pool.map(lambda _: first_use(), range(16)))
    assert len(set(keys)) == 1 and len(keys[0]) == rigkey.KEY_BYTES
    folder = rigkey.default_path().parent
    assert sorted(p.name for p in folder.iterdir()) == ["rig.key"]
    assert rigkey.read(folder / "rig.key") == keys[0]
