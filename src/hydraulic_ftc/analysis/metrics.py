"""Metrics: pure functions of recorded results (SI in, engineering units out where named)."""

from __future__ import annotations

import numpy as np

from hydraulic_ftc.config.units import PER_BAR


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def position_error(data: dict[str, np.ndarray], measured: bool = False) -> np.ndarray:
    """x_ref - x [m]; of the measured position when ``measured``."""
    return data["x_ref"] - (data["x_meas"] if measured else data["x"])


def tracking_summary(data: dict[str, np.ndarray], skip_s: float = 0.0) -> dict[str, float]:
    """RMS / max position error [mm] (true and measured), pressure extremes [bar]."""
    t = data["t"]
    m = t >= t[0] + skip_s
    e = position_error(data)[m]
    em = position_error(data, measured=True)[m]
    out = {
        "rms_position_error_mm": 1e3 * rms(e),
        "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
        "rms_measured_position_error_mm": 1e3 * rms(em),
        "max_measured_position_error_mm": 1e3 * float(np.max(np.abs(em))),
        "max_abs_valve_command_test": float(np.max(np.abs(data["u_t"][m]))),
        "max_abs_valve_command_load": float(np.max(np.abs(data["u_l"][m]))),
    }
    for c in ("p1", "p2", "p3", "p4"):
        out[f"min_{c}_bar"] = PER_BAR * float(np.min(data[c][m]))
        out[f"max_{c}_bar"] = PER_BAR * float(np.max(data[c][m]))
    return out
