"""docs/api.md against the app: every route, every setting, every run status and event kind.

The app is built with create_app and its OpenAPI schema read without entering the lifespan,
so no loop process, store or socket is started.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from server.app import create_app
from server.settings import Settings
from server.store import STATUSES
from wire.qcs1 import EVENT_KINDS

DOC = Path(__file__).resolve().parents[2] / "docs" / "api.md"
SPEC_STATUSES = ("queued", "running", "finished", "stopped", "estopped", "tripped", "failed",
                 "interrupted")
"""The run statuses of SPEC 7, in its order."""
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


def test_every_run_status_of_spec_7(doc: str) -> None:
    assert STATUSES == SPEC_STATUSES, "the store's statuses differ from SPEC 7"
    table = section(doc, "Run statuses")
    documented = re.findall(r"^\| `([a-z]+)` \|", table, re.MULTILINE)
    assert documented == list(SPEC_STATUSES), f"status rows {documented}, SPEC 7: {SPEC_STATUSES}"


def test_every_event_kind(doc: str) -> None:
    table = section(doc, "Events")
    documented = re.findall(r"^\| `([a-z_]+)` \|", table, re.MULTILINE)
    assert sorted(documented) == sorted(EVENT_KINDS), f"event rows {documented}, {EVENT_KINDS}"


def test_the_stream_is_pointed_to(doc: str) -> None:
    assert "(stream-protocol.md)" in doc
    assert (DOC.parent / "stream-protocol.md").is_file()
