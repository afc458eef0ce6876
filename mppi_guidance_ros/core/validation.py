"""Validation helpers shared by scenario files, the CLI and the ROS nodes.

Every error names the field and the offending value in one line.
"""

from __future__ import annotations

import math


MAX_MESSAGE = 400  # characters of an error message; a longer one keeps its head and tail


class ConfigError(ValueError):
    """A bad configuration value. The message names the field and the value (one line, at most
    :data:`MAX_MESSAGE` characters: a huge value is shown by its head and tail)."""

    def __init__(self, message="", *args):
        message = " ".join(str(message).splitlines())
        if len(message) > MAX_MESSAGE:
            message = f"{message[:MAX_MESSAGE - 120]} ...[{len(message)} characters]... {message[-80:]}"
        super().__init__(message, *args)


def check_keys(cfg: dict, allowed, where: str) -> None:
    """Refuse unknown keys in a mapping."""
    unknown = sorted(set(cfg) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} "
                          f"(allowed: {', '.join(sorted(allowed))})")


def number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {v!r}")
    try:
        return float(v)
    except OverflowError:  # an integer of hundreds of digits
        raise ConfigError(f"{where}: an integer of {v.bit_length()} bits is out of range") from None


def finite(v, where: str) -> float:
    v = number(v, where)
    if not math.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {v!r}")
    return v


def positive(v, where: str) -> float:
    v = finite(v, where)
    if v <= 0.0:
        raise ConfigError(f"{where}: must be > 0, got {v!r}")
    return v


def non_negative(v, where: str) -> float:
    v = finite(v, where)
    if v < 0.0:
        raise ConfigError(f"{where}: must be >= 0, got {v!r}")
    return v


def positive_int(v, where: str, maximum: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}: expected an integer, got {v!r}")
    if v <= 0:
        raise ConfigError(f"{where}: must be > 0, got {v!r}")
    if maximum is not None and v > maximum:
        raise ConfigError(f"{where}: must be <= {maximum}, got {v!r}")
    return v


def pair(v, where: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ConfigError(f"{where}: expected a pair [x, y], got {v!r}")
    return finite(v[0], f"{where}[0]"), finite(v[1], f"{where}[1]")


def choice(v, options, where: str) -> str:
    if v not in options:
        raise ConfigError(f"{where}: unknown value {v!r} (expected one of {', '.join(options)})")
    return v
