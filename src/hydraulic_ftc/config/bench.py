"""Typed, validated model of the AAU test bench (thesis ch. 1.2, 5.1, app. C).

Field names carry their unit when it is not SI (``piston_diameter_mm``). Conversion to SI
happens only in :mod:`hydraulic_ftc.config.derived`; the rest of the code works in SI.
Every model forbids unknown keys, so a typo in a TOML file is an error, not a silent default.
"""

from __future__ import annotations

import warnings
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hydraulic_ftc.config.io import IoMap
from hydraulic_ftc.errors import HftcWarning

# strict: a string such as "80.0" or "yes" is not converted; NaN and infinity are refused
STRICT = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
# an item of a list/tuple field (TOML arrays are lists; the container itself is lax)
StrictFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class PlausibilityWarning(HftcWarning):
    """A bench value that is allowed but looks like a unit mix-up (metres for millimetres,
    MPa for bar); the CLI prints it as one line."""


# below these a value in the field's unit cannot be meant (a servo cylinder of 0.08 mm bore
# is 0.08 m written into a millimetre field): refused with the unit named
MIN_BORE_MM = 1.0
MIN_STROKE_MM = 1.0


def plausibility_warnings(bench: Bench) -> list[str]:
    """Values inside the fields' bounds that are likely a unit mix-up (one line each)."""
    out = []
    for name in ("test_cylinder", "load_cylinder"):
        c = getattr(bench, name)
        if c.piston_diameter_mm < 10.0:
            out.append(f"{name}.piston_diameter_mm = {c.piston_diameter_mm:g} mm: a very "
                       "small bore; the field is in millimetres")
        if c.stroke_mm < 10.0:
            out.append(f"{name}.stroke_mm = {c.stroke_mm:g} mm: a very short stroke; the "
                       "field is in millimetres")
        for f in ("dead_volume_piston_l", "dead_volume_rod_l"):
            v = getattr(c, f)
            if v > 100.0:
                out.append(f"{name}.{f} = {v:g} L: above 100 L; the field is in litres "
                           "(a value in mL or cm3?)")
    if bench.supply.supply_pressure_bar < 10.0:
        out.append(f"supply.supply_pressure_bar = {bench.supply.supply_pressure_bar:g} bar: "
                   "below 10 bar; the field is in bar (a value in MPa?)")
    if bench.fluid.bulk_modulus_bar < 1000.0:
        out.append(f"fluid.bulk_modulus_bar = {bench.fluid.bulk_modulus_bar:g} bar: below "
                   "1000 bar (oil is 10 000-18 000); the field is in bar (a value in MPa?)")
    for name in ("test_valve", "load_valve"):
        v = getattr(bench, name)
        if v.rated_flow_l_min < 0.5:
            out.append(f"{name}.rated_flow_l_min = {v.rated_flow_l_min:g} L/min: below "
                       "0.5 L/min; the field is in L/min (a value in m3/s?)")
    return out


class _Strict(BaseModel):
    """Unknown keys, strings for numbers, NaN and infinity are refused. Upper bounds are
    generous plausibility limits (an order of magnitude or more beyond any servo bench);
    they keep every derived quantity finite."""

    model_config = STRICT


class Cylinder(_Strict):
    """A differential cylinder: piston side is chamber 1 (3), rod side chamber 2 (4)."""

    piston_diameter_mm: float = Field(gt=0, le=2000, description="piston diameter [mm] (1.2)")
    rod_diameter_mm: float = Field(gt=0, le=2000, description="rod diameter [mm] (1.2)")
    stroke_mm: float = Field(gt=0, le=1e4, description="full stroke [mm] (1.2)")
    dead_volume_piston_l: float = Field(
        gt=0, le=1e3, description="hose + end dead volume on the piston side [L]; chosen (5.6)"
    )
    dead_volume_rod_l: float = Field(
        gt=0, le=1e3, description="hose + end dead volume on the rod side [L]; chosen (5.7)"
    )
    # port relief valves, one per chamber line to tank (not in the thesis; docs/model.md)
    relief_cracking_bar: float = Field(
        default=250.0, gt=0, le=1e4,
        description="port relief cracking pressure above tank [bar]; chosen",
    )
    relief_full_flow_bar: float = Field(
        default=280.0, gt=0, le=1e4,
        description="pressure above tank at which the relief passes relief_full_flow_l_min [bar]",
    )
    relief_full_flow_l_min: float = Field(
        default=40.0, ge=0, le=1e5,
        description="relief flow at relief_full_flow_bar [L/min]; linear override; 0 = no relief",
    )

    @model_validator(mode="after")
    def _rod_smaller_than_piston(self) -> Cylinder:
        for f, lo in (("piston_diameter_mm", MIN_BORE_MM), ("stroke_mm", MIN_STROKE_MM)):
            v = getattr(self, f)
            if v < lo:
                raise ValueError(
                    f"{f} = {v:g} is below {lo:g} mm: the field is in millimetres (a value "
                    f"in metres? {v:g} m = {v * 1e3:g} mm)")
        if self.rod_diameter_mm >= self.piston_diameter_mm:
            raise ValueError(
                f"rod_diameter_mm ({self.rod_diameter_mm}) must be smaller than "
                f"piston_diameter_mm ({self.piston_diameter_mm})"
            )
        if self.relief_full_flow_bar <= self.relief_cracking_bar:
            raise ValueError(
                f"relief_full_flow_bar ({self.relief_full_flow_bar}) must be above "
                f"relief_cracking_bar ({self.relief_cracking_bar})"
            )
        return self


class Valve(_Strict):
    """MOOG D633 servo valve: orifice flow (5.16)-(5.20), 2nd-order spool (5.21)."""

    rated_flow_l_min: float = Field(gt=0, le=1e5, description="rated flow Q_N [L/min] (5.18)")
    rated_pressure_drop_bar: float = Field(gt=0, le=1e3, description="rated drop p_N [bar] (5.18)")
    natural_frequency_rad_s: float = Field(gt=0, le=1e5, description="spool omega_n [rad/s] (5.21)")
    damping: float = Field(gt=0, le=100, description="spool damping ratio zeta [-] (5.21); chosen")
    leakage_l_min: float = Field(
        ge=0, le=1e3,
        description="nominal internal valve leakage [L/min] at leakage_ref_bar (C.2.1)"
    )
    leakage_ref_bar: float = Field(gt=0, le=1e3, description="pressure of the leakage rating [bar]")
    max_pressure_bar: float = Field(
        default=350.0, gt=0, le=1e4,
        description="rated operating pressure of ports P, A, B [bar] (MOOG D633 datasheet)",
    )


class Fluid(_Strict):
    """Oil with entrained air, (5.12)-(5.15)."""

    bulk_modulus_bar: float = Field(gt=0, le=1e5,
        description="pure-oil bulk modulus beta_F [bar] (5.12)")
    air_ratio: float = Field(
        ge=0, le=0.05, description="free air at atmospheric pressure eps_A0 [-] (5.15)"
    )
    adiabatic_constant: float = Field(gt=1, le=10, description="c_ad of air [-] (5.13)")
    density_kg_m3: float = Field(gt=0, le=1e5, description="oil density [kg/m3]; chosen")
    discharge_coefficient: float = Field(gt=0, le=1, description="C_d of leak orifices (5.9)")
    atmospheric_pressure_bar: float = Field(gt=0, le=10, description="p_atm, absolute [bar] (5.14)")
    laminar_transition_bar: float = Field(
        gt=0, le=100,
        description="orifice regularisation pressure drop [bar]; chosen (see docs/model.md)"
    )
    cavitation_air_floor: float = Field(
        ge=0, le=1e-3, description="minimum air ratio used for cavitation [-]; chosen"
    )
    cavitation_pressure_bar: float = Field(
        default=0.1, gt=0, lt=1.0,
        description="absolute pressure at which a chamber cavitates and opens a void [bar]; chosen",
    )


class Mechanics(_Strict):
    """Moving mass and friction of the rod assembly, (5.1)-(5.3)."""

    moving_mass_kg: float = Field(gt=0, le=1e6,
        description="M_eq of rod, pistons, seals [kg] (app. C)")
    viscous_friction_ns_m: float = Field(ge=0, le=1e8, description="B [Ns/m] (5.3)")
    coulomb_friction_n: float = Field(ge=0, le=1e7, description="F_c [N] (5.3)")
    coulomb_velocity_mm_s: float = Field(gt=0, le=1e4,
        description="k_c of tanh(v/k_c) [mm/s] (5.3)")
    end_stop_stiffness_n_m: float = Field(gt=0, le=1e12,
        description="end-stop spring [N/m]; chosen")
    end_stop_damping_ns_m: float = Field(ge=0, le=1e10,
        description="end-stop damper [Ns/m]; chosen")


class Supply(_Strict):
    supply_pressure_bar: float = Field(gt=0, le=400, description="p_s [bar] (1.2)")
    tank_pressure_bar: float = Field(ge=0, le=400, description="p_t, gauge [bar]; chosen")

    @model_validator(mode="after")
    def _tank_below_supply(self) -> Supply:
        if self.tank_pressure_bar >= self.supply_pressure_bar:
            raise ValueError("tank_pressure_bar must be below supply_pressure_bar")
        return self


class Leakage(_Strict):
    """Fault leakage orifices on the test cylinder (5.9)-(5.11); zero = needle valves closed."""

    internal_area_mm2: float = Field(ge=0, le=100, description="A_LeakInt [mm2] (5.9)")
    external_1_area_mm2: float = Field(ge=0, le=100, description="A_LeakExt1 [mm2] (5.10)")
    external_2_area_mm2: float = Field(ge=0, le=100, description="A_LeakExt2 [mm2] (5.11)")


class Sensors(_Strict):
    """Measurement model of ch. 10 and 11 (intro), app. E.2.1."""

    sample_rate_hz: float = Field(gt=0, le=1e6, description="control/sampling rate [Hz] (10)")
    position_sigma_mm: float = Field(ge=0, le=1e3, description="position noise sigma [mm] (11)")
    velocity_sigma_mm_s: float = Field(ge=0, le=1e5, description="velocity noise sigma [mm/s] (11)")
    test_pressure_sigma_bar: float = Field(ge=0, le=1e3,
        description="p1, p2 noise sigma [bar] (11)")
    load_pressure_sigma_bar: float = Field(ge=0, le=1e3,
        description="p3, p4 noise sigma [bar] (11)")
    pressure_rise_time_ms: float = Field(
        ge=0, le=1e4, description="10-90 % rise time of the pressure sensor lag [ms] (10)"
    )
    control_delay_samples: int = Field(ge=0, le=10, description="command delay [samples] (10)")
    velocity_sensor: bool = Field(
        default=True,
        description="the bench measures the rod velocity; false: the controller uses the "
                    "state observer's estimate (issue 13, docs/velocity_estimation.md)",
    )
    velocity_from_position: bool = Field(
        description="derive velocity from filtered, differentiated position (E.2.1)"
    )
    velocity_filter_hz: tuple[StrictFloat, StrictFloat] = Field(
        strict=False,
        description="the two low-pass corner frequencies of the differentiator [Hz] (E.2.1)"
    )

    @model_validator(mode="after")
    def _filter_positive(self) -> Sensors:
        nyq = self.sample_rate_hz / 2
        for f in self.velocity_filter_hz:
            if not 0 < f < nyq:
                raise ValueError(f"velocity_filter_hz values must be in (0, {nyq:g}) Hz "
                                 f"(half of sample_rate_hz = {self.sample_rate_hz:g}), got {f}")
        return self


class Simulation(_Strict):
    plant_substeps: int = Field(ge=1, le=1000, description="RK4 plant sub-steps per sample")


class Bench(_Strict):
    """The whole test bench: test cylinder + load cylinder on one rod, two valves."""

    name: str = "bench"
    test_cylinder: Cylinder
    load_cylinder: Cylinder
    test_valve: Valve
    load_valve: Valve
    fluid: Fluid
    mechanics: Mechanics
    supply: Supply
    leakage: Leakage
    sensors: Sensors
    simulation: Simulation
    io: IoMap = IoMap()  # channel map of the real-time runtime (config/io.py)

    @model_validator(mode="after")
    def _plausible_units(self) -> Bench:
        for msg in plausibility_warnings(self):
            warnings.warn(f"bench {self.name!r}: {msg}", PlausibilityWarning, stacklevel=2)
        return self

    @model_validator(mode="after")
    def _within_valve_ratings(self) -> Bench:
        for cyl_name, valve_name in (("test_cylinder", "test_valve"),
                                     ("load_cylinder", "load_valve")):
            cyl, valve = getattr(self, cyl_name), getattr(self, valve_name)
            if cyl.relief_full_flow_bar + self.supply.tank_pressure_bar > valve.max_pressure_bar:
                raise ValueError(
                    f"{cyl_name}.relief_full_flow_bar ({cyl.relief_full_flow_bar}) + tank "
                    f"pressure exceeds {valve_name}.max_pressure_bar ({valve.max_pressure_bar})"
                )
            if self.supply.supply_pressure_bar > valve.max_pressure_bar:
                raise ValueError(
                    f"supply.supply_pressure_bar ({self.supply.supply_pressure_bar}) exceeds "
                    f"{valve_name}.max_pressure_bar ({valve.max_pressure_bar})"
                )
        return self
