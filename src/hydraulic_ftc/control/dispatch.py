"""The one place the compiled loop branches on the controller kind."""

from __future__ import annotations

from numba import njit

from hydraulic_ftc.control.baseline import baseline_step, open_loop_step
from hydraulic_ftc.control.iarc_controller import iarc_step

CTRL_OPEN_LOOP = 0
CTRL_BASELINE = 1
CTRL_IARC = 2
CONTROLLER_IDS = {"open_loop": CTRL_OPEN_LOOP, "baseline": CTRL_BASELINE, "iarc": CTRL_IARC}


@njit(cache=True, error_model="numpy")
def controller_step(ctrl_id, cp, cs, y, r, u_profile_k, csched_k, dt, u, diag):
    """Uniform step: measurement ``y``, reference ``r`` -> commands ``u``, diagnostics."""
    if ctrl_id == CTRL_IARC:
        iarc_step(cp, cs, y, r, csched_k, dt, u, diag)
    elif ctrl_id == CTRL_BASELINE:
        baseline_step(cp, cs, y, r, dt, u)
    else:
        open_loop_step(u_profile_k, u)
