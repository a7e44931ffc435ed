"""What the web origin guard (server/origin.py) costs a request, against the request itself.

    .venv/bin/python bench/origin_benchmark.py

Measures, in this run, with the headers Chromium sends for the dashboard's
`POST /api/runs/1/stop` (11 headers, Origin and Sec-Fetch-* included):

1. `check` alone, per call;
2. one ASGI request through `OriginGuard` around an app that answers 200 at once, against the
   same app without the guard (the reference: the guard's share of the cheapest request);
3. a real route, `GET /api/health` through the whole app (FastAPI, the token dependency),
   with TestClient, for scale;
4. server/jsonbody.py's checked parse of a 7 MB body against json.loads of the same body
   (the reference): a samples road of 400 000 floats (the fast check), and 3.4 M zeros
   ending in 1e999 (the slowest: the walk goes through every value to the last).

Prints medians of repeats, in microseconds, and the ratios (shared machines are noisy:
compare ratios, not absolute times).
"""

from __future__ import annotations

import asyncio
import contextlib
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.origin import OriginGuard, Policy, check

HEADERS = [("host", "127.0.0.1:8000"), ("connection", "keep-alive"),
           ("content-length", "0"), ("sec-ch-ua-platform", '"Linux"'),
           ("user-agent", "Mozilla/5.0 (X11; Linux x86_64) Chrome/131.0.0.0"),
           ("accept", "*/*"), ("origin", "http://127.0.0.1:8000"),
           ("sec-fetch-site", "same-origin"), ("sec-fetch-mode", "cors"),
           ("sec-fetch-dest", "empty"), ("referer", "http://127.0.0.1:8000/")]
SCOPE = {"type": "http", "method": "POST", "path": "/api/runs/1/stop", "scheme": "http",
         "headers": [(k.encode(), v.encode()) for k, v in HEADERS]}
POLICY = Policy.build()


def median_us(fn: Callable[[], Any], n: int, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


async def _ok_app(scope: Any, receive: Any, send: Any) -> None:
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": b""})


async def _receive() -> dict[str, Any]:
    return {"type": "http.request", "body": b"", "more_body": False}


async def _send(message: Any) -> None:
    pass


def asgi_us(app: Any, n: int) -> float:
    async def many() -> float:
        times = []
        for _ in range(7):
            t0 = time.perf_counter()
            for _ in range(n):
                await app(SCOPE, _receive, _send)
            times.append((time.perf_counter() - t0) / n * 1e6)
        return statistics.median(times)

    return asyncio.run(many())


def main() -> None:
    assert check("POST", "/api/runs/1/stop", HEADERS, POLICY) is None
    alone = median_us(lambda: check("POST", "/api/runs/1/stop", HEADERS, POLICY), 20_000)
    bare = asgi_us(_ok_app, 20_000)
    guarded = asgi_us(OriginGuard(_ok_app, POLICY), 20_000)
    print(f"check() alone:                      {alone:8.2f} µs per request")
    print(f"ASGI request, bare app (reference):  {bare:8.2f} µs")
    print(f"ASGI request, through OriginGuard:   {guarded:8.2f} µs  "
          f"(+{guarded - bare:.2f} µs, ×{guarded / bare:.2f})")

    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    with tempfile.TemporaryDirectory() as data:
        settings = Settings(data=Path(data), allowed_hosts=["testserver"])
        with TestClient(create_app(settings)) as client:
            assert client.get("/api/health").status_code == 200
            whole = median_us(lambda: client.get("/api/health"), 300, repeats=5)
    print(f"GET /api/health through the app:     {whole:8.2f} µs  "
          f"(the guard is {100 * (guarded - bare) / whole:.1f} % of it)")
    json_bodies()


def json_bodies() -> None:
    import json

    from fastapi import HTTPException

    from server.jsonbody import loads

    road = {"scenario": {"road": {"kind": "samples",
                                  "t_s": [i * 1e-3 for i in range(200_000)],
                                  "zr_m": [1e-3 * (i % 97) / 97 for i in range(200_000)]}}}
    cases = [("samples road", json.dumps(road).encode()),
             ("zeros, then 1e999", ("[" + "0," * 3_400_000 + "1e999]").encode())]
    for label, body in cases:
        def checked(body: bytes = body) -> None:
            with contextlib.suppress(HTTPException):  # the second body's 422
                loads(body)

        ours = median_us(checked, 1, repeats=3) / 1e6
        reference = median_us(lambda body=body: json.loads(body), 1, repeats=3) / 1e6
        print(f"{label:18s} {len(body) / 1e6:4.1f} MB: checked {ours:5.2f} s, json.loads "
              f"{reference:5.2f} s (×{ours / reference:.1f})")


if __name__ == "__main__":
    main()
