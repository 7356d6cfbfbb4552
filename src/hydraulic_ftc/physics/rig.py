"""The nonlinear bench model, eqs. (5.1)-(5.21), as pure compiled functions.

One rod carries the test piston (chambers 1, 2) and the load piston (chambers 3, 4), back to
back: +x extends the test cylinder (V1 grows) and retracts the load cylinder (V3 shrinks).
The load cylinder's pressure force p3 A3 - p4 A4 pushes towards -x.

Numerical choices (see docs/model.md):

* orifice square root regularised by ``dp / (dp^2 + dp_tr^2)^(1/4)``: laminar (linear) for
  |dp| << dp_tr, turbulent (sqrt) above; smooth, odd, finite slope at zero;
* cavitation: a small floor on the air ratio keeps some free air in (5.15), so the effective
  bulk modulus falls as c_ad p_a when the absolute pressure p_a -> 0; once a chamber reaches
  the cavitation pressure P_CAV it holds that pressure and a void (vapour / released gas)
  volume state takes up the difference between outflow and chamber growth, so no oil is
  created or destroyed (:func:`derivative`, :func:`clamp_state`);
* port relief valves to tank on every chamber line (cracking + linear pressure override);
* the spool is a 2nd-order system (5.21); the metering edge uses the spool clipped to ±1;
* end stops are a one-sided spring-damper that can only push.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydraulic_ftc.physics import indices as ix


@njit(cache=True, error_model="numpy", inline="always")
def reg_sqrt(dp, dp_tr):
    """sign(dp) sqrt(|dp|), made linear for |dp| << dp_tr (laminar region)."""
    return dp / math.sqrt(math.sqrt(dp * dp + dp_tr * dp_tr))


@njit(cache=True, error_model="numpy")
def air_fraction(p_abs, eps0, cad, p_atm):
    """Volumetric free-air ratio eps_A at absolute pressure p_abs, (5.15)."""
    if eps0 <= 0.0:
        return 0.0
    return 1.0 / ((1.0 - eps0) / eps0 * (p_abs / p_atm) ** (1.0 / cad) + 1.0)


@njit(cache=True, error_model="numpy")
def effective_bulk_modulus(p_abs, eps0, beta_f, cad, p_atm):
    """beta_eff of the oil-air mixture at absolute pressure p_abs [Pa], (5.12)-(5.13)."""
    if eps0 <= 0.0:
        return beta_f
    eps_a = air_fraction(p_abs, eps0, cad, p_atm)
    beta_a = cad * p_abs  # (5.13)
    return 1.0 / (1.0 / beta_f + eps_a * (1.0 / beta_a - 1.0 / beta_f))  # (5.12), exact form


# Above this absolute pressure the cavitation air floor changes beta_eff by < 1e-4
# (1e-6 floor: 9.5e-5 at 10 bar abs), so it is skipped there to save the power function.
P_FLOOR_SKIP = 10e5


@njit(cache=True, error_model="numpy", inline="always")
def chamber_bulk_modulus(p_gauge, eps0, p):
    """beta_eff of a chamber at gauge pressure ``p_gauge`` as the model uses it."""
    return _beta(p_gauge, eps0, p)


@njit(cache=True, error_model="numpy")
def chamber_bulk_modulus_array(p_gauge, eps0, p):
    """:func:`chamber_bulk_modulus` over arrays of pressures and air ratios."""
    out = np.empty(p_gauge.shape[0])
    for i in range(p_gauge.shape[0]):
        out[i] = _beta(p_gauge[i], eps0[i], p)
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _beta(p_gauge, eps0, p):
    p_abs = max(p_gauge + p[ix.P_ATM], 1.0)
    eps = eps0
    if eps < p[ix.EPS_FLOOR]:
        if p_abs > P_FLOOR_SKIP:
            return p[ix.BETA_F]
        eps = p[ix.EPS_FLOOR]
    return effective_bulk_modulus(p_abs, eps, p[ix.BETA_F], p[ix.CAD], p[ix.P_ATM])


@njit(cache=True, error_model="numpy", inline="always")
def valve_flows(xv, p_a, p_b, ps, pt, kq, dp_tr):
    """Port flows (Q_A into chamber A, Q_B into chamber B) of a 4/3 valve, (5.16)-(5.20).

    Positive spool connects supply to A and B to tank.
    """
    xe = min(max(xv, -1.0), 1.0)
    if xe >= 0.0:
        qa = kq * xe * reg_sqrt(ps - p_a, dp_tr)  # (5.16), (5.19)
        qb = -kq * xe * reg_sqrt(p_b - pt, dp_tr)  # (5.17), (5.20)
    else:
        qa = kq * xe * reg_sqrt(p_a - pt, dp_tr)
        qb = -kq * xe * reg_sqrt(ps - p_b, dp_tr)
    return qa, qb


@njit(cache=True, error_model="numpy", inline="always")
def valve_leakage(k, p_port, ps, pt):
    """Laminar leakage into a valve port at pressure ``p_port`` [m3/s], C.2.1: one land
    from supply, one to tank, ``k`` per land [m3/(s Pa)]: k (ps - p) - k (p - pt)."""
    return k * (ps + pt - 2.0 * p_port)


@njit(cache=True, error_model="numpy", inline="always")
def friction_force(v, b, fc, kc):
    """F_fric = B v + F_c tanh(v / k_c), (5.3)."""
    return b * v + fc * math.tanh(v / kc)


@njit(cache=True, error_model="numpy", inline="always")
def coulomb_stiff_part(v, fc, p):
    """S(v) = F_c (tanh(v/k_c) - tanh(v/k_s)), k_s = K_SPLIT > k_c: the stiff part of (5.3).

    The friction (5.3) = [B v + F_c tanh(v/k_s)] + S(v). The bracket has a slope the
    explicit step handles; S carries the steep tanh at v = 0 (F_c / k_c = 2e5 Ns/m on a
    25 kg rod: an eigenvalue near -9000 1/s) and vanishes once |v| >> k_s (1 N at 30 mm/s).
    """
    return fc * (math.tanh(v / p[ix.K_C]) - math.tanh(v / p[ix.K_SPLIT]))


@njit(cache=True, error_model="numpy", inline="always")
def end_stop_force(x, v, p):
    """One-sided spring-damper at the ends of travel; it never pulls."""
    if x > p[ix.X_MAX]:
        return min(-p[ix.K_STOP] * (x - p[ix.X_MAX]) - p[ix.D_STOP] * v, 0.0)
    if x < p[ix.X_MIN]:
        return max(p[ix.K_STOP] * (p[ix.X_MIN] - x) - p[ix.D_STOP] * v, 0.0)
    return 0.0


@njit(cache=True, error_model="numpy")
def chamber_flows(s, sched, p, q):
    """Net oil flow into each chamber from valves and leakages, excluding piston motion.

    Writes q[0:4] (chambers 1-4) [m3/s] and returns (Q_LeakInt, Q_LeakExt1, Q_LeakExt2).
    """
    ps = sched[ix.S_PS]
    pt = sched[ix.S_PT]
    p1, p2, p3, p4 = s[ix.P1], s[ix.P2], s[ix.P3], s[ix.P4]
    dp_tr = p[ix.DP_TR]
    q1, q2 = valve_flows(s[ix.XV_T], p1, p2, ps, pt, p[ix.KQ_T], dp_tr)
    q3, q4 = valve_flows(s[ix.XV_L], p3, p4, ps, pt, p[ix.KQ_L], dp_tr)
    # laminar valve leakage, C.2.1: one land from supply, one to tank, per port
    kt, kl = p[ix.KLEAK_T], p[ix.KLEAK_L]
    q1 += valve_leakage(kt, p1, ps, pt)
    q2 += valve_leakage(kt, p2, ps, pt)
    q3 += valve_leakage(kl, p3, ps, pt)
    q4 += valve_leakage(kl, p4, ps, pt)
    # fault leakage orifices on the test cylinder, (5.9)-(5.11)
    c = p[ix.CD_ORIF]
    q_li = q_le1 = q_le2 = 0.0
    if sched[ix.S_ALI] > 0.0:
        q_li = c * sched[ix.S_ALI] * reg_sqrt(p1 - p2, dp_tr)
    if sched[ix.S_ALE1] > 0.0:
        q_le1 = c * sched[ix.S_ALE1] * reg_sqrt(p1 - pt, dp_tr)
    if sched[ix.S_ALE2] > 0.0:
        q_le2 = c * sched[ix.S_ALE2] * reg_sqrt(p2 - pt, dp_tr)
    q[0] = q1 - q_li - q_le1  # (5.4)
    q[1] = q2 + q_li - q_le2  # (5.5)
    q[2] = q3
    q[3] = q4
    # port relief valves to tank (not in the thesis; docs/model.md)
    q[0] -= relief_flow(p1 - pt, p[ix.RELIEF_CRACK_T], p[ix.RELIEF_K_T])
    q[1] -= relief_flow(p2 - pt, p[ix.RELIEF_CRACK_T], p[ix.RELIEF_K_T])
    q[2] -= relief_flow(p3 - pt, p[ix.RELIEF_CRACK_L], p[ix.RELIEF_K_L])
    q[3] -= relief_flow(p4 - pt, p[ix.RELIEF_CRACK_L], p[ix.RELIEF_K_L])
    return q_li, q_le1, q_le2


@njit(cache=True, error_model="numpy", inline="always")
def relief_flow(dp, crack, k):
    """Flow [m3/s] through a port relief valve at drop ``dp`` to tank: 0 below cracking,
    then the linear pressure-override characteristic k (dp - crack)."""
    if dp > crack:
        return k * (dp - crack)
    return 0.0


@njit(cache=True, error_model="numpy")
def chamber_volumes(x, p):
    """V1..V4 at rod position x, (5.6)-(5.7), floored at V_MIN."""
    vmin = p[ix.V_MIN]
    v1 = max(p[ix.V01] + p[ix.A1] * x, vmin)
    v2 = max(p[ix.V02] - p[ix.A2] * x, vmin)
    v3 = max(p[ix.V03] - p[ix.A3] * x, vmin)
    v4 = max(p[ix.V04] + p[ix.A4] * x, vmin)
    return v1, v2, v3, v4


@njit(cache=True, error_model="numpy")
def load_force(s, p):
    """Pressure force of the load cylinder on the rod, acting towards -x [N]."""
    return s[ix.P3] * p[ix.A3] - s[ix.P4] * p[ix.A4]


@njit(cache=True, error_model="numpy")
def test_force(s, p):
    """Pressure force of the test cylinder, p1 A1 - p2 A2 [N], (5.1)."""
    return s[ix.P1] * p[ix.A1] - s[ix.P2] * p[ix.A2]


@njit(cache=True, error_model="numpy")
def derivative(s, u_t, u_l, sched, p, ds, q, split=False):
    """ds/dt of the bench state ``s`` for valve commands u_t, u_l in [-1, 1].

    ``sched`` holds supply/tank pressure, external force, leak areas and air ratio
    (indices ``S_*``); ``p`` the SI parameters (indices in :mod:`.indices`); ``q`` is a
    scratch array of length 4. Writes ``ds`` (length N_STATE).
    ``split=True`` leaves out the stiff Coulomb remainder :func:`coulomb_stiff_part`,
    which the integrator (:func:`rk4_step`) treats implicitly.
    """
    x = s[ix.X_POS]
    v = s[ix.X_VEL]
    chamber_flows(s, sched, p, q)
    v1, v2, v3, v4 = chamber_volumes(x, p)
    eps0 = sched[ix.S_EPS]
    b1 = _beta(s[ix.P1], eps0, p)
    b2 = _beta(s[ix.P2], eps0, p)
    b3 = _beta(s[ix.P3], eps0, p)
    b4 = _beta(s[ix.P4], eps0, p)
    # continuity (5.4)-(5.5) for the test cylinder; the load cylinder mirrored. A chamber
    # with a cavitation void holds its pressure; the void takes up the net outflow.
    _continuity(ds, s, ix.P1, ix.VOID1, b1 / v1, q[0] - p[ix.A1] * v)
    _continuity(ds, s, ix.P2, ix.VOID2, b2 / v2, q[1] + p[ix.A2] * v)
    _continuity(ds, s, ix.P3, ix.VOID3, b3 / v3, q[2] + p[ix.A3] * v)
    _continuity(ds, s, ix.P4, ix.VOID4, b4 / v4, q[3] - p[ix.A4] * v)
    # Newton (5.1) with friction (5.3), the load cylinder, external force and end stops
    f = test_force(s, p) - load_force(s, p) - sched[ix.S_FEXT] + end_stop_force(x, v, p)
    b = p[ix.B_VISC] + sched[ix.S_B_ADD]
    fc = p[ix.F_COUL] + sched[ix.S_FC_ADD]
    if split:  # (5.3) less its stiff part S(v): the same friction with the wide tanh
        f -= friction_force(v, b, fc, p[ix.K_SPLIT])
    else:
        f -= friction_force(v, b, fc, p[ix.K_C])
    ds[ix.X_POS] = v
    ds[ix.X_VEL] = f / (p[ix.MASS] + sched[ix.S_M_ADD])
    # spool dynamics (5.21), K_v = 1 on the normalised command
    wt, wl = p[ix.WN_T], p[ix.WN_L]
    ds[ix.XV_T] = s[ix.XVD_T]
    ds[ix.XVD_T] = wt * wt * (u_t - s[ix.XV_T]) - 2.0 * p[ix.ZETA_T] * wt * s[ix.XVD_T]
    ds[ix.XV_L] = s[ix.XVD_L]
    ds[ix.XVD_L] = wl * wl * (u_l - s[ix.XV_L]) - 2.0 * p[ix.ZETA_L] * wl * s[ix.XVD_L]


@njit(cache=True, error_model="numpy", inline="always")
def _continuity(ds, s, ip, iv, beta_over_v, w):
    """Pressure and void derivative of one chamber with net oil inflow ``w`` [m3/s]
    (valve + leak flows minus the chamber's growth)."""
    if s[iv] > 0.0:  # cavitating: p = P_CAV, the void shrinks with inflow, grows with outflow
        ds[ip] = 0.0
        ds[iv] = -w
    else:
        ds[ip] = beta_over_v * w
        ds[iv] = 0.0


@njit(cache=True, error_model="numpy")
def clamp_state(s, sched, p):
    """Move a chamber between its two representations after a discrete step, conserving oil.

    Near the cavitation pressure P_CAV the oil in a chamber, relative to the full chamber at
    P_CAV, is ``e = V / beta (p - P_CAV) - void``. A chamber whose pressure fell below P_CAV
    or that holds a void is set from ``e``: ``e >= 0`` -> full, ``p = P_CAV + beta e / V``;
    ``e < 0`` -> ``p = P_CAV``, ``void = -e``. beta is the model's beta_eff at P_CAV.
    Chambers above P_CAV without a void are untouched.
    """
    pc = p[ix.P_CAV]
    for j in range(4):
        ip = ix.P1 + j
        iv = ix.VOID1 + j
        if s[iv] == 0.0 and s[ip] >= pc:
            continue  # the usual case: no work (and no power function) per step
        v1, v2, v3, v4 = chamber_volumes(s[ix.X_POS], p)
        bc = _beta(pc, sched[ix.S_EPS], p)
        vj = v1 if j == 0 else v2 if j == 1 else v3 if j == 2 else v4
        e = vj / bc * (s[ip] - pc) - s[iv]
        if e >= 0.0:
            s[ip] = pc + bc / vj * e
            s[iv] = 0.0
        else:
            s[ip] = pc
            s[iv] = -e


@njit(cache=True, error_model="numpy")
def friction_substep(v0, tau, sched, p):
    """Advance M dv/dt = -S(v) (:func:`coulomb_stiff_part`) by ``tau``: trapezoidal rule.

    A-stable and second order. g(v1) = M v1 + tau/2 S(v1) - c is increasing while
    M > tau/2 F_c / k_s, which the sub-step rule guarantees (h (F_c / k_s) / M <= 2 and
    tau = h / 2); its root lies between 0 and c / M; a bracketed Newton iteration finds it.
    """
    m = p[ix.MASS] + sched[ix.S_M_ADD]
    fc = p[ix.F_COUL] + sched[ix.S_FC_ADD]
    kc, ks = p[ix.K_C], p[ix.K_SPLIT]
    half = 0.5 * tau
    c = m * v0 - half * coulomb_stiff_part(v0, fc, p)
    lo = min(0.0, c / m)
    hi = max(0.0, c / m)
    v = c / m  # away from v = 0, S is ~0 and this guess already solves g = 0
    tol = 1e-13 * m
    for _ in range(60):
        t1 = math.tanh(v / kc)
        t2 = math.tanh(v / ks)
        g = m * v + half * fc * (t1 - t2) - c
        if abs(g) <= tol * (abs(v) + kc):
            return v
        if g > 0.0:
            hi = v
        else:
            lo = v
        dg = m + half * fc * ((1.0 - t1 * t1) / kc - (1.0 - t2 * t2) / ks)
        v = v - g / dg
        if v <= lo or v >= hi:
            v = 0.5 * (lo + hi)
    return v


@njit(cache=True, error_model="numpy")
def rk4_step(s, u_t, u_l, sched, p, h, k1, k2, k3, k4, tmp, q):
    """One step of length h, in place on ``s``: Strang splitting of the stiff friction.

    implicit half step of the stiff Coulomb part S(v) (:func:`friction_substep`) ->
    classical RK4 of everything else -> implicit half step. Second order overall; RK4
    carries the hydraulics, spools, viscous friction and end stops, whose fastest modes
    (config.derived.fastest_explicit_rate) set the number of sub-steps. Because S vanishes
    away from v = 0, the splitting leaves the motion phases untouched (docs/model.md).
    """
    n = s.shape[0]
    s[ix.X_VEL] = friction_substep(s[ix.X_VEL], 0.5 * h, sched, p)
    derivative(s, u_t, u_l, sched, p, k1, q, True)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * h * k1[i]
    derivative(tmp, u_t, u_l, sched, p, k2, q, True)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * h * k2[i]
    derivative(tmp, u_t, u_l, sched, p, k3, q, True)
    for i in range(n):
        tmp[i] = s[i] + h * k3[i]
    derivative(tmp, u_t, u_l, sched, p, k4, q, True)
    for i in range(n):
        s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    s[ix.X_VEL] = friction_substep(s[ix.X_VEL], 0.5 * h, sched, p)
    clamp_state(s, sched, p)


@njit(cache=True, error_model="numpy")
def command_for_flow(q_des, p_a, ps, pt, kq, dp_tr, dp_min):
    """Spool opening that gives flow ``q_des`` into chamber A, inverting (5.16)/(5.19).

    The flow-direction case picks the metering edge (supply->A for q_des >= 0, A->tank
    otherwise), as (7.56)-(7.58). The pressure drop is floored at ``dp_min`` so a measured
    drop near zero cannot ask for an unbounded opening. Result clipped to [-1, 1].
    """
    if q_des >= 0.0:
        dp = max(ps - p_a, dp_min)
    else:
        dp = max(p_a - pt, dp_min)
    u = q_des / (kq * reg_sqrt(dp, dp_tr))
    return min(max(u, -1.0), 1.0)
