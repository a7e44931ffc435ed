"""The one place that compiles the model's hot loops with numba.

``kernel`` is ``numba.njit(cache=True, nogil=True)`` with a type that keeps the decorated
function's signature, so mypy --strict still checks its callers. Compiled code is cached in
``__pycache__`` beside the source, so only the first run on a machine pays the compile time.
``nogil`` lets the batch runner run tests on several cores from threads.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode (no Python objects inside), cached, GIL released."""
    return cast(F, numba.njit(cache=True, nogil=True, inline="always")(fn))
