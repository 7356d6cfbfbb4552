"""The command supervisor: checks, latch, saturation and the command delay line (E.1.2).

One compiled function, :func:`supervise`, runs after the controller in every sample of every
driver (the simulator's kernel, the scipy reference path, the real-time runtime):

1. unless already latched, the checks, in this order (the first that fails latches):
   measurement NaN/inf, sensor range, soft stroke limits (position), pressure over-limit
   (p1..p4, ps), frozen sensor (no change over N samples), command NaN/inf, command beyond
   a limit for N consecutive samples;
2. latched: both commands are the safe command at once (no delay); otherwise each command
   is limited to the valve range [-1, 1] (5.21);
3. the delay line: the command computed now is applied ``delay`` samples later (ch. 10).

The latch keeps the reason code, the sample at which it tripped and the channel; only
:func:`reset` clears it. A driver can latch its own causes (late iterations, lost
datagrams, E-stop) into the same latch with :func:`trip`.

Simulation defaults (:meth:`SupervisorSettings.simulation`) reproduce the simulator's
behaviour exactly: clip to [-1, 1], latch when |u_test| > u_abort or a command is NaN
(the kernel then stops the run), every other check off or wide.

Parameters and state are flat float64 arrays with declared layouts (:data:`PARAMS`,
:func:`state_layout`); integer-valued fields (reason, samples, counts) are declared as such
and are exact in float64 up to 2**53.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, types

from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix

# --- reason codes --------------------------------------------------------------------------
OK = 0
CMD_NONFINITE = 1
CMD_LIMIT = 2
MEAS_NONFINITE = 3
SENSOR_RANGE = 4
SENSOR_FROZEN = 5
STROKE_LIMIT = 6
PRESSURE_LIMIT = 7
# raised by a driver through trip(): the supervisor does not detect these itself
LATE = 8
COMM_LOST = 9
ESTOP = 10
INCONSISTENT_START = 11
EXTERNAL = 12
REASON_NAMES = {
    OK: "ok",
    CMD_NONFINITE: "command_nonfinite",
    CMD_LIMIT: "command_limit",
    MEAS_NONFINITE: "measurement_nonfinite",
    SENSOR_RANGE: "sensor_range",
    SENSOR_FROZEN: "sensor_frozen",
    STROKE_LIMIT: "stroke_limit",
    PRESSURE_LIMIT: "pressure_limit",
    LATE: "late_iterations",
    COMM_LOST: "datagrams_lost",
    ESTOP: "emergency_stop",
    INCONSISTENT_START: "inconsistent_start",
    EXTERNAL: "external",
}
REASON_CODES = {v: k for k, v in REASON_NAMES.items()}
PRESSURE_CHANNELS = (ix.Y_P1, ix.Y_P2, ix.Y_P3, ix.Y_P4, ix.Y_PS)

N_MEAS = ix.N_MEAS
PARAMS = Layout("supervisor_params", [
    Field("cmd_limit", 2, "-", "|u| above this counts towards a trip (test, load)"),
    Field("cmd_limit_samples", 1, "samples", "consecutive samples over the limit that trip"),
    Field("safe_cmd", 2, "-", "command while latched (test, load)"),
    Field("check_meas_finite", 1, "flag", "1: NaN/inf measurement trips"),
    Field("check_cmd_finite", 1, "flag", "1: NaN/inf command trips"),
    Field("meas_min", N_MEAS, "SI", "sensor range, lower (per measurement channel)"),
    Field("meas_max", N_MEAS, "SI", "sensor range, upper"),
    Field("stroke_min", 1, "m", "soft stroke limit on the measured position, lower"),
    Field("stroke_max", 1, "m", "soft stroke limit, upper"),
    Field("pressure_max", 1, "Pa", "over-limit on measured p1..p4 and ps"),
    Field("frozen_samples", 1, "samples", "no change over this many samples trips; 0: off"),
    Field("frozen_mask", N_MEAS, "flag", "channels watched for freezing"),
    Field("delay", 1, "samples", "command delay line length"),
    Field("meas_checked", N_MEAS, "flag", "1: the channel's NaN/range/frozen checks apply"),
])
STATE_FIXED = [
    Field("reason", 1, "code", "latched reason (REASON_NAMES); 0: not latched"),
    Field("first_sample", 1, "sample", "sample at which the latch tripped; -1: none"),
    Field("channel", 1, "index", "measurement or command channel that tripped; -1: none"),
    Field("k", 1, "sample", "samples supervised so far"),
    Field("over_count", 2, "samples", "consecutive samples over the command limit"),
    Field("frozen_last", N_MEAS, "SI", "last value of each measurement"),
    Field("frozen_count", N_MEAS, "samples", "consecutive samples without change"),
]
_FIXED = Layout("supervisor_state_fixed", STATE_FIXED)

SP_LIMIT = PARAMS.offset("cmd_limit")
SP_LIMIT_N = PARAMS.offset("cmd_limit_samples")
SP_SAFE = PARAMS.offset("safe_cmd")
SP_MEAS_FINITE = PARAMS.offset("check_meas_finite")
SP_CMD_FINITE = PARAMS.offset("check_cmd_finite")
SP_MIN = PARAMS.offset("meas_min")
SP_MAX = PARAMS.offset("meas_max")
SP_STROKE_MIN = PARAMS.offset("stroke_min")
SP_STROKE_MAX = PARAMS.offset("stroke_max")
SP_PMAX = PARAMS.offset("pressure_max")
SP_FROZEN_N = PARAMS.offset("frozen_samples")
SP_FROZEN_MASK = PARAMS.offset("frozen_mask")
SP_DELAY = PARAMS.offset("delay")
SP_CHECKED = PARAMS.offset("meas_checked")
N_SP = PARAMS.size
SS_REASON = _FIXED.offset("reason")
SS_FIRST = _FIXED.offset("first_sample")
SS_CHANNEL = _FIXED.offset("channel")
SS_K = _FIXED.offset("k")
SS_OVER = _FIXED.offset("over_count")
SS_LAST = _FIXED.offset("frozen_last")
SS_FCOUNT = _FIXED.offset("frozen_count")
SS_BUF = _FIXED.size  # the delay line follows: 2 (delay + 1) values


def state_layout(delay: int) -> Layout:
    """Supervisor state for a delay line of ``delay`` samples."""
    return Layout("supervisor_state", [
        *STATE_FIXED,
        Field("delay_line", 2 * (delay + 1), "-", "commands in flight (ring, test/load pairs)"),
    ])


# --- settings (Python side) -----------------------------------------------------------------


def _pair(name, v) -> tuple[float, float]:
    t = (float(v), float(v)) if np.ndim(v) == 0 else tuple(float(x) for x in v)
    if len(t) != 2:
        raise ConfigError(f"supervisor {name}: expected 2 values (test, load), got {len(t)}")
    return t


@dataclass(frozen=True)
class SupervisorSettings:
    """What the supervisor checks (SI; ``inf`` / 0 switch a check off).

    Attributes
    ----------
    command_limit : float or (float, float)
        |u| [-] above which a sample counts towards a trip (test, load); the thesis trips at
        once above 10 V, i.e. 1.0 of the normalised command.
    command_limit_samples : int
        Consecutive samples over the limit that trip (>= 1).
    safe_command : (float, float)
        Commands [-] while latched (valves closed: 0).
    check_measurements_finite, check_commands_finite : bool
        A NaN/inf measurement or command trips.
    sensor_min, sensor_max : sequence of N_MEAS floats or None
        Range of each measurement channel (order of ``physics.indices.MEAS_NAMES``, SI).
    stroke_min_m, stroke_max_m : float
        Soft stroke limits on the measured position [m].
    pressure_max_pa : float
        Over-limit on the measured p1..p4 and supply pressure [Pa].
    frozen_samples : int
        A watched channel that does not change over this many consecutive samples trips;
        0 switches the check off.
    frozen_channels : tuple of str
        Measurement names (``MEAS_NAMES``) watched for freezing.
    delay_samples : int
        Command delay line [samples] (the simulator's control delay, ch. 10; 0 on a bench,
        whose delay is physical).
    unchecked_channels : tuple of str
        Measurement names left out of the NaN, range and frozen checks: a channel with no
        sensor, or one whose failure the controller handles itself (the velocity with the
        IARC's state observer, issue 13).
    """

    command_limit: float | tuple[float, float] = 1.0
    command_limit_samples: int = 1
    safe_command: tuple[float, float] = (0.0, 0.0)
    check_measurements_finite: bool = True
    check_commands_finite: bool = True
    sensor_min: tuple[float, ...] | None = None
    sensor_max: tuple[float, ...] | None = None
    stroke_min_m: float = -math.inf
    stroke_max_m: float = math.inf
    pressure_max_pa: float = math.inf
    frozen_samples: int = 0
    frozen_channels: tuple[str, ...] = field(default_factory=lambda: tuple(ix.MEAS_NAMES))
    delay_samples: int = 0
    unchecked_channels: tuple[str, ...] = ()

    @classmethod
    def simulation(cls, u_abort: float = math.inf, delay_samples: int = 1) -> SupervisorSettings:
        """The simulator's behaviour: clip, latch above ``u_abort`` on the test valve or on a
        NaN command; every other check off or wide."""
        return cls(command_limit=(u_abort, math.inf), command_limit_samples=1,
                   delay_samples=delay_samples)

    def __post_init__(self):
        lim = _pair("command_limit", self.command_limit)
        if any(not (v > 0) for v in lim):  # also NaN
            raise ConfigError(f"supervisor command_limit must be > 0, got {lim}")
        safe = _pair("safe_command", self.safe_command)
        if any(not (math.isfinite(v) and abs(v) <= 1.0) for v in safe):
            raise ConfigError(f"supervisor safe_command must lie in [-1, 1], got {safe}")
        for name in ("command_limit_samples", "frozen_samples", "delay_samples"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"supervisor {name} must be an integer >= 0, got {v!r}")
        if self.command_limit_samples < 1:
            raise ConfigError("supervisor command_limit_samples must be >= 1")
        for name in ("sensor_min", "sensor_max"):
            v = getattr(self, name)
            if v is not None and (len(v) != N_MEAS or any(math.isnan(float(x)) for x in v)):
                raise ConfigError(f"supervisor {name}: expected {N_MEAS} numbers "
                                  f"({', '.join(ix.MEAS_NAMES)})")
        lo, hi = self._ranges()
        if np.any(lo > hi):
            raise ConfigError("supervisor sensor_min must not exceed sensor_max")
        if not self.stroke_min_m < self.stroke_max_m:
            raise ConfigError("supervisor stroke_min_m must be below stroke_max_m")
        if not self.pressure_max_pa > 0:
            raise ConfigError("supervisor pressure_max_pa must be > 0")
        for name in ("frozen_channels", "unchecked_channels"):
            bad = [c for c in getattr(self, name) if c not in ix.MEAS_NAMES]
            if bad:
                raise ConfigError(f"supervisor {name}: unknown {bad}; valid: "
                                  f"{', '.join(ix.MEAS_NAMES)}")

    def _ranges(self):
        lo = np.full(N_MEAS, -np.inf) if self.sensor_min is None else np.array(
            self.sensor_min, dtype=float)
        hi = np.full(N_MEAS, np.inf) if self.sensor_max is None else np.array(
            self.sensor_max, dtype=float)
        return lo, hi

    def params(self) -> np.ndarray:
        """The flat parameter array of :func:`supervise` (layout :data:`PARAMS`)."""
        sp = PARAMS.zeros()
        PARAMS.view(sp, "cmd_limit")[:] = _pair("command_limit", self.command_limit)
        sp[SP_LIMIT_N] = self.command_limit_samples
        PARAMS.view(sp, "safe_cmd")[:] = _pair("safe_command", self.safe_command)
        sp[SP_MEAS_FINITE] = 1.0 if self.check_measurements_finite else 0.0
        sp[SP_CMD_FINITE] = 1.0 if self.check_commands_finite else 0.0
        lo, hi = self._ranges()
        PARAMS.view(sp, "meas_min")[:] = lo
        PARAMS.view(sp, "meas_max")[:] = hi
        sp[SP_STROKE_MIN] = self.stroke_min_m
        sp[SP_STROKE_MAX] = self.stroke_max_m
        sp[SP_PMAX] = self.pressure_max_pa
        sp[SP_FROZEN_N] = self.frozen_samples
        mask = PARAMS.view(sp, "frozen_mask")
        for c in self.frozen_channels:
            mask[ix.MEAS_NAMES.index(c)] = 1.0
        sp[SP_DELAY] = self.delay_samples
        checked = PARAMS.view(sp, "meas_checked")
        checked[:] = 1.0
        for c in self.unchecked_channels:
            checked[ix.MEAS_NAMES.index(c)] = 0.0
        return sp


def make_state(sp: np.ndarray, u0=(0.0, 0.0)) -> np.ndarray:
    """A fresh supervisor state for parameters ``sp``; the delay line holds ``u0``."""
    ss = state_layout(int(sp[SP_DELAY])).zeros()
    init_state(sp, ss, np.asarray(u0, dtype=np.float64).reshape(2).copy())
    return ss


# --- compiled -------------------------------------------------------------------------------
F1 = types.Array(types.float64, 1, "C")
SUPERVISE_SIG = types.int64(F1, F1, F1, F1, F1)


@njit(types.void(F1, F1, F1), cache=True, error_model="numpy")
def init_state(sp, ss, u0):
    """Not latched, counters zero, the delay line filled with ``u0``."""
    ss[SS_REASON] = OK
    ss[SS_FIRST] = -1.0
    ss[SS_CHANNEL] = -1.0
    ss[SS_K] = 0.0
    for c in range(2):
        ss[SS_OVER + c] = 0.0
    for i in range(N_MEAS):
        ss[SS_LAST + i] = np.nan
        ss[SS_FCOUNT + i] = 0.0
    nb = int(sp[SP_DELAY]) + 1
    for j in range(nb):
        ss[SS_BUF + 2 * j] = u0[0]
        ss[SS_BUF + 2 * j + 1] = u0[1]


@njit(types.void(F1), cache=True, error_model="numpy")
def reset(ss):
    """Clear the latch and the trip counters (the operator's explicit reset)."""
    ss[SS_REASON] = OK
    ss[SS_FIRST] = -1.0
    ss[SS_CHANNEL] = -1.0
    for c in range(2):
        ss[SS_OVER + c] = 0.0
    for i in range(N_MEAS):
        ss[SS_LAST + i] = np.nan
        ss[SS_FCOUNT + i] = 0.0


@njit(types.int64(F1, types.int64, types.int64), cache=True, error_model="numpy")
def trip(ss, reason, channel):
    """Latch ``reason`` now (a driver's own cause), unless already latched; returns the
    latched reason."""
    if ss[SS_REASON] == OK and reason != OK:
        ss[SS_REASON] = reason
        ss[SS_FIRST] = ss[SS_K]
        ss[SS_CHANNEL] = channel
    return int(ss[SS_REASON])


@njit(cache=True, error_model="numpy")
def _check(sp, ss, y, u):
    """(reason, channel) of the first failing check; updates the counters."""
    reason = OK
    ch = -1
    # frozen-sensor counters advance every sample, whatever else fails
    n_frozen = sp[SP_FROZEN_N]
    for i in range(N_MEAS):
        if y[i] == ss[SS_LAST + i]:
            ss[SS_FCOUNT + i] += 1.0
        else:
            ss[SS_FCOUNT + i] = 0.0
        ss[SS_LAST + i] = y[i]
    if sp[SP_MEAS_FINITE] > 0.5:
        for i in range(N_MEAS):
            if sp[SP_CHECKED + i] > 0.5 and not np.isfinite(y[i]):
                return MEAS_NONFINITE, i
    for i in range(N_MEAS):
        if sp[SP_CHECKED + i] > 0.5 and (y[i] < sp[SP_MIN + i] or y[i] > sp[SP_MAX + i]):
            return SENSOR_RANGE, i
    if y[ix.Y_POS] < sp[SP_STROKE_MIN] or y[ix.Y_POS] > sp[SP_STROKE_MAX]:
        return STROKE_LIMIT, ix.Y_POS
    for i in PRESSURE_CHANNELS:
        if y[i] > sp[SP_PMAX]:
            return PRESSURE_LIMIT, i
    if n_frozen > 0.0:
        for i in range(N_MEAS):
            if (sp[SP_FROZEN_MASK + i] > 0.5 and sp[SP_CHECKED + i] > 0.5
                    and ss[SS_FCOUNT + i] >= n_frozen):
                return SENSOR_FROZEN, i
    for c in range(2):
        if sp[SP_CMD_FINITE] > 0.5 and not np.isfinite(u[c]):
            return CMD_NONFINITE, c
    for c in range(2):
        if abs(u[c]) > sp[SP_LIMIT + c]:
            ss[SS_OVER + c] += 1.0
            if ss[SS_OVER + c] >= sp[SP_LIMIT_N] and reason == OK:
                reason = CMD_LIMIT
                ch = c
        else:
            ss[SS_OVER + c] = 0.0
    return reason, ch


@njit(SUPERVISE_SIG, cache=True, error_model="numpy")
def supervise(sp, ss, y, u, u_app):
    """Check, latch, saturate and delay one sample's commands.

    ``y``: the measurement (``Y_*``); ``u``: the controller's commands, replaced in place by
    the commands computed at this sample (limited to [-1, 1], or the safe command when
    latched); ``u_app``: written with the commands applied now (after the delay line).
    Returns the latched reason (:data:`OK` = 0 when not latched).
    """
    k = ss[SS_K]
    reason = int(ss[SS_REASON])
    if reason == OK:
        reason, ch = _check(sp, ss, y, u)
        if reason != OK:
            ss[SS_REASON] = reason
            ss[SS_FIRST] = k
            ss[SS_CHANNEL] = ch
    nb = int(sp[SP_DELAY]) + 1
    j = int(k) % nb
    if reason != OK:
        for c in range(2):
            u[c] = sp[SP_SAFE + c]
            u_app[c] = u[c]
        for i in range(nb):  # nothing unsafe left in flight
            ss[SS_BUF + 2 * i] = u[0]
            ss[SS_BUF + 2 * i + 1] = u[1]
    else:
        u[0] = min(max(u[0], -1.0), 1.0)  # the valve range (5.21)
        u[1] = min(max(u[1], -1.0), 1.0)
        ss[SS_BUF + 2 * j] = u[0]
        ss[SS_BUF + 2 * j + 1] = u[1]
        jn = (int(k) + 1) % nb
        u_app[0] = ss[SS_BUF + 2 * jn]
        u_app[1] = ss[SS_BUF + 2 * jn + 1]
    ss[SS_K] = k + 1.0
    return reason


def status(ss: np.ndarray) -> dict:
    """The latch as a dict: reason code and name, first sample, channel."""
    code = int(ss[SS_REASON])
    return {"reason": code, "reason_name": REASON_NAMES.get(code, f"unknown({code})"),
            "first_sample": int(ss[SS_FIRST]), "channel": int(ss[SS_CHANNEL]),
            "samples": int(ss[SS_K])}
