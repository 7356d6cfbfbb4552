"""The IARC controller as the kernel and the runtime run it, one 1 kHz step at a time.

Per sample:

1. load side: the reference force (B.2) from the reference trajectory and the emulated
   mass / friction of the scenario, the PI-lead force controller (E.1, discretised) on the
   measured load force, plus velocity feed-forward (:mod:`hydraulic_ftc.control.force`);
   in "ideal load" mode the emulation is applied to the plant directly and the load valve
   only follows (force reference 0);
1b. the state observer (:mod:`hydraulic_ftc.control.state_observer`) gives the measurement
   the law and the estimator work on: y itself with a healthy velocity sensor, else the
   model-based estimate of position and velocity (issue 13);
2. the estimator (ch. 7.2) updates theta_hat from the raw measurements and the previous
   command (:mod:`hydraulic_ftc.control.iarc_estimator`);
3. the measured inputs of the law are low-pass filtered (15 Hz first order, ch. 11.2);
4. the IARC law (:func:`hydraulic_ftc.control.iarc.iarc_law`) gives the test valve command.

Parameters, persistent state and per-sample scratch live in three flat float64 arrays
(``cp``, ``cs``, ``cw``) whose layouts (:data:`PARAMS`, :data:`STATE`, :data:`SCRATCH`) are
declared once below; the offsets used by the compiled step are generated from them, and
the same tables name the values for recordings and checkpoints (docs/controller_api.md).
The step has the uniform controller signature of :mod:`hydraulic_ftc.control.dispatch`.
"""

from __future__ import annotations

from numba import njit

from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control import state_observer as obs
from hydraulic_ftc.control.force import force_step, reference_force
from hydraulic_ftc.control.iarc import (
    LAW_OUT,
    LAW_PARAMS,
    LO_ALPHA2,
    LO_DALPHA2C,
    LO_QL,
    LO_Z1,
    LO_Z2,
    LO_Z3,
    N_IP,
    N_LO,
    iarc_law,
)
from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.dsp import iir_step
from hydraulic_ftc.physics import indices as ix

# --- controller schedule (time-varying inputs of the controller, one row per sample) -------
CS_M_EMU = 0  # emulated extra mass [kg] for the load force reference (B.2)
CS_B_EMU = 1  # emulated extra viscous friction [Ns/m]
CS_FC_EMU = 2  # emulated extra Coulomb friction [N]
N_CSCHED = 3
CSCHED_NAMES = ("m_emu", "b_emu", "fc_emu")  # config.fault_catalogue emulated_column

# --- diagnostics recorded per sample -------------------------------------------------------
DIAG_NAMES = (
    ("theta1_hat", "kg"), ("theta2_hat", "Ns/m"), ("theta3_hat", "N"), ("theta4_hat", "N"),
    ("theta5_hat", "1/Pa"), ("theta6_hat", "m3/s"), ("theta7_hat", "m3/s"),
    ("z1", "m"), ("z2", "m/s"), ("z3", "N"), ("alpha2", "N"), ("q_l", "m2/s"),
    ("dalpha2c", "N/s"), ("f_ref_load", "N"), ("estimator_active", "-"),
    ("eps1", "N"), ("eps2", "m2/s"), ("eps3", "m2/s"),
    ("x_filt", "m"), ("x_ref_filt", "m"),
    *obs.OUT_NAMES,  # the state observer (issue 13)
    ("flow_gain_hat", "-"),  # 1 - theta8 (config.estimator.FlowGainEstimate; 1 when off)
)
N_DIAG = len(DIAG_NAMES)
D_KAPPA = N_DIAG - 1
D_THETA = 0
D_Z1 = 7
D_F_REF = 13
D_ACTIVE = 14
D_EPS = 15
D_XF = 18
D_OBS = 20
assert DIAG_NAMES[D_OBS][0] == "x_hat" and DIAG_NAMES[D_XF][0] == "x_filt"

# --- parameters, state and scratch: declared once, offsets generated --------------------------
N_LOAD = 5  # force controller: 5 + 5 coefficients (padded)
PARAMS = Layout("iarc_params", [
    Field("law", N_IP, "-", "law parameters (control.iarc.LAW_PARAMS)", sub=LAW_PARAMS),
    Field("in_b", 2, "-", "input low-pass numerator (x, v, reference)"),
    Field("in_a", 2, "-", "input low-pass denominator"),
    Field("pr_b", 2, "-", "pressure low-pass numerator (p1, p2, ps, pt)"),
    Field("pr_a", 2, "-", "pressure low-pass denominator"),
    Field("filt_ref", 1, "flag", "1: the reference passes the x/v filter too"),
    Field("load_b", N_LOAD, "1/N", "force controller numerator (E.7)"),
    Field("load_a", N_LOAD, "-", "force controller denominator"),
    Field("k_ff", 1, "1/(m/s)", "load-valve velocity feed-forward"),
    Field("kc_ref", 1, "m/s", "tanh scale of the emulated Coulomb friction"),
    Field("a3", 1, "m2", "load cylinder piston area"),
    Field("a4", 1, "m2", "load cylinder rod-side area"),
    Field("est_on", 1, "flag", "1: estimator runs; 0: theta_hat held"),
    Field("est", est.N_EP, "-", "estimator parameters", sub=est.PARAMS),
    Field("obs", obs.N_OP, "-", "state observer parameters", sub=obs.PARAMS),
])
STATE = Layout("iarc_state", [
    Field("in_filt", 6, "SI", "input filter states: x, v, p1, p2, ps, pt"),
    Field("ref_filt", 4, "SI", "reference filter states: x, v, a, jerk"),
    Field("theta", 7, "SI", "theta_hat used by the law"),
    Field("dtheta", 7, "SI/s", "its rate"),
    Field("kappa", 1, "-", "test-valve flow-gain factor estimate, used by the law's valve "
          "inversion (1: the bench's flow gain; config.estimator.FlowGainEstimate)"),
    Field("u_prev", 2, "-", "previous commands (test, load)"),
    Field("load_z", N_LOAD - 1, "-", "force controller state"),
    Field("initialised", 1, "flag", "0 until the first sample initialised the filters"),
    Field("est_pause", 1, "s", "the estimator holds theta_hat for this much longer "
          "(pause_estimation: a measurement gap or a valve closure seen by the runtime)"),
    Field("est", est.N_ES, "-", "estimator state", sub=est.STATE),
    Field("obs", obs.N_OS, "-", "state observer state", sub=obs.STATE),
])
SCRATCH = Layout("iarc_scratch", [
    Field("filt", 6, "SI", "filtered inputs of the law"),
    Field("ref", 4, "SI", "(filtered) reference of the law"),
    Field("law", N_LO, "-", "law outputs", sub=LAW_OUT),
    Field("est", est.N_EW, "-", "estimator scratch", sub=est.SCRATCH),
    Field("y_law", ix.N_MEAS, "SI", "measurement the law's filters get (observer output)"),
    Field("y_est", ix.N_MEAS, "SI", "measurement the ch. 7.2 estimator gets"),
])
N_CP = PARAMS.size
N_CS = STATE.size
N_CW = SCRATCH.size
P_LAW = PARAMS.offset("law")
P_IN_B = PARAMS.offset("in_b")
P_IN_A = PARAMS.offset("in_a")
P_PR_B = PARAMS.offset("pr_b")
P_PR_A = PARAMS.offset("pr_a")
P_FILT_REF = PARAMS.offset("filt_ref")
P_LOAD_B = PARAMS.offset("load_b")
P_LOAD_A = PARAMS.offset("load_a")
P_KFF = PARAMS.offset("k_ff")
P_KC_REF = PARAMS.offset("kc_ref")
P_A3 = PARAMS.offset("a3")
P_A4 = PARAMS.offset("a4")
P_EST_ON = PARAMS.offset("est_on")
P_EST = PARAMS.offset("est")
P_OBS = PARAMS.offset("obs")
S_IN = STATE.offset("in_filt")
S_REFF = STATE.offset("ref_filt")
S_THETA = STATE.offset("theta")
S_DTHETA = STATE.offset("dtheta")
S_KAPPA = STATE.offset("kappa")
S_UPREV = STATE.offset("u_prev")
S_LOADZ = STATE.offset("load_z")
S_INIT = STATE.offset("initialised")
S_PAUSE = STATE.offset("est_pause")
S_EST = STATE.offset("est")
S_OBS = STATE.offset("obs")
W_FILT = SCRATCH.offset("filt")
W_REF = SCRATCH.offset("ref")
W_LAW = SCRATCH.offset("law")
W_EST = SCRATCH.offset("est")
W_YL = SCRATCH.offset("y_law")
W_YE = SCRATCH.offset("y_est")


IN_CHANNELS = (ix.Y_POS, ix.Y_VEL, ix.Y_P1, ix.Y_P2, ix.Y_PS, ix.Y_PT)


@njit(cache=True, error_model="numpy")
def init_filters(cp, cs, cw, y, r):
    """Start the input, reference and estimator filters at measurement ``y``, reference ``r``
    (steady state: no start transient); the step does it at its first sample."""
    lp = cp[P_LAW:P_LAW + N_IP]
    b_in = cp[P_IN_B:P_IN_B + 2]
    b_pr = cp[P_PR_B:P_PR_B + 2]
    ep = cp[P_EST:P_EST + est.N_EP]
    es = cs[S_EST:S_EST + est.N_ES]
    ew = cw[W_EST:W_EST + est.N_EW]
    op = cp[P_OBS:P_OBS + obs.N_OP]
    os = cs[S_OBS:S_OBS + obs.N_OS]
    ym = cw[W_YL:W_YL + ix.N_MEAS]
    f_ni = y[ix.Y_P3] * cp[P_A3] - y[ix.Y_P4] * cp[P_A4]  # at rest: no emulated inertia
    obs.init_state(op, os, y, lp, f_ni, cs[S_THETA])
    for i in range(ix.N_MEAS):
        ym[i] = y[i]
    if op[obs.O_VS] < 0.5:  # no velocity sensor: start at rest
        ym[ix.Y_VEL] = 0.0
    for i in range(6):
        b0 = b_in[0] if i < 2 else b_pr[0]
        cs[S_IN + i] = (1.0 - b0) * ym[IN_CHANNELS[i]]
    for i in range(4):
        cs[S_REFF + i] = (1.0 - b_in[0]) * r[i]
    est.init_state(ep, es, ew, ym, lp)
    cs[S_INIT] = 1.0


@njit(cache=True, error_model="numpy")
def pause_estimation(cs, seconds):
    """Hold the estimates for at least ``seconds`` from the next sample on (the filters run
    on). Beyond the thesis: the runtime calls it while a measurement gap or a valve closure
    by the bench's watchdog lasts, so that a disturbance the model does not describe (valves
    shut while the law commands them; the load emulation gone) is not read as a change of
    mass, friction or leakage (docs/rig.md "Estimator pause")."""
    cs[S_PAUSE] = max(cs[S_PAUSE], seconds)


@njit(cache=True, error_model="numpy")
def iarc_step(cp, cs, cw, y, r, csched_k, dt, u, diag):
    """One sample of the whole IARC controller; writes u = [u_test, u_load] and ``diag``."""
    lp = cp[P_LAW:P_LAW + N_IP]
    b_in = cp[P_IN_B:P_IN_B + 2]
    a_in = cp[P_IN_A:P_IN_A + 2]
    b_pr = cp[P_PR_B:P_PR_B + 2]
    a_pr = cp[P_PR_A:P_PR_A + 2]
    ep = cp[P_EST:P_EST + est.N_EP]
    es = cs[S_EST:S_EST + est.N_ES]
    ew = cw[W_EST:W_EST + est.N_EW]
    if cs[S_INIT] == 0.0:  # start all filters at the first measurement: no start transient
        init_filters(cp, cs, cw, y, r)
    # 1. load side: (B.2), (E.7) + feed-forward, on raw load pressures (11.2: no filter)
    f_ref = reference_force(r[ix.R_ACC], r[ix.R_VEL], csched_k[CS_M_EMU], csched_k[CS_B_EMU],
                            csched_k[CS_FC_EMU], cp[P_KC_REF])
    f_load = y[ix.Y_P3] * cp[P_A3] - y[ix.Y_P4] * cp[P_A4]
    u[1] = force_step(cp[P_LOAD_B:P_LOAD_B + N_LOAD], cp[P_LOAD_A:P_LOAD_A + N_LOAD],
                      cs[S_LOADZ:S_LOADZ + N_LOAD - 1], f_ref - f_load, r[ix.R_VEL], cp[P_KFF])
    # 1b. state observer (issue 13): the measurement vectors of the law and the estimator;
    #     with a healthy velocity sensor they are copies of y
    op = cp[P_OBS:P_OBS + obs.N_OP]
    os = cs[S_OBS:S_OBS + obs.N_OS]
    ym = cw[W_YL:W_YL + ix.N_MEAS]
    ye = cw[W_YE:W_YE + ix.N_MEAS]
    # the model's mass: theta1_hat of the previous sample
    obs.step(op, os, y, lp, f_load - csched_k[CS_M_EMU] * r[ix.R_ACC], cs[S_THETA], ym, ye)
    # 2. estimator (7.2) on raw measurements and the previous test-valve command
    th = cs[S_THETA:S_THETA + 7]
    dth = cs[S_DTHETA:S_DTHETA + 7]
    active = 0.0
    if cp[P_EST_ON] > 0.5:
        freeze = 1.0 if cs[S_PAUSE] > 0.0 else 0.0
        cs[S_PAUSE] = max(cs[S_PAUSE] - dt, 0.0)
        active = est.step(ep, es, ew, ye, cs[S_UPREV], lp, dt, th, dth, diag[D_EPS:D_EPS + 3],
                          cs[S_KAPPA:S_KAPPA + 1], os[obs.Q_FROM_EST], freeze)
    else:
        for i in range(7):
            dth[i] = 0.0
    # 3. first-order low-pass on the law's inputs (11.2); the reference through the same
    #    filter as x and v, so the filter's delay does not become a tracking error
    f = cw[W_FILT:W_FILT + 6]  # scratch views: no allocation in the 1 kHz step
    for i in range(6):
        if i < 2:
            f[i] = iir_step(b_in, a_in, cs[S_IN + i:S_IN + i + 1], ym[IN_CHANNELS[i]])
        else:
            f[i] = iir_step(b_pr, a_pr, cs[S_IN + i:S_IN + i + 1], ym[IN_CHANNELS[i]])
    rf = cw[W_REF:W_REF + 4]
    for i in range(4):
        rf[i] = iir_step(b_in, a_in, cs[S_REFF + i:S_REFF + i + 1], r[i])
        if cp[P_FILT_REF] < 0.5:
            rf[i] = r[i]
    # 4. the law (7.1, 7.118)
    lo = cw[W_LAW:W_LAW + N_LO]
    u[0] = iarc_law(lp, th, dth, f[0], f[1], f[2], f[3], f[4], f[5], rf, lo, cs[S_KAPPA])
    cs[S_UPREV] = u[0]
    cs[S_UPREV + 1] = u[1]
    for i in range(7):
        diag[D_THETA + i] = th[i]
    diag[D_Z1] = lo[LO_Z1]
    diag[D_Z1 + 1] = lo[LO_Z2]
    diag[D_Z1 + 2] = lo[LO_Z3]
    diag[D_Z1 + 3] = lo[LO_ALPHA2]
    diag[D_Z1 + 4] = lo[LO_QL]
    diag[D_Z1 + 5] = lo[LO_DALPHA2C]
    diag[D_F_REF] = f_ref
    diag[D_ACTIVE] = active
    diag[D_XF] = f[0]
    diag[D_XF + 1] = rf[0]
    for i in range(obs.N_OUT):
        diag[D_OBS + i] = os[obs.Q_OUT + i]
    diag[D_KAPPA] = cs[S_KAPPA]
