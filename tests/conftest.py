"""Shared by every test folder: this folder is on sys.path, so tests import live_server.

FastAPI's TestClient sends "Host: testserver"; the server answers only for the Host names it
allows (server/origin.py), so the tests allow that one name through the environment, as an
operator would configure a name of the lab (QUARTERCAR_ALLOWED_HOSTS). Tests of the Host
rule pass their own allowed_hosts.

Every test runs with XDG_CONFIG_HOME in a temporary folder of its own: code that reaches for
the default rig key (wire.rigkey) makes it there, never in the home folder.

Hypothesis runs under the profile "repeatable" unless QUARTERCAR_HYPOTHESIS_PROFILE names
another: derandomized (the same examples on every run and machine, so a failure seen once is
seen again), no example database, no deadline (a deadline is a wall-clock assert) and at most
MAX_EXAMPLES examples where a test does not set its own bound. The profile "dev"
(QUARTERCAR_HYPOTHESIS_PROFILE=dev) draws random examples, e.g. to hunt for new failing cases:

    QUARTERCAR_HYPOTHESIS_PROFILE=dev .venv/bin/python -m pytest -q tests/sim
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

os.environ.setdefault("QUARTERCAR_ALLOWED_HOSTS", "testserver")

MAX_EXAMPLES = 50
settings.register_profile("repeatable", derandomize=True, database=None, deadline=None,
                          max_examples=MAX_EXAMPLES)
settings.register_profile("dev", derandomize=False, deadline=None, max_examples=MAX_EXAMPLES)
settings.load_profile(os.environ.get("QUARTERCAR_HYPOTHESIS_PROFILE", "repeatable"))


@pytest.fixture(autouse=True)
def _no_home_rig_key(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
                     ) -> Path:
    config = tmp_path_factory.mktemp("xdg-config")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(config))
    return config
