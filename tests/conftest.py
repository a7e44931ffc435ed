"""Shared by every test folder: this folder is on sys.path, so tests import live_server.

FastAPI's TestClient sends "Host: testserver"; the server answers only for the Host names it
allows (server/origin.py), so the tests allow that one name through the environment, as an
operator would configure a name of the lab (QUARTERCAR_ALLOWED_HOSTS). Tests of the Host
rule pass their own allowed_hosts.

Every test runs with XDG_CONFIG_HOME in a temporary folder of its own: code that reaches for
the default rig key (server.rigkey) makes it there, never in the home folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("QUARTERCAR_ALLOWED_HOSTS", "testserver")


@pytest.fixture(autouse=True)
def _no_home_rig_key(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
                     ) -> Path:
    config = tmp_path_factory.mktemp("xdg-config")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(config))
    return config
