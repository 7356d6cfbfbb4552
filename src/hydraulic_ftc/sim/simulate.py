"""Python API of the simulator: ``simulate(...) -> Result``."""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hydraulic_ftc import limits
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import Bench, fault_catalogue, load_bench
from hydraulic_ftc.config.derived import (
    constant_schedule_row,
    plant_params,
    required_substeps,
    sensor_params,
)
from hydraulic_ftc.config.scenario import Scenario, load_scenario
from hydraulic_ftc.control import api
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control.baseline import BaselineGains
from hydraulic_ftc.control.dispatch import CONTROLLER_IDS, CTRL_BASELINE, CTRL_IARC
from hydraulic_ftc.control.settings import IarcOptions
from hydraulic_ftc.control.supervisor import SupervisorSettings, make_state, status
from hydraulic_ftc.design import controller_settings, velocity_feedforward_gain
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
    u0: np.ndarray = field(default_factory=lambda: np.zeros(2))  # delay line start (commands)
    meta: dict[str, Any] = field(default_factory=dict)
    sup: np.ndarray | None = None  # supervisor parameters (control.supervisor.PARAMS)
    cw: np.ndarray | None = None  # controller scratch
    params: api.Params | None = None  # the built controller (layouts, diagnostics names)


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
    if np.any(sched[:, ix.S_PT] > sched[:, ix.S_PS]):
        # ps == pt is a lost pump (supply at tank pressure), a fault the model handles
        raise ConfigError("input 'pt': tank pressure must not exceed supply pressure 'ps'")
    return sched


# a CSV row takes effect at the first sample at or after its time stamp; stamps up to this
# fraction of a sample period late (logger rounding) count as on that sample
CSV_TIME_TOL = 1e-6

VALVE_APPLIED = ("u_t", "u_l")  # the valve inputs, as the recorded u_t, u_l columns
VALVE_COMMANDS = ("u_t_cmd", "u_l_cmd")  # controller outputs, before the control delay


def read_valve_csv(path: str | Path, t: np.ndarray) -> tuple[np.ndarray, bool]:
    """Valve signals from a CSV: columns ``t`` [s] and either ``u_t`` [, ``u_l``] or
    ``u_t_cmd`` [, ``u_l_cmd``] [-], as the recorded columns of the same names.

    Returns ``(profile, applied)``: one row per sample of ``t``, held (zero-order) from each
    CSV row's time stamp on, and ``applied = True`` for ``u_t``/``u_l`` (what reached the
    valve: no control delay is added) or ``False`` for ``*_cmd`` (controller outputs: they
    pass through the bench's control delay). A missing load column is 0.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: valve profile file not found")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}); CSV files must be "
                          "UTF-8") from None
    except (OSError, csv.Error) as e:
        raise ConfigError(f"{path}: cannot read the valve CSV: {e}") from None
    if len(rows) < 2:
        raise ConfigError(f"{path}: needs a header and at least one row")
    header = [h.strip() for h in rows[0]]
    if "t" not in header:
        raise ConfigError(f"{path}: missing column 't' (header: {header})")
    has_app = [c for c in VALVE_APPLIED if c in header]
    has_cmd = [c for c in VALVE_COMMANDS if c in header]
    if has_app and has_cmd:
        raise ConfigError(
            f"{path}: give either applied valve inputs (u_t, u_l) or controller commands "
            f"(u_t_cmd, u_l_cmd), not both (header: {header})"
        )
    applied = bool(has_app)
    names = VALVE_APPLIED if applied else VALVE_COMMANDS
    if names[0] not in header:
        raise ConfigError(f"{path}: missing column 'u_t' (or 'u_t_cmd') (header: {header})")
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
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    idx = np.clip(np.searchsorted(tt, t + CSV_TIME_TOL * dt, side="right") - 1, 0, len(tt) - 1)
    for j, name in enumerate(names):
        if name in cols:
            vals = np.array(cols[name])
            if np.any(np.abs(vals) > 1.0):
                raise ConfigError(f"{path}: column {name!r}: commands must lie in [-1, 1]")
            out[:, j] = vals[idx]
    return out, applied


def advance_for_delay(u: np.ndarray, delay: int) -> tuple[np.ndarray, np.ndarray]:
    """(profile, u0) that make the kernel's delay line apply ``u[k]`` at sample k.

    The delay line applies the profile ``delay`` samples late, so the profile is advanced
    by ``delay`` (its last value held) and the line starts filled with ``u[0]``; the valve
    then sees ``u[0]`` during the first ``delay`` samples and ``u[k]`` from then on.
    """
    if delay == 0:
        return u, np.zeros(2)
    adv = np.concatenate([u[delay:], np.repeat(u[-1:], delay, axis=0)])[: len(u)]
    return adv, u[0].copy()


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
    supervisor: SupervisorSettings | None = None,
    controller_bench: Bench | str | Path | None = None,
) -> Prepared:
    """Validate inputs and build the arrays of one run (see :func:`simulate`)."""
    if not isinstance(bench, Bench):
        bench = load_bench(bench)
    if scenario is None and trajectory is None:
        trajectory = "optimisation"
    if scenario is not None and not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    bench, cbench, mismatch = _plant_and_controller_benches(bench, controller_bench, scenario)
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
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                             or not 0 <= int(seed) < 2**63):
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    sens = sensor_params(bench)
    dt = sens.dt
    if duration is not None and not (isinstance(duration, (int, float)) and
                                     math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be a positive number of seconds, got {duration}")
    planned = _planned_duration(trajectory, duration)
    if planned is not None:  # before any per-sample array exists
        limits.check_memory(planned / dt + 1, dt, n_diag=ic.N_DIAG)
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
    warnings: list[str] = []
    if scenario is not None:
        inputs = scenario_inputs(scenario, t, inputs, csched)
        warnings += events_after_end(scenario, float(t[-1]))
    sched = build_schedule(bench, t, inputs)
    _check_total_mechanics(bench, sched, csched)
    u_profile = np.zeros((n, 2))
    u0 = np.zeros(2)
    if controller == "open_loop":
        if valve_profile is None:
            raise ConfigError("controller 'open_loop' needs a valve_profile (array or CSV)")
        if isinstance(valve_profile, (str, Path)):
            u_profile, applied = read_valve_csv(valve_profile, t)
            if applied:  # recorded valve inputs: they reach the valve at their time stamps
                u_profile, u0 = advance_for_delay(u_profile, sens.delay_samples)
        else:
            u_profile = np.asarray(valve_profile, dtype=float)
            if u_profile.shape != (n, 2) or not np.all(np.isfinite(u_profile)):
                raise ConfigError(f"valve_profile must be a finite ({n}, 2) array")
    elif valve_profile is not None:
        raise ConfigError("valve_profile is only used with controller 'open_loop'")
    ctrl_id = CONTROLLER_IDS[controller]
    ctrl_meta: dict[str, Any] = {}
    if ctrl_id == CTRL_IARC:
        iarc = iarc or IarcOptions()
        _check_iarc_rates(iarc, dt)
        if iarc.initial is None:
            if scenario is None:
                raise ConfigError("controller 'iarc' needs a scenario or initial estimates")
            iarc = IarcOptions(**{**iarc.__dict__, "initial": scenario.initial_estimates})
    if supervisor is None:  # the simulator's behaviour: clip, abort above u_abort or on NaN
        supervisor = SupervisorSettings.simulation(float(u_abort), sens.delay_samples)
        if ctrl_id == CTRL_IARC or not sens.velocity_sensor:
            # the IARC's state observer checks the velocity itself (issue 13); without a
            # velocity sensor the channel carries nothing
            from dataclasses import replace as _replace

            supervisor = _replace(supervisor, unchecked_channels=("v_meas",))
    elif supervisor.delay_samples != sens.delay_samples:
        raise ConfigError(f"supervisor delay_samples {supervisor.delay_samples} differs from "
                          f"the bench's control delay {sens.delay_samples}")
    params = api.build(controller_settings(cbench, controller, iarc=iarc, baseline=gains,
                                           supervisor=supervisor))
    cp, cs = params.cp, params.cs0
    if ctrl_id == CTRL_IARC:
        ctrl_meta = params.meta
    n_sub = bench.simulation.plant_substeps if substeps is None else int(substeps)
    if n_sub < 1:
        raise ConfigError("substeps must be >= 1")
    n_sub = required_substeps(bench, sched, at_least=n_sub)
    limits.check_memory(n, dt, n_diag=ic.N_DIAG if ctrl_id == CTRL_IARC else 0)
    limits.check_work(n, n_sub, dt)
    s0 = initial_state(p, sched[0], traj.x[0])
    lag0 = np.zeros(6)
    lag_init(lag0, s0, sched[0])
    zv = initial_state_for_constant(sens.velocity_filter_b, sens.velocity_filter_a, traj.x[0])
    meta = {
        "bench": bench.name,  # the plant's
        "controller_bench": cbench.name,
        "controller_bench_is_plant": cbench == bench,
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
    if mismatch is not None:
        meta["mismatch"] = mismatch.model_dump()
    if warnings:
        meta["warnings"] = warnings
    if ctrl_meta:
        meta["iarc"] = ctrl_meta
    if gains is not None or ctrl_id == CTRL_BASELINE:
        g = gains or BaselineGains()
        meta["gains"] = {"kp_1_s": g.kp, "kf_m3_s_N": g.kf, "f_ref_N": g.f_ref}
    noise_arr = make_noise(sens.sigma, n, seed, noise)
    sp_vec = sensor_vector(sens, dt / n_sub)
    sf = scenario.sensor_faults if scenario is not None else None
    if sf is not None:
        _velocity_sensor_fault(sf, t, noise_arr, sp_vec, meta)
    return Prepared(
        bench=bench,
        traj=traj,
        p=p,
        sched=np.ascontiguousarray(sched),
        ref=ref,
        noise=noise_arr,
        sp=sp_vec,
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
        u0=u0,
        meta=meta,
        sup=params.sp,
        cw=params.scratch_layout.zeros(),
        params=params,
    )


def _velocity_sensor_fault(sf, t: np.ndarray, noise: np.ndarray, sp: np.ndarray,
                           meta: dict) -> None:
    """Mark the samples from ``sf.velocity_fails_at_s`` on as failed (NaN noise: the sensor
    model then reads ``SP_VEL_FAILED``: 0 or NaN)."""
    from hydraulic_ftc.sensors import SP_VEL_FAILED

    k = int(np.searchsorted(t, sf.velocity_fails_at_s - 1e-9))
    noise[k:, ix.Y_VEL] = np.nan
    sp[SP_VEL_FAILED] = 0.0 if sf.velocity_failed_reads == "zero" else np.nan
    meta["velocity_sensor_fails_at_s"] = float(t[k]) if k < len(t) else None
    meta["velocity_failed_reads"] = sf.velocity_failed_reads


def _plant_and_controller_benches(bench: Bench, controller_bench, scenario):
    """(plant bench, controller bench, applied mismatch or None).

    ``controller_bench`` None: the controller is built from the plant's bench. A scenario's
    ``mismatch`` section makes the plant = the controller's bench with the factors applied
    (plant = factor x controller); it cannot be combined with a different
    ``controller_bench`` (two plants).
    """
    from hydraulic_ftc.config.scenario import apply_mismatch

    if controller_bench is None:
        cbench = bench
    elif isinstance(controller_bench, Bench):
        cbench = controller_bench
    else:
        cbench = load_bench(controller_bench)
    mm = scenario.mismatch if scenario is not None else None
    if mm is not None and not mm.is_identity():
        if cbench != bench:
            raise ConfigError(
                f"scenario {scenario.name!r} has a mismatch section (the plant relative to the "
                "controller's bench) and a controller bench different from the plant bench "
                "was given too: use one way to define the plant, not both")
        bench = apply_mismatch(cbench, mm, where=f"scenario {scenario.name!r}: mismatch")
    else:
        mm = None
    if cbench.sensors.sample_rate_hz != bench.sensors.sample_rate_hz:
        raise ConfigError(
            f"controller bench sensors.sample_rate_hz ({cbench.sensors.sample_rate_hz:g}) "
            f"differs from the plant bench's ({bench.sensors.sample_rate_hz:g}); the "
            "controller runs at the plant's sample rate")
    return bench, cbench, mm


def _planned_duration(trajectory, duration) -> float | None:
    """Length [s] a run will have, known before the trajectory is built (None: unknown)."""
    import inspect

    if duration is not None:
        return float(duration)
    if isinstance(trajectory, tr.Trajectory):
        return float(trajectory.duration)
    if isinstance(trajectory, str):
        key = trajectory.strip().lower()
        key = getattr(tr, "_ALIASES", {}).get(key, key)
        builder = getattr(tr, "_BUILDERS", {}).get(key)
        if builder is not None:
            par = inspect.signature(builder).parameters.get("duration")
            if par is not None and isinstance(par.default, (int, float)):
                return float(par.default)
    return None


def _check_iarc_rates(iarc: IarcOptions, dt: float) -> None:
    """Filter corners of the IARC must lie below the Nyquist frequency of the sampling."""
    from hydraulic_ftc.config.estimator import load_estimator

    nyq = 0.5 / dt
    est = iarc.estimator if iarc.estimator is not None else load_estimator()
    fc = getattr(est, "cutoff_hz", None)
    if fc is not None and not fc < nyq:
        raise ConfigError(
            f"estimator cutoff_hz = {fc:g} Hz must be below the Nyquist frequency "
            f"{nyq:g} Hz (half the bench's sensors.sample_rate_hz)")
    st = iarc.settings
    for name in ("input_filter_hz", "pressure_filter_hz"):
        v = getattr(st, name, None)
        if v is not None and v > 0 and not v < nyq:
            raise ConfigError(f"IARC {name} = {v:g} Hz must be below the Nyquist frequency "
                              f"{nyq:g} Hz (half the bench's sensors.sample_rate_hz)")


def _check_total_mechanics(bench: Bench, sched: np.ndarray, csched: np.ndarray) -> None:
    """Bench mass / friction plus the emulated (or added) ones must stay physical."""
    m = bench.mechanics
    for what, own, field_, plant_col, ctrl_col, strict_pos in (
        ("mass", m.moving_mass_kg, "moving_mass_kg", ix.S_M_ADD, ic.CS_M_EMU, True),
        ("viscous friction", m.viscous_friction_ns_m, "viscous_friction_ns_m", ix.S_B_ADD,
         ic.CS_B_EMU, False),
        ("Coulomb friction", m.coulomb_friction_n, "coulomb_friction_n", ix.S_FC_ADD,
         ic.CS_FC_EMU, False),
    ):
        for col, how in ((sched[:, plant_col], "added to the plant"),
                         (csched[:, ctrl_col], "emulated by the load cylinder")):
            total = own + float(np.min(col))
            if (total <= 0) if strict_pos else (total < 0):
                raise ConfigError(
                    f"the total {what} (bench mechanics.{field_} = {own:g} plus the {how} "
                    f"minimum {float(np.min(col)):g}) is {total:g}; it must be "
                    f"{'positive' if strict_pos else 'non-negative'}: raise mechanics.{field_} "
                    "or the scenario's emulated signal")


def events_after_end(sc: Scenario, t_end: float) -> list[str]:
    """Warnings for scenario changes that lie after the end of the run (they never happen)."""
    out = []
    for name in type(sc.signals).model_fields:
        prof = getattr(sc.signals, name)
        if prof is None:
            continue
        times = [float(x) for x in (getattr(prof, "times", None) or [])]
        for attr in ("t0", "t1"):
            v = getattr(prof, attr, None)
            if v is not None:
                times.append(float(v))
        late = [x for x in times if x > t_end]
        if late:
            out.append(f"scenario {sc.name!r}: signals.{name}: change(s) at t = "
                       f"{', '.join(f'{x:g}' for x in late)} s lie after the end of the run "
                       f"({t_end:g} s) and do not happen")
    return out


def scenario_inputs(sc: Scenario, t: np.ndarray, inputs: dict, csched: np.ndarray) -> dict:
    """Plant inputs (SI) and controller schedule from the scenario's signals.

    Each signal goes where the fault catalogue (:mod:`hydraulic_ftc.config.fault_catalogue`)
    says: ``value * si_factor`` into its plant schedule column, or, for a fault the load
    cylinder emulates (``load_mode = "force_controller"``), into the controller schedule's
    emulation column (written into ``csched``). Explicit ``inputs`` win.
    """
    sig = sc.sampled(t)
    out = {}
    for f in fault_catalogue.CATALOGUE:
        if f.signal not in sig:  # supply pressure absent: the bench file's
            continue
        value = sig[f.signal] * f.si_factor  # x 1.0 is exact: bit for bit the signal
        if f.emulated_column is not None and sc.load_mode != "ideal":
            csched[:, ic.CSCHED_NAMES.index(f.emulated_column)] = value
        else:
            out[f.column] = value
    out.update(inputs)  # explicit inputs win
    return out


# sub-steps per chunk of the compiled loop: ~0.1 s of one core, so that a signal (Ctrl-C,
# SIGTERM) is handled within a fraction of a second (interrupts.handle_signals)
CHUNK_SUBSTEPS = 20_000


def chunk_samples(n_sub: int, record_every: int) -> int:
    """Samples per call of the compiled kernel (a multiple of ``record_every``).

    ``CHUNK_SUBSTEPS = None`` makes it one call for the whole run. Chunks reproduce the
    unchunked run bit for bit: plant, sensor-lag, filter, controller and supervisor states
    (the delay line included) live in their arrays, which the next chunk continues.
    """
    if CHUNK_SUBSTEPS is None:
        return sys.maxsize
    per = max(1, CHUNK_SUBSTEPS // max(n_sub, 1))
    return max(record_every, (per // record_every) * record_every)


def iarc_arrays(bench: Bench, p: np.ndarray, dt: float, opt: IarcOptions):
    """(cp, cs0) of the IARC for ``opt`` on ``bench`` (tuning rebuilds these per run)."""
    return api.iarc_arrays(bench, p, dt, opt, velocity_feedforward_gain(bench))


def run_prepared(prep: Prepared, record_every: int = 1, allow_abort: bool = False,
                 on_chunk=None) -> Result:
    """Run the compiled kernel on a prepared problem (inputs are not modified).

    The kernel runs in chunks (:func:`chunk_samples`); between chunks Python handles
    signals, so Ctrl-C / SIGTERM stop a long run promptly. ``on_chunk(done, total)`` is
    called after every chunk (progress; an exception raised there stops the run).
    """
    from hydraulic_ftc.sim.result import Result

    n = prep.ref.shape[0]
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) \
            or record_every < 1:
        raise ConfigError("record_every must be an integer >= 1")
    record_every = int(record_every)
    n_rec = (n + record_every - 1) // record_every
    n_dcol = max(prep.n_diag, 1)
    rec = np.zeros((n_rec, rc.N_COLS))
    rec_diag = np.zeros((n_rec, n_dcol))
    s = prep.s0.copy()
    lag = prep.lag0.copy()
    zv = prep.zv.copy()
    cs = prep.cs.copy()
    cw = prep.cw.copy()
    ss = make_state(prep.sup, prep.u0)
    size = chunk_samples(prep.n_sub, record_every)
    done, st = 0, STATUS_OK
    for k0 in range(0, n, size):
        k1 = min(k0 + size, n)
        sl = slice(k0, k1)
        r0 = k0 // record_every  # size is a multiple of record_every: rows line up
        d, st = run_kernel(
            s, lag, prep.p, prep.sched[sl], prep.ref[sl], prep.noise[sl], prep.sp, prep.vb,
            prep.va, zv, prep.ctrl_id, prep.cp, prep.sup, cs, cw, ss, prep.u_profile[sl],
            prep.csched[sl], prep.n_sub, prep.dt, record_every, rec[r0:], rec_diag[r0:],
        )
        done = k0 + int(d)
        if st != STATUS_OK:
            break
        if on_chunk is not None:
            on_chunk(done, n)
    if size < n:
        # the kernel writes t = (local k) dt; the time of sample k is k dt, as unchunked
        rows_done = (done + record_every - 1) // record_every
        rec[:rows_done, rc.C_T] = (np.arange(rows_done) * record_every) * prep.dt
        if st == STATUS_ABORT and (done - 1) % record_every == 0:
            rec[(done - 1) // record_every, rc.C_T] = 0.0  # that row was never recorded
    meta = dict(prep.meta, record_every=record_every, samples_done=int(done),
                status={STATUS_OK: "ok", STATUS_ABORT: "aborted"}.get(st, "non-finite"))
    if st == STATUS_ABORT:
        meta["supervisor"] = status(ss)
    if st == STATUS_NONFINITE or (st == STATUS_ABORT and not allow_abort):
        sup = status(ss)
        what = ("the state became non-finite" if st == STATUS_NONFINITE
                else f"|test valve command| exceeded {prep.u_abort}"
                if sup["reason_name"] == "command_limit"
                else f"the supervisor latched ({sup['reason_name']})")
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
        Open-loop valve signals (test, load) in [-1, 1]. An array is the command sequence
        (like the recorded ``u_t_cmd``, ``u_l_cmd``): it passes through the control delay.
        A CSV (:func:`read_valve_csv`) with columns ``u_t``, ``u_l`` holds the valve
        inputs themselves (like the recorded ``u_t``, ``u_l``): a step at t0 reaches the
        valve at t0; with ``u_t_cmd``, ``u_l_cmd`` it reaches it at t0 + the control delay.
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
    controller_bench : Bench, path or None
        The bench the controller is built from (its model: the baseline's parameter vector,
        the IARC's areas, volumes, flow gain and load feed-forward); ``None``: the plant's
        ``bench``. ``bench`` is always the plant. ``meta["controller_bench"]`` names it.
        A scenario's ``mismatch`` section instead derives the plant from this bench.
    """
    prep = prepare(
        bench, trajectory, duration, controller, noise, seed, inputs, valve_profile, gains, x0,
        substeps, scenario, iarc, controller_bench=controller_bench,
    )
    return run_prepared(prep, record_every)
