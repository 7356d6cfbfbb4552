"""Reference trajectories for the piston position of the test cylinder.

Every trajectory is a :class:`Trajectory`: position ``x`` and its first three time
derivatives (velocity ``v``, acceleration ``a``, jerk ``j``) on a uniform time grid that
starts at 0 s. Everything is SI (s, m, m/s, m/s^2, m/s^3). ``x`` is measured from
mid-stroke, positive = extending, as in the rest of the package.

The thesis figures of the trajectories are missing from the specification, so the
builders below are *reconstructions* from the textual descriptions (section numbers in
the docstrings and comments; see ``docs/trajectories.md`` for the quotes). All builders
are analytic: ``x`` is a sum of products of polynomial smooth steps and sinusoids whose
derivatives are evaluated in closed form, so ``v``, ``a`` and ``j`` are the exact
derivatives of ``x`` and all four signals are continuous.

Public API
----------
Trajectory, TrajectoryError (re-exported), TRAJECTORY_NAMES,
optimisation, pulse, sine, mixed, constant, from_csv, to_csv, make,
validate, check_within_stroke, ReferenceSource (one sample at a time, for the runtime).
"""

from __future__ import annotations

import csv
import inspect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hydraulic_ftc.config.defaults import TRAJECTORY_NAMES
from hydraulic_ftc.errors import TrajectoryError

__all__ = [
    "TRAJECTORY_NAMES",
    "ReferenceSource",
    "Trajectory",
    "TrajectoryError",
    "check_within_stroke",
    "constant",
    "from_csv",
    "make",
    "mixed",
    "optimisation",
    "pulse",
    "sine",
    "to_csv",
    "validate",
]

#: Names accepted by :func:`make`: TRAJECTORY_NAMES, defined in config/defaults.py (which
#: scenarios read too).

#: Default sample period [s] (1 kHz, thesis ch. 11 "sampling frequency (1 kHz)").
DEFAULT_DT = 1e-3

_COLUMNS = ("t", "x", "v", "a", "j")


# --------------------------------------------------------------------------------------
# Trajectory container
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled reference trajectory ``x(t)`` with its derivatives.

    Parameters
    ----------
    name : str
        Human-readable name (``"sine"``, a CSV file stem, ...).
    t : numpy.ndarray
        Time [s]; uniform grid starting at 0, strictly increasing, at least 2 samples.
    x : numpy.ndarray
        Piston position [m] from mid-stroke, positive = extending.
    v : numpy.ndarray
        Velocity [m/s], ``dx/dt``.
    a : numpy.ndarray
        Acceleration [m/s^2], ``dv/dt``.
    j : numpy.ndarray
        Jerk [m/s^3], ``da/dt``.

    Raises
    ------
    TrajectoryError
        If the arrays have different lengths, contain non-finite values, or ``t`` is
        not a uniform increasing grid starting at 0 (see :func:`validate`).

    Notes
    -----
    The arrays are converted to contiguous ``float64`` copies and made read-only, so a
    Trajectory is immutable. Equality is identity (``eq=False``) because element-wise
    array comparison has no single truth value.
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray

    def __post_init__(self) -> None:
        for field in _COLUMNS:
            arr = np.array(getattr(self, field), dtype=float, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, field, arr)
        object.__setattr__(self, "name", str(self.name))
        validate(self)

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        """Time of the last sample [s] (the grid starts at 0)."""
        return float(self.t[-1])

    def __len__(self) -> int:
        return int(self.t.size)

    def sample(self, t: float) -> tuple[float, float, float, float]:
        """Reference at an arbitrary time by linear interpolation.

        Parameters
        ----------
        t : float
            Time [s]. Values before 0 or after :attr:`duration` are held at the first
            or last sample.

        Returns
        -------
        tuple of float
            ``(x, v, a, j)`` in m, m/s, m/s^2, m/s^3.
        """
        tq = float(t)
        return (
            float(np.interp(tq, self.t, self.x)),
            float(np.interp(tq, self.t, self.v)),
            float(np.interp(tq, self.t, self.a)),
            float(np.interp(tq, self.t, self.j)),
        )


def validate(traj: Trajectory) -> None:
    """Check that a trajectory is well formed.

    Parameters
    ----------
    traj : Trajectory
        Trajectory to check.

    Raises
    ------
    TrajectoryError
        If an array is not 1-D, the lengths differ, there are fewer than 2 samples,
        a value is NaN/inf (the message names the column and the sample index), or
        ``t`` does not start at 0 / is not strictly increasing / is not uniform.
    """
    arrays = {c: np.asarray(getattr(traj, c), dtype=float) for c in _COLUMNS}
    n = arrays["t"].size
    for col, arr in arrays.items():
        if arr.ndim != 1:
            raise TrajectoryError(f"trajectory {traj.name!r}: column {col!r} must be 1-D")
        if arr.size != n:
            raise TrajectoryError(
                f"trajectory {traj.name!r}: column {col!r} has {arr.size} samples, "
                f"column 't' has {n}"
            )
    if n < 2:
        raise TrajectoryError(f"trajectory {traj.name!r}: needs at least 2 samples, got {n}")
    for col, arr in arrays.items():
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            k = int(bad[0])
            raise TrajectoryError(
                f"trajectory {traj.name!r}: column {col!r} has a non-finite value "
                f"({arr[k]}) at sample index {k}"
            )
    t = arrays["t"]
    if abs(t[0]) > 1e-12:
        raise TrajectoryError(
            f"trajectory {traj.name!r}: column 't' must start at 0 s, starts at {t[0]} s"
        )
    d = np.diff(t)
    nonpos = np.flatnonzero(d <= 0.0)
    if nonpos.size:
        k = int(nonpos[0]) + 1
        raise TrajectoryError(
            f"trajectory {traj.name!r}: column 't' is not strictly increasing at sample {k} "
            f"(t = {t[k - 1]} s then {t[k]} s)"
        )
    dt = d[0]
    # Grids are built as k*dt, so the spacing is uniform to rounding (~1e-16 relative).
    dev = np.abs(t - dt * np.arange(n))
    k = int(np.argmax(dev))
    if dev[k] > 1e-6 * dt:
        raise TrajectoryError(
            f"trajectory {traj.name!r}: column 't' is not a uniform grid: sample {k} is "
            f"at {t[k]} s, expected {k * dt} s (dt = {dt} s)"
        )


def check_within_stroke(traj: Trajectory, x_min: float, x_max: float) -> None:
    """Raise if the reference position leaves ``[x_min, x_max]``.

    Parameters
    ----------
    traj : Trajectory
        Trajectory to check.
    x_min, x_max : float
        Lower and upper position limits [m] (e.g. the usable travel of the bench,
        about +-0.2 m from mid-stroke).

    Raises
    ------
    TrajectoryError
        If ``x_min >= x_max`` or either is not finite, or if any sample of ``x`` is
        outside the limits. The message names the limit, the time of the first
        violation and the worst excess in mm.
    """
    lo, hi = float(x_min), float(x_max)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
        raise TrajectoryError(
            f"stroke limits must be finite with x_min < x_max, got x_min = {lo} m, x_max = {hi} m"
        )
    x, t = traj.x, traj.t
    problems = []
    for label, limit, excess in (
        ("upper limit x_max", hi, x - hi),
        ("lower limit x_min", lo, lo - x),
    ):
        idx = np.flatnonzero(excess > 0.0)
        if idx.size:
            first = int(idx[0])
            worst = int(idx[np.argmax(excess[idx])])
            problems.append(
                f"exceeds the {label} = {limit:.4f} m from t = {t[first]:.3f} s "
                f"(x = {x[first]:.4f} m, {excess[first] * 1e3:.2f} mm beyond); worst "
                f"{excess[worst] * 1e3:.2f} mm beyond at t = {t[worst]:.3f} s "
                f"(x = {x[worst]:.4f} m)"
            )
    if problems:
        raise TrajectoryError(
            f"trajectory {traj.name!r} leaves the stroke [{lo:.4f}, {hi:.4f}] m: "
            + "; and ".join(problems)
        )


# --------------------------------------------------------------------------------------
# Analytic building blocks. A "signal" is the 4-tuple (f, f', f'', f''') on the grid.
# --------------------------------------------------------------------------------------
_Signal = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

# Septic smooth step h(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 on [0, 1]: h(0) = 0, h(1) = 1,
# h', h'', h''' vanish at both ends, so x, v, a and j stay continuous when pieces join.
# Peaks: max h' = 2.1875 (s = 0.5), max |h''| = 7.5132 (s = 0.2764), max |h'''| = 52.5.
_H = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
_H_DER = [np.polynomial.polynomial.polyder(_H, k) for k in range(4)]
_H_PEAK_V = 2.1875
_H_PEAK_A = 7.513188


def _zeros(t: np.ndarray) -> _Signal:
    z = np.zeros_like(t)
    return (z, z.copy(), z.copy(), z.copy())


def _smoothstep(t: np.ndarray, t0: float, width: float) -> _Signal:
    """Septic step from 0 (t <= t0) to 1 (t >= t0 + width) with derivatives."""
    s = np.clip((t - t0) / width, 0.0, 1.0)
    inside = (t > t0) & (t < t0 + width)
    out = []
    for k in range(4):
        val = np.polynomial.polynomial.polyval(s, _H_DER[k]) / width**k
        if k > 0:
            val = np.where(inside, val, 0.0)
        out.append(val)
    return (out[0], out[1], out[2], out[3])


def _one_minus(f: _Signal) -> _Signal:
    return (1.0 - f[0], -f[1], -f[2], -f[3])


def _scale(f: _Signal, c: float) -> _Signal:
    return (c * f[0], c * f[1], c * f[2], c * f[3])


def _add(*fs: _Signal) -> _Signal:
    return (
        sum(f[0] for f in fs),
        sum(f[1] for f in fs),
        sum(f[2] for f in fs),
        sum(f[3] for f in fs),
    )


def _product(f: _Signal, g: _Signal) -> _Signal:
    """Leibniz rule up to the third derivative."""
    return (
        f[0] * g[0],
        f[1] * g[0] + f[0] * g[1],
        f[2] * g[0] + 2.0 * f[1] * g[1] + f[0] * g[2],
        f[3] * g[0] + 3.0 * f[2] * g[1] + 3.0 * f[1] * g[2] + f[0] * g[3],
    )


def _sinusoid(t: np.ndarray, amplitude: float, frequency: float, t_ref: float = 0.0) -> _Signal:
    """``amplitude * sin(2 pi f (t - t_ref))`` with derivatives."""
    w = 2.0 * math.pi * frequency
    p = w * (t - t_ref)
    s, c = np.sin(p), np.cos(p)
    return (amplitude * s, amplitude * w * c, -amplitude * w**2 * s, -amplitude * w**3 * c)


def _window(t: np.ndarray, t_on: float, t_off: float, ramp: float) -> _Signal:
    """Smooth window: septic ramp up over [t_on, t_on+ramp], down over [t_off-ramp, t_off]."""
    return _product(_smoothstep(t, t_on, ramp), _one_minus(_smoothstep(t, t_off - ramp, ramp)))


def _move(t: np.ndarray, t0: float, duration: float, distance: float) -> _Signal:
    """Rest-to-rest septic move of ``distance`` [m] starting at ``t0`` lasting ``duration``."""
    return _scale(_smoothstep(t, t0, duration), distance)


def _burst(
    t: np.ndarray, accel: float, frequency: float, t_on: float, t_off: float, ramp: float
) -> _Signal:
    """Windowed position sinusoid whose acceleration amplitude on the plateau is ``accel``.

    ``x = W(t) * X sin(2 pi f (t - t_on))`` with ``X = accel / (2 pi f)^2``; W is zero
    outside [t_on, t_off], so the burst starts and ends at rest with zero net motion.
    """
    amp = accel / (2.0 * math.pi * frequency) ** 2
    return _product(_window(t, t_on, t_off, ramp), _sinusoid(t, amp, frequency, t_on))


# --------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------
def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise TrajectoryError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _check_finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise TrajectoryError(f"{name} must be a finite number, got {value!r}")
    return v


def _grid(duration: float, dt: float) -> np.ndarray:
    """Uniform grid ``k*dt`` for k = 0..N with N*dt <= duration (to 1e-9 relative)."""
    duration = _check_positive("duration", duration)
    dt = _check_positive("dt", dt)
    n = int(math.floor(duration / dt * (1.0 + 1e-12) + 1e-9))
    if n < 1:
        raise TrajectoryError(
            f"duration {duration} s is shorter than one sample period dt = {dt} s"
        )
    from hydraulic_ftc.limits import check_memory

    check_memory(n + 1, dt)  # --duration 1e9: refused here, before the grid is allocated
    return np.arange(n + 1, dtype=float) * dt


def _build(name: str, t: np.ndarray, x0: float, sig: _Signal) -> Trajectory:
    return Trajectory(name=name, t=t, x=x0 + sig[0], v=sig[1], a=sig[2], j=sig[3])


# --------------------------------------------------------------------------------------
# Builders
# --------------------------------------------------------------------------------------
#: Length of one cycle of the optimisation trajectory [s] (ch. 8.3: "extended to last
#: 25 seconds to make it start and stop at the same position").
OPTIMISATION_CYCLE = 25.0

# Schedule of the reconstructed optimisation trajectory (see :func:`optimisation`).
# Bursts: (acceleration amplitude [m/s^2], frequency [Hz], t_on [s], t_off [s]); all
# with a 1.0 s septic ramp at each end. Moves: (t0 [s], duration [s], distance [m]).
_OPT_RAMP = 1.0
_OPT_STROKE = 0.21  # peak-to-peak slow travel [m]: -0.105 m ... +0.105 m
_OPT_BURSTS: tuple[tuple[float, float, float, float], ...] = (
    (0.22, 4.0, 0.25, 4.25),
    (0.22, 3.0, 4.25, 8.50),
    (0.20, 2.0, 8.50, 12.50),  # overlays the first half move
    (0.22, 1.0, 12.50, 14.50),
    (0.145, 1.0, 14.50, 18.50),  # overlays the full move, velocity peak at 16.5 s
    (0.22, 2.0, 18.50, 20.75),
    (0.20, 3.0, 20.75, 24.75),  # overlays the return half move
)
_OPT_MOVES: tuple[tuple[float, float, float], ...] = (
    (8.50, 4.0, -0.5 * _OPT_STROKE),
    (14.50, 4.0, _OPT_STROKE),
    (20.75, 4.0, -0.5 * _OPT_STROKE),
)


def _optimisation_cycle(t: np.ndarray) -> _Signal:
    parts = [_burst(t, acc, f, a, b, _OPT_RAMP) for acc, f, a, b in _OPT_BURSTS]
    parts += [_move(t, t0, dur, dist) for t0, dur, dist in _OPT_MOVES]
    return _add(*parts)


def optimisation(
    duration: float = OPTIMISATION_CYCLE,
    dt: float = DEFAULT_DT,
    x0: float = 0.0,
    repeat: bool = True,
) -> Trajectory:
    """Reconstruction of the trajectory used for the parameter optimisations (ch. 8.1, D.1, 8.3).

    What the thesis states (figure 8.1/D.1 is missing):

    * "dynamic scenarios with frequencies of 1-4 Hz on the acceleration" (8.1, D.1);
      "An FFT has shown that the previous trajectory contains frequencies under 4 Hz"
      (F.1.2);
    * "acceleration of up to 0.25 m/s^2" (app. B, load-cylinder sizing);
    * peak velocity: "speeds of 20-150 mm/s" (5.1), "at the maximum velocity, the
      normalised valve opening is ~0.8" (8.1), valve flow "for velocities up to
      ~0.15 m/s" (app. B), and the load sizing 9000 kg * 0.25 m/s^2 + 30000 Ns/m * v
      + 1500 N = 7750 N (8.2, app. B), which gives v ~ 0.133 m/s;
    * "extended to last 25 seconds to make it start and stop at the same position"
      and run twice in a 50 s simulation (8.3);
    * "there are time periods with low or no accelerations" and "a low reference
      velocity" at 27-34 s of the 50 s run, i.e. at 2-9 s of the trajectory (8.3).

    Reconstruction (one 25 s cycle, t in s, x relative to ``x0``)::

        x(t) = sum_k W_k(t) X_k sin(2 pi f_k (t - t_on,k))  +  sum_m D_m h((t - t_m)/T_m)

    * Bursts (windowed sinusoids, X_k = A_k / (2 pi f_k)^2, septic 1 s ramps):
      4 Hz 0.25-4.25 s (A = 0.22 m/s^2), 3 Hz 4.25-8.5 s (0.22), 2 Hz 8.5-12.5 s (0.20),
      1 Hz 12.5-14.5 s (0.22), 1 Hz 14.5-18.5 s (0.145), 2 Hz 18.5-20.75 s (0.22),
      3 Hz 20.75-24.75 s (0.20). The first 8.5 s therefore have a low velocity
      (|v| < 13 mm/s), as 8.3 reports.
    * Slow septic rest-to-rest moves h(s) = 35s^4 - 84s^5 + 70s^6 - 20s^7 supplying the
      velocity: -0.105 m over 8.5-12.5 s, +0.21 m over 14.5-18.5 s, -0.105 m over
      20.75-24.75 s (net zero). The 1 Hz burst on the full move is phased so its
      velocity peak adds to the move's peak (2.1875*0.21/4 = 0.115 m/s) at 16.5 s.
    * 0-0.25 s and 24.75-25 s are at rest.

    Resulting figures (dt = 1 ms): peak |a| = 0.253 m/s^2, peak |v| = 0.138 m/s,
    x in [-0.110, +0.106] m, 92 % of the acceleration energy between 0.8 and 4.5 Hz
    (the slow moves, below 0.8 Hz, carry most of the rest: a peak velocity of
    0.13 m/s at 0.25 m/s^2 cannot be produced by 1-4 Hz content alone, whose
    velocity amplitude is at most 0.25/(2 pi) = 0.04 m/s). Starts and ends at rest
    (x, v, a, j) at ``x0``.

    Parameters
    ----------
    duration : float, optional
        Length [s], at least 25 s. With ``repeat`` the 25 s cycle is repeated as many
        whole times as fit (ch. 8.3 runs it twice in 50 s); the remainder is held at
        rest at ``x0``.
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Start/end position [m].
    repeat : bool, optional
        Repeat the cycle to fill ``duration`` (default) or run it once and hold.

    Returns
    -------
    Trajectory
        Named ``"optimisation"``.

    Raises
    ------
    TrajectoryError
        If ``duration`` < 25 s or an argument is not finite/positive.
    """
    t = _grid(duration, dt)
    x0 = _check_finite("x0", x0)
    if t[-1] < OPTIMISATION_CYCLE - 1e-9:
        raise TrajectoryError(
            f"optimisation: duration must be at least {OPTIMISATION_CYCLE} s (one cycle, "
            f"thesis 8.3), got {duration} s"
        )
    n_cycles = int(math.floor(t[-1] / OPTIMISATION_CYCLE + 1e-9)) if repeat else 1
    # Each cycle starts and ends at rest with all derivatives zero, so cycles concatenate
    # smoothly; evaluate on the time within the current cycle.
    tc = np.where(
        t < n_cycles * OPTIMISATION_CYCLE,
        np.mod(t, OPTIMISATION_CYCLE),
        OPTIMISATION_CYCLE,
    )
    return _build("optimisation", t, x0, _optimisation_cycle(tc))


def pulse(
    duration: float = 50.0,
    dt: float = DEFAULT_DT,
    x0: float = 0.0,
    amplitude: float = 0.05,
    move_time: float = 2.0,
    dwell: float = 1.5,
) -> Trajectory:
    """Pulse train: back-and-forth moves with a wait time between them (ch. 11.3.1, 13).

    What the thesis states (figure 11.4 is missing): "a pulse reference, moving from
    one end to the other" (11.3); "moves back and forth with a wait-time between each
    movement" (13); the estimator "will only be effective for small time periods" and
    does not update "when the velocity and/or acceleration are equal to zero"
    (11.3.1); a mass step is estimated "within three acceleration pulses ... After
    ~10 seconds" (11.3.1); "8-9 pulses" for a viscous-friction step and results
    averaged "from 20 to 50 seconds" (11.3.1, 12), i.e. 50 s runs.

    Reconstruction: rest at ``x0`` for ``dwell``, then septic rest-to-rest moves
    ``x = L_i + (L_{i+1} - L_i) h((t - t_i)/move_time)``, each followed by ``dwell``
    at rest, through the levels ``x0 -> x0+A -> x0-A -> x0+A -> ... -> x0``: the first
    and last moves are half moves, the others go "from one end to the other" of
    ``x0 +- A``. One pulse every ``move_time + dwell`` = 3.5 s gives 3 pulses in ~10 s
    and 13 moves in the default 50 s. Defaults: A = 0.05 m (0.1 m end-to-end moves), 2 s moves:
    peak |v| = 2.1875*0.1/2 = 0.109 m/s, peak |a| = 7.513*0.1/4 = 0.188 m/s^2, i.e.
    within the velocity (<= 0.15 m/s) and acceleration (0.25 m/s^2) range of the
    optimisation trajectory. x, v, a and j are continuous (septic steps).

    Parameters
    ----------
    duration : float, optional
        Length [s]; it must fit at least two moves (``dwell + 2*(move_time+dwell)``).
        Moves that do not fit entirely are dropped; the end is held at ``x0``.
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Centre, start and end position [m].
    amplitude : float, optional
        Half the end-to-end travel A [m]; negative makes the first move retract.
    move_time : float, optional
        Duration of each move [s].
    dwell : float, optional
        Wait time at rest before the first move and after each move [s] (may be 0).

    Returns
    -------
    Trajectory
        Named ``"pulse"``.
    """
    t = _grid(duration, dt)
    x0 = _check_finite("x0", x0)
    amp = _check_finite("amplitude", amplitude)
    move_time = _check_positive("move_time", move_time)
    dwell = float(dwell)
    if not (math.isfinite(dwell) and dwell >= 0.0):
        raise TrajectoryError(f"dwell must be a finite number >= 0, got {dwell!r}")
    period = move_time + dwell
    n_moves = int(math.floor((t[-1] - dwell) / period + 1e-9))
    if n_moves < 2:
        raise TrajectoryError(
            f"pulse: duration {duration} s is too short for two moves; it needs at least "
            f"dwell + 2*(move_time + dwell) = {dwell + 2 * period} s"
        )
    levels = [0.0] + [amp if i % 2 == 0 else -amp for i in range(n_moves - 1)] + [0.0]
    parts = [_zeros(t)]
    for i in range(n_moves):
        step = levels[i + 1] - levels[i]
        parts.append(_move(t, dwell + i * period, move_time, step))
    return _build("pulse", t, x0, _add(*parts))


def sine(
    duration: float = 20.0,
    dt: float = DEFAULT_DT,
    x0: float = 0.0,
    amplitude: float = 0.035,
    frequency: float = 0.5,
    ramp_time: float | None = None,
    ramp_out: bool = False,
) -> Trajectory:
    """0.5 Hz sine of 35 mm amplitude, ramped in from rest (ch. 11.3.2, E.2.1, F.1.3).

    What the thesis states: "The reference used in this section is a 0.5 Hz
    sine-curve, with an amplitude of 35 mm" (11.3.2); "a sine curve ... resulting in
    a system which is accelerated at all times" (11.3).

    Reconstruction: ``x = x0 + E(t) A sin(2 pi f t)`` with the envelope
    ``E(t) = h(t / ramp_time)`` (septic smooth step, default ``ramp_time`` = one period
    = 2 s). ``sin`` starts at its maximum velocity A*2*pi*f = 0.110 m/s; the envelope
    makes the trajectory start at rest (x = x0, v = a = j = 0) and is exactly 1 from
    ``ramp_time`` on, where the reference is the pure sine (peak |v| = 0.110 m/s,
    peak |a| = 0.345 m/s^2; during the default 2 s ramp |a| reaches 0.398 m/s^2).
    With ``ramp_out`` the same envelope, mirrored, brings it back to rest at the end.

    Parameters
    ----------
    duration : float, optional
        Length [s].
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Centre and start position [m].
    amplitude : float, optional
        Position amplitude A [m].
    frequency : float, optional
        Frequency f [Hz].
    ramp_time : float, optional
        Length of the ramp-in (and ramp-out) envelope [s]; default one period.
    ramp_out : bool, optional
        Also ramp the amplitude down to rest over the last ``ramp_time``.

    Returns
    -------
    Trajectory
        Named ``"sine"``.
    """
    t = _grid(duration, dt)
    x0 = _check_finite("x0", x0)
    amp = _check_finite("amplitude", amplitude)
    f = _check_positive("frequency", frequency)
    ramp = 1.0 / f if ramp_time is None else _check_positive("ramp_time", ramp_time)
    n_ramps = 2 if ramp_out else 1
    if n_ramps * ramp > t[-1] + 1e-9:
        raise TrajectoryError(
            f"sine: duration {duration} s is shorter than the ramp(s), {n_ramps} x {ramp} s"
        )
    env = _smoothstep(t, 0.0, ramp)
    if ramp_out:
        env = _product(env, _one_minus(_smoothstep(t, t[-1] - ramp, ramp)))
    return _build("sine", t, x0, _product(env, _sinusoid(t, amp, f)))


def mixed(
    duration: float = 4.0,
    dt: float = DEFAULT_DT,
    x0: float = 0.0,
    amplitude: float = 0.035,
    frequency: float = 0.5,
    fast_velocity: float = 0.01,
    fast_frequencies: Sequence[float] = (5.0, 10.0),
    switch_time: float = 2.0,
    crossfade: float = 0.2,
) -> Trajectory:
    """Higher-frequency test: 0.5 Hz sine plus a small 5 Hz, then 10 Hz, sine (app. F.1.2).

    What the thesis states: "A test where a large sine wave with a 0.5 Hz frequency is
    combined with smaller but faster sine waves to produce a velocity trajectory ...
    The 5 Hz sine wave is replaced with a 10 Hz sine at time 2 seconds" (F.1.2,
    figure "Higher frequency test of 5 Hz initially and 10 Hz after 2 seconds").
    The amplitudes are not given.

    Reconstruction::

        x = x0 + E(t) A sin(2 pi f0 t)
               + F(t) [ (1 - B(t)) X1 sin(2 pi f1 t) + B(t) X2 sin(2 pi f2 t) ]

    * Large sine: the 11.3.2 sine, A = 35 mm at f0 = 0.5 Hz (velocity amplitude
      0.110 m/s), ramped in by ``E = h(t/2 s)`` as in :func:`sine`.
    * Fast sines with the same velocity amplitude ``fast_velocity`` = 10 mm/s
      (Xi = V/(2 pi fi): 0.32 mm at 5 Hz, 0.16 mm at 10 Hz; "smaller but faster",
      and twice the 5 mm/s velocity-sensor noise of ch. 11). Acceleration amplitudes
      0.31 and 0.63 m/s^2, above the 1-4 Hz optimisation content (overall peak
      |a| = 0.97 m/s^2 with the fade-ins, peak |v| = 0.120 m/s).
    * ``F = h(t/crossfade)`` fades the fast part in; ``B = h((t - switch_time +
      crossfade/2)/crossfade)`` cross-fades 5 Hz -> 10 Hz over 0.2 s centred at 2 s,
      so a and j stay continuous across the switch.

    The test starts at rest at ``x0``; it does not end at rest (the thesis does not
    say so).

    Parameters
    ----------
    duration : float, optional
        Length [s].
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Centre and start position [m].
    amplitude : float, optional
        Position amplitude of the large sine [m].
    frequency : float, optional
        Frequency of the large sine [Hz].
    fast_velocity : float, optional
        Velocity amplitude of the fast sines [m/s].
    fast_frequencies : sequence of two floats, optional
        Frequencies before and after ``switch_time`` [Hz].
    switch_time : float, optional
        Centre of the cross-fade between the fast sines [s].
    crossfade : float, optional
        Length of the fast fade-in and of the cross-fade [s].

    Returns
    -------
    Trajectory
        Named ``"mixed"``.
    """
    t = _grid(duration, dt)
    x0 = _check_finite("x0", x0)
    amp = _check_finite("amplitude", amplitude)
    f0 = _check_positive("frequency", frequency)
    vf = _check_finite("fast_velocity", fast_velocity)
    freqs = tuple(float(f) for f in fast_frequencies)
    if len(freqs) != 2:
        raise TrajectoryError(f"fast_frequencies must hold two frequencies, got {freqs!r}")
    f1 = _check_positive("fast_frequencies[0]", freqs[0])
    f2 = _check_positive("fast_frequencies[1]", freqs[1])
    cf = _check_positive("crossfade", crossfade)
    ts = _check_finite("switch_time", switch_time)
    if ts - 0.5 * cf < cf:
        raise TrajectoryError(
            f"switch_time ({ts} s) must leave room for the fade-in: switch_time >= "
            f"1.5*crossfade = {1.5 * cf} s"
        )
    slow = _product(_smoothstep(t, 0.0, 1.0 / f0), _sinusoid(t, amp, f0))
    blend = _smoothstep(t, ts - 0.5 * cf, cf)
    fast = _add(
        _product(_one_minus(blend), _sinusoid(t, vf / (2.0 * math.pi * f1), f1)),
        _product(blend, _sinusoid(t, vf / (2.0 * math.pi * f2), f2)),
    )
    fast = _product(_smoothstep(t, 0.0, cf), fast)
    return _build("mixed", t, x0, _add(slow, fast))


def constant(duration: float = 10.0, dt: float = DEFAULT_DT, x0: float = 0.0) -> Trajectory:
    """Hold a position: ``x = x0``, ``v = a = j = 0``.

    Parameters
    ----------
    duration : float, optional
        Length [s].
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Position [m].

    Returns
    -------
    Trajectory
        Named ``"constant"``.
    """
    t = _grid(duration, dt)
    x0 = _check_finite("x0", x0)
    return _build("constant", t, x0, _zeros(t))


# --------------------------------------------------------------------------------------
# CSV input / output
# --------------------------------------------------------------------------------------
def _spline(t_src: np.ndarray, y: np.ndarray):
    """Interpolating spline of degree 5 (fewer if there are fewer than 6 points)."""
    from scipy.interpolate import make_interp_spline

    return make_interp_spline(t_src, y, k=min(5, t_src.size - 1))


def from_csv(path: str | Path, dt: float = DEFAULT_DT, name: str | None = None) -> Trajectory:
    """Read a trajectory from a CSV file and resample it onto a uniform grid.

    Format: a header row naming the columns, then one row per sample, comma-separated.
    Required columns ``t`` [s] and ``x`` [m]; optional ``v`` [m/s], ``a`` [m/s^2],
    ``j`` [m/s^3]. Column order is free, other columns are ignored, ``#`` lines are
    comments. Example::

        t,x
        0.0,0.0
        0.5,0.01

    Resampling: the time axis is shifted so the first sample is at 0 s, and the grid
    ``k*dt`` runs up to the last time (a final partial step is dropped). Each given
    column is interpolated with an interpolating spline of degree 5 (fewer if there are
    fewer than 6 rows; scipy ``make_interp_spline``); a missing derivative is the
    derivative of the highest given lower-order column's spline (e.g. without ``v``,
    ``a``, ``j`` they are the 1st-3rd derivatives of the quintic spline of ``x``). Given
    columns are used as they are, so their mutual consistency is the file's business.

    Parameters
    ----------
    path : str or Path
        CSV file.
    dt : float, optional
        Sample period of the output grid [s].
    name : str, optional
        Trajectory name; default the file stem.

    Returns
    -------
    Trajectory

    Raises
    ------
    TrajectoryError
        If the file cannot be read, has no header, a required column (``t``, ``x``) is
        missing, a column is duplicated, a value is not a number or is NaN/inf (column
        and row named), ``t`` is not strictly increasing (row named), or there are fewer
        than 2 rows.
    """
    p = Path(path)
    dt = _check_positive("dt", dt)
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:
            lines = [
                (i, row)
                for i, row in enumerate(csv.reader(fh), start=1)
                if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
            ]
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"trajectory CSV {str(p)!r} is not UTF-8 text (byte "
                              f"{exc.start}); CSV files must be UTF-8") from None
    except (OSError, csv.Error) as exc:
        raise TrajectoryError(f"cannot read trajectory CSV {str(p)!r}: {exc}") from exc
    if not lines:
        raise TrajectoryError(f"trajectory CSV {str(p)!r} is empty (expected a header 't,x,...')")
    header_line, header = lines[0]
    cols = [c.strip().lower() for c in header]
    for c in set(cols):
        if c and cols.count(c) > 1:
            raise TrajectoryError(
                f"trajectory CSV {str(p)!r}: column {c!r} appears twice in the header"
            )
    for req in ("t", "x"):
        if req not in cols:
            raise TrajectoryError(
                f"trajectory CSV {str(p)!r}: required column {req!r} is missing "
                f"(header on line {header_line}: {', '.join(cols)}; need t [s], x [m], "
                f"optional v, a, j)"
            )
    present = [c for c in _COLUMNS if c in cols]
    data = {c: [] for c in present}
    for row_no, (line_no, row) in enumerate(lines[1:], start=1):
        for c in present:
            idx = cols.index(c)
            where = f"column {c!r}, data row {row_no} (line {line_no})"
            if idx >= len(row):
                raise TrajectoryError(f"trajectory CSV {str(p)!r}: {where} is missing")
            text = row[idx].strip()
            try:
                val = float(text)
            except ValueError:
                raise TrajectoryError(
                    f"trajectory CSV {str(p)!r}: {where} is not a number: {text!r}"
                ) from None
            if not math.isfinite(val):
                raise TrajectoryError(f"trajectory CSV {str(p)!r}: {where} is not finite: {text!r}")
            data[c].append(val)
    n = len(data["t"])
    if n < 2:
        raise TrajectoryError(f"trajectory CSV {str(p)!r}: needs at least 2 data rows, got {n}")
    t_src = np.asarray(data["t"])
    bad = np.flatnonzero(np.diff(t_src) <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1  # 0-based index of the offending row
        raise TrajectoryError(
            f"trajectory CSV {str(p)!r}: column 't' is not strictly increasing at data row "
            f"{k + 1} (line {lines[k + 1][0]}): t = {t_src[k - 1]} then {t_src[k]}"
        )
    t_src = t_src - t_src[0]
    if t_src[-1] < dt:
        raise TrajectoryError(
            f"trajectory CSV {str(p)!r}: column 't' spans {t_src[-1]} s, less than one "
            f"sample period dt = {dt} s"
        )
    from hydraulic_ftc.limits import check_memory

    check_memory(t_src[-1] / dt + 1, dt)  # a CSV spanning 1e6 s: refused before the grid
    t = _grid(float(t_src[-1]), dt)
    t = t[t <= t_src[-1] * (1.0 + 1e-12)]
    out: dict[str, np.ndarray] = {}
    order = _COLUMNS[1:]  # x, v, a, j
    base, base_i = None, 0
    for i, c in enumerate(order):
        if c in data:  # given column: its own spline
            base, base_i = _spline(t_src, np.asarray(data[c])), i
            out[c] = base(t)
        else:  # derivative of the spline of the last given lower-order column
            d = i - base_i
            out[c] = base.derivative(d)(t) if d <= base.k else np.zeros_like(t)
    return Trajectory(
        name=p.stem if name is None else name,
        t=t,
        x=out["x"],
        v=out["v"],
        a=out["a"],
        j=out["j"],
    )


def to_csv(traj: Trajectory, path: str | Path) -> None:
    """Write a trajectory as CSV (header ``t,x,v,a,j``, full float precision).

    Parameters
    ----------
    traj : Trajectory
        Trajectory to write.
    path : str or Path
        Output file; overwritten.
    """
    arr = np.column_stack([traj.t, traj.x, traj.v, traj.a, traj.j])
    np.savetxt(Path(path), arr, delimiter=",", header="t,x,v,a,j", comments="", fmt="%.17g")


# --------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------
_BUILDERS: dict[str, Callable[..., Trajectory]] = {
    "optimisation": optimisation,
    "pulse": pulse,
    "sine": sine,
    "mixed": mixed,
    "constant": constant,
}
_ALIASES = {"optimization": "optimisation"}


def make(
    name: str,
    duration: float | None = None,
    dt: float = DEFAULT_DT,
    x0: float = 0.0,
    **kwargs: object,
) -> Trajectory:
    """Build a named trajectory.

    Parameters
    ----------
    name : str
        One of :data:`TRAJECTORY_NAMES` (case-insensitive; "optimization" is accepted).
    duration : float, optional
        Length [s]; ``None`` uses the builder's default (optimisation 25, pulse 50,
        sine 20, mixed 4, constant 10).
    dt : float, optional
        Sample period [s].
    x0 : float, optional
        Start position [m].
    **kwargs
        Further keyword arguments of the builder (e.g. ``amplitude`` for ``"sine"``).

    Returns
    -------
    Trajectory

    Raises
    ------
    TrajectoryError
        For an unknown name (the message lists the valid names) or a keyword argument
        the builder does not take (the message lists the ones it does).
    """
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in _BUILDERS:
        raise TrajectoryError(
            f"unknown trajectory {name!r}; valid names: {', '.join(TRAJECTORY_NAMES)}"
        )
    builder = _BUILDERS[key]
    params = inspect.signature(builder).parameters
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        accepted = ", ".join(p for p in params if p not in ("duration", "dt", "x0"))
        raise TrajectoryError(
            f"trajectory {key!r} does not take {', '.join(unknown)}; it accepts: "
            f"{accepted or '(no further arguments)'}"
        )
    call: dict[str, object] = {"dt": dt, "x0": x0, **kwargs}
    if duration is not None:
        call["duration"] = duration
    return builder(**call)


# --------------------------------------------------------------------------------------
# per-sample source (the real-time runtime)
# --------------------------------------------------------------------------------------


class ReferenceSource:
    """The reference one sample at a time: r(k) = (x, v, a, jerk), the simulator's ref rows.

    Built from any :class:`Trajectory` (a named one, :meth:`from_name`, or a CSV file,
    :meth:`from_csv`), evaluated and validated once when loaded, as the thesis's runtime
    reads its trajectory file once before the loop (app. E.1); a sample is then an O(1)
    copy into the caller's buffer, no allocation. Row k equals row k of the array the
    simulator precomputes (``column_stack([x, v, a, j])``). After the last sample the source
    holds the final position at rest (v = a = jerk = 0).

    ::

        src = ReferenceSource.from_name("sine", duration=20)
        r = np.empty(4)
        while src.next(r):      # False once the trajectory has ended (r then holds)
            u, diag = api.step(params, state, y, r)
    """

    def __init__(self, traj: Trajectory):
        validate(traj)
        self.name = traj.name
        self.dt = traj.dt
        self._table = np.ascontiguousarray(np.column_stack([traj.x, traj.v, traj.a, traj.j]),
                                           dtype=np.float64)
        self._table.flags.writeable = False
        self._hold = np.array([traj.x[-1], 0.0, 0.0, 0.0])
        self._k = 0

    @classmethod
    def from_name(cls, name: str, duration: float | None = None, dt: float = DEFAULT_DT,
                  x0: float = 0.0, **kwargs: object) -> ReferenceSource:
        """A built-in trajectory (:func:`make`)."""
        return cls(make(name, duration=duration, dt=dt, x0=x0, **kwargs))

    @classmethod
    def from_csv(cls, path: str | Path, dt: float = DEFAULT_DT) -> ReferenceSource:
        """A trajectory from a CSV file (:func:`from_csv`)."""
        return cls(from_csv(path, dt=dt))

    def __len__(self) -> int:
        return self._table.shape[0]

    @property
    def k(self) -> int:
        """Index of the sample :meth:`next` gives next."""
        return self._k

    @property
    def finished(self) -> bool:
        return self._k >= self._table.shape[0]

    @property
    def first(self) -> np.ndarray:
        """r(0), e.g. for the runtime's slow move to the start point."""
        return self._table[0].copy()

    def reset(self, k: int = 0) -> None:
        if not (isinstance(k, (int, np.integer)) and k >= 0):
            raise TrajectoryError(f"reset: k must be an integer >= 0, got {k!r}")
        self._k = int(k)

    def at(self, k: int, out: np.ndarray | None = None) -> np.ndarray:
        """r(k) written into ``out`` (a new array if None); k past the end: the hold row."""
        if k < 0:
            raise TrajectoryError(f"sample index must be >= 0, got {k}")
        row = self._table[k] if k < self._table.shape[0] else self._hold
        if out is None:
            return row.copy()
        out[:] = row
        return out

    def next(self, out: np.ndarray) -> bool:
        """Write r(k) into ``out`` and advance; False (``out`` = hold row) after the end."""
        k = self._k
        if k < self._table.shape[0]:
            out[:] = self._table[k]
            self._k = k + 1
            return True
        out[:] = self._hold
        return False
