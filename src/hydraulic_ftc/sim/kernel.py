"""The compiled closed-loop kernel: plant sub-steps inside each control period.

Per sample k (period dt, default 1 ms):

1. the sensors are sampled from the plant state (:func:`hydraulic_ftc.sensors.measure`);
2. the controller and its supervisor compute the commands
   (:func:`hydraulic_ftc.control.dispatch.control_step`, the step every driver calls): the
   supervisor limits them to [-1, 1], latches on its checks (the kernel then stops with
   STATUS_ABORT) and runs the delay line of the control delay (ch. 10);
4. the row is recorded;
5. the plant is advanced by ``n_sub`` RK4 sub-steps with the applied command held, the
   pressure-sensor lag advancing with it.

The same :func:`control_sample` is used by the scipy reference path in
:mod:`hydraulic_ftc.sim.reference`, so the two differ only in how the plant is integrated.
The only safety logic is the supervisor's (:mod:`hydraulic_ftc.control.supervisor`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hydraulic_ftc.control.dispatch import control_step
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import chamber_flows, rk4_step
from hydraulic_ftc.sensors import SP_ALPHA, lag_update, measure
from hydraulic_ftc.sim import record as rc

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_ABORT = 2


@njit(cache=True, error_model="numpy")
def control_sample(k, s, lag, noise, sp, vb, va, zv, ctrl_id, cp, sup, cs, cw, ss, ref,
                   u_profile, csched, dt, y, u, u_app, diag):
    """Sensors, controller and supervisor at sample k; writes ``y``, the commands computed
    ``u`` and applied ``u_app``, ``diag``; returns the supervisor's latched reason."""
    measure(s, lag, noise[k], sp, vb, va, zv, y)
    return control_step(ctrl_id, cp, sup, cs, cw, ss, y, ref[k], u_profile[k], csched[k], dt,
                        u, u_app, diag)


@njit(cache=True, error_model="numpy")
def record_row(rec, row, t, s, y, u_app, u_cmd, r, sched_k, p, q):
    rec[row, rc.C_T] = t
    for i in range(ix.N_STATE):
        rec[row, rc.C_STATE + i] = s[i]
    for i in range(ix.N_MEAS):
        rec[row, rc.C_MEAS + i] = y[i]
    rec[row, rc.C_U] = u_app[0]
    rec[row, rc.C_U + 1] = u_app[1]
    rec[row, rc.C_UCMD] = u_cmd[0]
    rec[row, rc.C_UCMD + 1] = u_cmd[1]
    for i in range(ix.N_REF):
        rec[row, rc.C_REF + i] = r[i]
    q_li, q_le1, q_le2 = chamber_flows(s, sched_k, p, q)
    rec[row, rc.C_QLEAK] = q_li
    rec[row, rc.C_QLEAK + 1] = q_le1
    rec[row, rc.C_QLEAK + 2] = q_le2
    rec[row, rc.C_SCHED] = sched_k[ix.S_PS]
    rec[row, rc.C_SCHED + 1] = sched_k[ix.S_PT]
    rec[row, rc.C_SCHED + 2] = sched_k[ix.S_FEXT]


@njit(cache=True, error_model="numpy")
def run_kernel(
    s, lag, p, sched, ref, noise, sp, vb, va, zv, ctrl_id, cp, sup, cs, cw, ss, u_profile, csched,
    n_sub, dt, rec_every, rec, rec_diag,
):
    """Run ``ref.shape[0]`` samples in place on ``s``; returns (samples done, status).

    ``rec`` has one row per ``rec_every`` samples (columns: :data:`record.COLUMNS`),
    ``rec_diag`` the controller's diagnostics on the same rows. ``sup``/``ss`` are the
    supervisor's parameters and state (delay line included); the run stops early with
    STATUS_ABORT when the supervisor latches (e.g. |u_test| above the abort limit, a tuning
    run's early exit, D.2); the reason stays in ``ss``.
    """
    n = ref.shape[0]
    h = dt / n_sub
    alpha = sp[SP_ALPHA]
    y = np.zeros(ix.N_MEAS)
    diag = np.zeros(rec_diag.shape[1])
    u = np.zeros(2)
    u_app = np.zeros(2)
    k1 = np.empty(ix.N_STATE)
    k2 = np.empty(ix.N_STATE)
    k3 = np.empty(ix.N_STATE)
    k4 = np.empty(ix.N_STATE)
    tmp = np.empty(ix.N_STATE)
    q = np.empty(4)
    for k in range(n):
        reason = control_sample(k, s, lag, noise, sp, vb, va, zv, ctrl_id, cp, sup, cs, cw, ss,
                                ref, u_profile, csched, dt, y, u, u_app, diag)
        if reason != 0:
            return k + 1, STATUS_ABORT
        if k % rec_every == 0:
            row = k // rec_every
            record_row(rec, row, k * dt, s, y, u_app, u, ref[k], sched[k], p, q)
            for i in range(diag.shape[0]):
                rec_diag[row, i] = diag[i]
        for _ in range(n_sub):
            rk4_step(s, u_app[0], u_app[1], sched[k], p, h, k1, k2, k3, k4, tmp, q)
            lag_update(lag, s, sched[k], alpha)
        for i in range(ix.N_STATE):
            if not np.isfinite(s[i]):
                return k + 1, STATUS_NONFINITE
    return n, STATUS_OK
