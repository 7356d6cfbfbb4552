"""The IARC controller as the kernel and the runtime run it, one 1 kHz step at a time.

Per sample:

1. load side: the reference force (B.2) from the reference trajectory and the emulated
   mass / friction of the scenario, the PI-lead force controller (E.1, discretised) on the
   measured load force, plus velocity feed-forward (:mod:`hydraulic_ftc.control.force`);
   in "ideal load" mode the emulation is applied to the plant directly and the load valve
   only follows (force reference 0);
2. the estimator (ch. 7.2) updates theta_hat from the raw measurements and the previous
   command (:mod:`hydraulic_ftc.control.iarc_estimator`);
3. the measured inputs of the law are low-pass filtered (15 Hz first order, ch. 11.2);
4. the IARC law (:func:`hydraulic_ftc.control.iarc.iarc_law`) gives the test valve command.

Parameters and state live in two flat arrays (``cp``, ``cs``) with the offsets below, so the
step has the uniform controller signature of :mod:`hydraulic_ftc.control.baseline`.
"""

from __future__ import annotations

from numba import njit

from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control.force import force_step, reference_force
from hydraulic_ftc.control.iarc import (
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
from hydraulic_ftc.dsp import iir_step
from hydraulic_ftc.physics import indices as ix

# --- controller schedule (time-varying inputs of the controller, one row per sample) -------
CS_M_EMU = 0  # emulated extra mass [kg] for the load force reference (B.2)
CS_B_EMU = 1  # emulated extra viscous friction [Ns/m]
CS_FC_EMU = 2  # emulated extra Coulomb friction [N]
N_CSCHED = 3

# --- diagnostics recorded per sample -------------------------------------------------------
DIAG_NAMES = (
    ("theta1_hat", "kg"), ("theta2_hat", "Ns/m"), ("theta3_hat", "N"), ("theta4_hat", "N"),
    ("theta5_hat", "1/Pa"), ("theta6_hat", "m3/s"), ("theta7_hat", "m3/s"),
    ("z1", "m"), ("z2", "m/s"), ("z3", "N"), ("alpha2", "N"), ("q_l", "m2/s"),
    ("dalpha2c", "N/s"), ("f_ref_load", "N"), ("estimator_active", "-"),
    ("eps1", "N"), ("eps2", "m2/s"), ("eps3", "m2/s"),
    ("x_filt", "m"), ("x_ref_filt", "m"),
)
N_DIAG = len(DIAG_NAMES)
D_THETA = 0
D_Z1 = 7
D_F_REF = 13
D_ACTIVE = 14
D_EPS = 15
D_XF = 18

# --- parameter vector cp ------------------------------------------------------------------------
P_LAW = 0  # N_IP law parameters (control.iarc)
P_IN_B = P_LAW + N_IP  # input filter (b0, b1, a0, a1) of a 1st-order low-pass: x, v, ref
P_IN_A = P_IN_B + 2
P_PR_B = P_IN_A + 2  # the same for the pressures p1, p2, ps, pt
P_PR_A = P_PR_B + 2
P_FILT_REF = P_PR_A + 2  # 1.0: the reference passes the x/v filter too (no phase error)
P_LOAD_B = P_FILT_REF + 1  # force controller, 5 + 5 coefficients (padded)
N_LOAD = 5
P_LOAD_A = P_LOAD_B + N_LOAD
P_KFF = P_LOAD_A + N_LOAD  # load-valve velocity feed-forward [1/(m/s)]
P_KC_REF = P_KFF + 1  # tanh scale of the emulated Coulomb friction [m/s]
P_A3 = P_KC_REF + 1  # load cylinder areas [m2]
P_A4 = P_A3 + 1
P_EST_ON = P_A4 + 1  # 1.0: estimator runs; 0.0: theta_hat held
P_EST = P_EST_ON + 1  # estimator parameters (iarc_estimator.N_EP)
N_CP = P_EST + est.N_EP

# --- state vector cs -----------------------------------------------------------------------------
S_IN = 0  # input filter states (6 channels: x, v, p1, p2, ps, pt; 1 value each)
S_REFF = 6  # reference filter states (4: x, v, a, jerk)
S_THETA = 10  # theta_hat (7) used by the law
S_DTHETA = 17  # its rate (7)
S_UPREV = 24  # previous commands (2)
S_LOADZ = 26  # force controller state (N_LOAD - 1)
S_INIT = S_LOADZ + N_LOAD - 1  # 0 until the first sample initialised the filters
S_SCRATCH = S_INIT + 1  # per-sample scratch: filtered inputs (6), reference (4), law (N_LO)
S_EST = S_SCRATCH + 10 + N_LO  # estimator state (iarc_estimator.N_ES)
N_CS = S_EST + est.N_ES


IN_CHANNELS = (ix.Y_POS, ix.Y_VEL, ix.Y_P1, ix.Y_P2, ix.Y_PS, ix.Y_PT)


@njit(cache=True, error_model="numpy")
def iarc_step(cp, cs, y, r, csched_k, dt, u, diag):
    """One sample of the whole IARC controller; writes u = [u_test, u_load] and ``diag``."""
    lp = cp[P_LAW:P_LAW + N_IP]
    b_in = cp[P_IN_B:P_IN_B + 2]
    a_in = cp[P_IN_A:P_IN_A + 2]
    b_pr = cp[P_PR_B:P_PR_B + 2]
    a_pr = cp[P_PR_A:P_PR_A + 2]
    ep = cp[P_EST:P_EST + est.N_EP]
    es = cs[S_EST:S_EST + est.N_ES]
    if cs[S_INIT] == 0.0:  # start all filters at the first measurement: no start transient
        for i in range(6):
            b0 = b_in[0] if i < 2 else b_pr[0]
            cs[S_IN + i] = (1.0 - b0) * y[IN_CHANNELS[i]]
        for i in range(4):
            cs[S_REFF + i] = (1.0 - b_in[0]) * r[i]
        est.init_state(ep, es, y, lp)
        cs[S_INIT] = 1.0
    # 1. load side: (B.2), (E.7) + feed-forward, on raw load pressures (11.2: no filter)
    f_ref = reference_force(r[ix.R_ACC], r[ix.R_VEL], csched_k[CS_M_EMU], csched_k[CS_B_EMU],
                            csched_k[CS_FC_EMU], cp[P_KC_REF])
    f_load = y[ix.Y_P3] * cp[P_A3] - y[ix.Y_P4] * cp[P_A4]
    u[1] = force_step(cp[P_LOAD_B:P_LOAD_B + N_LOAD], cp[P_LOAD_A:P_LOAD_A + N_LOAD],
                      cs[S_LOADZ:S_LOADZ + N_LOAD - 1], f_ref - f_load, r[ix.R_VEL], cp[P_KFF])
    # 2. estimator (7.2) on raw measurements and the previous test-valve command
    th = cs[S_THETA:S_THETA + 7]
    dth = cs[S_DTHETA:S_DTHETA + 7]
    active = 0.0
    if cp[P_EST_ON] > 0.5:
        active = est.step(ep, es, y, cs[S_UPREV], lp, dt, th, dth, diag[D_EPS:D_EPS + 3])
    else:
        for i in range(7):
            dth[i] = 0.0
    # 3. first-order low-pass on the law's inputs (11.2); the reference through the same
    #    filter as x and v, so the filter's delay does not become a tracking error
    f = cs[S_SCRATCH:S_SCRATCH + 6]  # scratch views: no allocation in the 1 kHz step
    for i in range(6):
        if i < 2:
            f[i] = iir_step(b_in, a_in, cs[S_IN + i:S_IN + i + 1], y[IN_CHANNELS[i]])
        else:
            f[i] = iir_step(b_pr, a_pr, cs[S_IN + i:S_IN + i + 1], y[IN_CHANNELS[i]])
    rf = cs[S_SCRATCH + 6:S_SCRATCH + 10]
    for i in range(4):
        rf[i] = iir_step(b_in, a_in, cs[S_REFF + i:S_REFF + i + 1], r[i])
        if cp[P_FILT_REF] < 0.5:
            rf[i] = r[i]
    # 4. the law (7.1, 7.118)
    lo = cs[S_SCRATCH + 10:S_SCRATCH + 10 + N_LO]
    u[0] = iarc_law(lp, th, dth, f[0], f[1], f[2], f[3], f[4], f[5], rf, lo)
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
