"""The IARC's parameter estimator (ch. 7.2): signals, regressors and the three RLS updates.

Per sample, from the raw measurements and the previous test-valve command u (the thesis
takes x_v = u, (7.58)):

* raw signals (7.70)-(7.72) with V1, V2 from the measured position and the valve flows
  Q1, Q2 of :func:`hydraulic_ftc.physics.rig.valve_flows` at the measured pressures;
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
  filtered velocity is below the gate (ch. 11.3.1, fig. 11.4);
* theta5 is estimated by estimators 2 and 3; the law uses their information-weighted
  mean (:func:`hydraulic_ftc.estimation.rls.fuse_theta5`, weights 1 / Gamma_11).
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
    IP_KQ,
    IP_V01,
    IP_V02,
)
from hydraulic_ftc.estimation.filters import butter_svf, svf_bank_step
from hydraulic_ftc.estimation.rls import INFO_RESETS, fuse_theta5, rls_step
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import valve_flows

ORDER = 3  # (7.73)
N_CH = 9  # filter-bank channels
C_FL, C_X2, C_S, C_Y2, C_X3, C_A1V1, C_Y3, C_X4, C_A2V2 = range(N_CH)
SIZES = (4, 2, 2)

# --- parameter vector ep ---------------------------------------------------------------------
E_AD = 0  # ORDER x ORDER
E_BD = E_AD + ORDER * ORDER
E_VGATE = E_BD + ORDER  # [m/s]
E_AGATE = E_VGATE + 1  # [m/s2]
E_RLS = E_AGATE + 1  # per estimator: nu, alpha, rho_max, rho_min, gamma0, min, max, rate max


def _rls_block(n: int) -> int:
    return 4 + 4 * n


_EP_OFF = []
_o = E_RLS
for _n in SIZES:
    _EP_OFF.append(_o)
    _o += _rls_block(_n)
N_EP = _o
EP1, EP2, EP3 = _EP_OFF

# --- state vector es --------------------------------------------------------------------------
S_Z = 0  # N_CH x ORDER filter states


def _state_block(n: int) -> int:
    return n + n * n + n + (n * n + n) + 2  # theta, Gamma, theta_dot, work, info (int64 view)


_ES_OFF = []
_o = S_Z + N_CH * ORDER
for _n in SIZES:
    _ES_OFF.append(_o)
    _o += _state_block(_n)
S_SCR = _o  # per-sample scratch: raw channels (N_CH) and the regressors (4 + 2 + 2)
N_ES = _o + N_CH + 8
ES1, ES2, ES3 = _ES_OFF


def params(settings, theta_min: np.ndarray, theta_max: np.ndarray, dt: float) -> np.ndarray:
    """Pack :class:`~hydraulic_ftc.config.estimator.EstimatorSettings` (None: table 8.3)."""
    from hydraulic_ftc.config.estimator import load_estimator

    if settings is None:
        settings = load_estimator()
    ep = np.zeros(N_EP)
    ad, bd = butter_svf(settings.cutoff_hz, dt, ORDER)
    ep[E_AD:E_AD + ORDER * ORDER] = ad.ravel()
    ep[E_BD:E_BD + ORDER] = bd
    ep[E_VGATE] = settings.velocity_gate_m_s
    ep[E_AGATE] = settings.acceleration_gate_m_s2
    idx = ((0, 1, 2, 3), (4, 5), (4, 6))
    for off, n, arr, sel in zip(_EP_OFF, SIZES, settings.arrays(), idx, strict=True):
        ep[off:off + 4] = (arr.nu, arr.alpha, arr.rho_max, arr.rho_min)
        ep[off + 4:off + 4 + n] = arr.gamma0
        ep[off + 4 + n:off + 4 + 2 * n] = theta_min[list(sel)]
        ep[off + 4 + 2 * n:off + 4 + 3 * n] = theta_max[list(sel)]
        ep[off + 4 + 3 * n:off + 4 + 4 * n] = arr.theta_dot_max
    return ep


def set_initial(ep: np.ndarray, es: np.ndarray, theta0: np.ndarray) -> None:
    """theta_hat(0) and Gamma(0) = diag(gamma0) (7.89) of the three estimators."""
    idx = ((0, 1, 2, 3), (4, 5), (4, 6))
    for eo, so, n, sel in zip(_EP_OFF, _ES_OFF, SIZES, idx, strict=True):
        es[so:so + n] = theta0[list(sel)]
        es[so + n:so + n + n * n] = np.diag(ep[eo + 4:eo + 4 + n]).ravel()


@njit(cache=True, error_model="numpy")
def _signals(y, u_prev, lp, raw):
    """Raw (unfiltered) channel values (7.70)-(7.72) from one measurement."""
    a1, a2 = lp[IP_A1], lp[IP_A2]
    x, x2, p1, p2 = y[ix.Y_POS], y[ix.Y_VEL], y[ix.Y_P1], y[ix.Y_P2]
    v1 = lp[IP_V01] + a1 * x
    v2 = lp[IP_V02] - a2 * x
    q1, q2 = valve_flows(u_prev, p1, p2, y[ix.Y_PS], y[ix.Y_PT], lp[IP_KQ], lp[IP_DP_TR])
    raw[C_FL] = p1 * a1 - p2 * a2  # y1 (7.70)
    raw[C_X2] = x2
    raw[C_S] = math.tanh(x2 / lp[IP_KC])
    raw[C_Y2] = -a1 * a1 / v1 * x2 + q1 * a1 / v1  # y2 (7.71)
    raw[C_X3] = p1 * a1
    raw[C_A1V1] = a1 / v1
    raw[C_Y3] = a2 * a2 / v2 * x2 + q2 * a2 / v2  # y3 (7.72)
    raw[C_X4] = p2 * a2
    raw[C_A2V2] = a2 / v2


@njit(cache=True, error_model="numpy")
def init_state(ep, es, y, lp):
    """Filters at steady state on the first measurement (valve closed, u = 0)."""
    raw = np.empty(N_CH)
    _signals(y, 0.0, lp, raw)
    z = es[S_Z:S_Z + N_CH * ORDER].reshape((N_CH, ORDER))
    for i in range(N_CH):
        z[i, 0] = raw[i]
        for j in range(1, ORDER):
            z[i, j] = 0.0


@njit(cache=True, error_model="numpy")
def _run_rls(ep, es, eo, so, n, phi, yv, dt, update):
    theta = es[so:so + n]
    gamma = es[so + n:so + n + n * n].reshape((n, n))
    tdot = es[so + n + n * n:so + 2 * n + n * n]
    work = es[so + 2 * n + n * n:so + 3 * n + 2 * n * n]
    info = es[so + 3 * n + 2 * n * n:so + 3 * n + 2 * n * n + 2].view(np.int64)
    b = eo + 4
    return rls_step(theta, gamma, phi, yv, dt, ep[eo], ep[eo + 1], ep[eo + 2], ep[eo + 3],
                    ep[b:b + n], ep[b + n:b + 2 * n], ep[b + 2 * n:b + 3 * n],
                    ep[b + 3 * n:b + 4 * n], update, work, tdot, info)


@njit(cache=True, error_model="numpy")
def step(ep, es, y, u_prev, lp, dt, th, dth, eps_out):
    """One estimator sample; writes the law's theta_hat ``th`` and rates ``dth``.

    Returns 1.0 when the estimators updated (excitation gate open), else 0.0.
    """
    raw = es[S_SCR:S_SCR + N_CH]  # scratch views: no allocation in the 1 kHz step
    _signals(y, u_prev, lp, raw)
    z = es[S_Z:S_Z + N_CH * ORDER].reshape((N_CH, ORDER))
    ad = ep[E_AD:E_AD + ORDER * ORDER].reshape((ORDER, ORDER))
    bd = ep[E_BD:E_BD + ORDER]
    svf_bank_step(ad, bd, z, raw)
    x2f, ax2f = z[C_X2, 0], z[C_X2, 1]
    update = abs(x2f) >= ep[E_VGATE] and abs(ax2f) >= ep[E_AGATE]
    phi1 = es[S_SCR + N_CH:S_SCR + N_CH + 4]
    phi1[0] = ax2f  # s x2f  (7.77)
    phi1[1] = x2f
    phi1[2] = z[C_S, 0]
    phi1[3] = -1.0  # (-1)_f of a constant
    eps_out[0] = _run_rls(ep, es, EP1, ES1, 4, phi1, z[C_FL, 0], dt, update)
    phi2 = es[S_SCR + N_CH + 4:S_SCR + N_CH + 6]
    phi2[0] = z[C_X3, 1]  # s x3f  (7.78)
    phi2[1] = z[C_A1V1, 0]  # +theta6 A1/V1, from (7.2)
    eps_out[1] = _run_rls(ep, es, EP2, ES2, 2, phi2, z[C_Y2, 0], dt, update)
    phi3 = es[S_SCR + N_CH + 6:S_SCR + N_CH + 8]
    phi3[0] = z[C_X4, 1]  # s x4f  (7.79)
    phi3[1] = -z[C_A2V2, 0]  # -theta7 A2/V2, from (7.3)
    eps_out[2] = _run_rls(ep, es, EP3, ES3, 2, phi3, z[C_Y3, 0], dt, update)
    for i in range(4):
        th[i] = es[ES1 + i]
        dth[i] = es[ES1 + 4 + 16 + i]
    g2 = es[ES2 + 2]  # Gamma_2[0, 0]
    g3 = es[ES3 + 2]
    th[4] = fuse_theta5(es[ES2], g2, es[ES3], g3)
    w2 = 1.0 / g2
    w3 = 1.0 / g3
    dth[4] = (w2 * es[ES2 + 2 + 4] + w3 * es[ES3 + 2 + 4]) / (w2 + w3)
    th[5] = es[ES2 + 1]
    dth[5] = es[ES2 + 2 + 4 + 1]
    th[6] = es[ES3 + 1]
    dth[6] = es[ES3 + 2 + 4 + 1]
    return 1.0 if update else 0.0


def resets(es: np.ndarray) -> tuple[int, int, int]:
    """Covariance resets so far (7.90) of the three estimators."""
    out = []
    for so, n in zip(_ES_OFF, SIZES, strict=True):
        o = so + 3 * n + 2 * n * n
        out.append(int(es[o:o + 2].view(np.int64)[INFO_RESETS]))
    return tuple(out)
