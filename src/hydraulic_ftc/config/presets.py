"""Preset names -> typed settings: gains, ranges, design bounds, estimator (data/presets).

A name is a shipped preset (``ga``, ``table_9_2``, ...: ``data/presets/<kind>_<name>.toml``)
or a path to a TOML file. The CLI, the campaign, tuning and the runtime resolve names here,
so every driver validates a preset the same way (the models of :mod:`config.iarc` and
:mod:`config.estimator`).
"""

from __future__ import annotations

from pathlib import Path

# The defaults of every driver: config/defaults.py (importable without pydantic, for the CLI)
from hydraulic_ftc.config.defaults import (
    DEFAULT_ESTIMATOR,
    DEFAULT_GAINS,
    DEFAULT_INPUT_FILTER_HZ,
    DEFAULT_RANGES,
)
from hydraulic_ftc.config.estimator import EstimatorSettings, load_estimator
from hydraulic_ftc.config.iarc import (
    PRESET_DIR,
    DesignBounds,
    IarcSettings,
    _preset_path,
    list_presets,
    load_bounds,
    load_gains,
)
from hydraulic_ftc.config.loader import load_model
from hydraulic_ftc.errors import ConfigError

__all__ = ["DEFAULT_ESTIMATOR", "DEFAULT_GAINS", "DEFAULT_RANGES", "DEFAULT_INPUT_FILTER_HZ",
           "estimator_preset",
           "estimator_preset_path", "iarc_settings", "list_presets",
           "preset_path"]


def preset_path(kind: str, name_or_path: str | Path) -> Path:
    """File of preset ``name_or_path`` of ``kind`` (gains, ranges, design, estimator)."""
    return _preset_path(kind, name_or_path)


def estimator_preset_path(name: str) -> str:
    """Path of an estimator preset name (``cutoff_4hz``, ``table_8_3``, ``ga``) or file."""
    return str(preset_path("estimator", name))


def estimator_preset(name: str | Path | EstimatorSettings | None) -> EstimatorSettings | None:
    """Estimator settings from a preset name, a file or an object; None stays None
    (= the table 8.3 preset where the settings are used)."""
    if name is None or isinstance(name, EstimatorSettings):
        return name
    path = preset_path("estimator", name)
    if not path.is_file():
        raise ConfigError(f"estimator preset {str(name)!r} not found (no file {path}); "
                          f"shipped: {', '.join(list_presets('estimator'))}")
    return load_estimator(path)


def iarc_settings(gains="table_9_2", ranges="table_9_1", design="default",
                  coulomb_velocity_mm_s: float = 5.0,
                  input_filter_hz: float = DEFAULT_INPUT_FILTER_HZ,
                  pressure_filter_hz: float | None = None, filter_reference: bool = True,
                  pressure_drop_min_bar: float = 5.0,
                  acceleration_estimate: str | None = None,
                  valve_leakage_model: bool = True) -> IarcSettings:
    """IARC settings from presets (names in data/presets or paths to TOML files).

    ``acceleration_estimate`` None: the gain set's own (``Gains.acceleration_estimate``, the
    law form it was tuned for), else the thesis's ``"model"``."""
    g = gains if not isinstance(gains, str) else load_gains(gains)
    b = ranges if not isinstance(ranges, str) else load_bounds(ranges)
    d = design if isinstance(design, DesignBounds) else load_model(
        DesignBounds, PRESET_DIR / f"design_{design}.toml" if design == "default" else design)
    return IarcSettings(gains=g, bounds=b, design=d,
                        coulomb_velocity_mm_s=coulomb_velocity_mm_s,
                        input_filter_hz=input_filter_hz,
                        pressure_filter_hz=_pick(pressure_filter_hz, g.pressure_filter_hz,
                                                 input_filter_hz),
                        filter_reference=filter_reference,
                        pressure_drop_min_bar=pressure_drop_min_bar,
                        acceleration_estimate=_pick(acceleration_estimate,
                                                    g.acceleration_estimate, "model"),
                        valve_leakage_model=valve_leakage_model)


def _pick(*values):
    return next(v for v in values if v is not None)
