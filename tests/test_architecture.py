"""The packages' import rules (docs/design/agent.md §Packages), checked on the source.

(a) The import graph of sim, wire, agent and server, built with ``ast`` from every import
statement that can run (deferred ones inside functions included, those under
``if TYPE_CHECKING:`` not): no cycle between modules, and every edge
in an allowed direction: sim → nothing of ours; wire → sim; agent → wire, sim; server → wire,
sim, and agent only from server/cli.py, where the `quartercar agent` subcommand is dispatched.
The agent and wire import nothing from outside the standard library but numpy.

(b) `quartercar agent --virtual` in a process where fastapi, starlette and uvicorn cannot be
imported (a sitecustomize.py refuses them) says hello, answers commands with samples and stops
cleanly on SIGTERM: the agent does not need the web stack.
"""

from __future__ import annotations

import ast
import graphlib
import signal
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest
from live_agent import Agent, Client

from wire import rigkey

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "wire", "agent", "server")
ALLOWED: Mapping[str, frozenset[str]] = {
    "sim": frozenset({"sim"}),
    "wire": frozenset({"wire", "sim"}),
    "agent": frozenset({"agent", "wire", "sim"}),
    "server": frozenset({"server", "wire", "sim"}),
}
"""The packages a package may import (besides the standard library and its dependencies)."""
DISPATCH = {("server.cli", "agent.cli")}
"""The one import of the agent by the server: the CLI registering its subcommand."""
THIRD_PARTY_OF_AGENT = frozenset({"numpy"})
"""What agent and wire may import beyond ours and the standard library."""
WEB_STACK = ("fastapi", "starlette", "uvicorn")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    """Every module of our packages: dotted name → file."""
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node of the tree but those under ``if TYPE_CHECKING:`` (never run)."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from (n for child in node.orelse for n in [child, *runtime_nodes(child)])
            continue
        yield node
        yield from runtime_nodes(node)


def _is_type_checking(test: ast.expr) -> bool:
    return ((isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
            or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def imported_names(path: Path, name: str) -> Iterator[str]:
    """The dotted names each import statement of the file names (``from a import b`` gives
    ``a.b`` and ``a``: the caller keeps the one that is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in runtime_nodes(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                yield f"{base}.{alias.name}"
            yield base


def import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(our module → our modules it imports, our module → outside top-level names)."""
    known = modules()
    graph: dict[str, set[str]] = {m: set() for m in known}
    outside: dict[str, set[str]] = {m: set() for m in known}
    for name, path in known.items():
        for target in imported_names(path, name):
            top = target.split(".")[0]
            if top not in PACKAGES:
                if top != "__future__":
                    outside[name].add(top)
                continue
            while target not in known and "." in target:  # a.b.Name → a.b
                target = target.rpartition(".")[0]
            if target in known and target != name:
                graph[name].add(target)
    return graph, outside


def find_cycle(graph: Mapping[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as [a, b, …, a], or None."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def forbidden_edges(graph: Mapping[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, targets in graph.items() for b in targets
                  if b.split(".")[0] not in ALLOWED[a.split(".")[0]] and (a, b) not in DISPATCH)


# --- (a) the graph ------------------------------------------------------------------------


def test_the_checks_find_a_cycle_and_a_forbidden_edge() -> None:
    """The two checks below can fail: a made-up graph with both faults."""
    graph = {"sim.a": {"wire.b"}, "wire.b": {"sim.a"}, "server.x": {"agent.loop"},
             "server.cli": {"agent.cli"}, "agent.cli": set(), "agent.loop": set()}
    cycle = find_cycle(graph)
    assert cycle is not None and set(cycle) == {"sim.a", "wire.b"}
    assert forbidden_edges(graph) == [("server.x", "agent.loop"), ("sim.a", "wire.b")]


def test_the_graph_sees_the_imports_of_every_package() -> None:
    graph, outside = import_graph()
    assert {"sim", "wire", "agent", "server"} <= {m.split(".")[0] for m in graph}
    assert "wire.qcr2.header" in graph["wire.qcr2.messages"]  # from a.b import name
    assert "wire.rigkey" in graph["agent.cli"]  # from a import module
    assert "agent.cli" in graph["server.cli"]  # a deferred import, inside a function
    assert "numpy" in outside["agent.injection"]
    assert "server.settings" not in graph["server.origin"]  # only under TYPE_CHECKING


def test_no_import_cycle_between_modules() -> None:
    graph, _ = import_graph()
    assert find_cycle(graph) is None


def test_every_import_goes_in_an_allowed_direction() -> None:
    graph, _ = import_graph()
    assert forbidden_edges(graph) == []


def test_the_agent_and_wire_need_only_the_standard_library_and_numpy() -> None:
    _, outside = import_graph()
    extra = {m: sorted(names - THIRD_PARTY_OF_AGENT - sys.stdlib_module_names)
             for m, names in outside.items() if m.split(".")[0] in ("agent", "wire")}
    assert {m: names for m, names in extra.items() if names} == {}


# --- (b) the agent without the web stack ----------------------------------------------------

SITECUSTOMIZE = f'''
import importlib.abc
import os
import sys

REFUSED = {WEB_STACK!r}


class RefuseWebStack(importlib.abc.MetaPathFinder):
    """Refuses the web stack; every attempt is written to QUARTERCAR_TEST_REFUSED_LOG."""

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in REFUSED:
            with open(os.environ["QUARTERCAR_TEST_REFUSED_LOG"], "a") as log:
                log.write(name + "\\n")
            raise ModuleNotFoundError(f"{{name}} is refused in this test", name=name)
        return None


sys.meta_path.insert(0, RefuseWebStack())
'''


@pytest.fixture
def no_web_stack(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """The environment of a process that cannot import the web stack; its refusals' log."""
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(SITECUSTOMIZE, encoding="utf-8")
    refused = tmp_path / "refused.log"
    return {"PYTHONPATH": str(folder), "QUARTERCAR_TEST_REFUSED_LOG": str(refused)}, refused


def test_the_refusing_environment_refuses_the_web_stack(
        no_web_stack: tuple[dict[str, str], Path]) -> None:
    """The check below can fail: in that environment, importing fastapi fails."""
    env, refused = no_web_stack
    from live_server import child_environment

    for name in WEB_STACK:
        done = subprocess.run([sys.executable, "-c", f"import {name}"], cwd=ROOT,
                              env={**child_environment(), **env}, capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 1 and "is refused in this test" in done.stderr
    assert refused.read_text(encoding="utf-8").split() == list(WEB_STACK)


@pytest.mark.slow
def test_quartercar_agent_runs_without_the_web_stack(
        no_web_stack: tuple[dict[str, str], Path]) -> None:
    env, refused = no_web_stack
    agent = Agent(env=env)
    client = Client(agent.port, rigkey.read(agent.key_file))
    try:
        agent.start()
        hello = client.hello()  # the hello request, its hello, a first disabled command
        assert client.last_hello is not None and client.last_hello.agent == "virtual"
        assert not hello.driver_enabled
        for k in range(5):
            cmd = client.send(0.2, enable=True, watchdog_ms=500)
            sample = client.sample(timeout_s=10.0)
            assert sample.command_seq == cmd.seq and sample.driver_enabled, k
            assert len(sample.counts) == len(client.last_hello.channels)
        client.send()
        assert not client.sample(timeout_s=10.0).driver_enabled
        assert agent.proc is not None
        agent.proc.send_signal(signal.SIGTERM)
        assert agent.proc.wait(timeout=10) == 0
        _, stopped = agent.wait_for("stopped", 10.0)
        assert stopped["reason"] == "SIGTERM" and stopped["counters"]["commands"] == 7
    finally:
        client.close()
        agent.stop()
    assert not refused.exists(), refused.read_text(encoding="utf-8")
