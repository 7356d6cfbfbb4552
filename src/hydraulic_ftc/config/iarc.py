"""Typed settings of the IARC control law (thesis ch. 7.1, 7.3.3, tables 8.1, 8.2, 9.1, 9.2).

Units are SI inside; the TOML files use the thesis's units where they differ and say so in
the key (``bulk_modulus_bar``, ``leak_l_min``). The normalisation scales of the GA tables are
applied in the files (``k1 = 76.5 * 0.05`` is stored as 3.825).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from hydraulic_ftc.config.bench import STRICT, StrictFloat
from hydraulic_ftc.config.loader import DATA_DIR, is_path, load_model
from hydraulic_ftc.config.units import BAR, L_MIN

PRESET_DIR = DATA_DIR / "presets"

THETA_NAMES = ("mass", "viscous", "coulomb", "d1n", "theta5", "d21n", "d22n")
THETA_UNITS = ("kg", "Ns/m", "N", "N", "1/Pa", "m3/s", "m3/s")


class _Strict(BaseModel):
    model_config = STRICT  # no string conversion, no NaN / infinity (config.bench)


class MassSchedule(_Strict):
    """Gains scheduled on the mass estimate theta1_hat (beyond the thesis; docs/iarc.md
    "Gains scheduled on the mass estimate"). Part of a gain set: the values belong to it."""

    damping_floor_kg: float = Field(
        default=0.0, ge=0, le=1e5, allow_inf_nan=False,
        description="below this mass estimate the velocity gain k2 grows by "
                    "damping_floor_rate_1_s x (floor - theta1_hat) [kg]; 0: off")
    damping_floor_rate_1_s: float | None = Field(
        default=None, gt=0, le=1e4, allow_inf_nan=False,
        description="damping added per kg below the floor [N s/m per kg = 1/s]; None: k1 "
                    "(the damping theta1 k1 + k2 of a floor-kg load is kept)")
    k_scale_light_1_m: float = Field(
        default=0.0, ge=0, le=1e6, allow_inf_nan=False,
        description="k_scale of (7.118) at a mass estimate <= light_mass_kg; 0: off")
    light_mass_kg: float = Field(default=2000.0, ge=0, allow_inf_nan=False,
                                 description="at and below: k_scale_light_1_m [kg]")
    full_mass_kg: float = Field(default=4000.0, ge=0, allow_inf_nan=False,
                                description="at and above: the gains' k_scale [kg]; between, "
                                            "1/k_scale is interpolated linearly")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.light_mass_kg < self.full_mass_kg:
            raise ValueError(f"light_mass_kg ({self.light_mass_kg}) must be below "
                             f"full_mass_kg ({self.full_mass_kg})")
        return self


class Gains(_Strict):
    """Linear gains k1..k3, the z2 scaling k_scale (7.118) and the robust-term widths."""

    name: str = "gains"
    k1_1_s: float = Field(gt=0, description="position gain k1 [1/s] (7.9)")
    k2_ns_m: float = Field(gt=0, description="velocity gain k2 [Ns/m] (7.17)")
    k3_m2_sn: float = Field(gt=0, description="force gain k3 [m2/(s N)] (7.48)")
    k_scale_1_m: float = Field(gt=0, description="z2 weight k_scale [1/m] (7.118)")
    eps2: float = Field(gt=0, description="epsilon_2 [N m/s] (7.21)")
    eps3: float = Field(gt=0, description="epsilon_3 [N m2/s] (7.53)")
    pressure_filter_hz: float | None = Field(
        default=None, ge=0, description="tuned pressure input filter [Hz] (None: as x, v)"
    )
    acceleration_estimate: Literal["model", "none"] | None = Field(
        default=None, description="the law form these gains are for (IarcSettings."
                                  "acceleration_estimate); None: the thesis's 'model'")
    mass_schedule: MassSchedule | None = Field(
        default=None, description="gains scheduled on the mass estimate; None: fixed gains "
                                  "(the thesis)")
    source: str = ""


class Bounds(_Strict):
    """[min, max] of each uncertain parameter (tables 8.1 / 9.1), in the thesis's units."""

    name: str = "ranges"
    mass_kg: tuple[StrictFloat, StrictFloat] = Field(strict=False)
    viscous_ns_m: tuple[StrictFloat, StrictFloat] = Field(strict=False)
    coulomb_n: tuple[StrictFloat, StrictFloat] = Field(strict=False)
    d1n_n: tuple[StrictFloat, StrictFloat] = Field(strict=False)
    bulk_modulus_bar: tuple[StrictFloat, StrictFloat] = Field(strict=False,
        description="[min, max] of beta [bar]; theta5 = 1/beta spans [1/max, 1/min]"
    )
    d21n_l_min: tuple[StrictFloat, StrictFloat] = Field(strict=False)
    d22n_l_min: tuple[StrictFloat, StrictFloat] = Field(strict=False)

    @model_validator(mode="after")
    def _ordered(self) -> Bounds:
        for f in ("mass_kg", "viscous_ns_m", "coulomb_n", "d1n_n", "bulk_modulus_bar",
                  "d21n_l_min", "d22n_l_min"):
            lo, hi = getattr(self, f)
            if not lo < hi:
                raise ValueError(f"{f}: need min < max, got [{lo}, {hi}]")
        if self.mass_kg[0] <= 0 or self.bulk_modulus_bar[0] <= 0:
            raise ValueError("mass_kg and bulk_modulus_bar must be positive")
        return self

    def si(self) -> tuple[np.ndarray, np.ndarray]:
        """theta_min, theta_max (7 values, SI)."""
        lo = np.array([
            self.mass_kg[0], self.viscous_ns_m[0], self.coulomb_n[0], self.d1n_n[0],
            1.0 / (self.bulk_modulus_bar[1] * BAR), self.d21n_l_min[0] * L_MIN,
            self.d22n_l_min[0] * L_MIN,
        ])
        hi = np.array([
            self.mass_kg[1], self.viscous_ns_m[1], self.coulomb_n[1], self.d1n_n[1],
            1.0 / (self.bulk_modulus_bar[0] * BAR), self.d21n_l_min[1] * L_MIN,
            self.d22n_l_min[1] * L_MIN,
        ])
        return lo, hi


class DesignBounds(_Strict):
    """Signal bounds that size the robust gains h2 (7.24) and h3 (7.55).

    The thesis defines h2, h3 from phi_max but gives no numbers for phi_max; these bounds
    are the chosen "max" values (documented in docs/iarc.md).
    """

    acceleration_max_m_s2: float = Field(gt=0, description="max |reference acceleration|")
    velocity_max_m_s: float = Field(gt=0, description="max |velocity|")
    velocity_error_max_m_s: float = Field(ge=0, description="max |x2 - v_ref|")
    jerk_max_m_s3: float = Field(ge=0, description="max |reference jerk|")
    acceleration_estimate_error_max_m_s2: float = Field(
        ge=0, description="max |x2_hat_dot - x2_dot|, sizes alpha_2u (7.36), (7.55)"
    )
    d1_max_n: float = Field(ge=0, description="max |D1 tilde| (7.24) [N]")
    d2_flow_max_l_min: float = Field(ge=0, description="unmodelled flow bounding D2 tilde")


class IarcSettings(_Strict):
    """Everything the IARC law needs besides the bench geometry and the estimator."""

    gains: Gains
    bounds: Bounds
    design: DesignBounds
    coulomb_velocity_mm_s: float = Field(
        gt=0, description="k_c of S(x2) = tanh(x2 / k_c) in the control law [mm/s]"
    )
    input_filter_hz: float = Field(
        ge=0, description="1st-order low-pass on the IARC's measured x, v (11.2); 0 = off"
    )
    pressure_filter_hz: float = Field(
        ge=0, description="1st-order low-pass on the IARC's measured pressures; 0 = off"
    )
    filter_reference: bool = Field(
        description="pass the reference through the x/v filter too (removes its delay)"
    )
    pressure_drop_min_bar: float = Field(gt=0, description="floor of sqrt(dp) in (7.58)")
    acceleration_estimate: Literal["model", "none"] = Field(
        default="model",
        description="x2_dot in the calculable derivative (7.35): 'model' = (7.44) on the law's "
                    "filtered inputs (the thesis); 'none' = left out, covered by h3 "
                    "(docs/iarc.md 'Acceleration estimate')")
    valve_leakage_model: bool = Field(
        default=True,
        description="the test valve's laminar leakage (C.2.1, bench test_valve.leakage_l_min) "
                    "in the law's valve inversion (7.56)-(7.58) and the estimator's valve "
                    "flows (7.71)-(7.72); False: left out, as in the thesis "
                    "(docs/iarc.md 'Valve leakage')")


class InitialEstimates(_Strict):
    """theta_hat(0) in the thesis's units (tables 8.1, 11.1)."""

    mass_kg: float = Field(gt=0)
    viscous_ns_m: float
    coulomb_n: float
    d1n_n: float
    bulk_modulus_bar: float = Field(gt=0)
    d21n_l_min: float
    d22n_l_min: float

    def si(self) -> np.ndarray:
        return np.array([
            self.mass_kg, self.viscous_ns_m, self.coulomb_n, self.d1n_n,
            1.0 / (self.bulk_modulus_bar * BAR), self.d21n_l_min * L_MIN, self.d22n_l_min * L_MIN,
        ])


def _preset_path(kind: str, name_or_path: str | Path) -> Path:
    """A path if it has a suffix or a folder separator (config.loader.is_path), else the
    shipped preset ``data/presets/KIND_NAME.toml`` (even if a file NAME exists here)."""
    if is_path(name_or_path):
        return Path(name_or_path)
    return PRESET_DIR / f"{kind}_{name_or_path}.toml"


def list_presets(kind: str) -> list[str]:
    return sorted(f.stem[len(kind) + 1:] for f in PRESET_DIR.glob(f"{kind}_*.toml"))


def _load_preset(model, kind: str, name_or_path: str | Path):
    from hydraulic_ftc.errors import ConfigError

    path = _preset_path(kind, name_or_path)
    if not path.is_file():
        raise ConfigError(f"{kind} preset {str(name_or_path)!r} not found (no file {path}); "
                          f"shipped: {', '.join(list_presets(kind))}")
    return load_model(model, path)


def load_gains(name_or_path: str | Path = "table_9_2") -> Gains:
    return _load_preset(Gains, "gains", name_or_path)


def load_bounds(name_or_path: str | Path = "table_9_1") -> Bounds:
    return _load_preset(Bounds, "ranges", name_or_path)
