"""The IARC control law: backstepping with robust tanh terms (thesis ch. 7.1, 7.3.3).

States (7.4)-(7.7): x1 = x, x2 = v, x3 = p1 A1, x4 = p2 A2; F_L = x3 - x4.

    z1 = x1 - x1d                                    (7.8)
    z2 = x2 - x2eq,  x2eq = x1d' - k1 z1              (7.9)-(7.10)
    alpha2 = alpha2a - k2 z2 - h2 tanh(h2 z2 / eps2)  (7.14)-(7.21)
    z3 = F_L - alpha2
    Q_L = Q_La - k3 z3 - h3 tanh(h3 z3 / eps3)        (7.46)-(7.53), Q_La of (7.118)
    u = Q_L / (k_q (A1/V1 sqrt(dp1) + A2/V2 sqrt(dp2)))   (7.56)-(7.58)

The calculable derivative alpha2c' (7.35) is computed with the exact partial derivatives of
alpha2 (the thesis's (7.39)-(7.40) drop the -theta1 k1 and theta3 S' terms of d alpha2/d x2,
and treat the tanh gain as constant); x2' is replaced by its model estimate (7.44).
h2 and h3 are computed from the parameter ranges and signal bounds (7.22)-(7.24),
(7.54)-(7.55) by :func:`robust_gains`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydraulic_ftc.config.iarc import IarcSettings
from hydraulic_ftc.config.units import BAR, L_MIN, MM
from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import reg_sqrt, valve_leakage

# --- parameter vector of the law (declared once; offsets generated) ---------------------
LAW_PARAMS = Layout("iarc_law_params", [
    Field("k1", 1, "1/s", "position error gain (7.10)"),
    Field("k2", 1, "Ns/m", "velocity error gain (7.17)"),
    Field("k3", 1, "m2/(s N)", "force error gain (7.48)"),
    Field("k_scale", 1, "1/m", "z2 coupling scale of (7.118)"),
    Field("eps2", 1, "N m/s", "robust term smoothing (7.21)"),
    Field("eps3", 1, "N m2/s", "robust term smoothing (7.53)"),
    Field("h2", 1, "N", "robust gain (7.24)"),
    Field("h3", 1, "m2/s", "robust gain (7.55)"),
    Field("kc", 1, "m/s", "S(x2) = tanh(x2 / kc)"),
    Field("a1", 1, "m2", "test cylinder piston area"),
    Field("a2", 1, "m2", "test cylinder rod-side area"),
    Field("v01", 1, "m3", "chamber 1 volume at x = 0"),
    Field("v02", 1, "m3", "chamber 2 volume at x = 0"),
    Field("kq", 1, "m3/(s sqrt(Pa))", "test valve flow gain"),
    Field("dp_min", 1, "Pa", "pressure-drop floor of the valve inversion"),
    Field("dp_tr", 1, "Pa", "orifice regularisation pressure"),
    Field("acc_model", 1, "flag", "1: x2_dot of (7.35) from the model (7.44); 0: taken as 0"),
    Field("m_floor", 1, "kg", "damping mass floor: k2 + c_floor max(0, m_floor - theta1_hat) "
          "replaces k2 (Gains.mass_schedule); 0: off (the thesis)"),
    Field("c_floor", 1, "1/s", "damping added per kg below m_floor "
          "(Gains.mass_schedule; k1 by default)"),
    Field("ks_light", 1, "1/m", "k_scale at a light mass estimate "
          "(Gains.mass_schedule); 0: k_scale at every mass (the thesis)"),
    Field("ks_m_lo", 1, "kg", "at and below this theta1_hat the light k_scale applies"),
    Field("ks_m_hi", 1, "kg", "at and above this theta1_hat k_scale applies; between, the "
          "coupling 1/k_scale is interpolated linearly"),
    Field("kleak", 1, "m3/(s Pa)", "test valve's laminar leakage per land (C.2.1) in the valve "
          "model of the law (7.56)-(7.58) and the estimator (7.71)-(7.72); 0: left out (the "
          "thesis)"),
])
(IP_K1, IP_K2, IP_K3, IP_KSCALE, IP_EPS2, IP_EPS3, IP_H2, IP_H3, IP_KC, IP_A1, IP_A2, IP_V01,
 IP_V02, IP_KQ, IP_DP_MIN, IP_DP_TR, IP_ACC_MODEL, IP_MFLOOR, IP_CFLOOR, IP_KS_LIGHT,
 IP_KS_MLO, IP_KS_MHI, IP_KLEAK) = (LAW_PARAMS.offset(n) for n in LAW_PARAMS.names())
N_IP = LAW_PARAMS.size

# --- outputs of one law evaluation (scratch, shown as diagnostics) ------------------------
LAW_OUT = Layout("iarc_law_out", [
    Field("u", 1, "-", "command before saturation"),
    Field("z1", 1, "m", "position error (7.8)"),
    Field("z2", 1, "m/s", "velocity error (7.9)"),
    Field("z3", 1, "N", "force error"),
    Field("alpha2", 1, "N", "virtual force (7.15)"),
    Field("q_l", 1, "m2/s", "flow demand (7.46)"),
    Field("dalpha2c", 1, "N/s", "calculable derivative of alpha2 (7.35)"),
])
LO_U, LO_Z1, LO_Z2, LO_Z3, LO_ALPHA2, LO_QL, LO_DALPHA2C = (
    LAW_OUT.offset(n) for n in LAW_OUT.names())
N_LO = LAW_OUT.size


def robust_gains(settings: IarcSettings, p: np.ndarray) -> tuple[float, float]:
    """h2 (7.24) and h3 (7.55) from the ranges (7.23) and the design bounds.

    |phi^T theta_range| is bounded by sum_i |phi_i,max| theta_range,i (the worst case of
    the estimation error over the ranges).
    """
    lo, hi = settings.bounds.si()
    rng = hi - lo
    g, d = settings.gains, settings.design
    xdot2eq_max = d.acceleration_max_m_s2 + g.k1_1_s * d.velocity_error_max_m_s
    phi2 = np.array([xdot2eq_max, d.velocity_max_m_s, 1.0, 1.0, 0.0, 0.0, 0.0])  # (7.20)
    h2 = float(np.sum(np.abs(phi2) * rng) + d.d1_max_n)  # (7.24)
    # bound on alpha2c' (7.35): d alpha/dt + d alpha/dx terms at the largest tanh slope
    ks_max = h2 * h2 / g.eps2
    dalpha_max = (hi[0] * (d.jerk_max_m_s3 + g.k1_1_s * d.acceleration_max_m_s2)
                  + (g.k2_ns_m + ks_max) * (d.acceleration_max_m_s2
                                            + g.k1_1_s * d.velocity_max_m_s))
    x_lo, x_hi = p[ix.X_MIN], p[ix.X_MAX]
    a1v1 = p[ix.A1] / (p[ix.V01] + p[ix.A1] * x_lo)  # largest at the smallest V1
    a2v2 = p[ix.A2] / (p[ix.V02] - p[ix.A2] * x_hi)
    phi3 = np.array([0.0, 0.0, 0.0, 0.0, dalpha_max, a1v1, a2v2])  # (7.50)
    alpha2u = (g.k2_ns_m + ks_max) * d.acceleration_estimate_error_max_m_s2  # (7.36)
    d2 = max(a1v1, a2v2) * d.d2_flow_max_l_min * L_MIN  # (7.33)
    h3 = float(np.sum(np.abs(phi3) * rng) + alpha2u * rng[4] + d2)  # (7.55)
    return h2, h3


def law_params(settings: IarcSettings, p: np.ndarray) -> np.ndarray:
    """Parameter vector of :func:`iarc_law` (SI), from the settings and bench parameters."""
    g = settings.gains
    h2, h3 = robust_gains(settings, p)
    cp = np.zeros(N_IP)
    cp[IP_K1] = g.k1_1_s
    cp[IP_K2] = g.k2_ns_m
    cp[IP_K3] = g.k3_m2_sn
    cp[IP_KSCALE] = g.k_scale_1_m
    cp[IP_EPS2] = g.eps2
    cp[IP_EPS3] = g.eps3
    cp[IP_H2] = h2
    cp[IP_H3] = h3
    cp[IP_KC] = settings.coulomb_velocity_mm_s * MM
    cp[IP_A1] = p[ix.A1]
    cp[IP_A2] = p[ix.A2]
    cp[IP_V01] = p[ix.V01]
    cp[IP_V02] = p[ix.V02]
    cp[IP_KQ] = p[ix.KQ_T]
    cp[IP_DP_MIN] = settings.pressure_drop_min_bar * BAR
    cp[IP_DP_TR] = p[ix.DP_TR]
    cp[IP_ACC_MODEL] = 1.0 if settings.acceleration_estimate == "model" else 0.0
    cp[IP_KLEAK] = p[ix.KLEAK_T] if settings.valve_leakage_model else 0.0
    # the mass schedule of the gain set (beyond the thesis; off when None)
    ms = g.mass_schedule
    cp[IP_CFLOOR] = g.k1_1_s
    cp[IP_KS_MLO], cp[IP_KS_MHI] = 0.0, 1.0
    if ms is not None:
        cp[IP_MFLOOR] = ms.damping_floor_kg
        if ms.damping_floor_rate_1_s is not None:
            cp[IP_CFLOOR] = ms.damping_floor_rate_1_s
        cp[IP_KS_LIGHT] = ms.k_scale_light_1_m
        cp[IP_KS_MLO], cp[IP_KS_MHI] = ms.light_mass_kg, ms.full_mass_kg
    return cp


@njit(cache=True, error_model="numpy")
def iarc_law(lp, th, dth, x1, x2, p1, p2, ps, pt, r, out, kappa=1.0):
    """One evaluation of the IARC law; writes ``out`` (indices LO_*), returns the command
    (not yet limited to [-1, 1]).

    ``th`` are the current estimates theta_hat (7), ``dth`` their rates (for the
    d alpha2 / d theta_hat term of (7.35)); x1..pt the (filtered) measurements; ``kappa``
    the test valve's flow-gain factor estimate (1: the bench's kq, the thesis), which the
    valve inversion (7.56)-(7.58) divides by.
    """
    k1, k2, k3 = lp[IP_K1], lp[IP_K2], lp[IP_K3]
    # damping mass floor (beyond the thesis; Gains.mass_schedule, off without one): below
    # m_floor the velocity-error gain grows by
    # c_floor (m_floor - theta1_hat); with c_floor = k1 that keeps the damping
    # theta1_hat k1 + k2 of an m_floor load
    dk2_dth1 = 0.0
    if th[0] < lp[IP_MFLOOR]:
        k2 = k2 + lp[IP_CFLOOR] * (lp[IP_MFLOOR] - th[0])
        dk2_dth1 = -lp[IP_CFLOOR]
    # z2 coupling of (7.118) scheduled on the mass estimate (beyond the thesis, off by
    # default; Gains.mass_schedule). It acts only in the last step, which is
    # not differentiated, so no d/d theta1 term enters (7.35).
    # (unscheduled, the division is the thesis's z2 / k_scale, bit for bit)
    k_scale = lp[IP_KSCALE]
    if lp[IP_KS_LIGHT] > 0.0 and th[0] < lp[IP_KS_MHI]:
        w = (th[0] - lp[IP_KS_MLO]) / (lp[IP_KS_MHI] - lp[IP_KS_MLO])
        w = min(max(w, 0.0), 1.0)
        k_scale = 1.0 / (w / k_scale + (1.0 - w) / lp[IP_KS_LIGHT])
    h2, h3 = lp[IP_H2], lp[IP_H3]
    eps2, eps3 = lp[IP_EPS2], lp[IP_EPS3]
    a1, a2 = lp[IP_A1], lp[IP_A2]
    kc = lp[IP_KC]
    xd, vd, ad, jd = r[ix.R_POS], r[ix.R_VEL], r[ix.R_ACC], r[ix.R_JERK]
    v1 = lp[IP_V01] + a1 * x1
    v2 = lp[IP_V02] - a2 * x1
    f_l = p1 * a1 - p2 * a2
    z1 = x1 - xd  # (7.8)
    x2eq = vd - k1 * z1  # (7.10)
    z2 = x2 - x2eq  # (7.9)
    dx2eq = ad - k1 * (x2 - vd)
    s = math.tanh(x2 / kc)
    ds = (1.0 - s * s) / kc
    alpha2a = th[0] * dx2eq + th[1] * x2 + th[2] * s - th[3]  # (7.16)
    tz2 = math.tanh(h2 * z2 / eps2)
    alpha2 = alpha2a - k2 * z2 - h2 * tz2  # (7.15), (7.17), (7.21)
    ks = h2 * h2 / eps2 * (1.0 - tz2 * tz2)  # d(h2 tanh(h2 z2/eps2))/dz2
    z3 = f_l - alpha2
    # (7.35)-(7.44): calculable derivative of alpha2
    # x2' by the model (7.44), or (acceleration_estimate = "none") left out: then the whole
    # d alpha2/d x2 x2' is the uncalculable part that h3 covers (docs/iarc.md)
    x2dot_hat = 0.0
    if lp[IP_ACC_MODEL] > 0.5:
        x2dot_hat = (f_l - th[1] * x2 - th[2] * s + th[3]) / th[0]  # (7.44)
    da_dx1 = -(k2 + ks) * k1  # (7.39)
    da_dx2 = -th[0] * k1 + th[1] + th[2] * ds - (k2 + ks)  # (7.40), exact
    da_dt = th[0] * (jd + k1 * ad) + (k2 + ks) * (ad + k1 * vd)  # (7.43)
    # (7.41); with the floor, alpha2 also depends on theta1 through k2: -dk2/dth1 z2
    da_dth = (dx2eq - dk2_dth1 * z2) * dth[0] + x2 * dth[1] + s * dth[2] - dth[3]
    dalpha2c = da_dx1 * x2 + da_dx2 * x2dot_hat + da_dth + da_dt  # (7.35)
    a1v1 = a1 / v1
    a2v2 = a2 / v2
    q_la = ((a1 * a1v1 + a2 * a2v2) * x2 - z2 / k_scale + a1v1 * th[5] + a2v2 * th[6]
            + th[4] * dalpha2c)  # (7.118)
    q_l = q_la - k3 * z3 - h3 * math.tanh(h3 * z3 / eps3)  # (7.46), (7.48), (7.53)
    # (7.56)-(7.58): invert the valve with the flow-direction case
    dpmin = lp[IP_DP_MIN]
    dptr = lp[IP_DP_TR]
    if q_l >= 0.0:
        d1 = max(ps - p1, dpmin)
        d2 = max(p2 - pt, dpmin)
    else:
        d1 = max(p1 - pt, dpmin)
        d2 = max(ps - p2, dpmin)
    den = lp[IP_KQ] * kappa * (a1v1 * reg_sqrt(d1, dptr) + a2v2 * reg_sqrt(d2, dptr))
    kl = lp[IP_KLEAK]
    q_leak = 0.0
    if kl > 0.0:  # C.2.1: the valve's laminar leakage flows whatever the spool does
        q_leak = (a1v1 * valve_leakage(kl, p1, ps, pt)
                  - a2v2 * valve_leakage(kl, p2, ps, pt))
    # unclipped: the kernel limits it to the valve range (and aborts at 1.5)
    u = (q_l - q_leak) / den
    out[LO_U] = u
    out[LO_Z1] = z1
    out[LO_Z2] = z2
    out[LO_Z3] = z3
    out[LO_ALPHA2] = alpha2
    out[LO_QL] = q_l
    out[LO_DALPHA2C] = dalpha2c
    return u
