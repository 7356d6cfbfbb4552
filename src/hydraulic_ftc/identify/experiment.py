"""Excitation experiments for identification (thesis app. C), written as CSV files.

* ``friction``: constant-velocity runs at several speeds in both directions (C.1.1:
  "velocities of +-[50:180] mm/s"), each a smooth (C2) acceleration to the run speed, a
  constant-speed stretch across the travel, a smooth stop and a dwell. A position
  reference (CSV ``t, x, v, a, j``) run in closed loop.
* ``leakage``: position holds at several positions joined by slow moves (C.2.1): while the
  rod stands still the valve must supply exactly the leakage, so the hold commands carry
  the leakage flows. A position reference, closed loop.
* ``step``: open-loop valve steps of several amplitudes in both directions (CSV
  ``t, u_t, u_l``), the load valve opened in proportion so the load cylinder follows
  without building force (ratio from the steady state of the bench,
  :func:`hydraulic_ftc.analysis.linear.operating_point`). The steps excite the spool, the
  flow gains and the pressure build-up (volumes, bulk modulus). The plan is checked by
  simulating it on the given bench: it must stay inside the stroke.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import Bench
from hydraulic_ftc.config.derived import bench_travel
from hydraulic_ftc.errors import ConfigError

EXPERIMENTS = ("friction", "leakage", "step")


def _smooth_profile(segments, dt: float, x0: float) -> tr.Trajectory:
    """Velocity profile from (duration, v_from, v_to) segments, quintic smoothstep."""
    total = sum(float(dur) for dur, _, _ in segments)
    if not math.isfinite(total):
        raise ConfigError("experiment: a segment length is not finite")
    from hydraulic_ftc.limits import check_memory

    check_memory(total / dt + len(segments) + 1, dt)  # --hold 1e9: refused, not allocated
    vs, as_, js = [], [], []
    for dur, va, vb in segments:
        n = max(1, int(round(dur / dt)))
        tau = np.arange(n) / n
        dv = vb - va
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
        vs.append(va + dv * s)
        as_.append(dv * ds / (n * dt))
        js.append(dv * dds / (n * dt) ** 2)
    v = np.concatenate(vs + [[segments[-1][2]]])
    a = np.concatenate(as_ + [[0.0]])
    j = np.concatenate(js + [[0.0]])
    x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    t = np.arange(len(x)) * dt
    return tr.Trajectory("experiment", t, x, v, a, j)


def friction_experiment(bench: Bench, speeds_mm_s=(50, 80, 110, 140, 180),
                        travel_fraction: float = 0.75, ramp_s: float = 0.2,
                        dwell_s: float = 0.5) -> tr.Trajectory:
    """Constant-velocity runs (C.1.1), each speed once in each direction."""
    dt = 1.0 / bench.sensors.sample_rate_hz
    lo, hi = bench_travel(bench)
    half = travel_fraction * 0.5 * (hi - lo)
    speeds = [float(s) * 1e-3 for s in speeds_mm_s]
    if not speeds or any(not (math.isfinite(s) and s > 0) for s in speeds):
        raise ConfigError("speeds_mm_s: give positive speeds")
    segs = [(dwell_s, 0.0, 0.0)]
    # start at -half: first a slow move there from 0
    segs += _move(-half, 0.05, ramp_s) + [(dwell_s, 0.0, 0.0)]
    for v in speeds:
        for sgn in (1.0, -1.0):
            segs += _move(sgn * 2 * half, v, ramp_s) + [(dwell_s, 0.0, 0.0)]
    segs += _move(half, 0.05, ramp_s) + [(dwell_s, 0.0, 0.0)]  # back to mid-stroke
    traj = _smooth_profile(segs, dt, 0.0)
    tr.check_within_stroke(traj, lo, hi)
    return traj


def _move(distance: float, speed: float, ramp_s: float):
    """Segments of a move over ``distance`` at ``speed`` with C2 ramps of ``ramp_s``."""
    sgn = np.sign(distance)
    d = abs(distance)
    ramp = min(ramp_s, d / speed)  # each ramp covers speed * ramp / 2
    cruise = (d - speed * ramp) / speed
    v = sgn * speed
    return [(ramp, 0.0, v), (max(cruise, 0.0), v, v), (ramp, v, 0.0)]


def leakage_experiment(bench: Bench, positions_mm=(-100, -50, 0, 50, 100),
                       hold_s: float = 2.0, speed_mm_s: float = 50.0,
                       ramp_s: float = 0.2) -> tr.Trajectory:
    """Position holds joined by slow moves (C.2.1)."""
    dt = 1.0 / bench.sensors.sample_rate_hz
    lo, hi = bench_travel(bench)
    pos = [float(p) * 1e-3 for p in positions_mm]
    if not pos:
        raise ConfigError("positions_mm: give at least one position")
    if not all(math.isfinite(p) for p in pos):
        raise ConfigError(f"positions_mm: every position must be finite, got {positions_mm}")
    if not (math.isfinite(hold_s) and hold_s > 0):
        raise ConfigError(f"--hold / hold_s: the hold time must be a positive number of "
                          f"seconds, got {hold_s}")
    segs = []
    x = 0.0
    for p in pos:
        if abs(p - x) > 1e-9:
            segs += _move(p - x, speed_mm_s * 1e-3, ramp_s)
            x = p
        segs.append((hold_s, 0.0, 0.0))
    if abs(x) > 1e-9:
        segs += _move(-x, speed_mm_s * 1e-3, ramp_s) + [(0.5, 0.0, 0.0)]
    traj = _smooth_profile(segs, dt, 0.0)
    tr.check_within_stroke(traj, lo, hi)
    return traj


def step_experiment(bench: Bench, amplitudes=(0.05, 0.1, 0.2, 0.3), on_s: float = 0.25,
                    off_s: float = 0.4, max_travel_mm: float = 40.0,
                    check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop valve steps: returns (t, u) with u (n, 2) = (u_t, u_l)."""
    from hydraulic_ftc.analysis.linear import operating_point

    dt = 1.0 / bench.sensors.sample_rate_hz
    amps = [float(a) for a in amplitudes]
    if not amps or any(not 0 < a <= 1 for a in amps):
        raise ConfigError("amplitudes: each in (0, 1]")
    ratio = {}
    speed = {}
    for sgn in (1.0, -1.0):
        op = operating_point(bench, x0=0.0, v0=sgn * 0.03, model="coupled")
        ratio[sgn] = op.u[1] / op.u[0]
        speed[sgn] = 0.03 / abs(op.u[0])  # rod speed per unit test opening [m/s]
    rows = [(0.5, 0.0, 0.0)]
    for a in amps:
        for sgn in (1.0, -1.0):
            dur = min(on_s, 1e-3 * max_travel_mm / (speed[sgn] * a))
            rows.append((dur, sgn * a, sgn * a * ratio[sgn]))
            rows.append((off_s, 0.0, 0.0))
    n = [max(1, int(round(d / dt))) for d, _, _ in rows]
    u = np.zeros((sum(n) + 1, 2))
    k = 0
    for (_, ut, ul), m in zip(rows, n, strict=True):
        u[k:k + m] = (ut, ul)
        k += m
    u = np.clip(u, -1.0, 1.0)
    t = np.arange(len(u)) * dt
    if check:
        _check_step_plan(bench, t, u)
    return t, u


def _check_step_plan(bench: Bench, t, u) -> None:
    import hydraulic_ftc as hf

    n = len(t)
    z = np.zeros(n)
    traj = tr.Trajectory("step", t, z, z, z, z)
    res = hf.simulate(bench, trajectory=traj, controller="open_loop", valve_profile=u,
                      noise=False)
    lo, hi = bench_travel(bench)
    x = res["x"]
    if x.min() < 0.8 * lo or x.max() > 0.8 * hi:
        raise ConfigError(
            f"step experiment leaves the safe travel on this bench (x from "
            f"{1e3 * x.min():.0f} to {1e3 * x.max():.0f} mm); reduce amplitudes or on_s")


def write_reference_csv(traj: tr.Trajectory, path: str | Path) -> Path:
    path = Path(path)
    tr.to_csv(traj, path)
    return path


def write_valve_csv(t: np.ndarray, u: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "u_t", "u_l"])
        for k in range(len(t)):
            w.writerow([f"{t[k]:.6f}", f"{u[k, 0]:.6g}", f"{u[k, 1]:.6g}"])
    return path
