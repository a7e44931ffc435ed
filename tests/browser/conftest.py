"""Fixtures for the dashboard in real Chromium against a real `quartercar serve`.

Needs the Python package `playwright` (its driver ships in the wheel; no browser download)
and a system Chromium (Debian's `chromium`; another path through QUARTERCAR_CHROMIUM).
Without either the browser tests are skipped with the reason, except in CI (the environment
variable CI set), where that is a failure.

Every test page comes from `open_page`: a page in a browser context of its own, 1280×800,
that records the page's uncaught errors and console errors (`Tab.errors`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import pytest
from live_server import Server, serving

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
VIEWPORT = {"width": 1280, "height": 800}
PAGE_TIMEOUT_S = 20.0
"""Playwright's default wait for the pages' selectors and functions."""
UNCAUGHT = "page error: "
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


@dataclass
class Tab:
    """A page in a browser context of its own, and what went wrong in it, in order: uncaught
    exceptions ("page error: …") and the console's error messages."""

    page: Any
    errors: list[str] = field(default_factory=list)

    @property
    def uncaught(self) -> list[str]:
        """The page's uncaught exceptions only."""
        return [e for e in self.errors if e.startswith(UNCAUGHT)]

    def errors_since(self, mark: int, allow: re.Pattern[str] | None = None) -> list[str]:
        """The errors after the first ``mark``, but those ``allow`` matches."""
        return [e for e in self.errors[mark:] if allow is None or not allow.search(e)]


OpenPage = Callable[..., Tab]


@pytest.fixture(scope="module")
def open_page(browser: Any) -> Iterator[OpenPage]:
    """``open_page(on=None)``: a new Tab in ``on`` (a browser; default `browser`), in a
    context of its own; every context it opened is closed after the module."""
    from playwright.sync_api import Error as PlaywrightError

    contexts: list[Any] = []

    def open_(on: Any = None) -> Tab:
        context = (browser if on is None else on).new_context(viewport=VIEWPORT)
        contexts.append(context)
        page = context.new_page()
        page.set_default_timeout(PAGE_TIMEOUT_S * 1000)
        tab = Tab(page)
        page.on("console", lambda m: tab.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: tab.errors.append(f"{UNCAUGHT}{e}"))
        return tab

    yield open_
    for context in contexts:
        with contextlib.suppress(PlaywrightError):  # closed already, with its browser
            context.close()
