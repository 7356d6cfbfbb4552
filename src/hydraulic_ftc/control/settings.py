"""Typed settings of the controllers (Python side): what :func:`control.api.build` reads."""

from __future__ import annotations

from dataclasses import dataclass, field

from hydraulic_ftc.config.iarc import IarcSettings, InitialEstimates
from hydraulic_ftc.config.presets import (
    DEFAULT_ESTIMATOR,
    DEFAULT_INPUT_FILTER_HZ,
    estimator_preset,
    iarc_settings,
)
from hydraulic_ftc.control import force
from hydraulic_ftc.errors import ConfigError


@dataclass
class IarcOptions:
    """What an IARC run needs besides the bench: settings, estimator, initial estimates."""

    settings: IarcSettings = field(default_factory=iarc_settings)
    initial: InitialEstimates | None = None
    estimator: object | None = None  # EstimatorSettings; None = the table 8.3 preset
    estimate: bool = True
    force_preset: str = "thesis"  # control.force.PRESETS: thesis (E.1) | aau_redesign | ...
    observer: object | None = None  # ObserverSettings or preset name; None = "kalman"

    @property
    def force_controller(self) -> force.PILead:
        if self.force_preset not in force.PRESETS:
            raise ConfigError(f"unknown force controller {self.force_preset!r}; "
                              f"known: {', '.join(force.PRESETS)}")
        return force.PRESETS[self.force_preset]

    @property
    def force_c2d(self) -> str:  # ZOH reproduces the thesis's (E.2); docs/linear.md
        return force.PRESET_C2D[self.force_preset]


def iarc_options(gains="robust", ranges="table_9_1", estimator: str | None = DEFAULT_ESTIMATOR,
                 force_controller: str = "thesis",
                 input_filter_hz: float = DEFAULT_INPUT_FILTER_HZ,
                 pressure_filter_hz: float | None = None,
                 initial: InitialEstimates | None = None,
                 observer: str | None = None) -> IarcOptions:
    """IARC options from preset names (the campaign's defaults); validated here."""
    settings = iarc_settings(gains=gains, ranges=ranges, input_filter_hz=input_filter_hz,
                             pressure_filter_hz=pressure_filter_hz)
    from hydraulic_ftc.config.observer import load_observer

    out = IarcOptions(settings=settings, estimator=estimator_preset(estimator),
                      force_preset=force_controller, initial=initial,
                      observer=load_observer(observer))
    _ = out.force_controller  # validate the name now
    return out
