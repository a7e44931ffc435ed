"""The one place that compiles the model's hot loops with numba.

``kernel`` is ``numba.njit(cache=True, nogil=True, inline="always")`` with a type that keeps
the decorated function's signature, so mypy --strict still checks its callers. ``nogil`` lets
the batch runner run tests on several cores from threads. ``inline="always"`` splices small
helpers into their caller at numba's level, so the tick keeps its state in registers instead
of passing arrays across calls.

The compiled code is cached on disk, so only the first run on a machine pays the compile
time. numba checks a cached function against its own source file only, while the tick
inlines helpers from several modules: an edit to sim/sensors.py would leave the tick's old
machine code in place. So the cache lives in a folder named by a digest of every source file
of this package (``__pycache__/numba-<digest>``): any edit to sim/ gives a fresh cache.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def _cache_dir() -> Path:
    package = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for source in sorted(package.glob("*.py")):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    return package / "__pycache__" / f"numba-{digest.hexdigest()[:16]}"


numba.config.CACHE_DIR = str(_cache_dir())  # type: ignore[attr-defined]


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode (no Python objects inside), cached, GIL released,
    inlined into its compiled callers."""
    return cast(F, numba.njit(cache=True, nogil=True, inline="always")(fn))
