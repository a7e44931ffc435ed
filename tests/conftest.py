"""Shared by every test folder: this folder is on sys.path, so tests import live_server.

Every test runs with XDG_CONFIG_HOME in a temporary folder of its own: code that reaches for
the default rig key (server.rigkey) makes it there, never in the home folder.
"""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _no_home_rig_key(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
                     ) -> Path:
    config = tmp_path_factory.mktemp("xdg-config")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(config))
    return config
