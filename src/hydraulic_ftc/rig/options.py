"""Checks of the rig commands' command-line options: one message each, naming the option.

Light on purpose (no pydantic, no numpy): the CLI imports it at start-up.
"""

from __future__ import annotations

import math

from hydraulic_ftc.errors import ConfigError


def check_port(value: int | None, option: str, allow_zero: bool = False) -> None:
    """A UDP/TCP port option: 1..65535 (0 too where it means "any free port")."""
    lo = 0 if allow_zero else 1
    if value is not None and not lo <= value <= 65535:
        raise ConfigError(f"{option}: a port is {lo}..65535, got {value}")


def check_seed(value: int | None, option: str = "--seed") -> None:
    if value is not None and not 0 <= value < 2**32:
        raise ConfigError(f"{option}: a noise seed is 0..{2**32 - 1}, got {value}")


def check_number(value: float | None, option: str, lo: float = 0.0, strict: bool = False,
                 hi: float = float("inf")) -> None:
    """A finite number >= lo (> lo with ``strict``) and <= hi, or an error naming the option."""
    if value is None:
        return
    ok = math.isfinite(value) and (value > lo if strict else value >= lo) and value <= hi
    if not ok:
        rel = ">" if strict else ">="
        raise ConfigError(f"{option}: expected a finite number {rel} {lo:g}"
                          + (f" and <= {hi:g}" if math.isfinite(hi) else "")
                          + f", got {value!r}")
