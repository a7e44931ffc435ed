"""The project stands alone: nothing in it cites a document a user of the project cannot read.

The project's own pages under docs/ are the reference (cited as "docs/physics.md §3",
"docs/safety.md §The e-stop"). This test fails, listing file:line and the text, on a
reference to anything outside the repository:

- a specification cited by its name and a section number, the way the project's first
  brief was cited;
- a brief or a set of notes kept outside the repository, by name;
- an issue tracker entry, by number;
- a folder beside the repository, or an absolute path of one machine (a home folder, the
  folder a checkout sits in).

OUTSIDE_REFERENCES below has the exact forms; MUST_MATCH and MUST_NOT_MATCH, their examples.

It reads the source and documentation files of the tree (not node_modules, caches or build
output; not this file, which holds the patterns and their examples), the OpenAPI document
of the app (``server.app.create_app`` on a temporary data folder; the lifespan is not
entered, so no loop process or socket starts), and the ``--help`` text of ``quartercar``
and of each sub-command (argparse, in-process). The patterns are tested on their own first,
on texts that must and must not match.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.app import create_app
from server.cli import build_parser
from server.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("sim", "server", "agent", "wire", "frontend", "docs", "tests", "bench", "examples",
           "scripts", ".ci", "README.md", "pyproject.toml", "Dockerfile", "run", "test")
"""What is read, from the repository's top folder; what does not exist is skipped."""
SELF = Path(__file__).resolve()
"""Not read: it holds the patterns and the examples they must find."""
SKIPPED_DIRS = frozenset({"node_modules", "__pycache__", ".mypy_cache", ".ruff_cache",
                          ".pytest_cache", "dist", "build", "test-artifacts", ".venv"})
TEXT_SUFFIXES = frozenset({".py", ".md", ".js", ".mjs", ".html", ".css", ".toml", ".json",
                           ".txt", ".sh", ".yml", ".yaml", ".cfg", ".ini", ".svg", ".csv"})
TEXT_NAMES = frozenset({"run", "test", "Dockerfile"})

# Letters and digits on either side make SPEC part of another word (SPECTRUM, TIMESPEC);
# a leading underscore makes it the end of an identifier (PANEL_SPEC: a specification of a
# panel, not a citation); a trailing underscore still cites (SPEC_COLUMNS). Lower-case
# "spec" is code (spec=, spec.key) unless a section number follows it.
OUTSIDE_REFERENCES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("SPEC", re.compile(r"(?<![A-Za-z0-9_])SPEC(?![A-Za-z0-9])(?:\s+\d+(?:\.\d+)*)?")),
    ("spec and a section", re.compile(r"(?i)(?<![A-Za-z0-9_])spec\s+\d+(?:\.\d+)*\b")),
    ("the brief", re.compile(r"(?i)\bthe\s+brief\b")),
    ("hardware-notes", re.compile(r"(?i)\bhardware[-_ ]notes\b")),
    ("an issue", re.compile(r"(?i)\b(?:issues?|PR|pull\s+request)\s+#?\d+\b")),
    # "#12" alone: not a colour (#047857, "#fff"), an anchor (#sec-2), an HTML entity
    # (&#39;) or a "# 1" comment
    ("an issue", re.compile(r"(?<![\w&#/'\"`\-])#\d{1,5}(?![\w\-])")),
    ("shared/", re.compile(r"(?<![\w.\-])shared/")),
    ("a machine path", re.compile(r"(?<![\w.~\-])/(?:work|root|home/\w+|Users/\w+)/")),
)

MUST_MATCH = (
    "SPEC 5.1", "(SPEC 10)", "as SPEC 7 asks", "thesis / SPEC", "SPEC's max(0, x)",
    "SPEC_COLUMNS = [", "see spec 3.2", "Spec 11", "in the brief", "The  Brief says",
    "hardware-notes.md", "see hardware_notes", "(hardware notes)", "issue 12", "Issue #7",
    "issues #3", "fixed in PR #41", "(#12)", "see #5.", "../shared/notes.md", "shared/x.md",
    "/work/main/docs", "cd /root/x/", "/home/alice/q", "/Users/bob/q",
)
MUST_NOT_MATCH = (
    "SPECTRUM", "spec=FieldSpec()", "for spec in LIVE_PANELS", "spec.key", "_TIMESPEC",
    "PANEL_SPEC = 1", "Specification", "inspect 5", "a brief pause", "briefly", "the briefing",
    "the hardware loop", "tissue 5", "color: #047857;", 'stroke: "#e5e7eb"', "'#fff'",
    "#b91c1c", "href=\"#sec-2\"", "[x](api.md#runs)", "&#39;", "# 1 comment", "#!/usr/bin/env",
    "shared memory", "server/sharedmem.py", "the network/work/", "~/work/x", "./work/x",
    "frontend/node_modules", "docs/physics.md §3", "/tmp/x", "https://rig.lab/work",
)


def find_references(text: str) -> list[tuple[int, str, str]]:
    """(line number, what it is, the text matched) of every outside reference in ``text``,
    in the order of the text; where two patterns match the same place, the first one."""
    found: dict[int, tuple[int, str, str]] = {}
    taken: set[int] = set()
    for what, pattern in OUTSIDE_REFERENCES:
        for match in pattern.finditer(text):
            span = set(range(match.start(), match.end()))
            if span & taken:
                continue
            taken |= span
            line = text.count("\n", 0, match.start()) + 1
            found[match.start()] = (line, what, " ".join(match.group(0).split()))
    return [found[start] for start in sorted(found)]


def scanned_files() -> Iterator[Path]:
    for name in SCANNED:
        top = ROOT / name
        if top.is_file():
            yield top
        elif top.is_dir():
            for path in sorted(top.rglob("*")):
                parts = path.relative_to(ROOT).parts
                if any(p in SKIPPED_DIRS or p.endswith(".egg-info") for p in parts):
                    continue
                if path == SELF:
                    continue
                if path.is_file() and (path.suffix in TEXT_SUFFIXES or path.name in TEXT_NAMES):
                    yield path


def file_references(paths: list[Path]) -> list[str]:
    """Every outside reference in the files, as "file:line: what: text"."""
    hits: list[str] = []
    for path in paths:
        text = path.read_text(encoding="utf-8", errors="replace")
        for line, what, found in find_references(text):
            hits.append(f"{path.relative_to(ROOT)}:{line}: {what}: {found!r}")
    return hits


def help_texts() -> Iterator[tuple[str, str]]:
    """("quartercar CMD --help", its text) for the program and every sub-command."""
    parser = build_parser()
    yield "quartercar --help", parser.format_help()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield f"quartercar {name} --help", sub.format_help()


@pytest.mark.parametrize("text", MUST_MATCH)
def test_the_patterns_find_an_outside_reference(text: str) -> None:
    assert find_references(text), text


@pytest.mark.parametrize("text", MUST_NOT_MATCH)
def test_the_patterns_leave_the_projects_own_text_alone(text: str) -> None:
    assert not find_references(text), find_references(text)


def test_a_hit_is_reported_with_its_line() -> None:
    text = "first line\nsecond, as in SPEC 3\nthird"
    assert find_references(text) == [(2, "SPEC", "SPEC 3")]
    assert find_references("issues #3 and #4") == [(1, "an issue", "issues #3"),
                                                        (1, "an issue", "#4")]


def test_the_walk_reads_the_tree() -> None:
    files = {p.relative_to(ROOT).as_posix() for p in scanned_files()}
    for expected in ("README.md", "server/cli.py", "docs/api.md", "frontend/js/main.js",
                     "tests/conftest.py", "run", "Dockerfile"):
        assert expected in files
    assert not any("node_modules" in f for f in files)
    assert "tests/test_self_contained.py" not in files


def test_no_file_cites_an_outside_document() -> None:
    hits = file_references(list(scanned_files()))
    assert not hits, f"{len(hits)} references to documents outside the project:\n" + \
        "\n".join(hits)


def test_the_openapi_document_cites_no_outside_document(tmp_path: Path) -> None:
    schema = create_app(Settings(data=tmp_path / "data")).openapi()
    text = json.dumps(schema, ensure_ascii=False, indent=1)
    assert '"paths"' in text and "/api/runs" in text
    hits = [f"openapi.json:{line}: {what}: {found!r}" for line, what, found in
            find_references(text)]
    assert not hits, "\n".join(hits)


def test_the_help_texts_cite_no_outside_document() -> None:
    texts = dict(help_texts())
    assert {"quartercar --help", "quartercar serve --help", "quartercar agent --help",
            "quartercar simulate --help"} <= set(texts)
    hits = [f"{name}: {what}: {found!r}" for name, text in texts.items()
            for _, what, found in find_references(" ".join(text.split()))]
    assert not hits, "\n".join(hits)
