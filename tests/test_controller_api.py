"""The controller API (build / init / step), its supervisor, state layouts, the per-sample
reference source and the fixed compiled signatures (issue 9, section 1)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control import api
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control import supervisor as sv
from hydraulic_ftc.control.dispatch import control_step
from hydraulic_ftc.control.layout import Field, Layout
from hydraulic_ftc.control.settings import iarc_options
from hydraulic_ftc.design import controller_settings
from hydraulic_ftc.errors import ConfigError, ControllerInputError, HftcError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import rk4_step
from hydraulic_ftc.sensors import SP_ALPHA, lag_update, measure
from hydraulic_ftc.sim import record as rc
from hydraulic_ftc.sim.simulate import prepare, run_prepared

SRC = Path(__file__).resolve().parents[1] / "src" / "hydraulic_ftc"


# ---------------------------------------------------------------------------------------------
# the kernel against a plain Python driver of the same functions
# ---------------------------------------------------------------------------------------------


def python_driver(prep):
    """Per sample: sensors.measure, api.step (controller + supervisor), physics.rk4_step.

    The loop a runtime (or a reader) would write; returns the rows the kernel records
    (state, measurement, applied and computed commands) and the diagnostics.
    """
    params = prep.params
    state = api.init(params)
    s, lag, zv = prep.s0.copy(), prep.lag0.copy(), prep.zv.copy()
    n, n_sub = prep.ref.shape[0], prep.n_sub
    h = prep.dt / n_sub
    y = np.zeros(ix.N_MEAS)
    k1, k2, k3, k4, tmp = (np.empty(ix.N_STATE) for _ in range(5))
    q = np.empty(4)
    rows = np.zeros((n, ix.N_STATE + ix.N_MEAS + 4))
    diag = np.zeros((n, max(params.n_diag, 1)))
    done = n
    for k in range(n):
        measure(s, lag, prep.noise[k], prep.sp, prep.vb, prep.va, zv, y)
        u, d = api.step(params, state, y, prep.ref[k], prep.dt, sched=prep.csched[k],
                        u_profile=prep.u_profile[k])
        if state.latched:
            done = k + 1
            break
        rows[k] = np.concatenate([s, y, u, state.u_cmd])
        diag[k] = d
        for _ in range(n_sub):
            rk4_step(s, u[0], u[1], prep.sched[k], prep.p, h, k1, k2, k3, k4, tmp, q)
            lag_update(lag, s, prep.sched[k], prep.sp[SP_ALPHA])
    return rows, diag, done, state


def _kernel_rows(res):
    d = res.data
    cols = list(range(rc.C_STATE, rc.C_STATE + ix.N_STATE + ix.N_MEAS)) + [
        rc.C_U, rc.C_U + 1, rc.C_UCMD, rc.C_UCMD + 1]
    return d[:, cols]


@pytest.mark.parametrize("case", ["iarc", "iarc_ideal", "baseline", "open_loop"])
def test_kernel_equals_python_driver_bit_for_bit(case):
    """The compiled kernel and a Python loop over measure + step + rk4_step: identical bits
    (np.array_equal), so the kernel runs exactly the controller the runtime will call."""
    if case.startswith("iarc"):
        sc = load_scenario("mass_step")  # emulated mass steps: the controller schedule matters
        if case == "iarc_ideal":
            sc = sc.model_copy(update={"load_mode": "ideal"})
        prep = prepare(trajectory=tr.sine(duration=1.2, ramp_time=0.3), controller="iarc",
                       scenario=sc,
                       noise=True, seed=5, iarc=iarc_options())
    elif case == "baseline":
        prep = prepare(trajectory=tr.sine(duration=1.0, ramp_time=0.3), noise=True, seed=2)
    else:
        t = np.arange(1001) * 1e-3
        prof = np.column_stack([0.2 * np.sin(2 * np.pi * 3 * t), -0.1 * np.sin(2 * np.pi * 3 * t)])
        prep = prepare(trajectory=tr.constant(duration=1.0), controller="open_loop",
                       valve_profile=prof, noise=True, seed=1)
    res = run_prepared(prep)
    rows, diag, done, _ = python_driver(prep)
    assert done == prep.ref.shape[0]
    assert np.array_equal(_kernel_rows(res), rows)
    if prep.params.n_diag:
        assert np.array_equal(res.diag, diag)
        assert np.ptp(res["theta1_hat"]) > 0  # the estimator really ran
    assert np.ptp(res["x"]) > 1e-3  # the rod really moved


def test_kernel_and_driver_latch_at_the_same_sample():
    """A tight abort limit: the supervisor latches in the kernel and in the Python driver at
    the same sample, with the reason command_limit."""
    prep = prepare(trajectory=tr.sine(duration=2.0, ramp_time=0.3), controller="iarc",
                   scenario="nominal",
                   noise=True, iarc=iarc_options(), u_abort=0.05)
    res = run_prepared(prep, allow_abort=True)
    _, _, done, state = python_driver(prep)
    assert res.meta["status"] == "aborted"
    assert res.meta["samples_done"] == done < prep.ref.shape[0]
    assert res.meta["supervisor"]["reason_name"] == "command_limit"
    assert state.supervisor_status()["first_sample"] == done - 1
    assert state.reason == sv.CMD_LIMIT


# ---------------------------------------------------------------------------------------------
# supervisor
# ---------------------------------------------------------------------------------------------


def _good_y():
    y = np.zeros(ix.N_MEAS)
    y[ix.Y_PS] = 140e5
    y[ix.Y_P1] = y[ix.Y_P2] = y[ix.Y_P3] = y[ix.Y_P4] = 60e5
    return y


class _Sup:
    def __init__(self, **kw):
        self.sp = sv.SupervisorSettings(**kw).params()
        self.ss = sv.make_state(self.sp)
        self.u_app = np.zeros(2)
        self.i = 0

    def __call__(self, y=None, u=(0.1, -0.1)):
        y = _good_y() + 1e-6 * self.i if y is None else y  # changing: never frozen
        self.i += 1
        self.u = np.array(u, dtype=float)
        return sv.supervise(self.sp, self.ss, y, self.u, self.u_app)


def _bad_y(channel, value):
    y = _good_y()
    y[channel] = value
    return y


CAUSES = [
    ("command_nonfinite", {}, dict(u=(np.nan, 0.0)), 0),
    ("command_nonfinite", {}, dict(u=(0.0, np.inf)), 1),
    ("command_limit", dict(command_limit=1.5), dict(u=(1.6, 0.0)), 0),
    ("measurement_nonfinite", {}, dict(y=_bad_y(ix.Y_P2, np.nan)), ix.Y_P2),
    ("sensor_range", dict(sensor_min=(-0.2, -1, -1e5, -1e5, -1e5, -1e5, 0, -1e5),
                          sensor_max=(0.2, 1, 3e7, 3e7, 3e7, 3e7, 3e7, 3e7)),
     dict(y=_bad_y(ix.Y_PS, -2e5)), ix.Y_PS),
    ("stroke_limit", dict(stroke_min_m=-0.19, stroke_max_m=0.19), dict(y=_bad_y(ix.Y_POS, 0.195)),
     ix.Y_POS),
    ("pressure_limit", dict(pressure_max_pa=200e5), dict(y=_bad_y(ix.Y_P3, 210e5)), ix.Y_P3),
]


@pytest.mark.parametrize(("name", "settings", "bad", "channel"), CAUSES)
def test_each_cause_trips_stays_latched_and_needs_reset(name, settings, bad, channel):
    s = _Sup(**settings, safe_command=(0.0, -0.05))
    for _ in range(5):
        assert s() == sv.OK  # good samples pass, commands go through the delay line
    assert s(**bad) == sv.REASON_CODES[name]
    st = sv.status(s.ss)
    assert (st["reason_name"], st["first_sample"], st["channel"]) == (name, 5, channel)
    assert list(s.u) == [0.0, -0.05] and list(s.u_app) == [0.0, -0.05]  # safe at once
    for _ in range(20):  # good samples again: still latched, still safe
        assert s() == sv.REASON_CODES[name]
        assert list(s.u_app) == [0.0, -0.05]
    assert sv.status(s.ss)["first_sample"] == 5
    sv.reset(s.ss)
    assert s() == sv.OK
    assert list(s.u) == [0.1, -0.1]
    # the same check still works after the reset
    assert s(**bad) == sv.REASON_CODES[name]


def test_command_limit_needs_consecutive_samples():
    s = _Sup(command_limit=0.8, command_limit_samples=3)
    assert s(u=(0.9, 0)) == sv.OK and s(u=(0.9, 0)) == sv.OK
    assert s(u=(0.5, 0)) == sv.OK  # the count restarts
    assert s(u=(0.9, 0)) == sv.OK and s(u=(0.9, 0)) == sv.OK
    assert s(u=(-0.9, 0)) == sv.CMD_LIMIT
    assert sv.status(s.ss)["first_sample"] == 5


def test_frozen_sensor():
    s = _Sup(frozen_samples=4, frozen_channels=("x_meas",))
    y = _good_y()
    y2 = y.copy()
    for i in range(6):  # other channels frozen: not watched; x changes
        y2[ix.Y_POS] = 1e-3 * i
        assert s(y=y2.copy()) == sv.OK
    codes = [s(y=y.copy()) for _ in range(6)]  # x stuck from here
    assert codes[:4] == [sv.OK] * 4  # 1st sets the value, then 4 unchanged samples trip
    assert codes[4] == sv.SENSOR_FROZEN
    assert sv.status(s.ss)["channel"] == ix.Y_POS


def test_saturation_delay_line_and_external_trip():
    s = _Sup(delay_samples=2, command_limit=math.inf)
    outs = []
    for u in ((1.7, -3.0), (0.2, 0.1), (0.3, 0.2), (0.4, 0.3)):
        assert s(u=u) == sv.OK
        outs.append((tuple(s.u), tuple(s.u_app)))
    assert outs[0] == ((1.0, -1.0), (0.0, 0.0))  # limited to the valve range, not yet applied
    assert outs[2][1] == (1.0, -1.0)  # applied two samples later
    assert outs[3][1] == (0.2, 0.1)
    assert sv.trip(s.ss, sv.ESTOP, -1) == sv.ESTOP
    assert sv.trip(s.ss, sv.LATE, -1) == sv.ESTOP  # the first cause is kept
    assert s() == sv.ESTOP and list(s.u_app) == [0.0, 0.0]
    sv.reset(s.ss)
    assert s() == sv.OK


def test_simulation_defaults_reproduce_the_kernel_rule():
    """Clip always; latch above u_abort on the test valve only, or on a NaN command."""
    sp = sv.SupervisorSettings.simulation(u_abort=1.5, delay_samples=1).params()
    cases = (((1.49, 7.0), sv.OK), ((1.51, 0.0), sv.CMD_LIMIT), ((np.nan, 0), sv.CMD_NONFINITE))
    for u, want in cases:
        ss = sv.make_state(sp)
        uu = np.array(u)
        assert sv.supervise(sp, ss, _good_y(), uu, np.zeros(2)) == want
        if want == sv.OK:
            assert list(uu) == [1.0, 1.0]


def test_supervisor_settings_are_validated():
    with pytest.raises(ConfigError, match="command_limit"):
        sv.SupervisorSettings(command_limit=0.0)
    with pytest.raises(ConfigError, match="safe_command"):
        sv.SupervisorSettings(safe_command=(2.0, 0.0))
    with pytest.raises(ConfigError, match="frozen_channels"):
        sv.SupervisorSettings(frozen_channels=("x",))
    with pytest.raises(ConfigError, match="sensor_min"):
        sv.SupervisorSettings(sensor_min=(0.0,))
    assert set(sv.REASON_NAMES) == set(sv.REASON_CODES.values())


# ---------------------------------------------------------------------------------------------
# layouts, named state, checkpoints
# ---------------------------------------------------------------------------------------------


def test_layout_offsets_and_views():
    inner = Layout("inner", [Field("a", 2, "m"), Field("n", 2, "count", kind="int64")])
    lay = Layout("outer", [Field("x", 3, "m"), Field("in", 4, "-", sub=inner), Field("z", 1, "s")])
    assert lay.size == 8
    assert (lay.offset("x"), lay.offset("in"), lay.offset("in.a"), lay.offset("in.n"),
            lay.offset("z")) == (0, 3, 3, 5, 7)
    arr = np.arange(8.0)
    assert lay.view(arr, "in.a").tolist() == [3.0, 4.0]
    lay.view(arr, "in.n")[1] = 7
    assert lay.view(arr, "in.n").dtype == np.int64 and lay.view(arr, "in.n")[1] == 7
    assert np.array_equal(lay.from_dict(lay.as_dict(arr)).view(np.uint64), arr.view(np.uint64))
    assert lay.column_names()[:4] == ["x[0]", "x[1]", "x[2]", "in.a[0]"]
    with pytest.raises(KeyError, match="fields: x, in, z"):
        lay.offset("y")
    with pytest.raises(ValueError, match="duplicate"):
        Layout("d", [Field("a", 1, "-"), Field("a", 1, "-")])


def test_iarc_layouts_match_the_step_offsets():
    """The constants the compiled step uses are the declared layout's offsets; state and
    scratch are disjoint arrays; the sizes add up."""
    assert ic.STATE.offset("theta") == ic.S_THETA
    assert ic.STATE.offset("est") == ic.S_EST
    assert ic.STATE.offset("est.rls2.gamma") == ic.S_EST + est.ES2 + est.R_GAMMA2
    assert ic.PARAMS.offset("law.h2") == ic.P_LAW + 6
    assert ic.STATE.size == sum(f.size for f in ic.STATE.fields) == ic.N_CS
    assert ic.SCRATCH.size == ic.N_CW > 0
    names = [n for n, _, _ in ic.STATE.flat_fields()]
    assert len(names) == len(set(names))
    assert "est.rls1.info" in names and ic.STATE._leaf("est.rls1.info").kind == "int64"
    # no scratch left in the persistent state
    assert not any("raw" in n or "phi" in n or "work" in n for n in names)


@pytest.fixture(scope="module")
def iarc_params():
    sc = load_scenario("nominal")
    return api.build(controller_settings(kind="iarc", iarc=iarc_options(
        initial=sc.initial_estimates)))


def _inputs(n=400, seed=0):
    """A plausible measurement and reference sequence (sine, noisy pressures)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    ys, rs = [], []
    for tk in t:
        y = _good_y()
        y[ix.Y_POS] = 0.01 * np.sin(2 * np.pi * tk)
        y[ix.Y_VEL] = 0.02 * np.pi * np.cos(2 * np.pi * tk)
        y[ix.Y_P1] += 1e5 * rng.standard_normal()
        ys.append(y)
        rs.append(np.array([y[ix.Y_POS] + 1e-4, y[ix.Y_VEL], 0.0, 0.0]))
    return ys, rs


def test_checkpoint_by_name_restores_the_run(iarc_params):
    """Save the state by name mid-run, restore it into a fresh state: the rest of the run
    is identical (scratch needs no saving)."""
    ys, rs = _inputs()
    a = api.init(iarc_params)
    for k in range(200):
        api.step(iarc_params, a, ys[k], rs[k])
    named = a.named()
    assert named["controller.theta"].shape == (7,)
    assert named["supervisor.k"][0] == 200
    b = api.init(iarc_params)
    b.cs[:] = iarc_params.state_layout.from_dict(
        {k[len("controller."):]: v for k, v in named.items() if k.startswith("controller.")})
    b.ss[:] = iarc_params.supervisor_layout.from_dict(
        {k[len("supervisor."):]: v for k, v in named.items() if k.startswith("supervisor.")})
    for k in range(200, 400):
        ua, da = (x.copy() for x in api.step(iarc_params, a, ys[k], rs[k]))
        ub, db = api.step(iarc_params, b, ys[k], rs[k])
        assert np.array_equal(ua, ub) and np.array_equal(da, db)
    assert np.array_equal(a.cs, b.cs)


def test_init_with_first_sample_equals_lazy_start(iarc_params):
    ys, rs = _inputs(50)
    a = api.init(iarc_params)
    b = api.init(iarc_params, ys[0], rs[0])
    assert b.view("initialised")[0] == 1.0
    for y, r in zip(ys, rs, strict=True):
        assert np.array_equal(api.step(iarc_params, a, y, r)[0].copy(),
                              api.step(iarc_params, b, y, r)[0])


# ---------------------------------------------------------------------------------------------
# fixed signatures
# ---------------------------------------------------------------------------------------------


def test_float32_and_noncontiguous_inputs_are_refused(iarc_params):
    st = api.init(iarc_params)
    y, r = _good_y(), np.zeros(4)
    with pytest.raises(ControllerInputError, match="float64"):
        api.step(iarc_params, st, y.astype(np.float32), r)
    with pytest.raises(TypeError):  # ControllerInputError is a TypeError too
        api.step(iarc_params, st, y, r.astype(np.float32))
    with pytest.raises(HftcError, match="C-contiguous"):
        api.step(iarc_params, st, np.zeros((ix.N_MEAS, 2))[:, 0], r)
    with pytest.raises(ControllerInputError, match="shape"):
        api.step(iarc_params, st, y[:5].copy(), r)
    with pytest.raises(ControllerInputError, match="list"):
        api.step(iarc_params, st, list(y), r)
    # the compiled function itself has exactly one signature and will not compile another
    n_sig = len(control_step.signatures)
    with pytest.raises(TypeError):
        control_step(iarc_params.ctrl_id, iarc_params.cp, iarc_params.sp, st.cs, st.cw, st.ss,
                     y.astype(np.float32), r, np.zeros(2), np.zeros(3), 1e-3, st.u_cmd,
                     st.u_app, st.diag)
    assert len(control_step.signatures) == n_sig == 1


def test_build_errors_name_the_field():
    with pytest.raises(ConfigError, match="load_feedforward_gain"):
        api.build(api.ControllerSettings(kind="iarc"))
    with pytest.raises(ConfigError, match="unknown controller"):
        api.ControllerSettings(kind="pid")


def test_controller_wrapper_and_warmup():
    ctl = api.Controller(controller_settings(kind="baseline"))
    ctl.warmup()
    u, diag = ctl.step(_good_y(), np.array([0.01, 0.0, 0.0, 0.0]))
    assert u.shape == (2,) and np.all(np.abs(u) <= 1.0)
    assert not ctl.latched


# ---------------------------------------------------------------------------------------------
# per-sample reference source
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["sine", "pulse", "csv"])
def test_reference_source_equals_the_simulators_arrays(kind, tmp_path):
    if kind == "csv":
        path = tmp_path / "ref.csv"
        t = np.linspace(0.0, 2.0, 41)
        path.write_text("t,x\n" + "\n".join(f"{a},{0.02 * np.sin(np.pi * a)}" for a in t))
        src = tr.ReferenceSource.from_csv(path)
        traj = tr.from_csv(path)
    else:
        dur = 9.0 if kind == "pulse" else 3.0
        src = tr.ReferenceSource.from_name(kind, duration=dur)
        traj = tr.make(kind, duration=dur)
    prep = prepare(trajectory=traj, noise=False)
    out = np.empty(4)
    rows = []
    while src.next(out):
        rows.append(out.copy())
    assert np.array_equal(np.array(rows), prep.ref)
    assert src.finished and not src.next(out)
    assert out.tolist() == [prep.ref[-1, 0], 0.0, 0.0, 0.0]  # holds at rest after the end
    assert np.array_equal(src.at(17), prep.ref[17])
    src.reset()
    assert src.k == 0 and np.array_equal(src.first, prep.ref[0])


# ---------------------------------------------------------------------------------------------
# layering
# ---------------------------------------------------------------------------------------------


def _imports(path: Path) -> set[str]:
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module)
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    return mods


@pytest.mark.parametrize(("package", "forbidden"), [
    ("control", ("hydraulic_ftc.analysis", "hydraulic_ftc.design", "hydraulic_ftc.sim",
                 "hydraulic_ftc.tuning")),
    ("sim", ("hydraulic_ftc.analysis", "hydraulic_ftc.tuning")),
    ("design", ("hydraulic_ftc.tuning", "hydraulic_ftc.sim")),
])
def test_layers_do_not_reach_up(package, forbidden):
    for f in sorted((SRC / package).glob("*.py")):
        bad = [m for m in _imports(f) if m.startswith(forbidden)]
        assert not bad, f"{f.name} imports {bad}"


def test_build_needs_no_python_control_or_matplotlib():
    """The cause of the slow build (python-control pulls in matplotlib) is gone."""
    import subprocess
    import sys

    code = ("import sys, hydraulic_ftc.control.api as api;"
            "from hydraulic_ftc.design import controller_settings;"
            "from hydraulic_ftc.control.settings import iarc_options;"
            "from hydraulic_ftc.config.scenario import load_scenario;"
            "p = api.build(controller_settings(kind='iarc', iarc=iarc_options("
            "initial=load_scenario('nominal').initial_estimates)));"
            "print(sorted(m for m in ('control', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**__import__("os").environ,
                                          "PYTHONPATH": str(SRC.parent)})
    assert out.stdout.strip() == "[]"


def test_out_of_range_sensor_gives_the_safe_command_in_the_same_sample():
    """Issue 9's reaction figure at the API: the sample with the bad sensor already returns
    the safe command (no delay line on a bench)."""
    sup = sv.SupervisorSettings(pressure_max_pa=250e5, safe_command=(0.0, 0.0))
    ctl = api.Controller(controller_settings(kind="baseline", supervisor=sup))
    r = np.array([0.05, 0.1, 0.0, 0.0])  # far from y: a large command
    u, _ = ctl.step(_good_y(), r)
    assert abs(u[0]) > 0.1 and not ctl.latched
    u, _ = ctl.step(_bad_y(ix.Y_P1, 300e5), r)
    assert list(u) == [0.0, 0.0] and ctl.state.reason == sv.PRESSURE_LIMIT
    assert ctl.step(_good_y(), r)[0].tolist() == [0.0, 0.0]  # latched
    ctl.reset()
    assert abs(ctl.step(_good_y(), r)[0][0]) > 0.1


def test_reference_path_uses_the_same_supervisor():
    from hydraulic_ftc.sim.reference import run_reference

    prep = prepare(trajectory=tr.sine(duration=0.2, ramp_time=0.1), noise=False,
                   u_abort=1e-3)
    with pytest.raises(HftcError, match="supervisor latched \\(command_limit\\)"):
        run_reference(prep, n_samples=100)
