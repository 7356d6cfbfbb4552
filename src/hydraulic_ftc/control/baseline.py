"""Open-loop valve commands and the baseline controller, behind the common step interface.

Every controller in :mod:`hydraulic_ftc.control` is a compiled ``step`` over plain arrays:
parameter vector ``cp``, mutable state ``cs``, measurement ``y`` (indices ``Y_*``),
reference ``r`` (indices ``R_*``), sample period ``dt`` and output ``u = [u_test, u_load]``;
:func:`hydraulic_ftc.control.dispatch.controller_step` dispatches on an integer id and
:mod:`hydraulic_ftc.control.api` is the public build / init / step.

Baseline (ch. 7 is the real controller; this is the reference point to beat):

* test valve: velocity feed-forward plus PID position feedback, as a flow demand
  Q1 = A1 (v_ref + k_p e + k_i int(e) + k_d (v_ref - v)), e = x_ref - x, turned into a spool
  command by inverting the valve flow equation with the measured pressures (k_i = k_d = 0:
  the original P + feed-forward law, bit for bit). The integral is clamped to +-i_max
  (anti-windup); :func:`hydraulic_ftc.design.baseline.pid_gains` designs the gains from the
  linear model;
* load valve: velocity feed-forward Q3 = -A3 v_ref so the load cylinder follows without
  locking, plus a weak force feedback towards the force reference (default 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import command_for_flow

# baseline parameter vector (declared once; offsets generated). No state, no scratch.
PARAMS = Layout("baseline_params", [
    Field("kp", 1, "1/s", "position gain"),
    Field("kf", 1, "m3/(s N)", "load force gain"),
    Field("f_ref", 1, "N", "load cylinder force reference"),
    Field("kq_t", 1, "m3/(s sqrt(Pa))", "test valve flow gain"),
    Field("kq_l", 1, "m3/(s sqrt(Pa))", "load valve flow gain"),
    Field("a1", 1, "m2", "test cylinder piston area"),
    Field("a3", 1, "m2", "load cylinder piston area"),
    Field("a4", 1, "m2", "load cylinder rod-side area"),
    Field("dp_min", 1, "Pa", "pressure-drop floor of the inversion"),
    Field("dp_tr", 1, "Pa", "orifice regularisation pressure"),
    Field("ki", 1, "1/s2", "integral gain on the position error"),
    Field("i_max", 1, "m s", "clamp of the integrated position error (anti-windup)"),
    Field("kd", 1, "-", "gain on the velocity error v_ref - v"),
])
STATE = Layout("baseline_state", [
    Field("e_int", 1, "m s", "integrated position error"),
])
SCRATCH = Layout("baseline_scratch", [])
(BP_KP, BP_KF, BP_F_REF, BP_KQ_T, BP_KQ_L, BP_A1, BP_A3, BP_A4, BP_DP_MIN, BP_DP_TR, BP_KI,
 BP_I_MAX, BP_KD) = (PARAMS.offset(n) for n in PARAMS.names())
BS_E_INT = STATE.offset("e_int")
N_BP = PARAMS.size


@dataclass(frozen=True)
class BaselineGains:
    """Gains of the baseline controller (SI)."""

    kp: float = 40.0  # [1/s]
    kf: float = 1e-7  # [m3/s/N]: ~20 ms force loop on the load chamber
    f_ref: float = 0.0  # [N]
    dp_min: float = 5e5  # [Pa]
    ki: float = 0.0  # [1/s2]
    i_max: float = 0.0  # [m s]: clamp of int(e); 0 with ki = 0
    kd: float = 0.0  # [-]

    def __post_init__(self):
        for name in ("kp", "kf", "dp_min", "ki", "i_max", "kd"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"baseline gain {name} must be finite and >= 0")


def baseline_params(p: np.ndarray, gains: BaselineGains = BaselineGains()) -> np.ndarray:
    cp = np.zeros(N_BP)
    cp[BP_KP] = gains.kp
    cp[BP_KF] = gains.kf
    cp[BP_F_REF] = gains.f_ref
    cp[BP_KQ_T] = p[ix.KQ_T]
    cp[BP_KQ_L] = p[ix.KQ_L]
    cp[BP_A1] = p[ix.A1]
    cp[BP_A3] = p[ix.A3]
    cp[BP_A4] = p[ix.A4]
    cp[BP_DP_MIN] = gains.dp_min
    cp[BP_DP_TR] = p[ix.DP_TR]
    cp[BP_KI] = gains.ki
    cp[BP_I_MAX] = gains.i_max
    cp[BP_KD] = gains.kd
    return cp


@njit(cache=True, error_model="numpy")
def baseline_step(cp, cs, y, r, dt, u):
    ps = y[ix.Y_PS]
    pt = y[ix.Y_PT]
    e = r[ix.R_POS] - y[ix.Y_POS]
    if cp[BP_KI] != 0.0:
        i_new = cs[BS_E_INT] + e * dt
        cs[BS_E_INT] = min(max(i_new, -cp[BP_I_MAX]), cp[BP_I_MAX])
        q1 = cp[BP_A1] * (r[ix.R_VEL] + cp[BP_KP] * e + cp[BP_KI] * cs[BS_E_INT]
                          + cp[BP_KD] * (r[ix.R_VEL] - y[ix.Y_VEL]))
    elif cp[BP_KD] != 0.0:
        q1 = cp[BP_A1] * (r[ix.R_VEL] + cp[BP_KP] * e + cp[BP_KD] * (r[ix.R_VEL] - y[ix.Y_VEL]))
    else:  # the original P + feed-forward expression (bit for bit)
        q1 = cp[BP_A1] * (r[ix.R_VEL] + cp[BP_KP] * (r[ix.R_POS] - y[ix.Y_POS]))
    u[0] = command_for_flow(q1, y[ix.Y_P1], ps, pt, cp[BP_KQ_T], cp[BP_DP_TR], cp[BP_DP_MIN])
    f_load = y[ix.Y_P3] * cp[BP_A3] - y[ix.Y_P4] * cp[BP_A4]
    q3 = -cp[BP_A3] * r[ix.R_VEL] - cp[BP_KF] * (f_load - cp[BP_F_REF])
    u[1] = command_for_flow(q3, y[ix.Y_P3], ps, pt, cp[BP_KQ_L], cp[BP_DP_TR], cp[BP_DP_MIN])


@njit(cache=True, error_model="numpy")
def open_loop_step(u_profile_k, u):
    """Open loop: the commands are the k-th row of a profile (e.g. replayed from a CSV)."""
    u[0] = min(max(u_profile_k[0], -1.0), 1.0)
    u[1] = min(max(u_profile_k[1], -1.0), 1.0)
