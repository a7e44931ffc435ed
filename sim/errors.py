"""Domain errors of the model.

Each names the field at fault and the accepted range, as scipy and python-control do, so the
edges (CLI exit 2, HTTP 422) can pass the message on unchanged.
"""

from __future__ import annotations


class ParameterError(ValueError):
    """A parameter, scenario field or option outside its accepted range or of the wrong type.

    ``field`` is the dotted path of the offending value (``rig.sprung_mass_kg``,
    ``road.speed_mps``), so an API can point at it.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.detail = message


class DivergenceError(RuntimeError):
    """The state became non-finite or left the physical bounds of the rig model."""

    def __init__(self, t_s: float, tick: int, reason: str) -> None:
        super().__init__(f"simulation diverged at t = {t_s:.4f} s (tick {tick}): {reason}")
        self.t_s = t_s
        self.tick = tick
        self.reason = reason
