"""The docs against the code: docs/api.md (every route, setting, run status and event kind),
docs/cli.md (every command and option), docs/dashboard.md (every test hook of the page), and
every relative link of README.md and docs/ (the file exists; the #anchor is a heading there).

The app is built with create_app and its OpenAPI schema read without entering the lifespan,
so no loop process, store or socket is started.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

import pytest

from server.app import create_app
from server.cli import build_parser
from server.settings import Settings
from server.store import STATUSES
from wire.qcs1 import EVENT_KINDS

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "api.md"
HTTP_METHODS = ("GET", "POST", "PUT", "PATCH", "DELETE")
ROUTE_HEADING = re.compile(rf"^### ({'|'.join(HTTP_METHODS)}) (/\S*)$", re.MULTILINE)


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


@pytest.fixture
def routes(tmp_path: Path) -> set[tuple[str, str]]:
    """(METHOD, path) of every operation in the app's OpenAPI schema."""
    schema: dict[str, Any] = create_app(Settings(data=tmp_path)).openapi()
    found = {(method.upper(), path) for path, operations in schema["paths"].items()
             for method in operations if method.upper() in HTTP_METHODS}
    assert len(found) >= 14, f"the schema lists only {sorted(found)}"
    return found


def section(doc: str, heading: str) -> str:
    """The text under the `## heading` up to the next `## `."""
    match = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", doc, re.MULTILINE | re.DOTALL)
    assert match is not None, f"docs/api.md has no section '## {heading}'"
    return match.group(1)


def test_every_route_has_its_section(doc: str, routes: set[tuple[str, str]]) -> None:
    documented = set(ROUTE_HEADING.findall(doc))
    missing = sorted(f"{m} {p}" for m, p in routes - documented)
    assert not missing, f"routes without a '### METHOD /path' section in docs/api.md: {missing}"
    for method, path in routes:
        assert f"| {method} {path} |" in doc, f"{method} {path} is not in the routes table"


def test_no_section_for_a_route_the_app_lacks(doc: str, routes: set[tuple[str, str]]) -> None:
    stale = sorted(f"{m} {p}" for m, p in set(ROUTE_HEADING.findall(doc)) - routes)
    assert not stale, f"docs/api.md documents routes the app does not have: {stale}"


def _default_text(value: object) -> str:
    return "unset" if value is None else str(value)


def test_every_setting_with_its_environment_name_and_default(doc: str) -> None:
    prefix = Settings.model_config.get("env_prefix", "")
    assert prefix == "QUARTERCAR_"
    table = section(doc, "Settings")
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    for name, field in Settings.model_fields.items():
        env = f"`{prefix}{name.upper()}`"
        row = [line for line in rows if env in line]
        assert len(row) == 1, f"setting {name}: expected one row with {env}, got {row}"
        cells = [cell.strip() for cell in row[0].strip("|").split("|")]
        assert cells[0] == f"`{name}`", f"{env}: the row names {cells[0]}, not `{name}`"
        default = f"`{_default_text(field.default)}`"
        assert cells[2] == default, f"{name}: documented default {cells[2]}, the code has {default}"
    assert len(rows) == len(Settings.model_fields), "the settings table has rows for no setting"


def test_every_run_status_in_the_stores_order(doc: str) -> None:
    table = section(doc, "Run statuses")
    documented = re.findall(r"^\| `([a-z]+)` \|", table, re.MULTILINE)
    assert documented == list(STATUSES), f"status rows {documented}, the store's: {STATUSES}"


def test_every_event_kind(doc: str) -> None:
    table = section(doc, "Events")
    documented = re.findall(r"^\| `([a-z_]+)` \|", table, re.MULTILINE)
    assert sorted(documented) == sorted(EVENT_KINDS), f"event rows {documented}, {EVENT_KINDS}"


def test_the_stream_is_pointed_to(doc: str) -> None:
    assert "(stream-protocol.md)" in doc
    assert (DOC.parent / "stream-protocol.md").is_file()


# --- docs/cli.md ---------------------------------------------------------------------------


def _commands() -> dict[str, argparse.ArgumentParser]:
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("quartercar has no sub-commands")


def test_cli_md_has_every_command_with_every_option() -> None:
    doc = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    commands = _commands()
    assert {"simulate", "serve", "agent"} <= set(commands)
    for name, parser in commands.items():
        text = section(doc, name)
        for action in parser._actions:
            for option in action.option_strings:
                if option.startswith("--") and option != "--help":
                    assert f"`{option}" in text or f"{option} " in text, \
                        f"docs/cli.md ## {name} does not mention {option}"
    headings = re.findall(r"^## ([a-z-]+)$", doc, re.MULTILINE)
    assert set(headings) == set(commands), f"command sections {headings}, commands {commands}"


# --- docs/dashboard.md ---------------------------------------------------------------------

TESTID = re.compile(r"""data-testid["']?\s*[=:]\s*["']([a-z0-9-]+)["']""")


def test_dashboard_md_lists_every_test_hook_of_the_page() -> None:
    doc = (ROOT / "docs" / "dashboard.md").read_text(encoding="utf-8")
    frontend = ROOT / "frontend"
    sources = [frontend / "index.html", *sorted((frontend / "js").glob("*.js"))]
    hooks = {h for path in sources for h in TESTID.findall(path.read_text(encoding="utf-8"))}
    assert {"estop", "live-plot", "run-status", "download-csv"} <= hooks, hooks
    missing = sorted(h for h in hooks if not re.search(rf"\b{re.escape(h)}\b", doc))
    assert not missing, f"data-testid hooks docs/dashboard.md does not list: {missing}"


# --- links -------------------------------------------------------------------------------

LINK = re.compile(r"\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6} (.+?)\s*$", re.MULTILINE)
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)


def slug(heading: str) -> str:
    """The anchor GitHub makes of a heading: lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    found = set()
    for heading in HEADING.findall(text):
        base = slug(heading)
        n = seen.get(base, 0)
        seen[base] = n + 1
        found.add(base if n == 0 else f"{base}-{n}")
    return found


def test_slug_follows_githubs_rule() -> None:
    assert slug("Web origins, hosts and tokens") == "web-origins-hosts-and-tokens"
    assert slug("15. Scenario JSON (`sim/scenario.py`)") == "15-scenario-json-simscenariopy"
    assert slug("### GET /api/runs/{run_id}".lstrip("# ")) == "get-apirunsrun_id"


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_every_relative_link_resolves() -> None:
    broken = []
    for page in _markdown_files():
        text = FENCE.sub("", page.read_text(encoding="utf-8"))
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)
