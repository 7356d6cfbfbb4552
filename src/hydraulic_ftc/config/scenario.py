"""Scenarios as data: trajectory, duration, seed, initial estimates, fault time profiles.

Units are in the key names. Physical faults act on the plant (leakage areas, air ratio,
supply pressure, disturbance force); force-related faults are *emulated* by the load
cylinder (app. B): the emulated mass and friction are added by the force controller, or
directly to the plant in ``load_mode = "ideal"`` (so force-controller effects can be told
apart from IARC effects, ch. 12.7). The ``[signals]`` keys, their units, ranges, defaults
and where each acts are the fault catalogue's (:mod:`hydraulic_ftc.config.fault_catalogue`,
``hftc faults``); this module repeats none of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, create_model, model_validator

from hydraulic_ftc import faults
from hydraulic_ftc.config import fault_catalogue as fc
from hydraulic_ftc.config.bench import STRICT
from hydraulic_ftc.config.iarc import InitialEstimates
from hydraulic_ftc.config.loader import DATA_DIR, is_path, load_model, validate_dict
from hydraulic_ftc.errors import ConfigError

SCENARIO_DIR = DATA_DIR / "scenarios"


# one optional time profile per fault class of the catalogue (config/fault_catalogue.py:
# keys, units, ranges and defaults live there, once); a missing entry keeps its default
Signals = create_model(
    "Signals",
    __config__=STRICT,
    __doc__="Time profiles (see :mod:`hydraulic_ftc.faults`), one per fault class of "
            ":mod:`hydraulic_ftc.config.fault_catalogue`; a missing entry keeps its default.",
    __module__=__name__,
    **{f.signal: (faults.Profile | None, Field(
        default=None, description=f"{f.label} [{f.unit}], {f.range_text}: {f.description}"))
       for f in fc.CATALOGUE},
)


# mismatch factor: (bench sections and fields it multiplies)
MISMATCH_FIELDS = {
    "test_valve_flow_gain": (("test_valve", "rated_flow_l_min"),),
    "load_valve_flow_gain": (("load_valve", "rated_flow_l_min"),),
    "test_dead_volumes": (("test_cylinder", "dead_volume_piston_l"),
                          ("test_cylinder", "dead_volume_rod_l")),
    "load_dead_volumes": (("load_cylinder", "dead_volume_piston_l"),
                          ("load_cylinder", "dead_volume_rod_l")),
    "bulk_modulus": (("fluid", "bulk_modulus_bar"),),
    "viscous_friction": (("mechanics", "viscous_friction_ns_m"),),
    "coulomb_friction": (("mechanics", "coulomb_friction_n"),),
    "moving_mass": (("mechanics", "moving_mass_kg"),),
}


class SensorFaults(BaseModel):
    """Sensor failures during a run (issue 13): from ``velocity_fails_at_s`` on, the velocity
    sensor reads 0 (a dead sensor / broken cable: 0 V) or NaN (the acquisition flags it)."""

    model_config = STRICT

    velocity_fails_at_s: float = Field(gt=0, description="time the velocity sensor fails [s]")
    velocity_failed_reads: Literal["zero", "nan"] = Field(
        default="zero", description="what the failed sensor reads from then on")


def _factor(desc: str):
    return Field(default=1.0, gt=0, le=10, description=desc)


class Mismatch(BaseModel):
    """How the PLANT differs from the bench the controller is built from (issue 10 item 1).

    Every ``*_factor`` multiplies the controller's bench value to give the plant's
    (``plant = factor * controller``; 0.85 = the plant's valve passes 15 % less flow than
    the controller believes). ``extra_delay_samples`` adds command delay to the plant's
    (the controller has no delay model; the simulator's delay line grows).
    """

    model_config = STRICT

    test_valve_flow_gain_factor: float = _factor("test valve rated flow (flow gain) [-]")
    load_valve_flow_gain_factor: float = _factor("load valve rated flow (flow gain) [-]")
    test_dead_volumes_factor: float = _factor("both test-cylinder dead volumes [-]")
    load_dead_volumes_factor: float = _factor("both load-cylinder dead volumes [-]")
    bulk_modulus_factor: float = _factor("pure-oil bulk modulus [-]")
    viscous_friction_factor: float = Field(default=1.0, ge=0, le=10,
                                           description="viscous friction B [-]")
    coulomb_friction_factor: float = Field(default=1.0, ge=0, le=10,
                                           description="Coulomb friction F_c [-]")
    moving_mass_factor: float = _factor("the bench's own moving mass [-]")
    extra_delay_samples: int = Field(default=0, ge=0, le=10,
                                     description="command delay added to the plant [samples]")

    def is_identity(self) -> bool:
        return self.extra_delay_samples == 0 and all(
            getattr(self, f"{k}_factor") == 1.0 for k in MISMATCH_FIELDS)

    def factors(self) -> dict[str, float]:
        return {f"{k}_factor": float(getattr(self, f"{k}_factor")) for k in MISMATCH_FIELDS}


def apply_mismatch(bench, mismatch: Mismatch | dict, where: str = "mismatch"):
    """The plant bench: ``bench`` (the controller's) with the mismatch applied, re-validated.

    A result outside the bench file's limits is a ConfigError naming the mismatch field and
    the bench field (``mismatch.extra_delay_samples: sensors.control_delay_samples = 12 ...``).
    """
    from hydraulic_ftc.config.bench import Bench

    if isinstance(mismatch, dict):
        mismatch = validate_dict(Mismatch, mismatch, source=where)
    data = bench.model_dump()
    for key, targets in MISMATCH_FIELDS.items():
        f = getattr(mismatch, f"{key}_factor")
        for section, name in targets:
            data[section][name] = data[section][name] * f
    data["sensors"]["control_delay_samples"] += mismatch.extra_delay_samples
    return validate_dict(Bench, data, source=f"{where} (the plant bench it gives)")


class Scenario(BaseModel):
    model_config = STRICT

    name: str
    description: str = ""
    trajectory: str = Field(description="trajectory name (trajectories.TRAJECTORY_NAMES)")
    duration_s: float = Field(gt=0)
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    load_mode: Literal["force_controller", "ideal"] = "force_controller"
    initial_estimates: InitialEstimates
    signals: Signals = Signals()
    # the plant relative to the controller's bench (None: the plant is that bench)
    mismatch: Mismatch | None = None
    sensor_faults: SensorFaults | None = None
    thesis_reference: str = ""

    @model_validator(mode="after")
    def _trajectory_known(self) -> Scenario:
        from hydraulic_ftc.config.defaults import TRAJECTORY_NAMES

        if self.trajectory not in TRAJECTORY_NAMES:
            raise ValueError(f"trajectory: {self.trajectory!r} is not one of {TRAJECTORY_NAMES}")
        return self

    def injected(self, dt: float = 1e-3) -> list[tuple[fc.FaultClass, float, float]]:
        """(fault class, smallest, largest value) of each signal the scenario sets, over
        its duration on a ``dt`` grid (catalogue order; reports label them)."""
        t = np.arange(int(round(self.duration_s / dt)) + 1) * dt
        sig = self.sampled(t)
        return [(f, float(sig[f.signal].min()), float(sig[f.signal].max()))
                for f in fc.CATALOGUE if getattr(self.signals, f.signal) is not None]

    def sampled(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Every signal on the grid ``t`` (units of the key names), range-checked."""
        out = {}
        for f in fc.CATALOGUE:
            prof = getattr(self.signals, f.signal)
            if prof is None and f.default is None:  # the bench file's value
                continue
            arr = faults.sample(prof, t, default=f.default)
            bad = f.out_of_range(float(arr.min()), float(arr.max()))  # NaN: refused too
            if bad:
                raise ConfigError(f"scenario {self.name!r}: signals.{f.signal}: {bad}")
            out[f.signal] = arr
        return out


def scenario_path(name_or_path: str | Path) -> Path:
    """A path if it has a suffix or a folder separator (config.loader.is_path), else the
    shipped scenario ``data/scenarios/NAME.toml`` (even if a file NAME exists here)."""
    if is_path(name_or_path):
        return Path(name_or_path)
    return SCENARIO_DIR / f"{name_or_path}.toml"


def list_scenarios() -> list[str]:
    return sorted(f.stem for f in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = scenario_path(name_or_path)
    if not path.is_file():
        raise ConfigError(
            f"scenario {str(name_or_path)!r} not found; shipped scenarios: "
            f"{', '.join(list_scenarios())}"
        )
    return load_model(Scenario, path)
