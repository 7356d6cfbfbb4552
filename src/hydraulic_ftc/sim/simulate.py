"""Python API of the simulator: ``simulate(...) -> Result``."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.config.derived import (
    constant_schedule_row,
    plant_params,
    required_substeps,
    sensor_params,
)
from hydraulic_ftc.config.scenario import Scenario, load_scenario
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control.baseline import BaselineGains, baseline_params
from hydraulic_ftc.control.dispatch import CONTROLLER_IDS, CTRL_BASELINE, CTRL_IARC
from hydraulic_ftc.control.setup import IarcOptions, describe, iarc_arrays
from hydraulic_ftc.dsp import initial_state_for_constant
from hydraulic_ftc.errors import ConfigError, SimulationError, TrajectoryError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.sensors import lag_init, make_noise, sensor_vector
from hydraulic_ftc.sim import record as rc
from hydraulic_ftc.sim.kernel import STATUS_ABORT, STATUS_NONFINITE, STATUS_OK, run_kernel

if TYPE_CHECKING:
    from hydraulic_ftc.sim.result import Result


@dataclass
class Prepared:
    """Everything the kernel (or the reference path) needs, as arrays."""

    bench: Bench
    traj: tr.Trajectory
    p: np.ndarray
    sched: np.ndarray
    ref: np.ndarray
    noise: np.ndarray
    sp: np.ndarray
    vb: np.ndarray
    va: np.ndarray
    zv: np.ndarray
    ctrl_id: int
    cp: np.ndarray
    cs: np.ndarray
    u_profile: np.ndarray
    csched: np.ndarray
    n_diag: int
    n_sub: int
    dt: float
    delay: int
    s0: np.ndarray
    lag0: np.ndarray
    u_abort: float = np.inf
    meta: dict[str, Any] = field(default_factory=dict)


def initial_state(p: np.ndarray, sched_row: np.ndarray, x0: float) -> np.ndarray:
    """Rod at rest at x0, both cylinders force-free at mid-supply pressure on the rod side."""
    s = np.zeros(ix.N_STATE)
    s[ix.X_POS] = x0
    mid = 0.5 * (sched_row[ix.S_PS] + sched_row[ix.S_PT])
    s[ix.P2] = mid
    s[ix.P1] = mid * p[ix.A2] / p[ix.A1]
    s[ix.P4] = mid
    s[ix.P3] = mid * p[ix.A4] / p[ix.A3]
    return s


def _column(name: str, value, t: np.ndarray) -> np.ndarray:
    """A schedule column from a scalar, an array on the grid, or a (t, values) pair."""
    n = len(t)
    if isinstance(value, tuple) and len(value) == 2:
        tv = np.asarray(value[0], dtype=float)
        vv = np.asarray(value[1], dtype=float)
        if tv.ndim != 1 or tv.shape != vv.shape or len(tv) < 1:
            raise ConfigError(f"input {name!r}: (t, values) must be 1-D arrays of equal length")
        if not (np.all(np.isfinite(tv)) and np.all(np.isfinite(vv))):
            raise ConfigError(f"input {name!r}: contains NaN or infinity")
        if np.any(np.diff(tv) <= 0):
            raise ConfigError(f"input {name!r}: time must be strictly increasing")
        col = np.interp(t, tv, vv)
    else:
        col = np.asarray(value, dtype=float)
        if col.ndim == 0:
            col = np.full(n, float(col))
        if col.shape != (n,):
            raise ConfigError(f"input {name!r}: expected {n} samples, got shape {col.shape}")
    if not np.all(np.isfinite(col)):
        raise ConfigError(f"input {name!r}: contains NaN or infinity")
    return col


_INPUT_LIMITS = {
    "mass_add": (-20.0, 2e4),
    "viscous_add": (-1.8e4, 1e5),
    "coulomb_add": (-200.0, 1e4),
    "ps": (0.0, 400e5),
    "pt": (0.0, 50e5),
    "f_ext": (-1e6, 1e6),
    "a_leak_int": (0.0, 1e-4),
    "a_leak_ext1": (0.0, 1e-4),
    "a_leak_ext2": (0.0, 1e-4),
    "air_ratio": (0.0, 0.05),
}


def build_schedule(bench: Bench, t: np.ndarray, inputs: dict | None) -> np.ndarray:
    """(n, N_SCHED) time-varying plant inputs; ``inputs`` overrides columns by name (SI)."""
    sched = np.tile(constant_schedule_row(bench), (len(t), 1))
    for name, value in (inputs or {}).items():
        if name not in ix.SCHED_NAMES:
            raise ConfigError(
                f"unknown input {name!r}; valid inputs: {', '.join(ix.SCHED_NAMES)}"
            )
        col = _column(name, value, t)
        lo, hi = _INPUT_LIMITS[name]
        if col.min() < lo or col.max() > hi:
            raise ConfigError(f"input {name!r}: values must lie in [{lo:g}, {hi:g}] (SI)")
        sched[:, ix.SCHED_NAMES.index(name)] = col
    if np.any(sched[:, ix.S_PT] >= sched[:, ix.S_PS]):
        raise ConfigError("input 'pt': tank pressure must stay below supply pressure 'ps'")
    return sched


def read_valve_csv(path: str | Path, t: np.ndarray) -> np.ndarray:
    """Valve commands from a CSV with columns t [s], u_t [-], and optionally u_l [-].

    Held (zero-order) between rows, as a recorded command; commands must lie in [-1, 1].
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: valve profile file not found")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2:
        raise ConfigError(f"{path}: needs a header and at least one row")
    header = [h.strip() for h in rows[0]]
    for need in ("t", "u_t"):
        if need not in header:
            raise ConfigError(f"{path}: missing column {need!r} (header: {header})")
    cols = {h: [] for h in header}
    for r_i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigError(f"{path}: row {r_i} has {len(row)} fields, expected {len(header)}")
        for h, v in zip(header, row, strict=True):
            try:
                val = float(v)
            except ValueError:
                raise ConfigError(f"{path}: column {h!r}, row {r_i}: not a number: {v!r}") from None
            if not math.isfinite(val):
                raise ConfigError(f"{path}: column {h!r}, row {r_i}: NaN or infinity")
            cols[h].append(val)
    tt = np.array(cols["t"])
    if np.any(np.diff(tt) <= 0):
        bad = int(np.argmax(np.diff(tt) <= 0)) + 3
        raise ConfigError(f"{path}: column 't' must be strictly increasing (row {bad})")
    out = np.zeros((len(t), 2))
    idx = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
    for j, name in enumerate(("u_t", "u_l")):
        if name in cols:
            vals = np.array(cols[name])
            if np.any(np.abs(vals) > 1.0):
                raise ConfigError(f"{path}: column {name!r}: commands must lie in [-1, 1]")
            out[:, j] = vals[idx]
    return out


def prepare(
    bench: Bench | str | Path | None = None,
    trajectory: str | tr.Trajectory | None = None,
    duration: float | None = None,
    controller: str = "baseline",
    noise: bool = True,
    seed: int | None = 0,
    inputs: dict | None = None,
    valve_profile: np.ndarray | str | Path | None = None,
    gains: BaselineGains | None = None,
    x0: float | None = None,
    substeps: int | None = None,
    scenario: Scenario | str | None = None,
    iarc: IarcOptions | None = None,
    u_abort: float = np.inf,
    controller_bench: Bench | str | Path | None = None,
) -> Prepared:
    """Validate inputs and build the arrays of one run (see :func:`simulate`)."""
    if not isinstance(bench, Bench):
        bench = load_bench(bench)
    if scenario is None and trajectory is None:
        trajectory = "optimisation"
    if scenario is not None and not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if scenario is not None:
        if trajectory is None:
            trajectory = scenario.trajectory  # the scenario's unless one was asked for
        if duration is None and not isinstance(trajectory, tr.Trajectory):
            duration = scenario.duration_s
        seed = scenario.seed if seed == 0 else seed
    if controller not in CONTROLLER_IDS:
        raise ConfigError(
            f"unknown controller {controller!r}; valid: {', '.join(CONTROLLER_IDS)}"
        )
    sens = sensor_params(bench)
    dt = sens.dt
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be a positive number of seconds, got {duration}")
    if isinstance(trajectory, tr.Trajectory):
        traj = trajectory
        if duration is not None:
            raise ConfigError("duration: give it to the trajectory builder, not with a Trajectory")
        if abs(traj.dt - dt) > 1e-12:
            raise TrajectoryError(
                f"trajectory dt {traj.dt} s differs from the sample period {dt} s"
            )
    else:
        kw = {} if x0 is None else {"x0": x0}
        traj = tr.make(trajectory, duration=duration, dt=dt, **kw)
    tr.validate(traj)
    p = plant_params(bench)
    lo, hi = p[ix.X_MIN], p[ix.X_MAX]
    tr.check_within_stroke(traj, lo, hi)
    n = len(traj.t)
    t = traj.t
    ref = np.ascontiguousarray(np.column_stack([traj.x, traj.v, traj.a, traj.j]))
    inputs = dict(inputs or {})
    csched = np.zeros((n, ic.N_CSCHED))
    if scenario is not None:
        inputs = _scenario_inputs(scenario, t, inputs, csched)
    sched = build_schedule(bench, t, inputs)
    u_profile = np.zeros((n, 2))
    if controller == "open_loop":
        if valve_profile is None:
            raise ConfigError("controller 'open_loop' needs a valve_profile (array or CSV)")
        if isinstance(valve_profile, (str, Path)):
            u_profile = read_valve_csv(valve_profile, t)
        else:
            u_profile = np.asarray(valve_profile, dtype=float)
            if u_profile.shape != (n, 2) or not np.all(np.isfinite(u_profile)):
                raise ConfigError(f"valve_profile must be a finite ({n}, 2) array")
    elif valve_profile is not None:
        raise ConfigError("valve_profile is only used with controller 'open_loop'")
    ctrl_id = CONTROLLER_IDS[controller]
    cs = np.zeros(1)
    ctrl_meta: dict[str, Any] = {}
    # the controller's model of the bench (principle 10): the plant's unless given
    cbench = bench if controller_bench is None else (
        controller_bench if isinstance(controller_bench, Bench) else load_bench(controller_bench))
    pc = p if controller_bench is None else plant_params(cbench)
    if ctrl_id == CTRL_BASELINE:
        cp = baseline_params(pc, gains or BaselineGains())
    elif ctrl_id == CTRL_IARC:
        iarc = iarc or IarcOptions()
        if iarc.initial is None:
            if scenario is None:
                raise ConfigError("controller 'iarc' needs a scenario or initial estimates")
            iarc = IarcOptions(**{**iarc.__dict__, "initial": scenario.initial_estimates})
        cp, cs = iarc_arrays(cbench, pc, dt, iarc)
        ctrl_meta = describe(iarc, cp)
    else:
        cp = np.zeros(1)
    n_sub = bench.simulation.plant_substeps if substeps is None else int(substeps)
    if n_sub < 1:
        raise ConfigError("substeps must be >= 1")
    n_sub = max(n_sub, required_substeps(bench, sched))
    s0 = initial_state(p, sched[0], traj.x[0])
    lag0 = np.zeros(6)
    lag_init(lag0, s0, sched[0])
    zv = initial_state_for_constant(sens.velocity_filter_b, sens.velocity_filter_a, traj.x[0])
    meta = {
        "bench": bench.name,
        "trajectory": traj.name,
        "duration_s": float(traj.duration),
        "controller": controller,
        "noise": bool(noise),
        "seed": seed,
        "sample_period_s": dt,
        "plant_substeps": n_sub,
        "control_delay_samples": sens.delay_samples,
        "inputs_overridden": sorted((inputs or {}).keys()),
        "scenario": scenario.name if scenario is not None else None,
        "load_mode": scenario.load_mode if scenario is not None else None,
    }
    if ctrl_meta:
        meta["iarc"] = ctrl_meta
    if controller_bench is not None:
        meta["controller_bench"] = cbench.name
    if gains is not None or ctrl_id == CTRL_BASELINE:
        g = gains or BaselineGains()
        meta["gains"] = {"kp_1_s": g.kp, "kf_m3_s_N": g.kf, "f_ref_N": g.f_ref}
    return Prepared(
        bench=bench,
        traj=traj,
        p=p,
        sched=np.ascontiguousarray(sched),
        ref=ref,
        noise=make_noise(sens.sigma, n, seed, noise),
        sp=sensor_vector(sens, dt / n_sub),
        vb=sens.velocity_filter_b,
        va=sens.velocity_filter_a,
        zv=np.ascontiguousarray(zv, dtype=float),
        ctrl_id=ctrl_id,
        cp=cp,
        cs=cs,
        u_profile=np.ascontiguousarray(u_profile),
        csched=np.ascontiguousarray(csched),
        n_diag=ic.N_DIAG if ctrl_id == CTRL_IARC else 0,
        n_sub=n_sub,
        dt=dt,
        delay=sens.delay_samples,
        s0=s0,
        lag0=lag0,
        u_abort=float(u_abort),
        meta=meta,
    )


def _scenario_inputs(sc: Scenario, t: np.ndarray, inputs: dict, csched: np.ndarray) -> dict:
    """Plant inputs (SI) and controller schedule from the scenario's signals."""
    sig = sc.sampled(t)
    out = {
        "f_ext": sig["disturbance_force_n"],
        "air_ratio": sig["air_ratio"],
        "a_leak_int": sig["internal_leak_mm2"] * 1e-6,
        "a_leak_ext1": sig["external_leak_1_mm2"] * 1e-6,
        "a_leak_ext2": sig["external_leak_2_mm2"] * 1e-6,
    }
    if "supply_pressure_bar" in sig:
        out["ps"] = sig["supply_pressure_bar"] * 1e5
    emu = (sig["emulated_mass_kg"], sig["emulated_viscous_ns_m"], sig["emulated_coulomb_n"])
    if sc.load_mode == "ideal":
        out["mass_add"], out["viscous_add"], out["coulomb_add"] = emu
    else:
        csched[:, ic.CS_M_EMU], csched[:, ic.CS_B_EMU], csched[:, ic.CS_FC_EMU] = emu
    out.update(inputs)  # explicit inputs win
    return out


def run_prepared(prep: Prepared, record_every: int = 1, allow_abort: bool = False) -> Result:
    """Run the compiled kernel on a prepared problem (inputs are not modified)."""
    from hydraulic_ftc.sim.result import Result

    n = prep.ref.shape[0]
    if record_every < 1:
        raise ConfigError("record_every must be >= 1")
    n_rec = (n + record_every - 1) // record_every
    rec = np.zeros((n_rec, rc.N_COLS))
    rec_diag = np.zeros((n_rec, max(prep.n_diag, 1)))
    s = prep.s0.copy()
    lag = prep.lag0.copy()
    zv = prep.zv.copy()
    cs = prep.cs.copy()
    done, status = run_kernel(
        s, lag, prep.p, prep.sched, prep.ref, prep.noise, prep.sp, prep.vb, prep.va, zv,
        prep.ctrl_id, prep.cp, cs, prep.u_profile, prep.csched, prep.n_sub, prep.dt, prep.delay,
        np.zeros(2), record_every, rec, rec_diag, prep.u_abort,
    )
    meta = dict(prep.meta, record_every=record_every, samples_done=int(done),
                status={STATUS_OK: "ok", STATUS_ABORT: "aborted"}.get(status, "non-finite"))
    if status == STATUS_NONFINITE or (status == STATUS_ABORT and not allow_abort):
        what = ("the state became non-finite" if status == STATUS_NONFINITE
                else f"|test valve command| exceeded {prep.u_abort}")
        raise SimulationError(
            f"{what} at t = {done * prep.dt:.4f} s "
            f"(controller {prep.meta['controller']}); check gains and inputs"
        )
    rows = (done + record_every - 1) // record_every
    diag = rec_diag[:rows, :prep.n_diag] if prep.n_diag else None
    return Result(data=rec[:rows], meta=meta, bench=prep.bench, diag=diag)


def simulate(
    bench: Bench | str | Path | None = None,
    trajectory: str | tr.Trajectory | None = None,
    duration: float | None = None,
    controller: str = "baseline",
    noise: bool = True,
    seed: int | None = 0,
    inputs: dict | None = None,
    valve_profile: np.ndarray | str | Path | None = None,
    gains: BaselineGains | None = None,
    x0: float | None = None,
    substeps: int | None = None,
    record_every: int = 1,
    scenario: Scenario | str | None = None,
    iarc: IarcOptions | None = None,
    controller_bench: Bench | str | Path | None = None,
) -> Result:
    """Simulate the bench in closed (or open) loop and return a :class:`Result`.

    Parameters
    ----------
    bench : Bench, path or None
        Bench model; ``None`` loads the AAU bench shipped with the package.
    trajectory : str or Trajectory, optional
        One of :data:`hydraulic_ftc.trajectories.TRAJECTORY_NAMES` or a Trajectory built
        with the same sample period (e.g. ``trajectories.from_csv``); default: the
        scenario's trajectory, else "optimisation".
    duration : float, optional
        Length [s] for a named trajectory (its default otherwise).
    controller : {"baseline", "open_loop", "iarc"}
        ``open_loop`` needs ``valve_profile``.
    noise : bool
        Sensor noise on (seeded by ``seed``).
    inputs : dict, optional
        Time-varying plant inputs by name (SI): ``ps``, ``pt``, ``f_ext``, ``a_leak_int``,
        ``a_leak_ext1``, ``a_leak_ext2``, ``air_ratio``; each a scalar, an array with one
        value per sample, or a ``(t, values)`` pair interpolated linearly.
    valve_profile : array (n, 2) or CSV path
        Open-loop valve commands (test, load) in [-1, 1].
    gains : BaselineGains, optional
    x0 : float, optional
        Start position [m] of a named trajectory.
    substeps : int, optional
        Plant RK4 sub-steps per sample (default from the bench file).
    record_every : int
        Keep every n-th sample.
    scenario : Scenario or name, optional
        A fault scenario (``configs/scenarios``): trajectory, duration, seed, initial
        estimates and the fault / emulation time profiles.
    iarc : IarcOptions, optional
        Settings of the IARC controller (``controller="iarc"``).
    controller_bench : Bench or path, optional
        The bench the controller is built from (its model: flow gains, areas, volumes);
        default the plant's ``bench``.
    """
    prep = prepare(
        bench, trajectory, duration, controller, noise, seed, inputs, valve_profile, gains, x0,
        substeps, scenario, iarc, controller_bench=controller_bench,
    )
    return run_prepared(prep, record_every)
