"""The runtime's side of the error latch: its parameter vector and its supervisor settings.

Every command-level and sensor check (command limit over N samples, NaN command, NaN or
out-of-range measurement, frozen sensor, soft stroke limits, pressure limit) is the controller
API's supervisor, :mod:`hydraulic_ftc.control.supervisor`, the same one the simulator kernel
and the reference path run: :func:`supervisor_settings` builds its
:class:`~hydraulic_ftc.control.supervisor.SupervisorSettings` from the runtime's ``limits``
and the bench's I/O channel ranges. What stays here is runtime-level only (late iterations,
lost datagrams, inconsistent start, E-stop, recorder overflow); the loop latches those through
:func:`hydraulic_ftc.control.supervisor.trip` with the supervisor's reserved reason codes
(8-12), so there is one latch (the supervisor state ``ss``) and one reason table
(:data:`hydraulic_ftc.control.supervisor.REASON_NAMES`).
"""

from __future__ import annotations

import numpy as np

from hydraulic_ftc.config.units import BAR, MM
from hydraulic_ftc.control import supervisor as sv
from hydraulic_ftc.physics import indices as ix

# latch reasons: the supervisor's codes (one table); the runtime's own causes are 8-12
R_NONE = sv.OK
R_COMMAND_LIMIT = sv.CMD_LIMIT
R_COMMAND_NAN = sv.CMD_NONFINITE
R_SENSOR_NAN = sv.MEAS_NONFINITE
R_SENSOR_RANGE = sv.SENSOR_RANGE
R_SENSOR_FROZEN = sv.SENSOR_FROZEN
R_STROKE = sv.STROKE_LIMIT
R_PRESSURE = sv.PRESSURE_LIMIT
R_LATE = sv.LATE
R_LOST = sv.COMM_LOST
R_ESTOP = sv.ESTOP
R_START = sv.INCONSISTENT_START
R_RECORDER = sv.EXTERNAL  # the recorder's writer fell behind (the runtime's external cause)
REASONS = sv.REASON_NAMES
# what the operator reads (status ``latch_reason``, summary ``latches``): display texts keyed
# by the supervisor's codes, the JSON API's values since the runtime existed (the panel shows
# them); the code itself is ``latch_code`` and the supervisor's name ``latch_name``
TEXT = {
    sv.OK: "none",
    sv.CMD_NONFINITE: "command not finite",
    sv.CMD_LIMIT: "command beyond its limit",
    sv.MEAS_NONFINITE: "sensor out of range or NaN",
    sv.SENSOR_RANGE: "sensor out of range or NaN",
    sv.SENSOR_FROZEN: "sensor frozen",
    sv.STROKE_LIMIT: "position beyond the soft stroke limits",
    sv.PRESSURE_LIMIT: "pressure over its limit",
    sv.LATE: "late iterations",
    sv.COMM_LOST: "lost datagrams",
    sv.ESTOP: "E-stop",
    sv.INCONSISTENT_START: "inconsistent start",
    R_RECORDER: "recorder overflow",
}


def reason_text(code: int) -> str:
    """The display text of supervisor reason ``code`` (see :data:`TEXT`)."""
    code = int(code)
    return TEXT.get(code, REASONS.get(code, f"unknown({code})"))


# rp layout (float64): runtime-level parameters only
RP_LATE_WINDOW = 0
RP_LATE_MAX = 1
RP_LATE_TRIP_NS = 2
RP_LOST_NS = 3
RP_START_TOL = 4
RP_HOLD_N = 5
RP_SAFE_T = 6
RP_SAFE_L = 7
RP_MIN_PS = 8
RP_PAUSE_S = 9  # estimator pause after a disturbance [s] (settings.disturbance)
RP_GAP_N = 10  # periods without a new measurement that count as a gap
RP_GAIN = 16  # 8 channel gains
RP_OFFSET = RP_GAIN + ix.N_MEAS
RP_OUT_SCALE = RP_OFFSET + ix.N_MEAS  # 2
RP_OUT_OFFSET = RP_OUT_SCALE + 2  # 2
N_RP = RP_OUT_OFFSET + 2


def supervisor_settings(bench, limits, frozen: bool = True) -> sv.SupervisorSettings:
    """The supervisor of the runtime from ``limits`` (RigSettings.limits) and the bench.

    * command limit: ``command_limit_v`` over ``command_limit_samples`` samples, per valve
      ``command_limit_v / full_scale_v`` of the normalised command;
    * sensor range: each channel's raw range (``io.<channel>.raw_min_v/raw_max_v``) through
      its gain and offset, in SI; a NaN or infinite measurement trips too;
    * soft stroke limits, pressure limit (p1..p4, ps), frozen channels and samples.

    ``frozen=False``: the same without the frozen-sensor check (the ARMED mode, valves closed:
    a still cylinder is not a frozen sensor). The delay line is 0: the bench's delay is
    physical. The loop runs the supervisor on new measurements only, so a period without a
    datagram never counts as a frozen sample (that is the lost-datagram check's business).
    """
    from hydraulic_ftc.rig.virtual_bench import io_vectors

    gain, offset, lo, hi, oscale, _ = io_vectors(bench)
    a = gain * lo + offset
    b = gain * hi + offset
    return sv.SupervisorSettings(
        command_limit=tuple(float(limits.command_limit_v / abs(s)) for s in oscale),
        command_limit_samples=int(limits.command_limit_samples),
        safe_command=(0.0, 0.0),
        sensor_min=tuple(float(v) for v in np.minimum(a, b)),
        sensor_max=tuple(float(v) for v in np.maximum(a, b)),
        stroke_min_m=MM * limits.soft_stroke_mm[0],
        stroke_max_m=MM * limits.soft_stroke_mm[1],
        pressure_max_pa=limits.pressure_limit_bar * BAR,
        frozen_samples=int(limits.frozen_samples) if frozen else 0,
        frozen_channels=tuple(limits.frozen_channels),
        delay_samples=0,
        # no velocity sensor: the channel carries nothing; the IARC's observer replaces it
        unchecked_channels=() if bench.sensors.velocity_sensor else ("v_meas",),
    )
