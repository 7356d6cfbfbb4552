"""State observer of the IARC's inputs: velocity without a velocity sensor (issue 13).

Model (the IARC's own mechanical equation, (5.1) with (7.77)'s regressor)::

    x' = v
    m v' = F - b v + d,        F = A1 p1 - A2 p2 - (F_load - m_emu a_ref)
    d' = w                     (random walk: load-force error, Coulomb friction, D1n, mass error)

with m = the controller's initial theta1 (its prior M_eq, the same in both load modes; or,
``mass_source = "theta1_hat"``, the IARC's estimate of each sample), b = its initial theta2
(or the preset's values), F_load = A3 p3
- A4 p4 the load cylinder's measured force and m_emu a_ref the inertia it is told to emulate
(B.2). The same equation holds in both load modes: with the force-controlled load the
plant is 25 kg + the load force, which is m_emu a_ref plus everything else the load cylinder
does (emulated friction, force-controller error: measured, so in F); in "ideal" mode the
emulated mass is in the plant (m_emu = 0 for the controller) and F_load is the small force
of the load cylinder tracking zero. d absorbs the rest (mass error, friction, D1n).

Design (offline, :func:`params`): for each mass of a log-spaced grid over theta1's range,
zero-order-hold discretisation with ``scipy.signal.cont2discrete`` and the steady-state prior
covariance from ``scipy.linalg.solve_discrete_are`` (:func:`kalman_design`); noise from the
bench's sensor sigmas (ch. 11 intro) and the preset's random-walk intensity. The compiled
:func:`step` interpolates Ad, Bd, M at the current mass (linear in log mass) and does the
correct / predict arithmetic of the current-estimate form (a few dozen flops, no
allocation)::

    z_k|k   = z_k|k-1 + M (x_meas,k - z_k|k-1[0])
    z_k+1|k = Ad z_k|k + Bd F_k

It then writes the measurement vectors the law (``ym``) and the ch. 7.2 estimator (``ye``)
use: the measurement itself while a velocity sensor is present and healthy (bit for bit),
otherwise the estimate (``kalman``) or the thesis's ch. 12.1 rig pipeline (``thesis_rig``).
A velocity sensor is declared failed (latched) when its value is non-finite, or when it
repeats its last value or reads exactly 0 on N consecutive samples while the estimate says
the rod moves (frozen / dead sensor; a noisy sensor does neither). The test is model-free on
purpose: a residual test |v_meas - v_hat| false-alarmed in the fast Coulomb-step transients
(280 mm/s residual with a healthy sensor). A suspect sample is replaced by the estimate at
once, so the law's filtered velocity continues from the estimate (bumpless). The residual is
recorded (``v_residual``) for diagnosis; bias or gain faults are not detected.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydraulic_ftc.config.units import BAR, MM
from hydraulic_ftc.control.iarc import IP_A1, IP_A2
from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.physics import indices as ix

KIND_KALMAN = 0
KIND_RIG = 1
KINDS = {"kalman": KIND_KALMAN, "thesis_rig": KIND_RIG}
N_Z = 3  # x, v, d
N_M = 24  # masses of the gain schedule (log-spaced over theta1's range)
N_COEF = N_Z * N_Z + 2 * N_Z  # Ad, Bd, M per grid mass

PARAMS = Layout("observer_params", [
    Field("kind", 1, "code", "0: Kalman estimate replaces v; 1: ch. 12.1 rig pipeline"),
    Field("velocity_sensor", 1, "flag", "1: the bench measures the velocity"),
    Field("detect", 1, "flag", "1: watch the velocity sensor, switch on failure"),
    Field("x_from_estimate", 1, "flag", "1: without velocity, the law gets x_hat too"),
    Field("load_force", 1, "flag", "1: F also takes the load cylinder's measured force "
          "less its emulated inertia"),
    Field("table", N_M * N_COEF, "SI", "per grid mass: discrete A (row major, ZOH), B of F "
          "[per N], steady-state Kalman gain M (current-estimate form)"),
    Field("log_m0", 1, "ln kg", "log of the first grid mass"),
    Field("dlog_m", 1, "-", "log spacing of the mass grid"),
    Field("mass_fixed", 1, "kg", "> 0: this mass; 0: the IARC's theta1_hat"),
    Field("moving_thr", 1, "m/s", "|v_hat| above which a frozen / zero reading is suspect"),
    Field("suspect_n", 1, "samples", "consecutive suspect samples that latch the failure"),
    Field("dt", 1, "s", "sample period of the design"),
    Field("lp_b", 2, "-", "rig pipeline: first-order filter on the estimator's velocity"),
    Field("lp_a", 2, "-", "its denominator"),
])
STATE = Layout("observer_state", [
    Field("z", N_Z, "SI", "prior estimate (x [m], v [m/s], d [N]) for this sample"),
    Field("x_prev", 1, "m", "previous measured position (rig pipeline difference)"),
    Field("coef", N_COEF, "SI", "Ad, Bd, M interpolated at the current mass"),
    Field("lp_z", 1, "m/s", "rig pipeline velocity filter state"),
    Field("failed", 1, "flag", "1: the velocity sensor was declared failed (latched)"),
    Field("fail_k", 1, "sample", "sample at which it was declared failed; -1: never"),
    Field("suspect", 1, "samples", "consecutive suspect samples"),
    Field("v_prev", 1, "m/s", "previous measured velocity (frozen test)"),
    Field("y_prev", 3, "SI", "previous x, p1, p2 (a repeated sample is stale: runtime)"),
    Field("dx_prev", 1, "m/s", "previous position difference (rig pipeline)"),
    Field("k", 1, "sample", "samples so far"),
    Field("out", 6, "SI", "x_hat, v_hat, d_hat, residual, velocity from estimate, failed"),
])
N_OP = PARAMS.size
N_OS = STATE.size
O_KIND = PARAMS.offset("kind")
O_VS = PARAMS.offset("velocity_sensor")
O_DETECT = PARAMS.offset("detect")
O_XEST = PARAMS.offset("x_from_estimate")
O_LOADF = PARAMS.offset("load_force")
O_TAB = PARAMS.offset("table")
O_LM0 = PARAMS.offset("log_m0")
O_DLM = PARAMS.offset("dlog_m")
O_MFIX = PARAMS.offset("mass_fixed")
O_THR = PARAMS.offset("moving_thr")
O_NSUS = PARAMS.offset("suspect_n")
O_DT = PARAMS.offset("dt")
O_LPB = PARAMS.offset("lp_b")
O_LPA = PARAMS.offset("lp_a")
Q_Z = STATE.offset("z")
Q_XPREV = STATE.offset("x_prev")
Q_COEF = STATE.offset("coef")
Q_LPZ = STATE.offset("lp_z")
Q_FAILED = STATE.offset("failed")
Q_FAILK = STATE.offset("fail_k")
Q_SUS = STATE.offset("suspect")
Q_VPREV = STATE.offset("v_prev")
Q_YPREV = STATE.offset("y_prev")
Q_DXPREV = STATE.offset("dx_prev")
Q_K = STATE.offset("k")
Q_OUT = STATE.offset("out")
OUT_NAMES = (("x_hat", "m"), ("v_hat", "m/s"), ("d_hat", "N"), ("v_residual", "m/s"),
             ("velocity_from_estimate", "-"), ("velocity_sensor_failed", "-"))
N_OUT = len(OUT_NAMES)
Q_FROM_EST = Q_OUT + 4  # "velocity_from_estimate": 1 while the law runs on the estimate


# ---------------------------------------------------------------------------------------------
# design (Python)
# ---------------------------------------------------------------------------------------------


def kalman_design(mass: float, viscous: float, force_sigma: float, walk: float,
                  position_sigma: float, dt: float) -> dict:
    """Steady-state Kalman filter of the (x, v, d) model; returns Ad, Bd, gain M, prior P.

    ``force_sigma`` [N] is the per-sample noise of the force input, ``walk`` [N/sqrt(s)]
    the random-walk intensity of d (per-sample variance walk^2 dt), ``position_sigma`` [m].
    """
    from scipy.linalg import solve_discrete_are
    from scipy.signal import cont2discrete

    a = np.array([[0.0, 1.0, 0.0], [0.0, -viscous / mass, 1.0 / mass], [0.0, 0.0, 0.0]])
    b = np.array([[0.0], [1.0 / mass], [0.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    ad, bd, _, _, _ = cont2discrete((a, b, c, np.zeros((1, 1))), dt, method="zoh")
    # process noise: the force noise enters through Bd, the walk on d directly
    g = np.column_stack([bd[:, 0], [0.0, 0.0, 1.0]])
    q = g @ np.diag([force_sigma ** 2, walk ** 2 * dt]) @ g.T
    r = np.array([[position_sigma ** 2]])
    p = solve_discrete_are(ad.T, c.T, q, r)  # prior covariance (filtering DARE)
    m = p @ c.T / (c @ p @ c.T + r)[0, 0]  # current-estimate gain
    return {"ad": ad, "bd": bd[:, 0], "gain": m[:, 0], "p": p, "c": c}


def mass_grid(m_min: float, m_max: float) -> np.ndarray:
    """The N_M log-spaced masses of the gain schedule [kg]."""
    return np.geomspace(m_min, m_max, N_M)


def params(settings, bench, theta0: np.ndarray, dt: float,
           mass_range: tuple[float, float] = (10.0, 9000.0)) -> np.ndarray:
    """Pack :class:`~hydraulic_ftc.config.observer.ObserverSettings` for the step: one
    Kalman design per mass of :func:`mass_grid` over ``mass_range`` (theta1's range)."""
    from hydraulic_ftc.config.derived import areas
    from hydraulic_ftc.config.observer import load_observer
    from hydraulic_ftc.dsp import c2d_tf

    s = load_observer(settings)
    sens = bench.sensors
    a1, a2 = areas(bench.test_cylinder)
    visc = s.viscous_ns_m if s.viscous_ns_m is not None else max(float(theta0[1]), 0.0)
    sp = sens.test_pressure_sigma_bar * BAR
    sl = sens.load_pressure_sigma_bar * BAR if s.load_force_input else 0.0
    a3, a4 = areas(bench.load_cylinder)
    f_sig = s.force_sigma_n if s.force_sigma_n is not None else max(
        math.sqrt((sp * a1) ** 2 + (sp * a2) ** 2 + (sl * a3) ** 2 + (sl * a4) ** 2), 1.0)
    x_sig = MM * (s.position_sigma_mm if s.position_sigma_mm is not None else max(
        sens.position_sigma_mm, 1e-3))
    grid = mass_grid(*mass_range)
    op = PARAMS.zeros()
    tab = PARAMS.view(op, "table").reshape(N_M, N_COEF)
    op[O_LM0] = math.log(grid[0])
    op[O_DLM] = math.log(grid[1] / grid[0])
    if s.mass_kg is not None:
        op[O_MFIX] = s.mass_kg
    elif s.mass_source == "initial_estimate":
        op[O_MFIX] = float(theta0[0])
    else:
        op[O_MFIX] = 0.0  # theta1_hat, sample by sample
    # a fixed mass: its exact design in row 0 (no interpolation); else the whole grid
    masses = [float(op[O_MFIX])] if op[O_MFIX] > 0.0 else [float(m) for m in grid]
    for i, m in enumerate(masses):
        d = kalman_design(m, visc, f_sig, s.disturbance_walk_n_sqrt_s, x_sig, dt)
        tab[i, :9] = d["ad"].ravel()
        tab[i, 9:12] = d["bd"]
        tab[i, 12:15] = d["gain"]
    op[O_KIND] = KINDS[s.kind]
    op[O_VS] = 1.0 if sens.velocity_sensor else 0.0
    # the E.2.1 differentiator is the thesis's own replacement of the sensor: not watched
    op[O_DETECT] = 1.0 if (s.detect_failure and not sens.velocity_from_position) else 0.0
    op[O_XEST] = 1.0 if s.position_from_estimate else 0.0
    op[O_LOADF] = 1.0 if s.load_force_input else 0.0
    op[O_THR] = s.moving_threshold_mm_s * MM
    op[O_NSUS] = s.suspect_samples
    op[O_DT] = dt
    tau = 1.0 / (2.0 * math.pi * s.estimator_velocity_filter_hz)
    b, a = c2d_tf([1.0], [tau, 1.0], dt, method="zoh")
    PARAMS.view(op, "lp_b")[:] = b
    PARAMS.view(op, "lp_a")[:] = a
    return op


def describe(settings) -> dict:
    from hydraulic_ftc.config.observer import load_observer

    return load_observer(settings).model_dump()


# ---------------------------------------------------------------------------------------------
# compiled
# ---------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def schedule(op, os, mass):
    """Ad, Bd, M at ``mass`` (linear in log mass between grid points) into os.coef; a
    fixed mass (``mass_fixed`` > 0) has its own exact design in row 0."""
    if op[O_MFIX] > 0.0:
        for j in range(N_COEF):
            os[Q_COEF + j] = op[O_TAB + j]
        return
    u = (math.log(max(mass, 1e-3)) - op[O_LM0]) / op[O_DLM]
    i = int(math.floor(u))
    if i < 0:
        i = 0
    if i > N_M - 2:
        i = N_M - 2
    w = min(max(u - i, 0.0), 1.0)
    a = O_TAB + N_COEF * i
    b = a + N_COEF
    for j in range(N_COEF):
        os[Q_COEF + j] = (1.0 - w) * op[a + j] + w * op[b + j]


@njit(cache=True, error_model="numpy")
def init_state(op, os, y, lp, f_load_ni, mass):
    """At the first measurement: rod at rest at x_meas (or at v_meas if measured and finite),
    d balancing the measured pressure force (no start transient)."""
    x0 = y[ix.Y_POS]
    v0 = 0.0
    if op[O_VS] > 0.5 and np.isfinite(y[ix.Y_VEL]):
        v0 = y[ix.Y_VEL]
    f = y[ix.Y_P1] * lp[IP_A1] - y[ix.Y_P2] * lp[IP_A2]
    if op[O_LOADF] > 0.5:
        f -= f_load_ni
    schedule(op, os, mass)
    os[Q_Z] = x0
    os[Q_Z + 1] = v0
    # at rest the model's force balance 0 = F + d
    os[Q_Z + 2] = -f
    os[Q_XPREV] = x0
    os[Q_LPZ] = 0.0
    os[Q_FAILED] = 0.0
    os[Q_FAILK] = -1.0
    os[Q_SUS] = 0.0
    os[Q_VPREV] = np.nan
    for i in range(3):
        os[Q_YPREV + i] = np.nan
    os[Q_DXPREV] = 0.0
    os[Q_K] = 0.0
    for i in range(N_OUT):
        os[Q_OUT + i] = 0.0


@njit(cache=True, error_model="numpy")
def step(op, os, y, lp, f_load_ni, mass, ym, ye):
    """One sample: Kalman correct + predict, failure check, and the measurement vectors.

    ``f_load_ni`` [N]: the load cylinder's measured force less the inertia it emulates
    (m_emu a_ref of (B.2)); with ``load_force`` set, F = A1 p1 - A2 p2 - f_load_ni.
    ``mass`` [kg]: the model's mass now (the IARC's theta1_hat), unless the preset fixes it.

    ``ym`` (for the law's input filters) and ``ye`` (for the ch. 7.2 estimator) are written
    as copies of ``y`` with position / velocity replaced when the velocity is not measured.
    Returns 1.0 when the velocity came from the observer at this sample, else 0.0.
    """
    x_m = y[ix.Y_POS]
    f = y[ix.Y_P1] * lp[IP_A1] - y[ix.Y_P2] * lp[IP_A2]
    if op[O_LOADF] > 0.5:
        f -= f_load_ni
    schedule(op, os, mass)
    c = Q_COEF
    # the runtime steps on the last measurement when no new datagram came: a repeated
    # (x, p1, p2), which a noisy sensor never gives, is no new information: predict only
    stale = (x_m == os[Q_YPREV] and y[ix.Y_P1] == os[Q_YPREV + 1]
             and y[ix.Y_P2] == os[Q_YPREV + 2])
    os[Q_YPREV] = x_m
    os[Q_YPREV + 1] = y[ix.Y_P1]
    os[Q_YPREV + 2] = y[ix.Y_P2]
    # correct (current estimate)
    innov = 0.0 if stale else x_m - os[Q_Z]
    zx = os[Q_Z] + os[c + 12] * innov
    zv = os[Q_Z + 1] + os[c + 13] * innov
    zd = os[Q_Z + 2] + os[c + 14] * innov
    # predict for the next sample
    for i in range(N_Z):
        os[Q_Z + i] = (os[c + 3 * i] * zx + os[c + 3 * i + 1] * zv
                       + os[c + 3 * i + 2] * zd + os[c + 9 + i] * f)
    # is the measured velocity usable?
    v_m = y[ix.Y_VEL]
    resid = 0.0
    use_est = True
    if op[O_VS] > 0.5 and os[Q_FAILED] < 0.5:
        use_est = False
        if op[O_DETECT] > 0.5:
            if not np.isfinite(v_m):
                os[Q_FAILED] = 1.0
                use_est = True
            else:
                resid = v_m - zv
                # a noisy sensor never repeats its value nor reads exactly 0 while the rod
                # moves: a frozen or dead sensor does (model-free, so no false alarm when the
                # model is off in a fast transient)
                if stale:  # a repeated sample repeats v_meas too: not a frozen sensor
                    use_est = os[Q_FROM_EST] > 0.5  # keep the last sample's choice
                elif abs(zv) > op[O_THR] and (v_m == os[Q_VPREV] or v_m == 0.0):
                    os[Q_SUS] += 1.0
                    use_est = True  # a suspect sample: the estimate at once
                    if os[Q_SUS] >= op[O_NSUS]:
                        os[Q_FAILED] = 1.0
                else:
                    os[Q_SUS] = 0.0
            if os[Q_FAILED] > 0.5 and os[Q_FAILK] < 0.0:
                os[Q_FAILK] = os[Q_K]
    elif op[O_VS] > 0.5 and np.isfinite(v_m):
        resid = v_m - zv
    os[Q_VPREV] = v_m
    for i in range(ix.N_MEAS):
        ym[i] = y[i]
        ye[i] = y[i]
    dx = os[Q_DXPREV] if stale else (x_m - os[Q_XPREV]) / op[O_DT]
    os[Q_DXPREV] = dx
    # the rig pipeline's estimator velocity runs every sample (its filter stays current)
    v_rig = op[O_LPB] * dx + os[Q_LPZ]
    os[Q_LPZ] = op[O_LPB + 1] * dx - op[O_LPA + 1] * v_rig
    os[Q_XPREV] = x_m
    if use_est:
        if op[O_KIND] == KIND_RIG:
            # (12.1): the law's 1 Hz filter on the difference = derivative of the filtered x
            ym[ix.Y_VEL] = dx
            ye[ix.Y_VEL] = v_rig
        else:
            ym[ix.Y_VEL] = zv
            ye[ix.Y_VEL] = zv
            if op[O_XEST] > 0.5:
                ym[ix.Y_POS] = zx
                ye[ix.Y_POS] = zx
    os[Q_OUT] = zx
    os[Q_OUT + 1] = zv
    os[Q_OUT + 2] = zd
    os[Q_OUT + 3] = resid
    os[Q_FROM_EST] = 1.0 if use_est else 0.0
    os[Q_OUT + 5] = os[Q_FAILED]
    os[Q_K] += 1.0
    return 1.0 if use_est else 0.0
