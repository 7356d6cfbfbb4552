"""Replay a recording through the model: the simulator's own open-loop path.

The recorded valve commands are the open-loop profile of
:func:`hydraulic_ftc.sim.simulate.prepare` (``controller="open_loop"``), the measured supply
and tank pressures (and the external force, if recorded) its time-varying inputs, noise off.
A window starts from the measured state (position, velocity, the four pressures, spools at
the last command), so a long recording can be replayed in windows that do not accumulate
the open-loop drift of an integrating plant. The compared outputs are the model's
*measured* signals (pressure-sensor lag included), like the recording's.

The "measured pressures into the mechanical equation" mode (thesis 11.1, fig. 11.3) is
:func:`mechanical_replay`: only Newton's law (5.1)-(5.3) is integrated, driven by the
measured pressures, with the friction, pressure-force and end-stop functions of
:mod:`hydraulic_ftc.physics.rig` and its split integrator for the stiff Coulomb part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.signal import savgol_filter

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import Bench
from hydraulic_ftc.config.derived import plant_params
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.identify.recording import REPLAY_SIGNALS, Recording, RecordingError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics import rig
from hydraulic_ftc.sensors import lag_init
from hydraulic_ftc.sim.simulate import prepare, run_prepared

#: compared signals: recording name -> model's measured column
COMPARED = {"x": "x_meas", "v": "v_meas", "p1": "p1_meas", "p2": "p2_meas",
            "p3": "p3_meas", "p4": "p4_meas"}

SMOOTH_WINDOW = 21  # samples of the Savitzky-Golay smoother of initial states and inputs
SUPPLY_FILTER_HZ = 10.0  # measured supply/tank pressure -> model input (noise 0.75 bar)
QUIET = 50  # samples of steady command before a window boundary (spool settled, 5.21)


def resample(rec: Recording, dt: float) -> Recording:
    """The recording on the grid of period ``dt``: signals linear, commands held."""
    if abs(rec.dt - dt) <= 1e-9 * dt:
        return rec
    t = np.arange(0.0, rec.t[-1] + 0.5 * dt, dt)
    t = t[t <= rec.t[-1] + 1e-12]
    sig = {}
    for name, v in rec.signals.items():
        if name in ("u_t", "u_l"):
            idx = np.clip(np.searchsorted(rec.t, t, side="right") - 1, 0, len(rec.t) - 1)
            sig[name] = v[idx]
        else:
            sig[name] = np.interp(t, rec.t, v)
    return Recording(t, sig, rec.source, dict(rec.meta, resampled_from_dt=rec.dt))


def _lowpass(v: np.ndarray, fc: float, dt: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    if len(v) < 30 or fc >= 0.5 / dt:
        return _smooth(v)
    sos = butter(2, fc, fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, v)


def _smooth(v: np.ndarray, deriv: int = 0, dt: float = 1.0) -> np.ndarray:
    w = min(SMOOTH_WINDOW, len(v) - (1 - len(v) % 2))
    if w < 5:
        return np.gradient(v, dt) if deriv else v.copy()
    return savgol_filter(v, w, 2, deriv=deriv, delta=dt)


@dataclass
class Prepared:
    """Inputs of one replay window that do not depend on the model parameters."""

    rec: Recording  # the window
    i0: int  # first sample in the whole recording
    u: np.ndarray  # (n, 2) commands
    inputs: dict
    s0_meas: dict  # x, v, p1..p4 at the start, smoothed
    u_prev: np.ndarray  # command applied just before the window


def prepare_window(rec: Recording, i0: int, i1: int, smoothed: dict | None = None) -> Prepared:
    rec.require(REPLAY_SIGNALS, "a model replay")
    n = len(rec.t)
    i0, i1 = max(0, int(i0)), min(n, int(i1))
    if i1 - i0 < 10:
        raise RecordingError(f"{rec.source}: replay window [{i0}, {i1}) shorter than 10 samples")
    sm = smoothed if smoothed is not None else smooth_signals(rec)
    w = rec.slice(i0, i1)
    u = np.column_stack([w["u_t"], w["u_l"]])
    ps = sm["ps"][i0:i1]
    pt = np.clip(sm["pt"][i0:i1], 0.0, None)
    ps = np.maximum(ps, pt + 1e5)
    inputs = {"ps": ps, "pt": pt}
    if rec.has("f_ext"):
        inputs["f_ext"] = rec["f_ext"][i0:i1]
    s0 = initial_state(rec, sm, i0)
    u_prev = u[0] if i0 == 0 else np.array([rec["u_t"][i0 - 1], rec["u_l"][i0 - 1]])
    return Prepared(w, i0, u, inputs, s0, np.asarray(u_prev, dtype=float))


def initial_state(rec: Recording, sm: dict, i0: int, max_half: int = 150) -> dict:
    """Measured state at sample i0 for a replay start.

    Inside a stretch of steady valve commands (|u - u(i0)| < 1e-3 on both valves) the
    state is estimated from the whole stretch around i0 (up to ``max_half`` samples each
    side) by straight-line fits (a slow drift, e.g. by leakage, is followed). With
    closed valves the chambers are locked, so an initial pressure error would persist
    through the replay; averaging keeps it well below the sensor noise. Elsewhere the
    Savitzky-Golay smoothed values are used.
    """
    ut, ul = rec["u_t"], rec["u_l"]
    n = len(ut)

    def steady(j):
        return abs(ut[j] - ut[i0]) < 1e-3 and abs(ul[j] - ul[i0]) < 1e-3

    a = i0
    while a > 0 and i0 - a < max_half and steady(a - 1):
        a -= 1
    b = i0 + 1
    while b < n and b - i0 <= max_half and steady(b):
        b += 1
    if b - a < QUIET or (i0 > 0 and min(i0 - a, b - i0) < 10):
        return {k: float(sm[k][i0]) for k in ("x", "v", "p1", "p2", "p3", "p4")}
    tt = rec.t[a:b] - rec.t[i0]
    out = {k: float(np.polyfit(tt, rec[k][a:b], 1)[1]) for k in ("p1", "p2", "p3", "p4")}
    slope, icpt = np.polyfit(tt, rec["x"][a:b], 1)
    out["x"], out["v"] = float(icpt), float(slope)
    return out


def smooth_signals(rec: Recording) -> dict[str, np.ndarray]:
    """Smoothed x, v, pressures (initial states of windows, supply/tank inputs)."""
    out = {k: _smooth(rec[k]) for k in ("x", "p1", "p2", "p3", "p4")}
    for k in ("ps", "pt"):  # model inputs: low-passed (SUPPLY_FILTER_HZ, zero phase)
        out[k] = _lowpass(rec[k], SUPPLY_FILTER_HZ, rec.dt)
    out["v"] = _smooth(rec["v"]) if rec.has("v") else _smooth(rec["x"], 1, rec.dt)
    return out


def check_window(window_s: float | None) -> None:
    """Refuse a replay window that is not None, 0 (whole recording) or a positive length."""
    if window_s is None:
        return
    try:
        w = float(window_s)
    except (TypeError, ValueError):
        raise ConfigError(f"--window: a length in seconds, got {window_s!r}") from None
    if not math.isfinite(w) or w < 0:
        raise ConfigError(f"--window: the replay window must be a finite length >= 0 s "
                          f"(0: the whole recording), got {window_s!r}")


def windows(n: int, dt: float, window_s: float | None, u: np.ndarray | None = None
            ) -> list[tuple[int, int]]:
    """Sample ranges of consecutive replay windows (the whole recording if None).

    With the commands ``u`` (n, 2), each boundary moves (by up to a quarter window) to a
    quiet sample: small and steady commands, where the spools are at rest and the first
    replayed sample (held at zero by the kernel's delay line) differs least.
    """
    check_window(window_s)
    if window_s is None or window_s <= 0:
        return [(0, n)]
    m = max(10, int(round(window_s / dt)))
    edges = list(range(m, n, m))
    if edges and n - edges[-1] < m // 2:  # merge a short tail
        edges.pop()
    if u is not None and edges:
        du = np.abs(np.diff(u, axis=0, prepend=u[:1])).sum(axis=1)
        act = np.convolve(du, np.ones(2 * QUIET + 1), mode="same")  # activity around k
        score = np.abs(u).sum(axis=1) + 10.0 * act
        q = m // 4
        moved = []
        for e in edges:
            a, b = max(e - q, (moved[-1] + QUIET) if moved else QUIET), min(e + q, n - 10)
            moved.append(a + int(np.argmin(score[a:b])) if b > a else e)
        edges = moved
    bounds = [0] + edges + [n]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _commands(w: Prepared, neg_flow_ratio: float) -> np.ndarray:
    u = w.u.copy()
    if neg_flow_ratio != 1.0:
        neg = u[:, 0] < 0
        u[neg, 0] = np.clip(u[neg, 0] * neg_flow_ratio, -1.0, 1.0)
    return u


def prepare_replay(bench: Bench, w: Prepared, neg_flow_ratio: float = 1.0):
    """The simulator's open-loop problem of one window (:func:`sim.simulate.prepare`),
    started from the measured state."""
    u = _commands(w, neg_flow_ratio)
    x0 = w.s0_meas["x"]
    n = len(w.rec.t)
    z = np.zeros(n)
    traj = tr.Trajectory("replay", w.rec.t, np.full(n, x0), z, z, z)
    prep = prepare(bench, traj, controller="open_loop", noise=False, seed=None,
                   inputs=w.inputs, valve_profile=u)
    _start_from_measured(prep, w, neg_flow_ratio)
    return prep


def reprepare(prep0, bench: Bench, w: Prepared, neg_flow_ratio: float = 1.0):
    """:func:`prepare_replay` for new plant parameters, reusing what does not depend on
    them (trajectory, sensors, inputs): only the plant vector, the bench's constant
    schedule columns (leak areas, air), the sub-step count and the sensor lag factor
    that depends on it change. Checked against :func:`prepare_replay` by the tests and
    once per fit (:class:`hydraulic_ftc.identify.fit.Problem`)."""
    from dataclasses import replace

    from hydraulic_ftc.config.derived import (
        constant_schedule_row,
        required_substeps,
        sensor_params,
    )
    from hydraulic_ftc.sensors import sensor_vector

    sched = prep0.sched.copy()
    row = constant_schedule_row(bench)
    for i in (ix.S_ALI, ix.S_ALE1, ix.S_ALE2, ix.S_EPS):
        sched[:, i] = row[i]
    n_sub = max(bench.simulation.plant_substeps, required_substeps(bench, sched))
    key = prep0.bench.sensors.model_dump_json()  # the sensors are never fitted
    sens = _SENSORS.get(key)
    if sens is None:
        sens = _SENSORS[key] = sensor_params(prep0.bench)
    prep = replace(prep0, bench=bench, p=plant_params(bench), sched=sched, n_sub=n_sub,
                   sp=sensor_vector(sens, prep0.dt / n_sub),
                   u_profile=np.ascontiguousarray(_commands(w, neg_flow_ratio)),
                   s0=prep0.s0.copy(), lag0=prep0.lag0.copy())
    _start_from_measured(prep, w, neg_flow_ratio)
    return prep


_SENSORS: dict[str, object] = {}


def replay_window(bench: Bench, w: Prepared, neg_flow_ratio: float = 1.0, prep0=None):
    """Simulate one window open loop; returns the :class:`~hydraulic_ftc.sim.result.Result`.

    ``neg_flow_ratio`` scales the test-valve command where it is negative: the flow gain of
    the negative spool direction relative to the bench's (5.16)-(5.20) gain, which is
    linear in the spool opening. ``prep0``: a :func:`prepare_replay` of the same window
    to reuse (:func:`reprepare`).
    """
    prep = (prepare_replay(bench, w, neg_flow_ratio) if prep0 is None
            else reprepare(prep0, bench, w, neg_flow_ratio))
    return run_prepared(prep)


def _start_from_measured(prep, w: Prepared, neg_flow_ratio: float) -> None:
    x0 = w.s0_meas["x"]
    p = prep.p
    s0 = prep.s0
    s0[ix.X_POS] = x0
    s0[ix.X_VEL] = w.s0_meas["v"]
    lo = 1.0 - p[ix.P_ATM]
    ps0 = prep.sched[0, ix.S_PS]
    for name, i in (("p1", ix.P1), ("p2", ix.P2), ("p3", ix.P3), ("p4", ix.P4)):
        s0[i] = min(max(w.s0_meas[name], lo), ps0)
    up = w.u_prev.copy()
    if neg_flow_ratio != 1.0 and up[0] < 0:
        up[0] = max(up[0] * neg_flow_ratio, -1.0)
    s0[ix.XV_T], s0[ix.XV_L] = up
    s0[ix.XVD_T] = s0[ix.XVD_L] = 0.0
    lag_init(prep.lag0, s0, prep.sched[0])
    if hasattr(prep, "u0"):  # a simulator whose delay line can start filled: the command
        prep.u0 = up.copy()  # applied before the window, not zero, for its first sample


def replay(bench: Bench, rec: Recording, window_s: float | None = None,
           neg_flow_ratio: float = 1.0) -> dict[str, np.ndarray]:
    """Replay the whole recording (in windows) and return the model's signals.

    Keys: ``t`` and for each of :data:`COMPARED` the model's measured signal, plus the
    model's chamber states and valve flows (``q1``..``q4`` into the chambers) for plots.
    """
    dt = 1.0 / bench.sensors.sample_rate_hz
    rec = resample(rec, dt)
    sm = smooth_signals(rec)
    n = len(rec.t)
    out = {k: np.empty(n) for k in list(COMPARED) + ["xv_t", "xv_l", "q1", "q2", "q3", "q4"]}
    p = plant_params(bench)
    u = np.column_stack([rec["u_t"], rec["u_l"]])
    for a, b in windows(n, dt, window_s, u):
        w = prepare_window(rec, a, b, sm)
        res = replay_window(bench, w, neg_flow_ratio)
        for k, col in COMPARED.items():
            out[k][a:b] = res[col]
        out["xv_t"][a:b] = res["xv_t"]
        out["xv_l"][a:b] = res["xv_l"]
        q = valve_flow_series(res, p)
        for j in range(4):
            out[f"q{j + 1}"][a:b] = q[:, j]
    out["t"] = rec.t
    return out


def valve_flow_series(res, p: np.ndarray) -> np.ndarray:
    """Valve port flows Q1..Q4 [m3/s] of a result, from (5.16)-(5.20) on its states."""
    return _valve_flows(res["xv_t"], res["xv_l"], res["p1"], res["p2"], res["p3"],
                        res["p4"], res["ps"], res["pt"], p)


@njit(cache=True, error_model="numpy")
def _valve_flows(xt, xl, p1, p2, p3, p4, ps, pt, p):
    n = xt.shape[0]
    q = np.empty((n, 4))
    for k in range(n):
        q[k, 0], q[k, 1] = rig.valve_flows(xt[k], p1[k], p2[k], ps[k], pt[k], p[ix.KQ_T],
                                           p[ix.DP_TR])
        q[k, 2], q[k, 3] = rig.valve_flows(xl[k], p3[k], p4[k], ps[k], pt[k], p[ix.KQ_L],
                                           p[ix.DP_TR])
    return q


# --- measured pressures into the mechanical equation -------------------------------------

@njit(cache=True, error_model="numpy")
def _mech_kernel(x0, v0, pr, fext, p, dt, n_sub):
    """Newton (5.1)-(5.3) driven by pressures ``pr`` (n, 4), held over each sample."""
    n = pr.shape[0]
    xs = np.empty(n)
    vs = np.empty(n)
    s = np.zeros(ix.N_STATE)
    sched = np.zeros(ix.N_SCHED)
    x, v = x0, v0
    h = dt / n_sub
    m = p[ix.MASS]
    for k in range(n):
        xs[k] = x
        vs[k] = v
        s[ix.P1], s[ix.P2], s[ix.P3], s[ix.P4] = pr[k, 0], pr[k, 1], pr[k, 2], pr[k, 3]
        f_p = rig.test_force(s, p) - rig.load_force(s, p) - fext[k]
        for _ in range(n_sub):
            # Strang splitting as rig.rk4_step: stiff Coulomb part implicit, rest by RK2
            v = rig.friction_substep(v, 0.5 * h, sched, p)
            a1 = (f_p + rig.end_stop_force(x, v, p)
                  - rig.friction_force(v, p[ix.B_VISC], p[ix.F_COUL], p[ix.K_SPLIT])) / m
            xm = x + 0.5 * h * v
            vm = v + 0.5 * h * a1
            a2 = (f_p + rig.end_stop_force(xm, vm, p)
                  - rig.friction_force(vm, p[ix.B_VISC], p[ix.F_COUL], p[ix.K_SPLIT])) / m
            x = x + h * vm
            v = v + h * a2
            v = rig.friction_substep(v, 0.5 * h, sched, p)
    return xs, vs


def mechanical_replay(bench: Bench, rec: Recording, window_s: float | None = None,
                      n_sub: int | None = None) -> dict[str, np.ndarray]:
    """Position and velocity from Newton's law alone, driven by the measured pressures.

    Thesis 11.1 (fig. 11.3): "the measured pressures are used directly in the mechanical
    equation, omitting the orifice equation and continuity equation". Each window starts
    from the measured (smoothed) position and velocity.
    """
    rec.require(("x", "p1", "p2", "p3", "p4"), "the mechanical-equation replay")
    p = plant_params(bench)
    dt = 1.0 / bench.sensors.sample_rate_hz
    rec = resample(rec, dt)
    if n_sub is None:  # the explicit part: viscous + wide Coulomb slope, end stop
        rate = (p[ix.B_VISC] + p[ix.F_COUL] / p[ix.K_SPLIT]) / p[ix.MASS]
        rate = max(rate, math.sqrt(p[ix.K_STOP] / p[ix.MASS]))
        n_sub = max(1, math.ceil(dt * rate / 1.0))
    sm = smooth_signals(rec)
    pr = np.ascontiguousarray(np.column_stack([rec[c] for c in ("p1", "p2", "p3", "p4")]))
    fext = rec["f_ext"] if rec.has("f_ext") else np.zeros(len(rec.t))
    n = len(rec.t)
    xs, vs = np.empty(n), np.empty(n)
    for a, b in windows(n, dt, window_s):
        xa, va = _mech_kernel(float(sm["x"][a]), float(sm["v"][a]),
                              np.ascontiguousarray(pr[a:b]), np.ascontiguousarray(fext[a:b]),
                              p, dt, int(n_sub))
        xs[a:b], vs[a:b] = xa, va
    return {"t": rec.t, "x": xs, "v": vs}
