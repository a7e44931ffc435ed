"""Fixtures for the dashboard in real Chromium against a real `quartercar serve`.

Needs the Python package `playwright` (its driver ships in the wheel; no browser download)
and a system Chromium (Debian's `chromium`; another path through QUARTERCAR_CHROMIUM).
Without either the browser tests are skipped with the reason, except in CI (the environment
variable CI set), where that is a failure.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

import pytest
from live_server import Server, serving

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]


def chromium_path() -> str | None:
    given = os.environ.get("QUARTERCAR_CHROMIUM")
    if given:
        return given
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="session")
def server_class() -> type[Server]:
    """For a test that needs a server of its own (e.g. with a token)."""
    return Server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with serving(tmp_path_factory.mktemp("dashboard") / "data") as s:
        yield s


def _missing(reason: str) -> NoReturn:
    """Skip on a developer's machine without a browser; in CI (CI set) a missing browser is
    a failure, so that the browser tests can never pass by not running."""
    if os.environ.get("CI"):
        pytest.fail(f"browser tests cannot run in CI: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    try:
        from playwright import sync_api
    except ImportError:
        _missing("the Python package playwright is not installed")
    path = chromium_path()
    if path is None:
        _missing("no Chromium found (install Debian's chromium or set QUARTERCAR_CHROMIUM)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def launch_browser(browser: Any) -> Iterator[Any]:
    """Launch another Chromium like `browser`, with extra command-line arguments (e.g.
    --host-resolver-rules, to point a foreign name at 127.0.0.1); closed after the module."""
    launched: list[Any] = []

    def launch(*extra: str) -> Any:
        b = browser.browser_type.launch(executable_path=chromium_path(),
                                        args=[*CHROMIUM_ARGS, *extra])
        launched.append(b)
        return b

    yield launch
    for b in launched:
        b.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
