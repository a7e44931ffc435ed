"""Reading a TOML file the user named (a rig file, a board file), with one-line errors."""

from __future__ import annotations

import os
import tomllib
from typing import Any

from sim.errors import ParameterError


def read_toml(path: str | os.PathLike[str], field: str) -> dict[str, Any]:
    """The parsed file; ParameterError naming ``field`` if it cannot be read or parsed."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ParameterError(field, f"cannot read {str(path)!r}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(field, f"{str(path)!r} is not valid TOML: {exc}") from exc
