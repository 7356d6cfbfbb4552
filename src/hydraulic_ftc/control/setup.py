"""Build the parameter and state arrays of a controller from typed settings (Python side)."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field

import numpy as np

from hydraulic_ftc.config import Bench
from hydraulic_ftc.config.iarc import (
    PRESET_DIR,
    DesignBounds,
    IarcSettings,
    InitialEstimates,
    load_bounds,
    load_gains,
)
from hydraulic_ftc.config.loader import load_model
from hydraulic_ftc.control import force
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control.iarc import law_params
from hydraulic_ftc.dsp import c2d_tf, pad_ba
from hydraulic_ftc.errors import ConfigError


def iarc_settings(gains="table_9_2", ranges="table_9_1", design="default",
                  coulomb_velocity_mm_s: float = 5.0, input_filter_hz: float = 15.0,
                  pressure_filter_hz: float | None = None, filter_reference: bool = True,
                  pressure_drop_min_bar: float = 5.0) -> IarcSettings:
    """IARC settings from presets (names in data/presets or paths to TOML files)."""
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
                        pressure_drop_min_bar=pressure_drop_min_bar)


def _pick(*values):
    return next(v for v in values if v is not None)


@functools.lru_cache(maxsize=16)
def _feedforward_gain(bench_json: str) -> float:
    return force.velocity_feedforward_gain(Bench.model_validate_json(bench_json))


@dataclass
class IarcOptions:
    """What an IARC run needs besides the bench: settings, estimator, initial estimates."""

    settings: IarcSettings = field(default_factory=iarc_settings)
    initial: InitialEstimates | None = None
    estimator: object | None = None  # EstimatorSettings; None = the table 8.3 preset
    estimate: bool = True
    force_preset: str = "thesis"  # control.force.PRESETS: thesis (E.1) | aau_redesign | ...

    @property
    def force_controller(self) -> force.PILead:
        if self.force_preset not in force.PRESETS:
            raise ConfigError(f"unknown force controller {self.force_preset!r}; "
                              f"known: {', '.join(force.PRESETS)}")
        return force.PRESETS[self.force_preset]

    @property
    def force_c2d(self) -> str:  # ZOH reproduces the thesis's (E.2); docs/linear.md
        return force.PRESET_C2D[self.force_preset]


def iarc_arrays(bench: Bench, p: np.ndarray, dt: float, opt: IarcOptions):
    """(cp, cs0) of :func:`hydraulic_ftc.control.iarc_controller.iarc_step`."""
    s = opt.settings
    cp = np.zeros(ic.N_CP)
    cp[ic.P_LAW:ic.P_LAW + len(law_params(s, p))] = law_params(s, p)
    for name, fc, ob, oa in (("input_filter_hz", s.input_filter_hz, ic.P_IN_B, ic.P_IN_A),
                             ("pressure_filter_hz", s.pressure_filter_hz, ic.P_PR_B, ic.P_PR_A)):
        cp[ob:ob + 2], cp[oa:oa + 2] = _first_order(name, fc, dt)
    cp[ic.P_FILT_REF] = 1.0 if s.filter_reference else 0.0
    b, a = force.discretise(opt.force_controller, dt, method=opt.force_c2d)
    if len(b) > ic.N_LOAD:
        raise ConfigError(f"force controller of order {len(b) - 1} > {ic.N_LOAD - 1}")
    b, a = pad_ba(np.concatenate([b, np.zeros(ic.N_LOAD - len(b))]),
                  np.concatenate([a, np.zeros(ic.N_LOAD - len(a))]))
    cp[ic.P_LOAD_B:ic.P_LOAD_B + ic.N_LOAD] = b
    cp[ic.P_LOAD_A:ic.P_LOAD_A + ic.N_LOAD] = a
    cp[ic.P_KFF] = _feedforward_gain(bench.model_dump_json())
    cp[ic.P_KC_REF] = bench.mechanics.coulomb_velocity_mm_s * 1e-3
    from hydraulic_ftc.physics import indices as ix

    cp[ic.P_A3] = p[ix.A3]
    cp[ic.P_A4] = p[ix.A4]
    cp[ic.P_EST_ON] = 1.0 if opt.estimate else 0.0
    lo, hi = s.bounds.si()
    theta0 = opt.initial.si() if opt.initial is not None else None
    cp[ic.P_EST:ic.P_EST + est.N_EP] = est.params(opt.estimator, lo, hi, dt)
    cs = np.zeros(ic.N_CS)
    if theta0 is None:
        raise ConfigError("IARC needs initial estimates (scenario initial_estimates)")
    if np.any(theta0 < lo) or np.any(theta0 > hi):
        bad = [i for i in range(7) if not lo[i] <= theta0[i] <= hi[i]]
        raise ConfigError(f"initial estimates outside the parameter ranges: theta{bad}")
    cs[ic.S_THETA:ic.S_THETA + 7] = theta0
    est.set_initial(cp[ic.P_EST:ic.P_EST + est.N_EP], cs[ic.S_EST:ic.S_EST + est.N_ES], theta0)
    return cp, cs


def _first_order(name: str, fc: float, dt: float):
    """1st-order low-pass at ``fc`` Hz discretised by scipy (ZOH); fc = 0: pass-through."""
    if fc <= 0:
        return np.array([1.0, 0.0]), np.array([1.0, 0.0])
    if fc >= 0.5 / dt:
        raise ConfigError(f"{name} must be below the Nyquist frequency {0.5 / dt} Hz")
    tau = 1.0 / (2 * np.pi * fc)
    return c2d_tf([1.0], [tau, 1.0], dt, method="zoh")


def describe(opt: IarcOptions, cp: np.ndarray) -> dict:
    from hydraulic_ftc.control.iarc import IP_H2, IP_H3

    return {
        "gains": json.loads(opt.settings.gains.model_dump_json()),
        "ranges": opt.settings.bounds.name,
        "h2_N": float(cp[ic.P_LAW + IP_H2]),
        "h3_m2_s": float(cp[ic.P_LAW + IP_H3]),
        "input_filter_hz": opt.settings.input_filter_hz,
        "pressure_filter_hz": opt.settings.pressure_filter_hz,
        "filter_reference": opt.settings.filter_reference,
        "estimate": opt.estimate,
        "force_controller": opt.force_controller.as_dict(),
        "force_c2d": opt.force_c2d,
        "load_feedforward_gain": float(cp[ic.P_KFF]),
    }
