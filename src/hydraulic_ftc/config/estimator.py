"""Typed, validated settings of the three RLS estimators, thesis ch. 7.2 and table 8.3.

Everything is SI (the GA's normalisation scales of table 8.3 already applied in the preset
files); the only non-SI fields say their unit in the name (``velocity_gate_mm_s``).

* estimator 1: θ = [θ1, θ2, θ3, θ4] = [M, B, F_c, D1n]          (7.74), (7.77), (7.80)
* estimator 2: θ = [θ5, θ6] = [1/β, D21n]                       (7.75), (7.78), (7.81)
* estimator 3: θ = [θ5, θ7] = [1/β, D22n]                       (7.76), (7.79), (7.82)

The projection bounds θ_min/θ_max are not estimator settings: they are the uncertain
parameter ranges (table 8.1), which the control law's h2, h3 (8.5) use as well.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NamedTuple

import numpy as np
from pydantic import BaseModel, Field, model_validator

from hydraulic_ftc.config.bench import STRICT
from hydraulic_ftc.config.loader import DATA_DIR, load_model
from hydraulic_ftc.config.units import MM

PRESETS_DIR = DATA_DIR / "presets"
DEFAULT_ESTIMATOR = PRESETS_DIR / "estimator_table_8_3.toml"

_PosFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
# NaN fails gt=0; inf means "no limit"
_PosOrInf = Annotated[float, Field(gt=0, allow_inf_nan=True)]


class _Strict(BaseModel):
    model_config = STRICT  # no string conversion; NaN refused; inf only where allowed


class RlsArrays(NamedTuple):
    """What :func:`hydraulic_ftc.estimation.rls.rls_step` needs, SI, float64."""

    gamma0: np.ndarray  # diagonal of Γ(0), also the reset value (7.89)-(7.90)
    theta_dot_max: np.ndarray  # θ̇_M per parameter (7.91)
    nu: float  # ν (7.87)
    alpha: np.ndarray  # α_i [1/s] per parameter (7.88); all α unless alpha_per_parameter
    rho_max: float  # ρ_M (7.91)
    rho_min: float  # ρ_l (7.90)


class _Rls(_Strict):
    """Settings of one estimator; the list lengths are fixed by the subclasses."""

    nu: float = Field(ge=0, allow_inf_nan=False, description="normalisation factor ν [-] (7.87)")
    alpha: float = Field(ge=0, allow_inf_nan=False, description="forgetting factor α [1/s] (7.88)")
    rho_max: float = Field(gt=0, allow_inf_nan=True,
        description="maximum eigenvalue ρ_M of Γ (7.91); inf = off")
    rho_min: float = Field(
        ge=0, allow_inf_nan=False, description="covariance-reset eigenvalue ρ_l of Γ (7.90)"
    )
    alpha_per_parameter: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] | None = Field(
        default=None,
        description="vector forgetting: θ_i's information fades at its own α_i [1/s] "
        "(estimation.rls); one value per parameter; None = alpha for all (7.88)",
    )

    @model_validator(mode="after")
    def _rho_order(self):
        if not self.rho_min < self.rho_max:
            raise ValueError(
                f"rho_min ({self.rho_min}) must be smaller than rho_max ({self.rho_max})"
            )
        ap = self.alpha_per_parameter
        if ap is not None and len(ap) != len(self.gamma0):
            raise ValueError(f"alpha_per_parameter has {len(ap)} values, gamma0 has "
                             f"{len(self.gamma0)}")
        return self

    def arrays(self) -> RlsArrays:
        """The SI arrays and scalars for the compiled step."""
        return RlsArrays(
            gamma0=np.array(self.gamma0, dtype=np.float64),
            theta_dot_max=np.array(self.theta_dot_max, dtype=np.float64),
            nu=float(self.nu),
            alpha=np.array(self.alpha_per_parameter if self.alpha_per_parameter is not None
                           else [self.alpha] * len(self.gamma0), dtype=np.float64),
            rho_max=float(self.rho_max),
            rho_min=float(self.rho_min),
        )


class ForceEstimator(_Rls):
    """Estimator 1: θ = [M kg, B Ns/m, F_c N, D1n N], (7.74), (7.77)."""

    gamma0: list[_PosFinite] = Field(
        min_length=4, max_length=4, description="diag Γ1(0), SI (7.89); 4 values"
    )
    theta_dot_max: list[_PosOrInf] = Field(
        min_length=4,
        max_length=4,
        description="θ̇_M;1..4 [kg/s, Ns/m/s, N/s, N/s] (7.91); 4 values, inf allowed",
    )


class PressureEstimator(_Rls):
    """Estimator 2 or 3: θ = [θ5 1/Pa, θ6 or θ7 m³/s], (7.75)-(7.76), (7.78)-(7.79)."""

    gamma0: list[_PosFinite] = Field(
        min_length=2, max_length=2, description="diag Γ(0), SI (7.89); 2 values"
    )
    theta_dot_max: list[_PosOrInf] = Field(
        min_length=2,
        max_length=2,
        description="θ̇_M of [θ5 1/(Pa s), leakage m³/s²] (7.91); 2 values, inf allowed",
    )


class FlowGainEstimate(_Strict):
    """Estimators 2 and 3 also estimate the test valve's flow-gain factor κ (issue 10).

    The thesis's (7.2)-(7.3) take the valve flow Q1, Q2 from the controller's bench (7.56); a
    valve that passes κ x that flow leaves (1 − κ) Q A / V in y2, y3 (7.71)-(7.72), which the
    constant leak terms θ6, θ7 cannot take up. With this section each of estimators 2, 3 gets
    a third parameter θ8 = 1 − κ with regressor +(Q1 A1/V1)_f resp. +(Q2 A2/V2)_f:

        y2 = θ5 s x3f + θ6 (A1/V1)_f + θ8 (Q1 A1/V1)_f
        y3 = θ5 s x4f − θ7 (A2/V2)_f + θ8 (Q2 A2/V2)_f

    The two θ8 are fused by information weight like θ5, and the law's valve inversion
    (7.56)-(7.58) divides by κ̂ kq instead of kq."""

    gamma0: list[_PosFinite] = Field(
        min_length=2, max_length=2,
        description="Γ(0) of θ8 in estimators 2 and 3 [s/m⁴] (θ8 is 1, its regressor m²/s)")
    theta_dot_max: float = Field(gt=0, allow_inf_nan=True,
                                 description="rate limit of θ8 [1/s] (7.91); inf allowed")
    factor_min: float = Field(default=0.7, gt=0, lt=1, allow_inf_nan=False,
                              description="projection: κ̂ ≥ this [-]")
    factor_max: float = Field(default=1.3, gt=1, allow_inf_nan=False,
                              description="projection: κ̂ ≤ this [-]")
    start_factor: float = Field(
        default=1.0, ge=1, le=1e4, allow_inf_nan=False,
        description="θ8's Γ starts at start_factor × gamma0 and decays by the least-squares "
                    "update (7.89) to gamma0 as information accumulates [-]; 1: constant gain")


class ChangeReset(_Strict):
    """Estimator 1 takes a parameter as unknown again when its estimate departs from its own
    recent mean (issue 10, mass re-convergence).

    With forgetting α the estimate is a least-squares fit over about the last 1/α seconds:
    a fast α follows a mass step quickly but is noisy in between (the test-pressure noise
    alone spreads a 1 s fit of the mass by about 60 kg), a slow α is quiet but slow. With a
    slow α for the mass (``ForceEstimator.alpha_per_parameter``) this section makes it fast
    again after a change: while ``|θ̂_i − m_i| > threshold_i`` for a watched parameter, where
    m_i is θ̂_i low-passed with ``tau_s``, Γ1[i, i] += Γ1(0)[i, i] (the start value (7.89);
    the information on the other parameters is kept) and m ← θ̂. No reset is taken for
    ``hold_s`` afterwards and after the start, and none while any estimate departs by more
    than its ``veto`` (another parameter is changing: a friction step moves the mass
    estimate too) or a rate limit (7.91) binds; m follows θ̂ meanwhile (control.
    iarc_estimator.change_reset)."""
    threshold: list[_PosOrInf] = Field(
        min_length=4, max_length=4,
        description="departure of θ̂1..θ̂4 from their mean that restarts the fit [kg, Ns/m, N, "
                    "N]; inf = that parameter is not watched")
    veto: list[_PosOrInf] = Field(
        default=[np.inf] * 4, min_length=4, max_length=4,
        description="a departure of θ̂1..θ̂4 beyond this [kg, Ns/m, N, N] holds the reset: "
                    "another parameter is changing; inf = no veto")
    tau_s: float = Field(gt=0, allow_inf_nan=False,
                         description="time constant of the mean m the estimate is compared "
                                     "with [s]")
    hold_s: float = Field(ge=0, allow_inf_nan=False,
                          description="no reset for this long after a reset and after the "
                                      "start [s]")


class EstimatorSettings(_Strict):
    """The estimator of ch. 7.2: SVF cut-off, excitation gates, three RLS settings."""

    cutoff_hz: float = Field(
        default=15.0,
        gt=0,
        description="SVF Butterworth cut-off [Hz] (7.73); 1 Hz in ch. 7.2, 15 Hz in ch. 12",
    )
    velocity_gate_mm_s: float = Field(
        default=5.0,
        ge=0,
        description="no update while |x2f| < this [mm/s] (ch. 11.3.1); chosen, 1σ of the "
        "velocity noise (ch. 11)",
    )
    acceleration_gate_m_s2: float = Field(
        default=0.0,
        ge=0,
        description="no update while |s·x2f| < this [m/s²] (ch. 11.3.1); 0 = off",
    )
    flow_velocity_gate_mm_s: float | None = Field(
        default=None,
        ge=0,
        description="estimators 2 and 3 only: no update while |x2f| < this [mm/s]; None = "
        "the gates of estimator 1 (velocity and acceleration, as the thesis gates all three, "
        "ch. 11.3.1). The leakage regressors A1/V1, A2/V2 (7.78)-(7.79) never vanish and the "
        "leak flows while the rod stands still, so 0 (never gated) is a valid choice",
    )
    match_pressure_lag: bool = Field(
        default=False,
        description="estimator 1: pass the velocity channels through the pressure "
        "transducers' first-order lag (the controller bench's sensors.pressure_rise_time_ms) "
        "so that y1 = p1 A1 - p2 A2 and phi1 carry the same lag; False = the thesis",
    )
    flow_gain: FlowGainEstimate | None = Field(
        default=None,
        description="estimators 2 and 3 also estimate the test valve's flow-gain factor; "
        "None = the thesis (the bench's flow gain is taken as exact)",
    )
    change_reset: ChangeReset | None = Field(
        default=None,
        description="estimator 1 takes a parameter as unknown again (Γ1[i, i] += Γ1(0)[i, i]) "
        "when its estimate departs from its recent mean; None = the thesis (only the "
        "eigenvalue reset (7.90))",
    )
    estimator1: ForceEstimator
    estimator2: PressureEstimator
    estimator3: PressureEstimator

    @property
    def velocity_gate_m_s(self) -> float:
        """The velocity gate in SI [m/s]."""
        return self.velocity_gate_mm_s * MM

    @property
    def flow_velocity_gate_m_s(self) -> float:
        """The gate of estimators 2 and 3 in SI [m/s]; -1.0 = those of estimator 1."""
        g = self.flow_velocity_gate_mm_s
        return -1.0 if g is None else g * MM

    def arrays(self) -> tuple[RlsArrays, RlsArrays, RlsArrays]:
        """SI arrays of estimators 1, 2, 3 (index i - 1 for estimator i)."""
        return (self.estimator1.arrays(), self.estimator2.arrays(), self.estimator3.arrays())


def load_estimator(path: str | Path | None = None) -> EstimatorSettings:
    """Load estimator settings from TOML (default: table 8.3 preset).

    Raises
    ------
    hydraulic_ftc.errors.ConfigError
        Naming each offending field.
    """
    return load_model(EstimatorSettings, DEFAULT_ESTIMATOR if path is None else path)
