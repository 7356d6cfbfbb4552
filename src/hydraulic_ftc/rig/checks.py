"""Command-level and sensor checks of the error latch (compiled).

TO BE REPLACED by the controller API's supervisor (issue 9 section 1) after the merge: this
is the one place the runtime implements saturation / NaN / range / frozen checks; the loop
calls :func:`sensor_checks` and :func:`command_checks` and nothing else of it. Runtime-level
checks (late iterations, lost datagrams, start consistency) stay in :mod:`hydraulic_ftc.rig.loop`.

Parameter offsets into the loop's parameter vector ``rp`` and the reason codes are defined here
and used by the loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hydraulic_ftc.physics import indices as ix

# latch reasons (recorded as numbers, reported by name)
R_NONE = 0
R_COMMAND_LIMIT = 1
R_COMMAND_NAN = 2
R_SENSOR_RANGE = 3
R_SENSOR_FROZEN = 4
R_STROKE = 5
R_PRESSURE = 6
R_LATE = 7
R_LOST = 8
R_START = 9
R_ESTOP = 10
R_RECORDER = 11
REASONS = {
    R_NONE: "none",
    R_COMMAND_LIMIT: "command beyond its limit",
    R_COMMAND_NAN: "command not finite",
    R_SENSOR_RANGE: "sensor out of range or NaN",
    R_SENSOR_FROZEN: "sensor frozen",
    R_STROKE: "position beyond the soft stroke limits",
    R_PRESSURE: "pressure over its limit",
    R_LATE: "late iterations",
    R_LOST: "lost datagrams",
    R_START: "inconsistent start",
    R_ESTOP: "E-stop",
    R_RECORDER: "recorder overflow",
}

# rp layout (float64)
RP_CMD_LIMIT_V = 0
RP_CMD_LIMIT_N = 1
RP_X_MIN = 2
RP_X_MAX = 3
RP_P_MAX = 4
RP_FROZEN_N = 5
RP_LATE_WINDOW = 6
RP_LATE_MAX = 7
RP_LATE_TRIP_NS = 8
RP_LOST_NS = 9
RP_START_TOL = 10
RP_HOLD_N = 11
RP_SAFE_T = 12
RP_SAFE_L = 13
RP_MIN_PS = 14
RP_GAIN = 16  # 8 channel gains
RP_OFFSET = RP_GAIN + ix.N_MEAS
RP_RAW_LO = RP_OFFSET + ix.N_MEAS
RP_RAW_HI = RP_RAW_LO + ix.N_MEAS
RP_FROZEN_MASK = RP_RAW_HI + ix.N_MEAS
RP_OUT_SCALE = RP_FROZEN_MASK + ix.N_MEAS  # 2
RP_OUT_OFFSET = RP_OUT_SCALE + 2  # 2
N_RP = RP_OUT_OFFSET + 2

PRESSURES = (ix.Y_P1, ix.Y_P2, ix.Y_P3, ix.Y_P4, ix.Y_PS)


@njit(cache=True, error_model="numpy", nogil=True)
def sensor_checks(rp, raw, y, frozen_cnt, last_raw, check_frozen, fresh):
    """Reason code of the first failing sensor check (0: all fine).

    The frozen counters advance only on a new measurement (``fresh``): a period without a
    datagram is the lost-datagram check's business, not a frozen sensor.
    """
    for i in range(ix.N_MEAS):
        if not np.isfinite(raw[i]) or raw[i] < rp[RP_RAW_LO + i] or raw[i] > rp[RP_RAW_HI + i]:
            return 3  # R_SENSOR_RANGE
    if y[ix.Y_POS] < rp[RP_X_MIN] or y[ix.Y_POS] > rp[RP_X_MAX]:
        return 5  # R_STROKE
    for j in range(len(PRESSURES)):
        if y[PRESSURES[j]] > rp[RP_P_MAX]:
            return 6  # R_PRESSURE
    nf = rp[RP_FROZEN_N]
    reason = 0
    for i in range(ix.N_MEAS):
        if not fresh:
            pass
        elif raw[i] == last_raw[i]:
            frozen_cnt[i] += 1
        else:
            frozen_cnt[i] = 0
        last_raw[i] = raw[i]
        if check_frozen and nf > 0 and rp[RP_FROZEN_MASK + i] > 0.5 and frozen_cnt[i] >= nf:
            reason = 4  # R_SENSOR_FROZEN
    return reason


@njit(cache=True, error_model="numpy", nogil=True)
def command_checks(rp, over_cnt, u):
    """Reason code for the computed commands u (normalised); ``over_cnt[0]`` counts samples."""
    if not (np.isfinite(u[0]) and np.isfinite(u[1])):
        return 2  # R_COMMAND_NAN
    over = False
    for i in range(2):
        if abs(u[i] * rp[RP_OUT_SCALE + i]) > rp[RP_CMD_LIMIT_V]:
            over = True
    if over:
        over_cnt[0] += 1
        if over_cnt[0] >= rp[RP_CMD_LIMIT_N]:
            return 1  # R_COMMAND_LIMIT
    else:
        over_cnt[0] = 0
    return 0
