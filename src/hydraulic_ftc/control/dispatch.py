"""The one place the compiled loop branches on the controller kind, and the combined step.

:func:`control_step` = controller + supervisor, compiled eagerly with a fixed signature
(float64 C-contiguous arrays): every driver (simulator kernel, scipy reference path,
real-time runtime) calls exactly this function once per sample.
"""

from __future__ import annotations

from numba import njit, types

from hydraulic_ftc.control.baseline import baseline_step, open_loop_step
from hydraulic_ftc.control.iarc_controller import iarc_step, pause_estimation
from hydraulic_ftc.control.supervisor import F1, supervise

CTRL_OPEN_LOOP = 0
CTRL_BASELINE = 1
CTRL_IARC = 2
CONTROLLER_IDS = {"open_loop": CTRL_OPEN_LOOP, "baseline": CTRL_BASELINE, "iarc": CTRL_IARC}

# control_step(ctrl_id, cp, sp, cs, cw, ss, y, r, u_profile_k, csched_k, dt, u_cmd, u_app, diag)
STEP_SIG = types.int64(types.int64, F1, F1, F1, F1, F1, F1, F1, F1, F1, types.float64,
                       F1, F1, F1)


@njit(cache=True, error_model="numpy")
def controller_step(ctrl_id, cp, cs, cw, y, r, u_profile_k, csched_k, dt, u, diag):
    """Uniform step: measurement ``y``, reference ``r`` -> commands ``u``, diagnostics."""
    if ctrl_id == CTRL_IARC:
        iarc_step(cp, cs, cw, y, r, csched_k, dt, u, diag)
    elif ctrl_id == CTRL_BASELINE:
        baseline_step(cp, cs, y, r, dt, u)
    else:
        open_loop_step(u_profile_k, u)


@njit(cache=True, error_model="numpy")
def controller_pause_estimation(ctrl_id, cs, seconds):
    """Hold an adaptive controller's estimates for ``seconds`` (the others have none)."""
    if ctrl_id == CTRL_IARC:
        pause_estimation(cs, seconds)


@njit(STEP_SIG, cache=True, error_model="numpy")
def control_step(ctrl_id, cp, sp, cs, cw, ss, y, r, u_profile_k, csched_k, dt, u_cmd, u_app,
                 diag):
    """One sample: controller, then :func:`~hydraulic_ftc.control.supervisor.supervise`.

    Writes ``u_cmd`` (commands computed now, limited or safe), ``u_app`` (applied now, after
    the delay line) and ``diag``; returns the supervisor's latched reason (0: none).
    """
    controller_step(ctrl_id, cp, cs, cw, y, r, u_profile_k, csched_k, dt, u_cmd, diag)
    return supervise(sp, ss, y, u_cmd, u_app)
