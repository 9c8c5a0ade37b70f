"""The machinery of tightfit's settings: frozen dataclasses whose fields carry their allowed
range (`num`), checked when made (`Section`), with a message naming the field and the range."""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import field
from typing import Any

import numpy as np

from tightfit.errors import ConfigError

INF = float("inf")


def num(default: Any, lo: float = 0.0, hi: float = INF, choices: tuple | None = None) -> Any:
    """A config field with its allowed range (inclusive) or its allowed values."""
    meta = {"choices": choices} if choices is not None else {"range": (lo, hi)}
    if isinstance(default, tuple):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


class Section:
    """A settings dataclass checks itself when made: every field in its range, of its type.
    SECTION names it in messages ("spiral.max_hover_s")."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            where = f"{type(self).SECTION}.{f.name}"
            hint = hints[f.name]
            if value is None:
                if type(None) not in typing.get_args(hint):
                    raise ConfigError(f"{where} may not be None")
                continue
            if "choices" in f.metadata:
                if value not in f.metadata["choices"]:
                    raise ConfigError(f"{where} = {value!r}: choose one of {', '.join(map(repr, f.metadata['choices']))}")
                continue
            lo, hi = f.metadata.get("range", (-INF, INF))
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                    raise ConfigError(f"{where} = {value!r}: expected a number")
                if base_type(hint) is int and not isinstance(v, (int, np.integer)):
                    raise ConfigError(f"{where} = {value!r}: expected an integer")
                if math.isnan(float(v)) or not lo <= float(v) <= hi:
                    raise ConfigError(f"{where} = {value!r}: allowed range is [{lo:g}, {hi:g}]")


def base_type(hint: Any) -> Any:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if typing.get_origin(hint) is typing.Union and args else hint
