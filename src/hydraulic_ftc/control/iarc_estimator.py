"""The IARC's parameter estimator (ch. 7.2): signals, regressors and the three RLS updates.

Per sample, from the raw measurements and the previous test-valve command u (the thesis
takes x_v = u, (7.58)):

* raw signals (7.70)-(7.72) with V1, V2 from the measured position and the valve flows
  Q1, Q2 of :func:`hydraulic_ftc.physics.rig.valve_flows` at the measured pressures, plus
  the valve's own laminar leakage (:func:`hydraulic_ftc.physics.rig.valve_leakage`, C.2.1)
  when ``IarcSettings.valve_leakage_model`` is on (the law's ``kleak`` > 0);
* a 3rd-order Butterworth state-variable filter bank (:mod:`hydraulic_ftc.estimation.filters`)
  gives each filtered signal and its exact filtered derivative s x_f (7.73)-(7.76);
* regressors (7.77)-(7.79), with the signs that follow from the model (7.2)-(7.3):
  y1 = [s x2f, x2f, S(x2)_f, -1] . [th1..th4],
  y2 = [s x3f, +(A1/V1)_f] . [th5, th6],  y3 = [s x4f, -(A2/V2)_f] . [th5, th7].
  (7.71)-(7.72) as printed carry the opposite signs on th6, th7; rearranging (7.2),
  -A1/V1 x2 + Q1/V1 = th5 p1' + th6/V1, shows the printed sign is a typo, and (7.78)-(7.79)
  (both +) are right for th6 only. With the printed signs the leakage estimates came out
  with the wrong sign in the campaign (docs/iarc.md).
* three RLS updates (:func:`hydraulic_ftc.estimation.rls.rls_step`), gated while the
  filtered velocity is below the gate (ch. 11.3.1, fig. 11.4); estimators 2 and 3 may have
  their own gate (``flow_velocity_gate_mm_s``, 0 in the `robust` preset: the leak flows and
  A/V stays excited while the rod stands still); the ``estimator_active`` diagnostic is
  estimator 1's gate;
* optionally (``match_pressure_lag``) estimator 1's velocity channels x2, S(x2) pass the
  pressure transducers' first-order lag before the filter bank, as y1 = p1 A1 - p2 A2 does;
* theta5 is estimated by estimators 2 and 3; the law uses their information-weighted
  mean (:func:`hydraulic_ftc.estimation.rls.fuse_theta5`, weights 1 / Gamma_11);
* optionally (``FlowGainEstimate``) theta8 = 1 - kappa in estimators 2 and 3, fused the same
  way; held without a velocity sensor and while the rod stands still; its entry of Gamma
  starts at start_factor x gamma0 and decays to gamma0 (:func:`g8_decay`);
* optionally each parameter forgets at its own rate (``alpha_per_parameter``, vector
  forgetting in :func:`~hydraulic_ftc.estimation.rls.rls_step`), and estimator 1 takes a
  parameter whose estimate leaves its own recent mean as unknown again (``ChangeReset``,
  :func:`change_reset`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydraulic_ftc.control.iarc import (
    IP_A1,
    IP_A2,
    IP_DP_TR,
    IP_KC,
    IP_KLEAK,
    IP_KQ,
    IP_V01,
    IP_V02,
)
from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.dsp import lag_factor
from hydraulic_ftc.estimation.filters import butter_svf, svf_bank_step
from hydraulic_ftc.estimation.rls import (
    FLAG_RATE_LIMITED,
    INFO_FLAGS,
    INFO_RESETS,
    INFO_SIZE,
    fuse_theta5,
    rls_step,
    rls_work_size,
)
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import valve_flows, valve_leakage

ORDER = 3  # (7.73)
N_CH = 11  # filter-bank channels; the last two only when the flow gain is estimated
C_FL, C_X2, C_S, C_Y2, C_X3, C_A1V1, C_Y3, C_X4, C_A2V2, C_Q1, C_Q2 = range(N_CH)
N_CH_THESIS = C_Q1  # channels of (7.70)-(7.79)
SIZES = (4, 3, 3)  # capacities; estimators 2 and 3 run with 2 unless the flow gain is on
THETA_SEL = ((0, 1, 2, 3), (4, 5), (4, 6))  # which theta each estimator holds (+ theta8)


def _rls_params(n: int) -> Layout:
    return Layout(f"rls{n}_params", [
        Field("nu", 1, "-", "normalisation factor (7.87)"),
        Field("alpha", n, "1/s", "forgetting factor of each parameter (7.88)"),
        Field("rho_max", 1, "SI", "largest eigenvalue of Gamma (7.91)"),
        Field("rho_min", 1, "SI", "reset threshold (7.90)"),
        Field("gamma0", n, "SI", "diagonal of Gamma(0) (7.89)"),
        Field("theta_min", n, "SI", "projection lower bounds"),
        Field("theta_max", n, "SI", "projection upper bounds"),
        Field("theta_dot_max", n, "SI/s", "rate limits (7.91)"),
    ])


def _rls_state(n: int) -> Layout:
    return Layout(f"rls{n}_state", [
        Field("theta", n, "SI", "estimate"),
        Field("gamma", n * n, "SI", "adaptation gain Gamma, row major (7.88)"),
        Field("theta_dot", n, "SI/s", "estimate rate of the last update"),
        Field("info", INFO_SIZE, "count", "covariance resets, flags of the last call",
              kind="int64"),
    ])


PARAMS = Layout("estimator_params", [
    Field("ad", ORDER * ORDER, "-", "state-variable filter, discrete A (row major) (7.73)"),
    Field("bd", ORDER, "-", "state-variable filter, discrete B"),
    Field("v_gate", 1, "m/s", "excitation gate on |filtered velocity|"),
    Field("a_gate", 1, "m/s2", "excitation gate on |filtered acceleration|"),
    Field("v_gate_flow", 1, "m/s", "estimators 2 and 3: gate on |filtered velocity|; < 0: "
          "the gates of estimator 1"),
    Field("lag_a", 1, "-", "1 - exp(-dt/tau_p): the pressure transducers' lag on estimator "
          "1's velocity channels (1 = none)"),
    Field("n_flow", 1, "count", "parameters of estimators 2 and 3: 2 (the thesis) or 3 (with "
          "theta8 = 1 - flow-gain factor, config.estimator.FlowGainEstimate)"),
    Field("g8_start", 2, "s/m4", "theta8's Gamma entry of estimators 2 and 3 at the start "
          "(FlowGainEstimate.start_factor x gamma0); it decays to gamma0 (g8_decay)"),
    Field("cd_threshold", 4, "SI", "estimator 1: departure of theta1..4 from their mean that "
          "restarts the fit (config.estimator.ChangeReset; inf = not watched)"),
    Field("cd_veto", 4, "SI", "a departure beyond this of any parameter holds the change reset"),
    Field("cd_a", 1, "-", "dt / tau of that mean; 0 = no change reset"),
    Field("cd_hold", 1, "s", "no change reset for this long after one and after the start"),
    *[Field(f"rls{i + 1}", _rls_params(n).size, "-", f"estimator {i + 1}", sub=_rls_params(n))
      for i, n in enumerate(SIZES)],
])
STATE = Layout("estimator_state", [
    Field("svf", N_CH * ORDER, "SI", "filter-bank states, channel major (7.73)-(7.76)"),
    *[Field(f"rls{i + 1}", _rls_state(n).size, "-", f"estimator {i + 1}", sub=_rls_state(n))
      for i, n in enumerate(SIZES)],
    Field("lag", 2, "SI", "velocity and S(x2) through the pressure lag [m/s, -]"),
    Field("g8", 2, "s/m4", "theta8's Gamma entry (its reset value) of estimators 2 and 3"),
    Field("cd_mean", 4, "SI", "estimator 1: theta1..4 low-passed (ChangeReset)"),
    Field("cd_hold", 1, "s", "time left without change reset"),
    Field("cd_resets", 1, "count", "change resets so far"),
])
SCRATCH = Layout("estimator_scratch", [
    Field("raw", N_CH, "SI", "raw channel values (7.70)-(7.72)"),
    Field("phi1", 4, "SI", "regressor (7.77)"),
    Field("phi2", 3, "SI", "regressor (7.78) (+ theta8's)"),
    Field("phi3", 3, "SI", "regressor (7.79) (+ theta8's)"),
    *[Field(f"work{i + 1}", rls_work_size(n) + n * n + n, "-", f"RLS {i + 1} scratch (+ a "
            "copy of the active block of Gamma and of Gamma(0))") for i, n in enumerate(SIZES)],
])
N_EP = PARAMS.size
N_ES = STATE.size
N_EW = SCRATCH.size

# offsets for the compiled code (module constants: numba folds them)
E_AD = PARAMS.offset("ad")
E_BD = PARAMS.offset("bd")
E_VGATE = PARAMS.offset("v_gate")
E_AGATE = PARAMS.offset("a_gate")
E_VGATE_FLOW = PARAMS.offset("v_gate_flow")
E_LAG = PARAMS.offset("lag_a")
S_LAG = STATE.offset("lag")
EP1, EP2, EP3 = (PARAMS.offset(f"rls{i}") for i in (1, 2, 3))
S_Z = STATE.offset("svf")
ES1, ES2, ES3 = (STATE.offset(f"rls{i}") for i in (1, 2, 3))
W_RAW = SCRATCH.offset("raw")
W_PHI1 = SCRATCH.offset("phi1")
W_PHI2 = SCRATCH.offset("phi2")
W_PHI3 = SCRATCH.offset("phi3")
W_WORK1, W_WORK2, W_WORK3 = (SCRATCH.offset(f"work{i}") for i in (1, 2, 3))
N_WORK1, N_WORK2 = (SCRATCH.field(f"work{i}").size for i in (1, 2))
# inside an RLS state block of n parameters: theta, gamma, theta_dot, info
R_GAMMA1 = 4  # n = 4
R_TDOT1 = 4 + 16
R_INFO1 = 4 + 16 + 4
R_GAMMA2 = 3  # capacity 3: theta 3, gamma 9, theta_dot 3, info
R_TDOT2 = 3 + 9
R_INFO2 = 3 + 9 + 3
assert _rls_state(4).offset("info") == R_INFO1 and _rls_state(3).offset("info") == R_INFO2
E_NFLOW = PARAMS.offset("n_flow")
E_G8 = PARAMS.offset("g8_start")
R_G0 = _rls_params(3).offset("gamma0")  # Gamma(0) inside an RLS parameter block
R_G0_1 = _rls_params(4).offset("gamma0")
for _m in (3, 4):  # the offsets _run_rls computes from the capacity m
    _L = _rls_params(_m)
    assert (_L.offset("alpha"), _L.offset("rho_max"), _L.offset("rho_min"), _L.offset("gamma0"),
            _L.offset("theta_min"), _L.offset("theta_dot_max")) == (1, 1 + _m, 2 + _m, 3 + _m,
                                                                  3 + 2 * _m, 3 + 4 * _m)
S_G8 = STATE.offset("g8")
E_CD_THR = PARAMS.offset("cd_threshold")
E_CD_A = PARAMS.offset("cd_a")
E_CD_VETO = PARAMS.offset("cd_veto")
E_CD_HOLD = PARAMS.offset("cd_hold")
S_CD_M = STATE.offset("cd_mean")
S_CD_H = STATE.offset("cd_hold")
S_CD_N = STATE.offset("cd_resets")


def params(settings, theta_min: np.ndarray, theta_max: np.ndarray, dt: float,
           pressure_tau_s: float = 0.0) -> np.ndarray:
    """Pack :class:`~hydraulic_ftc.config.estimator.EstimatorSettings` (None: table 8.3).

    ``pressure_tau_s``: the pressure transducers' first-order lag of the controller's bench
    (used when ``settings.match_pressure_lag``)."""
    from hydraulic_ftc.config.estimator import load_estimator

    if settings is None:
        settings = load_estimator()
    ep = PARAMS.zeros()
    ad, bd = butter_svf(settings.cutoff_hz, dt, ORDER)
    PARAMS.view(ep, "ad")[:] = ad.ravel()
    PARAMS.view(ep, "bd")[:] = bd
    ep[E_VGATE] = settings.velocity_gate_m_s
    ep[E_AGATE] = settings.acceleration_gate_m_s2
    ep[E_VGATE_FLOW] = settings.flow_velocity_gate_m_s
    ep[E_LAG] = lag_factor(dt, pressure_tau_s) if settings.match_pressure_lag else 1.0
    cr = settings.change_reset
    if cr is not None:
        ep[E_CD_THR:E_CD_THR + 4] = cr.threshold
        ep[E_CD_VETO:E_CD_VETO + 4] = cr.veto
        ep[E_CD_A] = dt / cr.tau_s
        ep[E_CD_HOLD] = cr.hold_s
    fg = settings.flow_gain
    ep[E_NFLOW] = 2.0 if fg is None else 3.0
    for i, (arr, sel) in enumerate(zip(settings.arrays(), THETA_SEL, strict=True)):
        blk = f"rls{i + 1}."
        n = len(sel)
        ep[PARAMS.slice(blk + "nu").start] = arr.nu
        PARAMS.view(ep, blk + "alpha")[:n] = arr.alpha
        ep[PARAMS.slice(blk + "rho_max").start] = arr.rho_max
        ep[PARAMS.slice(blk + "rho_min").start] = arr.rho_min
        PARAMS.view(ep, blk + "gamma0")[:n] = arr.gamma0
        PARAMS.view(ep, blk + "theta_min")[:n] = theta_min[list(sel)]
        PARAMS.view(ep, blk + "theta_max")[:n] = theta_max[list(sel)]
        PARAMS.view(ep, blk + "theta_dot_max")[:n] = arr.theta_dot_max
        if i > 0:  # theta8 = 1 - kappa: its slot (unused when n_flow = 2)
            g = 1.0 if fg is None else fg.gamma0[i - 1]
            PARAMS.view(ep, blk + "gamma0")[2] = g
            own = settings.estimator2 if i == 1 else settings.estimator3
            PARAMS.view(ep, blk + "alpha")[2] = own.alpha  # theta8 forgets like the estimator
            PARAMS.view(ep, blk + "theta_min")[2] = 0.0 if fg is None else 1.0 - fg.factor_max
            PARAMS.view(ep, blk + "theta_max")[2] = 0.0 if fg is None else 1.0 - fg.factor_min
            PARAMS.view(ep, blk + "theta_dot_max")[2] = 1.0 if fg is None else fg.theta_dot_max
            ep[E_G8 + i - 1] = g if fg is None else g * fg.start_factor
    return ep


def set_initial(ep: np.ndarray, es: np.ndarray, theta0: np.ndarray) -> None:
    """theta_hat(0) and Gamma(0) = diag(gamma0) (7.89) of the three estimators."""
    for i, sel in enumerate(THETA_SEL):
        blk = f"rls{i + 1}."
        m = SIZES[i]
        th = np.zeros(m)
        th[:len(sel)] = theta0[list(sel)]  # theta8(0) = 0: the bench's flow gain
        STATE.view(es, blk + "theta")[:] = th
        g = np.zeros((m, m))
        g0 = PARAMS.view(ep, blk + "gamma0")
        for j in range(m):  # diag(gamma0); theta8's entry too (held or unused when n < m)
            g[j, j] = g0[j]
        if i > 0:  # theta8 starts from its start value (FlowGainEstimate.start_factor)
            g[2, 2] = es[S_G8 + i - 1] = ep[E_G8 + i - 1]
        STATE.view(es, blk + "gamma")[:] = g.ravel()
    es[S_CD_M:S_CD_M + 4] = theta0[:4]
    es[S_CD_H] = ep[E_CD_HOLD]
    es[S_CD_N] = 0.0


@njit(cache=True, error_model="numpy")
def _signals(y, u_prev, lp, raw):
    """Raw (unfiltered) channel values (7.70)-(7.72) from one measurement."""
    a1, a2 = lp[IP_A1], lp[IP_A2]
    x, x2, p1, p2 = y[ix.Y_POS], y[ix.Y_VEL], y[ix.Y_P1], y[ix.Y_P2]
    v1 = lp[IP_V01] + a1 * x
    v2 = lp[IP_V02] - a2 * x
    q1, q2 = valve_flows(u_prev, p1, p2, y[ix.Y_PS], y[ix.Y_PT], lp[IP_KQ], lp[IP_DP_TR])
    kl = lp[IP_KLEAK]  # C.2.1: the valve's laminar leakage, as the plant model has it
    ql1 = valve_leakage(kl, p1, y[ix.Y_PS], y[ix.Y_PT]) if kl > 0.0 else 0.0
    ql2 = valve_leakage(kl, p2, y[ix.Y_PS], y[ix.Y_PT]) if kl > 0.0 else 0.0
    raw[C_FL] = p1 * a1 - p2 * a2  # y1 (7.70)
    raw[C_X2] = x2
    raw[C_S] = math.tanh(x2 / lp[IP_KC])
    raw[C_Y2] = -a1 * a1 / v1 * x2 + (q1 + ql1) * a1 / v1  # y2 (7.71)
    raw[C_X3] = p1 * a1
    raw[C_A1V1] = a1 / v1
    raw[C_Y3] = a2 * a2 / v2 * x2 + (q2 + ql2) * a2 / v2  # y3 (7.72)
    raw[C_X4] = p2 * a2
    raw[C_A2V2] = a2 / v2
    raw[C_Q1] = q1 * a1 / v1  # theta8's regressors (config.estimator.FlowGainEstimate)
    raw[C_Q2] = q2 * a2 / v2


@njit(cache=True, error_model="numpy")
def init_state(ep, es, ew, y, lp):
    """Filters at steady state on the first measurement (valve closed, u = 0)."""
    raw = ew[W_RAW:W_RAW + N_CH]
    _signals(y, 0.0, lp, raw)
    z = es[S_Z:S_Z + N_CH * ORDER].reshape((N_CH, ORDER))
    for i in range(N_CH):
        z[i, 0] = raw[i]
        for j in range(1, ORDER):
            z[i, j] = 0.0
    es[S_LAG] = raw[C_X2]
    es[S_LAG + 1] = raw[C_S]


@njit(cache=True, error_model="numpy")
def g8_decay(g8, floor, gamma, phi, nu, dt):
    """One sample of theta8's adaptation gain: the least-squares decay (7.89) without
    forgetting of its diagonal entry, d g/dt = -g^2 phi8^2 / (1 + nu phi' Gamma phi), down to
    ``floor`` (gamma0, the constant-gain rate of the preset). Stepped in information form,
    d(1/g)/dt = phi8^2 / (1 + nu q), exact over a sample for constant q and never below 0.
    ``gamma`` is the estimator's 3 x 3 Gamma (row major) with theta8's entry equal to ``g8``.

    Why: estimators 2 and 3 run at Gamma = Gamma(0) (the reset (7.90) fires every sample,
    see the presets), so a slow theta8 (needed against leak confusion) is slow from the start
    too. Starting from start_factor x gamma0 lets theta8 learn the flow gain while it knows
    nothing, then slows to gamma0 as information accumulates (FlowGainEstimate.start_factor).
    """
    if g8 <= floor:
        return floor
    q = 0.0
    for i in range(3):
        for j in range(3):
            q += phi[i] * gamma[3 * i + j] * phi[j]
    g8 = 1.0 / (1.0 / g8 + phi[2] * phi[2] * dt / (1.0 + nu * q))  # information form
    return floor if g8 < floor else g8


@njit(cache=True, error_model="numpy")
def change_reset(ep, es, dt, update):
    """Estimator 1's change reset (config.estimator.ChangeReset), after its update.

    The mean m of theta1..4 follows theta_hat with dt / tau while the estimator updates.
    When |theta_hat_i - m_i| exceeds its threshold, parameter i is taken as unknown again:
    Gamma1[i, i] += Gamma1(0)[i, i] (the start value (7.89); Gamma1 stays symmetric positive
    definite, the information on the other parameters is kept) and m <- theta_hat; then no
    further reset is taken for the hold time (counted in time, m follows theta_hat meanwhile).
    """
    flags = es[ES1 + R_INFO1 + INFO_FLAGS:ES1 + R_INFO1 + INFO_FLAGS + 1].view(np.int64)[0]
    if flags & FLAG_RATE_LIMITED:
        es[S_CD_H] = ep[E_CD_HOLD]  # a rate limit binds (7.91): a transient, not evidence
    if es[S_CD_H] > 0.0 or not update:
        es[S_CD_H] -= dt
        for i in range(4):
            es[S_CD_M + i] = es[ES1 + i]
        return
    a = ep[E_CD_A]
    veto = False
    for i in range(4):
        es[S_CD_M + i] += a * (es[ES1 + i] - es[S_CD_M + i])
        veto |= abs(es[ES1 + i] - es[S_CD_M + i]) > ep[E_CD_VETO + i]
    fired = False
    for i in range(4):
        if not veto and abs(es[ES1 + i] - es[S_CD_M + i]) > ep[E_CD_THR + i]:
            es[ES1 + R_GAMMA1 + 5 * i] += ep[EP1 + R_G0_1 + i]  # Gamma1[i, i] += gamma0_i
            fired = True
    if fired or veto:
        for i in range(4):
            es[S_CD_M + i] = es[ES1 + i]
        es[S_CD_H] = ep[E_CD_HOLD]
        if fired:
            es[S_CD_N] += 1.0


@njit(cache=True, error_model="numpy")
def _run_rls(ep, es, work, eo, so, m, n, phi, yv, dt, update, g8):
    """RLS of an estimator whose blocks have capacity ``m`` (Gamma m x m, row major), with
    the first ``n`` <= m parameters active: the leading n x n block of Gamma is updated
    (through a copy in ``work``), the other parameters and their rows of Gamma are held.
    ``g8`` > 0 replaces the third entry of Gamma(0), the reset value (7.90), when n = 3."""
    theta = es[so:so + n]
    g = es[so + m:so + m + m * m].reshape((m, m))
    tdot = es[so + m + m * m:so + m + m * m + n]
    info = es[so + 2 * m + m * m:so + 2 * m + m * m + 2].view(np.int64)
    b = eo + 3 + m  # gamma0 (layout _rls_params(m): nu, alpha[m], rho_max, rho_min, gamma0[m], ...)
    if n == m:
        gamma = g
    else:
        gamma = work[m * m + m:m * m + m + n * n].reshape((n, n))
        for i in range(n):
            for j in range(n):
                gamma[i, j] = g[i, j]
    g0 = ep[b:b + n]
    if g8 > 0.0 and n == 3:
        g0 = work[m * m + m + n * n:m * m + m + n * n + n]
        for i in range(n):
            g0[i] = ep[b + i]
        g0[2] = g8
    eps = rls_step(theta, gamma, phi[:n], yv, dt, ep[eo], ep[eo + 1:eo + 1 + n], ep[eo + 1 + m],
                   ep[eo + 2 + m], g0, ep[b + m:b + m + n], ep[b + 2 * m:b + 2 * m + n],
                   ep[b + 3 * m:b + 3 * m + n], update, work[:m * m + m], tdot, info)
    if n < m:
        for i in range(n):
            for j in range(n):
                g[i, j] = gamma[i, j]
        for i in range(n, m):
            es[so + m + m * m + i] = 0.0  # held parameters: rate 0
    return eps


@njit(cache=True, error_model="numpy")
def step(ep, es, ew, y, u_prev, lp, dt, th, dth, eps_out, kappa, hold_flow, freeze):
    """One estimator sample; writes the law's theta_hat ``th`` and rates ``dth``, and into
    ``kappa[0]`` the flow-gain factor estimate 1 - theta8 (1.0 when it is not estimated).
    ``hold_flow`` > 0.5 holds theta8 (the velocity is the observer's, not a sensor's): its
    term moves to the output, estimators 2 and 3 run with their two parameters.
    ``freeze`` > 0.5 holds every estimate, as a closed gate does, while the filters run on
    (the runtime after a measurement gap or a valve closure it did not command;
    control.api.pause_estimation).

    Returns 1.0 when the estimators updated (excitation gate open), else 0.0.
    """
    raw = ew[W_RAW:W_RAW + N_CH]  # scratch views: no allocation in the 1 kHz step
    _signals(y, u_prev, lp, raw)
    # y1 = p1 A1 - p2 A2 comes through the pressure transducers' lag; the same lag on the
    # velocity channels keeps y1 and phi1 aligned (a lag on y1 alone biases theta1 by
    # -tau_p theta2: M a + B v lagged = M a + B v - tau_p (M j + B a) + ...)
    la = ep[E_LAG]
    if la < 1.0:  # (la = 1: no lag; skipped, so the thesis's estimator stays bit for bit)
        es[S_LAG] += la * (raw[C_X2] - es[S_LAG])
        es[S_LAG + 1] += la * (raw[C_S] - es[S_LAG + 1])
        raw[C_X2] = es[S_LAG]
        raw[C_S] = es[S_LAG + 1]
    z = es[S_Z:S_Z + N_CH * ORDER].reshape((N_CH, ORDER))
    ad = ep[E_AD:E_AD + ORDER * ORDER].reshape((ORDER, ORDER))
    bd = ep[E_BD:E_BD + ORDER]
    nf = int(ep[E_NFLOW])
    n_ch = N_CH if nf == 3 else N_CH_THESIS  # theta8's regressors only when estimated
    svf_bank_step(ad, bd, z[:n_ch], raw[:n_ch])
    x2f, ax2f = z[C_X2, 0], z[C_X2, 1]
    update = abs(x2f) >= ep[E_VGATE] and abs(ax2f) >= ep[E_AGATE] and freeze < 0.5
    # estimators 2 and 3 (continuity equations): their leakage regressor A/V never vanishes,
    # and the leak flows while the rod stands still, so they may have their own gate
    update_p = update if ep[E_VGATE_FLOW] < 0.0 else (abs(x2f) >= ep[E_VGATE_FLOW]
                                                      and freeze < 0.5)
    phi1 = ew[W_PHI1:W_PHI1 + 4]
    phi1[0] = ax2f  # s x2f  (7.77)
    phi1[1] = x2f
    phi1[2] = z[C_S, 0]
    phi1[3] = -1.0  # (-1)_f of a constant
    eps_out[0] = _run_rls(ep, es, ew[W_WORK1:W_WORK1 + N_WORK1], EP1, ES1, 4, 4, phi1,
                          z[C_FL, 0], dt, update, 0.0)
    if ep[E_CD_A] > 0.0:
        change_reset(ep, es, dt, update)
    y2 = z[C_Y2, 0]
    y3 = z[C_Y3, 0]
    # theta8 held: without a velocity sensor (hold_flow), and while the rod stands still,
    # where its regressor (Q A/V)_f is a constant like the leak's A/V and the two cannot be
    # told apart (the leak is what estimators 2 and 3 must take up at rest)
    if nf == 3 and (hold_flow > 0.5 or abs(x2f) < ep[E_VGATE]):  # a known term of y2, y3
        nf = 2
        y2 -= es[ES2 + 2] * z[C_Q1, 0]
        y3 -= es[ES3 + 2] * z[C_Q2, 0]
    phi2 = ew[W_PHI2:W_PHI2 + 3]
    phi2[0] = z[C_X3, 1]  # s x3f  (7.78)
    phi2[1] = z[C_A1V1, 0]  # +theta6 A1/V1, from (7.2)
    phi2[2] = z[C_Q1, 0]  # +theta8 Q1 A1/V1 (FlowGainEstimate)
    phi3 = ew[W_PHI3:W_PHI3 + 3]
    phi3[0] = z[C_X4, 1]  # s x4f  (7.79)
    phi3[1] = -z[C_A2V2, 0]  # -theta7 A2/V2, from (7.3)
    phi3[2] = z[C_Q2, 0]  # +theta8 Q2 A2/V2
    g8_2 = g8_3 = 0.0  # theta8's reset value: only when it is estimated
    if nf == 3:
        if update_p:
            es[S_G8] = g8_decay(es[S_G8], ep[EP2 + R_G0 + 2],
                                es[ES2 + R_GAMMA2:ES2 + R_TDOT2], phi2, ep[EP2], dt)
            es[S_G8 + 1] = g8_decay(es[S_G8 + 1], ep[EP3 + R_G0 + 2],
                                    es[ES3 + R_GAMMA2:ES3 + R_TDOT2], phi3, ep[EP3], dt)
        g8_2, g8_3 = es[S_G8], es[S_G8 + 1]
    eps_out[1] = _run_rls(ep, es, ew[W_WORK2:W_WORK2 + N_WORK2], EP2, ES2, 3, nf, phi2,
                          y2, dt, update_p, g8_2)
    eps_out[2] = _run_rls(ep, es, ew[W_WORK3:W_WORK3 + N_WORK2], EP3, ES3, 3, nf, phi3,
                          y3, dt, update_p, g8_3)
    for i in range(4):
        th[i] = es[ES1 + i]
        dth[i] = es[ES1 + R_TDOT1 + i]
    g2 = es[ES2 + R_GAMMA2]  # Gamma_2[0, 0]
    g3 = es[ES3 + R_GAMMA2]
    th[4] = fuse_theta5(es[ES2], g2, es[ES3], g3)
    w2 = 1.0 / g2
    w3 = 1.0 / g3
    dth[4] = (w2 * es[ES2 + R_TDOT2] + w3 * es[ES3 + R_TDOT2]) / (w2 + w3)
    th[5] = es[ES2 + 1]
    dth[5] = es[ES2 + R_TDOT2 + 1]
    th[6] = es[ES3 + 1]
    dth[6] = es[ES3 + R_TDOT2 + 1]
    kappa[0] = 1.0
    if ep[E_NFLOW] == 3.0:  # theta8 of both chambers, information-weighted like theta5
        n3 = 3 + 1  # Gamma[2, 2] in a 3 x 3 row-major block
        kappa[0] = 1.0 - fuse_theta5(es[ES2 + 2], es[ES2 + R_GAMMA2 + 2 * n3],
                                     es[ES3 + 2], es[ES3 + R_GAMMA2 + 2 * n3])
    return 1.0 if update else 0.0


def change_resets(es: np.ndarray) -> int:
    """Change resets of estimator 1 so far (config.estimator.ChangeReset)."""
    return int(es[S_CD_N])


def resets(es: np.ndarray) -> tuple[int, int, int]:
    """Covariance resets so far (7.90) of the three estimators."""
    return tuple(int(STATE.view(es, f"rls{i}.info")[INFO_RESETS]) for i in (1, 2, 3))
