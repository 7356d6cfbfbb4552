"""The controller API every driver uses: build, init, step (plain functions over arrays).

::

    from hydraulic_ftc.control import api
    from hydraulic_ftc.design import controller_settings

    settings = controller_settings(bench, "iarc", iarc=opts)   # offline: feed-forward gain
    params = api.build(settings)         # frozen: flat numba arrays + layouts (milliseconds)
    state = api.init(params)             # mutable: controller, scratch, supervisor arrays
    api.warmup(params)                   # before the loop: compiled code loaded and touched
    for k in ...:
        u, diag = api.step(params, state, y, r, params.dt)   # u: applied commands [-]
        if state.latched: ...            # supervisor latch (reason, first sample)
    api.reset(state)                     # the operator's explicit reset of the latch

The compiled core is :func:`hydraulic_ftc.control.dispatch.control_step` (controller +
supervisor), compiled eagerly with a fixed signature: float64 C-contiguous arrays only. The
Python functions here check their inputs and raise :class:`ControllerInputError` (a
``TypeError`` and an ``HftcError``) instead of letting numba compile a new specialisation.
Layouts, reason codes and the warm-up are described in docs/controller_api.md.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.config.derived import plant_params, sensor_params
from hydraulic_ftc.config.units import MM, MS
from hydraulic_ftc.control import baseline as bl
from hydraulic_ftc.control import force
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control import state_observer as obs
from hydraulic_ftc.control import supervisor as sv
from hydraulic_ftc.control.baseline import BaselineGains, baseline_params
from hydraulic_ftc.control.dispatch import CONTROLLER_IDS, control_step, controller_pause_estimation
from hydraulic_ftc.control.iarc import law_params
from hydraulic_ftc.control.layout import Layout
from hydraulic_ftc.control.settings import IarcOptions
from hydraulic_ftc.control.supervisor import SupervisorSettings
from hydraulic_ftc.dsp import c2d_tf, pad_ba
from hydraulic_ftc.errors import ConfigError, ControllerInputError
from hydraulic_ftc.physics import indices as ix

KINDS = tuple(CONTROLLER_IDS)
N_MEAS = ix.N_MEAS
N_REF = ix.N_REF
N_SCHED = ic.N_CSCHED  # controller schedule: emulated mass, viscous, Coulomb (B.2)
_EMPTY = Layout("empty", [])


@dataclass(frozen=True)
class ControllerSettings:
    """Typed settings of one controller (the controller's model, not the plant).

    Attributes
    ----------
    kind : {"open_loop", "baseline", "iarc"}
    bench : Bench or None
        The controller's model of the bench (nominal); None: the shipped AAU bench.
        Sample period, areas, valve gains come from it.
    iarc : IarcOptions, optional
        IARC settings (``kind="iarc"``); initial estimates required.
    baseline : BaselineGains, optional
        Baseline gains (``kind="baseline"``; default gains if None).
    supervisor : SupervisorSettings
        Checks, latch, saturation, delay line (:mod:`hydraulic_ftc.control.supervisor`).
    load_feedforward_gain : float, optional
        Load-valve velocity feed-forward [1/(m/s)] of the IARC's force controller (app. B),
        from an operating point of the bench: computed offline by
        :func:`hydraulic_ftc.design.controller_settings` (cached), or given here.
    """

    kind: str = "baseline"
    bench: Bench | None = None
    iarc: IarcOptions | None = None
    baseline: BaselineGains | None = None
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    load_feedforward_gain: float | None = None

    def __post_init__(self):
        if self.kind not in CONTROLLER_IDS:
            raise ConfigError(f"unknown controller {self.kind!r}; valid: {', '.join(KINDS)}")
        if not isinstance(self.supervisor, SupervisorSettings):
            raise ConfigError("supervisor must be a SupervisorSettings")


@dataclass(frozen=True, eq=False)
class Params:
    """A built controller: frozen settings as flat float64 arrays with their layouts.

    The arrays are shared, never written by the step (do not modify them either).
    """

    kind: str
    ctrl_id: int
    dt: float  # sample period [s]
    cp: np.ndarray  # controller parameters (``param_layout``)
    sp: np.ndarray  # supervisor parameters (supervisor.PARAMS)
    cs0: np.ndarray  # initial controller state (``state_layout``), e.g. theta_hat(0)
    param_layout: Layout
    state_layout: Layout
    scratch_layout: Layout
    supervisor_layout: Layout
    diag_names: tuple[tuple[str, str], ...]  # (name, unit) of each diagnostic
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_diag(self) -> int:
        return len(self.diag_names)

    @property
    def delay(self) -> int:
        return int(self.sp[sv.SP_DELAY])


@dataclass(eq=False)
class State:
    """Everything a controller changes while it runs (one flat array per part).

    ``cs`` persistent controller state (``params.state_layout``), ``cw`` per-sample scratch
    (``params.scratch_layout``, not state: never needs saving), ``ss`` supervisor state
    (latch, counters, delay line), ``u_cmd`` the commands computed at the last sample,
    ``u_app`` those applied (after the delay line), ``diag`` the last diagnostics.
    """

    cs: np.ndarray
    cw: np.ndarray
    ss: np.ndarray
    u_cmd: np.ndarray
    u_app: np.ndarray
    diag: np.ndarray
    state_layout: Layout
    supervisor_layout: Layout
    _sched0: np.ndarray = field(default_factory=lambda: np.zeros(N_SCHED), repr=False)
    _prof0: np.ndarray = field(default_factory=lambda: np.zeros(2), repr=False)

    @property
    def reason(self) -> int:
        """Latched supervisor reason (0: not latched; names: supervisor.REASON_NAMES)."""
        return int(self.ss[sv.SS_REASON])

    @property
    def latched(self) -> bool:
        return self.reason != sv.OK

    def supervisor_status(self) -> dict:
        return sv.status(self.ss)

    def named(self) -> dict[str, np.ndarray]:
        """Controller and supervisor state by name (copies): a checkpoint or a display."""
        out = {f"controller.{k}": v for k, v in self.state_layout.as_dict(self.cs).items()}
        out.update({f"supervisor.{k}": v
                    for k, v in self.supervisor_layout.as_dict(self.ss).items()})
        return out

    def view(self, name: str) -> np.ndarray:
        """A live view of controller state field ``name`` (dotted for nested fields)."""
        return self.state_layout.view(self.cs, name)


# ---------------------------------------------------------------------------------------------
# build
# ---------------------------------------------------------------------------------------------


def build(settings: ControllerSettings) -> Params:
    """Flat parameter arrays of the controller and its supervisor (no design, no solver).

    Raises
    ------
    ConfigError
        Naming the offending setting.
    """
    if not isinstance(settings, ControllerSettings):
        raise ConfigError("build: expected ControllerSettings")
    bench = settings.bench if settings.bench is not None else load_bench()
    p = plant_params(bench)
    dt = sensor_params(bench).dt
    kind = settings.kind
    meta: dict[str, Any] = {}
    diag_names: tuple = ()
    if kind == "iarc":
        opt = settings.iarc or IarcOptions()
        if settings.load_feedforward_gain is None:
            raise ConfigError("load_feedforward_gain: the IARC's force controller needs it; "
                              "use hydraulic_ftc.design.controller_settings(bench, 'iarc', ...)")
        k_ff = float(settings.load_feedforward_gain)
        if not math.isfinite(k_ff):
            raise ConfigError("load_feedforward_gain must be finite")
        cp, cs0 = iarc_arrays(bench, p, dt, opt, k_ff)
        layouts = (ic.PARAMS, ic.STATE, ic.SCRATCH)
        diag_names = ic.DIAG_NAMES
        meta = describe(opt, cp)
    elif kind == "baseline":
        g = settings.baseline or BaselineGains()
        cp = baseline_params(p, g)
        cs0 = bl.STATE.zeros()  # the PID's integral (issue 10)
        layouts = (bl.PARAMS, bl.STATE, bl.SCRATCH)
        meta = {"kp_1_s": g.kp, "kf_m3_s_N": g.kf, "f_ref_N": g.f_ref, "ki_1_s2": g.ki,
                "i_max_m_s": g.i_max, "kd": g.kd}
    else:
        cp = np.zeros(0)
        cs0 = np.zeros(0)
        layouts = (_EMPTY, _EMPTY, _EMPTY)
    sp = settings.supervisor.params()
    return Params(kind=kind, ctrl_id=CONTROLLER_IDS[kind], dt=dt, cp=cp, sp=sp, cs0=cs0,
                  param_layout=layouts[0], state_layout=layouts[1], scratch_layout=layouts[2],
                  supervisor_layout=sv.state_layout(settings.supervisor.delay_samples),
                  diag_names=tuple(diag_names), meta=meta)


def iarc_arrays(bench: Bench, p: np.ndarray, dt: float, opt: IarcOptions, k_ff: float):
    """(cp, cs0) of :func:`hydraulic_ftc.control.iarc_controller.iarc_step`."""
    opt = pipeline_options(opt)
    s = opt.settings
    cp = ic.PARAMS.zeros()
    lp = law_params(s, p)
    cp[ic.P_LAW:ic.P_LAW + len(lp)] = lp
    for name, fc, ob, oa in (("input_filter_hz", s.input_filter_hz, ic.P_IN_B, ic.P_IN_A),
                             ("pressure_filter_hz", s.pressure_filter_hz, ic.P_PR_B, ic.P_PR_A)):
        cp[ob:ob + 2], cp[oa:oa + 2] = _first_order(name, fc, dt)
    cp[ic.P_FILT_REF] = 1.0 if s.filter_reference else 0.0
    b, a = force.discretise(opt.force_controller, dt, method=opt.force_c2d)
    if len(b) > ic.N_LOAD:
        raise ConfigError(f"force controller of order {len(b) - 1} > {ic.N_LOAD - 1}")
    b, a = pad_ba(np.concatenate([b, np.zeros(ic.N_LOAD - len(b))]),
                  np.concatenate([a, np.zeros(ic.N_LOAD - len(a))]))
    cp[ic.P_LOAD_B:ic.P_LOAD_B + ic.N_LOAD] = b
    cp[ic.P_LOAD_A:ic.P_LOAD_A + ic.N_LOAD] = a
    cp[ic.P_KFF] = k_ff
    cp[ic.P_KC_REF] = bench.mechanics.coulomb_velocity_mm_s * MM
    cp[ic.P_A3] = p[ix.A3]
    cp[ic.P_A4] = p[ix.A4]
    cp[ic.P_EST_ON] = 1.0 if opt.estimate else 0.0
    lo, hi = s.bounds.si()
    theta0 = opt.initial.si() if opt.initial is not None else None
    from hydraulic_ftc.config.derived import pressure_time_constant

    tau_p = pressure_time_constant(bench.sensors.pressure_rise_time_ms * MS)
    cp[ic.P_EST:ic.P_EST + est.N_EP] = est.params(opt.estimator, lo, hi, dt, tau_p)
    cs = ic.STATE.zeros()
    if theta0 is None:
        raise ConfigError("IARC needs initial estimates (scenario initial_estimates)")
    if np.any(theta0 < lo) or np.any(theta0 > hi):
        bad = [i for i in range(7) if not lo[i] <= theta0[i] <= hi[i]]
        raise ConfigError(f"initial estimates outside the parameter ranges: theta{bad}")
    cs[ic.S_THETA:ic.S_THETA + 7] = theta0
    cs[ic.S_KAPPA] = 1.0  # the bench's flow gain until estimated
    cp[ic.P_OBS:ic.P_OBS + obs.N_OP] = obs.params(opt.observer, bench, theta0, dt,
                                                  (float(lo[0]), float(hi[0])))
    est.set_initial(cp[ic.P_EST:ic.P_EST + est.N_EP], cs[ic.S_EST:ic.S_EST + est.N_ES], theta0)
    return cp, cs


def pipeline_options(opt: IarcOptions) -> IarcOptions:
    """``opt`` with the observer preset's filter overrides applied (the ch. 12.1 rig
    pipeline sets the law's filters to 1 Hz and the estimator's to 15 Hz)."""
    from dataclasses import replace

    from hydraulic_ftc.config.estimator import load_estimator
    from hydraulic_ftc.config.observer import load_observer

    o = load_observer(opt.observer)
    upd = {k: v for k, v in (("input_filter_hz", o.law_input_filter_hz),
                             ("pressure_filter_hz", o.law_pressure_filter_hz)) if v is not None}
    out = replace(opt, observer=o)
    if upd:
        out = replace(out, settings=opt.settings.model_copy(update=upd))
    if o.estimator_cutoff_hz is not None:
        e = opt.estimator if opt.estimator is not None else load_estimator()
        out = replace(out, estimator=e.model_copy(update={"cutoff_hz": o.estimator_cutoff_hz}))
    return out


def _first_order(name: str, fc: float, dt: float):
    """1st-order low-pass at ``fc`` Hz discretised by scipy (ZOH); fc = 0: pass-through."""
    if fc <= 0:
        return np.array([1.0, 0.0]), np.array([1.0, 0.0])
    if fc >= 0.5 / dt:
        raise ConfigError(f"{name} must be below the Nyquist frequency {0.5 / dt} Hz")
    tau = 1.0 / (2 * np.pi * fc)
    return c2d_tf([1.0], [tau, 1.0], dt, method="zoh")


def describe(opt: IarcOptions, cp: np.ndarray) -> dict:
    """The IARC settings and derived gains for a run's metadata."""
    from hydraulic_ftc.control.iarc import IP_H2, IP_H3

    opt = pipeline_options(opt)

    return {
        "gains": json.loads(opt.settings.gains.model_dump_json()),
        "ranges": opt.settings.bounds.name,
        "h2_N": float(cp[ic.P_LAW + IP_H2]),
        "h3_m2_s": float(cp[ic.P_LAW + IP_H3]),
        "input_filter_hz": opt.settings.input_filter_hz,
        "pressure_filter_hz": opt.settings.pressure_filter_hz,
        "filter_reference": opt.settings.filter_reference,
        "estimate": opt.estimate,
        "force_controller": opt.force_controller.as_dict(),
        "force_c2d": opt.force_c2d,
        "load_feedforward_gain": float(cp[ic.P_KFF]),
        "observer": obs.describe(opt.observer),
        "velocity_sensor": bool(cp[ic.P_OBS + obs.O_VS] > 0.5),
    }


# ---------------------------------------------------------------------------------------------
# init / step / reset
# ---------------------------------------------------------------------------------------------


def init(params: Params, y0: np.ndarray | None = None, r0: np.ndarray | None = None,
         u0=(0.0, 0.0)) -> State:
    """A fresh state: controller state from ``params.cs0``, supervisor not latched, the
    delay line holding ``u0``.

    With ``y0`` (first measurement) and ``r0`` (first reference row) the IARC's filters are
    started at them now, exactly as its first step would; otherwise at the first step.
    """
    cs = params.cs0.copy()
    cw = params.scratch_layout.zeros()
    ss = sv.make_state(params.sp, u0)
    st = State(cs=cs, cw=cw, ss=ss, u_cmd=np.zeros(2), u_app=np.asarray(u0, float).copy(),
               diag=np.zeros(max(params.n_diag, 1)), state_layout=params.state_layout,
               supervisor_layout=params.supervisor_layout)
    if (y0 is None) != (r0 is None):
        raise ConfigError("init: give both y0 and r0, or neither")
    if y0 is not None and params.kind == "iarc":
        _check_vec("y0", y0, N_MEAS)
        _check_vec("r0", r0, N_REF)
        ic.init_filters(params.cp, cs, cw, y0, r0)
    return st


def _check_vec(name: str, a, n: int) -> None:
    if not isinstance(a, np.ndarray):
        raise ControllerInputError(f"{name}: expected a numpy float64 array of {n} values, "
                                   f"got {type(a).__name__}")
    if a.dtype != np.float64:
        raise ControllerInputError(f"{name}: dtype {a.dtype}, expected float64 (a compiled "
                                   "step has one fixed signature; convert before the loop)")
    if a.ndim != 1 or a.shape[0] != n:
        raise ControllerInputError(f"{name}: shape {a.shape}, expected ({n},)")
    if not a.flags.c_contiguous:
        raise ControllerInputError(f"{name}: not C-contiguous (use np.ascontiguousarray "
                                   "before the loop)")


def step(params: Params, state: State, y: np.ndarray, r: np.ndarray, dt: float | None = None,
         sched: np.ndarray | None = None, u_profile: np.ndarray | None = None):
    """One sample: controller + supervisor. Returns ``(u, diag)``.

    Parameters
    ----------
    y : ndarray (N_MEAS,), float64
        Measurement (``physics.indices.Y_*``, SI).
    r : ndarray (N_REF,), float64
        Reference row x [m], v [m/s], a [m/s2], jerk [m/s3] (``R_*``).
    dt : float, optional
        Sample period [s] (default ``params.dt``).
    sched : ndarray (N_SCHED,), optional
        IARC load emulation at this sample: mass [kg], viscous [Ns/m], Coulomb [N] (B.2).
    u_profile : ndarray (2,), optional
        Open loop: the commands to pass through.

    Returns
    -------
    u : ndarray (2,)
        Commands applied now (test, load) [-], after saturation, latch and delay line.
        The array is ``state.u_app``, reused by the next step (copy it to keep it).
    diag : ndarray
        Diagnostics (``params.diag_names``), ``state.diag``, reused likewise.
    """
    if sched is None:
        sched = state._sched0
    if u_profile is None:
        u_profile = state._prof0
    # lengths here (the compiled code does not bounds-check); dtype, dimensions and memory
    # layout by the fixed signature itself: a mismatch is numba's TypeError, turned into a
    # clear ControllerInputError below (no per-call cost when the arrays are right)
    try:
        if (len(y) != N_MEAS or len(r) != N_REF or len(sched) != N_SCHED
                or len(u_profile) != 2):
            raise TypeError
        control_step(params.ctrl_id, params.cp, params.sp, state.cs, state.cw, state.ss, y,
                     r, u_profile, sched, params.dt if dt is None else float(dt), state.u_cmd,
                     state.u_app, state.diag)
    except TypeError:
        _check_vec("y", y, N_MEAS)
        _check_vec("r", r, N_REF)
        _check_vec("sched", sched, N_SCHED)
        _check_vec("u_profile", u_profile, 2)
        raise
    return state.u_app, state.diag


def reset(state: State) -> None:
    """Clear the supervisor's latch (the operator's explicit reset); nothing else changes."""
    sv.reset(state.ss)


def trip(state: State, reason: int, channel: int = -1) -> int:
    """Latch a driver's own reason (``supervisor.LATE``, ``COMM_LOST``, ``ESTOP``, ...)."""
    if reason not in sv.REASON_NAMES:
        raise ConfigError(f"unknown supervisor reason {reason}")
    return int(sv.trip(state.ss, int(reason), int(channel)))


def pause_estimation(params: Params, state: State, seconds: float) -> None:
    """Hold the IARC's estimates for ``seconds`` from the next step on (the filters run on;
    a longer pause already set is kept). For a driver that knows the measurements just now
    do not describe the plant the model describes: a gap in them, or valves closed by a
    watchdog while the law commands them (docs/rig.md "Estimator pause"). No effect on the
    other controllers."""
    s = float(seconds)
    if not (math.isfinite(s) and s >= 0.0):
        raise ConfigError(f"pause_estimation: seconds must be finite and >= 0, got {seconds!r}")
    controller_pause_estimation(params.ctrl_id, state.cs, s)


def warmup(params: Params, n: int = 3) -> None:
    """Load the compiled step and touch its code and data before a real-time loop starts.

    Runs ``n`` steps on a throw-away state with a plausible measurement (mid-stroke, supply
    and tank pressure of the controller's bench); the caller's state is not touched.
    """
    st = init(params)
    y = np.zeros(N_MEAS)
    y[ix.Y_PS] = 140e5
    y[ix.Y_P1] = y[ix.Y_P2] = y[ix.Y_P3] = y[ix.Y_P4] = 70e5
    r = np.zeros(N_REF)
    for _ in range(max(int(n), 1)):
        step(params, st, y, r)


class Controller:
    """Convenience wrapper: ``Controller(settings)`` holds params and state.

    ``u, diag = ctl.step(y, r)``; ``ctl.reset()`` clears a latch; ``ctl.state.named()``
    gives the state by name.
    """

    def __init__(self, settings: ControllerSettings | Params, y0=None, r0=None):
        self.params = settings if isinstance(settings, Params) else build(settings)
        self.state = init(self.params, y0, r0)

    def step(self, y, r, dt=None, sched=None, u_profile=None):
        return step(self.params, self.state, y, r, dt, sched, u_profile)

    def reset(self) -> None:
        reset(self.state)

    def pause_estimation(self, seconds: float) -> None:
        pause_estimation(self.params, self.state, seconds)

    def warmup(self, n: int = 3) -> None:
        warmup(self.params, n)

    @property
    def latched(self) -> bool:
        return self.state.latched
