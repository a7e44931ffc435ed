"""What a user hands the programs: a TOML file they named (a rig file, a board file) or an
option's text, read into the values sim's validators check, with one-line errors.

Both command lines use it (server.cli and agent.cli): a rig file's sections are
sim.params.RigConfig's, so its reader lives beside them (docs/design/agent.md §Packages).
"""

from __future__ import annotations

import os
import tomllib
from typing import Any

from sim.errors import ParameterError
from sim.params import RigConfig


def read_toml(path: str | os.PathLike[str], field: str) -> dict[str, Any]:
    """The parsed file; ParameterError naming ``field`` if it cannot be read or parsed."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ParameterError(field, f"cannot read {str(path)!r}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(field, f"{str(path)!r} is not valid TOML: {exc}") from exc


def load_rig_file(path: str | None) -> RigConfig:
    """The rig configuration of a TOML rig file, or the defaults when ``path`` is None."""
    if path is None:
        return RigConfig()
    return RigConfig.from_mapping(read_toml(path, "rig_file"))


def number_or_text(text: str | None) -> Any:
    """The text as an int or float if it reads as one, else unchanged for the validator
    (None stays None: an option not given)."""
    if text is None:
        return None
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return text
