"""Error latch (thesis E.1.2): every trip cause trips, puts the valves to the safe command in
the same sample, keeps the loop running in the fault state and needs an explicit reset.

The loop runs against the virtual plant stepped in-process (SyncBackend) on a free-running
clock, so these tests have no timing in them; lateness is injected through the clock.
"""

import dataclasses

import numpy as np
import pytest

from hydraulic_ftc.config import load_bench
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import checks as ck
from hydraulic_ftc.rig.controller import ControllerChoice, build
from hydraulic_ftc.rig.loop import FreeClock, RigLoop, SyncBackend
from hydraulic_ftc.rig.recorder import Recorder
from hydraulic_ftc.rig.settings import RigSettings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant

BENCH = load_bench()


@pytest.fixture(scope="module")
def ctrl():
    return build(BENCH, ControllerChoice(scenario="nominal", duration_s=3.0))


def settings(**limits):
    return RigSettings.model_validate({"limits": limits, "timing": {"fifo_priority": None}})


class Tamper(SyncBackend):
    """SyncBackend whose reading can be spoilt from a sample on (channel value, or nothing)."""

    def __init__(self, plant):
        super().__init__(plant)
        self.n = 0
        self.from_n = None
        self.channel = None
        self.value = None
        self.silent = False

    def read(self, raw, aux, minfo, mf, newest=True):
        new = super().read(raw, aux, minfo, mf)
        self.n += 1
        if self.from_n is not None and self.n >= self.from_n:
            if self.silent:
                return 0
            raw[self.channel] = self.value if self.value is not None else self._held
        elif self.channel is not None:
            self._held = raw[self.channel]
        return new


class LateClock(FreeClock):
    """Wakes ``late_ns`` after the deadline from sample ``at`` on (``every``: all later too)."""

    def __init__(self, at, late_ns, every=False):
        super().__init__()
        self.at, self.late, self.every, self.n = at, late_ns, every, 0

    def wait(self, deadline_ns):
        self.n += 1
        t = super().wait(deadline_ns)
        if self.n == self.at or (self.every and self.n >= self.at):
            self.t = t + self.late
        return self.t


def make(ctrl, st=None, clock=None, capacity=20000, start_recorder=True, noise=True):
    plant = VirtualPlant(BENCH, seed=1, noise=noise)
    be = Tamper(plant)
    rec = Recorder(None, capacity=capacity, keep=True)
    if start_recorder:
        rec.start()
    loop = RigLoop(BENCH, st or settings(), be, ctrl, rec, clock=clock or FreeClock())
    return loop, be, rec


def arm_start(loop):
    loop.run(max_samples=loop.k + 5)
    loop.submit("arm")
    loop.submit("start")


def run_to_fault(loop, limit=8000):
    loop.run(until=lambda lp: lp.mode == "fault" or lp.k > limit)
    first = loop.latches[0] if loop.latches else None
    loop.run(max_samples=loop.k + 50)  # the loop keeps running in the fault state
    return first


def check_latched(loop, rec, reason):
    assert loop.mode == "fault"
    assert loop.status()["latch_reason"] == ck.reason_text(reason)
    rec.close()
    d = rec.data()
    k = loop.latches[0]["sample"]
    row = int(np.flatnonzero(d["seq"] == k)[0])
    # the same sample already sends the safe command with the valves disabled
    assert d["mode"][row] == 4 and d["latch_reason"][row] == reason
    assert d["u_t_v"][row] == 0.0 and d["u_l_v"][row] == 0.0 and d["enable"][row] == 0
    assert np.all(d["mode"][row:] == 4) and np.all(d["enable"][row:] == 0)
    assert len(d["seq"]) > row + 40  # still running
    # stays latched until reset; reset goes to idle, from where it can be armed again
    with pytest.raises(ConfigError, match="not allowed"):
        loop.submit("arm")
    assert loop.submit("reset")["mode"] == "idle"
    return d, row


def test_normal_run_completes_without_latch(ctrl):
    loop, be, rec = make(ctrl)
    arm_start(loop)
    loop.run(until=lambda lp: lp.mode in ("armed", "fault"))
    assert loop.mode == "armed" and not loop.latches
    loop.run(max_samples=loop.k + 5)
    rec.close()
    d = rec.data()
    assert np.all(np.diff(d["seq"]) == 1)
    traj = (d["mode"] == 2) & (d["traj_t"] >= 0)
    assert d["traj_t"][traj].max() == pytest.approx(3.0)
    e = d["x_ref"][traj] - d["x"][traj]
    assert np.sqrt(np.mean(e**2)) < 0.5e-3  # tracks (the simulator: ~0.1 mm)
    # stop: holds the last point for stop_hold_s, then 0 V and armed
    hold = d["mode"] == 3
    assert np.count_nonzero(hold) == 1000 and np.all(d["enable"][hold] == 1)
    assert d["u_t_v"][-1] == 0.0 and d["enable"][-1] == 0


def test_command_limit(ctrl):
    loop, be, rec = make(ctrl, settings(command_limit_v=0.5, command_limit_samples=3))
    arm_start(loop)
    first = run_to_fault(loop)
    assert first["reason"] == ck.reason_text(ck.R_COMMAND_LIMIT)
    d, row = check_latched(loop, rec, ck.R_COMMAND_LIMIT)
    # the supervisor counts three samples beyond the limit; the third is replaced by the
    # safe command in the very sample (the recorded command is the supervisor's output)
    over = np.abs(d["u_t_cmd"] * 10) > 0.5
    assert np.all(over[row - 2:row]) and d["u_t_cmd"][row] == 0.0
    assert first["supervisor"]["reason_name"] == "command_limit"
    assert first["supervisor"]["channel"] == 0  # the test valve


def test_command_nan(ctrl):
    cp = ctrl.cp.copy()
    cp[ic.P_KFF] = np.nan  # load valve feed-forward gain -> NaN command
    loop, be, rec = make(dataclasses.replace(ctrl, cp=cp))
    arm_start(loop)
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_COMMAND_NAN)
    check_latched(loop, rec, ck.R_COMMAND_NAN)


@pytest.mark.parametrize(("value", "reason"), [(np.nan, ck.R_SENSOR_NAN),
                                               (11.0, ck.R_SENSOR_RANGE)])
def test_sensor_out_of_range_gives_safe_command_in_the_same_sample(ctrl, value, reason):
    loop, be, rec = make(ctrl)
    arm_start(loop)
    be.channel, be.value, be.from_n = ix.Y_P2, value, be.n + 1500
    first = run_to_fault(loop)
    assert first["reason"] == ck.reason_text(reason)
    assert first["supervisor"]["channel"] == ix.Y_P2
    d, row = check_latched(loop, rec, reason)
    assert d["mode"][row - 1] == 2  # running until the very sample the bad value arrived
    assert not np.isfinite(d["raw_p2"][row]) or d["raw_p2"][row] == 11.0


def test_frozen_sensor(ctrl):
    loop, be, rec = make(ctrl, settings(frozen_samples=50))
    arm_start(loop)
    be.channel, be.from_n = ix.Y_P1, be.n + 1000
    loop.run(max_samples=loop.k + 1)
    be.value = None
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_SENSOR_FROZEN)
    d, row = check_latched(loop, rec, ck.R_SENSOR_FROZEN)
    assert np.all(d["raw_p1"][row - 50:row + 1] == d["raw_p1"][row])


def test_soft_stroke_limit(ctrl):
    loop, be, rec = make(ctrl, settings(soft_stroke_mm=(-10.0, 10.0)))  # the sine goes to 35
    arm_start(loop)
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_STROKE)
    d, row = check_latched(loop, rec, ck.R_STROKE)
    assert abs(d["x_meas"][row]) > 0.010


def test_pressure_limit(ctrl):
    loop, be, rec = make(ctrl, settings(pressure_limit_bar=150.0))  # supply is 180 bar
    loop.run(max_samples=5)
    loop.submit("arm")
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_PRESSURE)
    check_latched(loop, rec, ck.R_PRESSURE)


def test_one_very_late_iteration(ctrl):
    clock = LateClock(at=2000, late_ns=150_000_000)  # 150 ms > late_trip_ms = 100
    loop, be, rec = make(ctrl, clock=clock)
    arm_start(loop)
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_LATE)
    d, row = check_latched(loop, rec, ck.R_LATE)
    assert d["lateness"][row] == pytest.approx(0.150)


def test_too_many_finished_late_iterations(ctrl):
    clock = LateClock(at=1500, late_ns=1_200_000, every=True)  # every sample 1.2 ms late
    loop, be, rec = make(ctrl, settings(late_window_max=5), clock=clock)
    arm_start(loop)
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_LATE)
    d, row = check_latched(loop, rec, ck.R_LATE)
    assert d["finished_late"][row - 6:row].sum() == 6


def test_lost_datagrams(ctrl):
    loop, be, rec = make(ctrl, settings(lost_periods_max=5))
    arm_start(loop)
    be.silent, be.from_n = True, be.n + 800
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_LOST)
    d, row = check_latched(loop, rec, ck.R_LOST)
    assert np.all(d["new_meas"][row - 5:row + 1] == 0)
    assert d["meas_age"][row] > 0.005


def test_inconsistent_start(ctrl):
    loop, be, rec = make(ctrl, settings(start_tolerance_mm=1e-4))  # 0.1 um, noise 0.1 mm
    arm_start(loop)
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_START)
    d, row = check_latched(loop, rec, ck.R_START)
    assert d["traj_t"][row] == 0.0  # at the first trajectory point


def test_arm_refused_without_supply_pressure(ctrl):
    loop, be, rec = make(ctrl)
    be.plant.sched[ix.S_PS] = 20e5
    be.plant.reset()
    loop.run(max_samples=20)
    with pytest.raises(ConfigError, match="supply pressure"):
        loop.submit("arm")
    assert loop.mode == "idle"


def test_estop(ctrl):
    loop, be, rec = make(ctrl)
    arm_start(loop)
    loop.run(max_samples=loop.k + 700)
    loop.submit("estop")
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_ESTOP)
    check_latched(loop, rec, ck.R_ESTOP)


def test_recorder_overflow_latches_rather_than_losing_rows(ctrl):
    loop, be, rec = make(ctrl, capacity=300, start_recorder=False)  # writer never drains
    arm_start(loop)
    loop.run(until=lambda lp: lp.mode == "fault" or lp.k > 1000)
    assert loop.latches[0]["reason"] == ck.reason_text(ck.R_RECORDER)
    assert rec.head[0] < 300  # no row was overwritten before the writer took it


def test_stop_holds_then_zeroes(ctrl):
    loop, be, rec = make(ctrl)
    arm_start(loop)
    loop.run(max_samples=loop.k + 2500)
    loop.submit("stop")
    loop.run(until=lambda lp: lp.mode == "armed" or lp.k > 9000)
    loop.run(max_samples=loop.k + 10)
    rec.close()
    d = rec.data()
    hold = np.flatnonzero(d["mode"] == 3)
    assert len(hold) == 1000
    assert np.all(d["x_ref"][hold] == d["x_ref"][hold[0]]) and np.all(d["v_ref"][hold] == 0)
    assert np.all(d["enable"][hold] == 1) and np.all(d["enable"][hold[-1] + 1:] == 0)
    assert not loop.latches


def test_periods_without_a_measurement_are_not_a_frozen_sensor(ctrl):
    """Stale periods hold the last values: the lost-datagram check's business, not 'frozen'."""
    loop, be, rec = make(ctrl, settings(frozen_samples=50, lost_periods_max=200))
    arm_start(loop)
    be.silent, be.from_n = True, be.n + 800
    loop.run(max_samples=loop.k + 900)
    assert loop.mode == "running"  # 100 silent periods: neither trip yet
    assert run_to_fault(loop)["reason"] == ck.reason_text(ck.R_LOST)


def test_runtime_recording_replays_bit_for_bit_through_the_controller_api(ctrl):
    """One controller + supervisor (issue 9): the runtime's computed commands are those of
    control.api (build/init/step) fed the recorded measurements, references and schedule,
    with the supervisor built from the runtime's limits and the bench's channel ranges."""
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.control import api
    from hydraulic_ftc.control.settings import IarcOptions
    from hydraulic_ftc.design import controller_settings

    st = settings()
    loop, be, rec = make(ctrl, st)
    arm_start(loop)
    loop.run(until=lambda lp: lp.mode in ("armed", "fault"))
    assert loop.mode == "armed"
    rec.close()
    d = rec.data()
    opts = iarc_options(CampaignOptions())
    opts = IarcOptions(**{**opts.__dict__,
                          "initial": load_scenario("nominal").initial_estimates})
    params = api.build(controller_settings(BENCH, "iarc", iarc=opts,
                                           supervisor=ck.supervisor_settings(BENCH, st.limits)))
    np.testing.assert_array_equal(params.cp, ctrl.cp)  # the adapter builds the API's IARC
    np.testing.assert_array_equal(params.cs0, ctrl.cs0)
    np.testing.assert_array_equal(params.sp, loop.sp)
    state = api.init(params)
    rows = np.flatnonzero((d["mode"] == 2) | (d["mode"] == 3))
    assert len(rows) > 4000 and np.all(d["new_meas"][rows] == 1)
    y = np.ascontiguousarray(np.column_stack([d[n] for n in ix.MEAS_NAMES]))
    r = np.ascontiguousarray(np.column_stack([d[n] for n in ix.REF_NAMES]))
    sch = np.ascontiguousarray(np.column_stack([d["m_emu"], d["b_emu"], d["fc_emu"]]))
    u = np.zeros((len(rows), 2))
    disturbed = (d["health"].astype(np.int64) & 0b110) != 0  # bench watchdog or stall
    assert disturbed[rows].any()  # the start: the valves were shut while armed
    for j, k in enumerate(rows):
        if disturbed[k]:  # the runtime's estimator pause (docs/rig.md), through the API
            api.pause_estimation(params, state, st.disturbance.estimator_pause_s)
        u[j] = api.step(params, state, y[k], r[k], sched=sch[k])[0]
    np.testing.assert_array_equal(u[:, 0], d["u_t_cmd"][rows])
    np.testing.assert_array_equal(u[:, 1], d["u_l_cmd"][rows])
    assert not state.latched and np.abs(u[:, 0]).max() > 0.05  # it did move the valves
