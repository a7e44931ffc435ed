"""The web origin rules in real Chromium against a real `quartercar serve`.

- The dashboard with an operator token of awkward characters (``+ / = % ; " \\``, spaces,
  non-ASCII): the page asks for it, keeps it percent-encoded in its cookie, loads, starts a
  run, reads the stream and stops the run.
- A foreign page (served from another origin on loopback, cross-site and same-site) tries
  what an attacker's page would: a form post to stop the running test and to press the
  e-stop, a no-cors text/plain POST to start a test, the stream. The server refuses each
  (the form's answer, read from its frame, is the server's 403) and the run goes on.
- DNS rebinding: Chromium resolves evil.example to 127.0.0.1 (--host-resolver-rules); the
  dashboard under that name and a same-origin POST from it get 421.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from live_server import Server, free_port

pytestmark = pytest.mark.browser

OpenPage = Callable[..., Any]
"""conftest's open_page: a new page of its own context (a Tab: .page, .errors, .uncaught)."""
STATUS = "[data-testid=run-status]"
LIVE = "[data-testid=live-plot]"
TOKEN = 'tök+/=%;"\\ ,é🚗 x-0123'
LONG = {"scenario": {"name": "held", "duration_s": 60.0,
                     "road": {"kind": "sine", "amplitude_m": 0.001, "frequency_hz": 1.0}}}
FOREIGN_PAGE = b"""<!doctype html><meta charset=utf-8><title>not the rig</title>
<iframe name=out></iframe><iframe name=out2></iframe>"""
ATTACK_JS = """async ([rig, runId]) => {
  const formPost = (action, target) => new Promise((resolve) => {
    const frame = document.querySelector(`iframe[name=${target}]`);
    frame.addEventListener('load', () => resolve(), {once: true});
    const form = document.createElement('form');
    form.method = 'post'; form.action = action; form.target = target;
    document.body.appendChild(form);
    form.submit();
  });
  await formPost(`${rig}/api/runs/${runId}/stop`, 'out');
  await formPost(`${rig}/api/estop`, 'out2');
  await fetch(`${rig}/api/runs`, {method: 'POST', mode: 'no-cors',
    headers: {'Content-Type': 'text/plain'}, body: JSON.stringify({preset: 'bump-passive'})});
  await fetch(`${rig}/api/estop`, {method: 'POST', mode: 'no-cors'});
  const ws = await new Promise((resolve) => {
    const s = new WebSocket(rig.replace('http', 'ws') + '/api/stream');
    let opened = false;
    s.onopen = () => { opened = true; s.close(); };
    s.onclose = (e) => resolve({opened, code: e.code});
  });
  return ws;
}"""


class _ForeignPage(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(FOREIGN_PAGE)))
        self.end_headers()
        self.wfile.write(FOREIGN_PAGE)

    def log_message(self, format: str, *args: Any) -> None:
        pass


@pytest.fixture(scope="module")
def foreign_port() -> Iterator[int]:
    """Another web server on loopback: the attacker's page."""
    httpd = ThreadingHTTPServer(("127.0.0.1", free_port()), _ForeignPage)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield int(httpd.server_address[1])
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=10)


def wait_running(server: Server, run_id: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while server.get(f"/api/runs/{run_id}").json()["status"] != "running":
        assert time.monotonic() < deadline, f"run {run_id} did not start"
        time.sleep(0.05)


def wait_ended(server: Server, run_id: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while server.get(f"/api/runs/{run_id}").json()["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, f"run {run_id} did not end"
        time.sleep(0.05)


def wait_status(page: Any, word: str, timeout_s: float = 20.0) -> None:
    page.wait_for_function(
        "(w) => document.querySelector('[data-testid=run-status]').textContent.includes(w)",
        arg=word, timeout=timeout_s * 1000)


def test_a_token_of_awkward_characters_works_from_the_page(
        open_page: OpenPage, server_class: type[Server], tmp_path: Path, artifacts: Path
) -> None:
    guarded = server_class(tmp_path / "data", token=TOKEN)
    guarded.start()
    tab = open_page()
    page, context = tab.page, tab.page.context
    try:
        page.goto(guarded.url + "/")
        page.wait_for_selector("#token-dialog[open]")
        page.fill("#token-input", TOKEN)
        page.click("#token-dialog button[type=submit]")
        page.wait_for_selector("[data-testid=connection][data-state=connected]")  # the stream
        page.wait_for_function(
            "() => document.querySelectorAll('[data-testid=preset-select] option').length > 10")
        cookies = {c["name"]: c["value"] for c in context.cookies()}
        assert cookies["quartercar_token"] == page.evaluate("(t) => encodeURIComponent(t)",
                                                            TOKEN)
        page.select_option("[data-testid=preset-select]", "bump-passive")
        page.click("[data-testid=start-run]")
        wait_status(page, "running")
        page.wait_for_function(f"() => Number(document.querySelector('{LIVE}').dataset.samples)"
                               " > 100")
        page.click("[data-testid=stop-run]")
        wait_status(page, "stopped")
        runs = guarded.get("/api/runs", headers={
            "authorization": b"Bearer " + TOKEN.encode()}).json()
        assert [(r["name"], r["status"]) for r in runs] == [("bump-passive", "stopped")]
        page.screenshot(path=str(artifacts / "dashboard-14-awkward-token.png"))
        assert not page.is_visible("#token-dialog")
        assert tab.uncaught == []
    finally:
        context.close()
        guarded.stop()


@pytest.mark.parametrize("foreign_host", ["localhost", "127.0.0.1"])  # cross-, same-site
def test_a_foreign_page_can_neither_stop_start_estop_nor_listen(
        open_page: OpenPage, server: Server, foreign_port: int, foreign_host: str) -> None:
    run_id = int(server.post("/api/runs", json=LONG).json()["id"])
    page = open_page().page
    try:
        wait_running(server, run_id)
        page.goto(f"http://{foreign_host}:{foreign_port}/")
        ws = page.evaluate(ATTACK_JS, [server.url, run_id])
        assert ws["opened"] is False
        for name in ("out", "out2"):
            answer = page.frame(name=name)
            assert answer is not None
            assert "may not change the rig" in answer.content(), name  # the server's 403
        run = server.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "running", run
        assert server.get("/api/runs?limit=1").json()[0]["id"] == run_id  # none started
    finally:
        page.context.close()
        server.post(f"/api/runs/{run_id}/stop")
        wait_ended(server, run_id)


def test_dns_rebinding_gets_421(launch_browser: Any, open_page: OpenPage, server: Server
                                ) -> None:
    rebinding = launch_browser("--host-resolver-rules=MAP evil.example 127.0.0.1")
    page = open_page(rebinding).page
    before = server.get("/api/runs").json()
    try:
        url = f"http://evil.example:{server.port}"
        response = page.goto(url + "/")
        assert response is not None and response.status == 421
        status = page.evaluate("""async () => (await fetch('/api/runs', {method: 'POST',
            headers: {'Content-Type': 'application/json'},
            body: JSON.stringify({preset: 'bump-passive'})})).status""")
        assert status == 421
        assert server.get("/api/runs").json() == before
    finally:
        page.context.close()
