"""The runtime's estimator pause (beyond the thesis; docs/rig.md "Estimator pause").

While the bench's watchdog has shut the valves (they do not follow the law's command, and the
load cylinder no longer emulates the 6.5 t), or while measurements are missing, the IARC's
estimates are held, and for `disturbance.estimator_pause_s` after. Measured before it on the
virtual bench: after each VM stall of 65-153 ms the mass estimate fell by 360-920 kg and
came back (docs/rig.md). References: the estimator's own equations hold the estimates
exactly when it does not update (a closed gate, 11.3.1); a run without the pause, the same
disturbance and seed, shows what the pause prevents.
"""

import numpy as np
import pytest

from hydraulic_ftc.config import load_bench
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import protocol as pr
from hydraulic_ftc.rig.controller import ControllerChoice, build
from hydraulic_ftc.rig.loop import FreeClock, RigLoop, SyncBackend
from hydraulic_ftc.rig.recorder import Recorder
from hydraulic_ftc.rig.settings import RigSettings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant

BENCH = load_bench()
SHUT_AT_S = 5.0  # plant time: about 3 s into the trajectory (after the approach and dwell)
SHUT_S = 0.15  # the longest VM stall seen on the virtual bench (docs/rig.md)
BENCH_DT = 1.0 / BENCH.sensors.sample_rate_hz


@pytest.fixture(scope="module")
def ctrl():
    return build(BENCH, ControllerChoice(scenario="nominal", duration_s=8.0))


class Shut(SyncBackend):
    """The bench's watchdog: from plant time ``at`` for ``length`` s the valves ignore the
    commands (0 V) and the status says so; or (``silent``) no measurement arrives."""

    def __init__(self, plant, at, length, silent=False):
        super().__init__(plant)
        self.at, self.length, self.silent = at, length, silent

    def _inside(self):
        t = self.plant.ticks * self.plant.dt
        return self.at <= t < self.at + self.length

    def read(self, raw, aux, minfo, mf, newest=True):
        if self._inside():
            if self.silent:
                self.plant.tick(0.0, 0.0)  # time goes on, nothing is sent
                return 0
            enabled, self.enabled = self.enabled, False
            n = super().read(raw, aux, minfo, mf)
            self.enabled = enabled
            minfo[2] |= pr.ST_STALLED
            return n
        return super().read(raw, aux, minfo, mf)


def run(ctrl, pause_s, silent=False, at=SHUT_AT_S, length=SHUT_S):
    st = RigSettings.model_validate({"timing": {"fifo_priority": None},
                                     "disturbance": {"estimator_pause_s": pause_s}})
    be = Shut(VirtualPlant(BENCH, seed=3, noise=True), at, length, silent)
    rec = Recorder(None, capacity=20000, keep=True)
    rec.start()
    loop = RigLoop(BENCH, st, be, ctrl, rec, clock=FreeClock())
    loop.run(max_samples=loop.k + 5)
    loop.submit("arm")
    loop.submit("start")
    loop.run(until=lambda lp: lp.mode in ("armed", "fault"))
    rec.close()
    assert loop.mode == "armed" and not loop.latches
    return rec.data()


def test_a_valve_shutdown_does_not_move_the_estimates(ctrl):
    on, off = run(ctrl, 0.5), run(ctrl, 0.0)
    t = on["bench_time"]
    shut = (t >= SHUT_AT_S) & (t < SHUT_AT_S + SHUT_S)
    assert np.count_nonzero(shut) > 100
    held = (t >= SHUT_AT_S) & (t < SHUT_AT_S + SHUT_S + 0.5 - BENCH_DT)
    th = np.column_stack([on[f"theta{i}_hat"] for i in range(1, 8)])
    assert np.all(th[held] == th[held][0])  # exactly held, all seven
    assert on["cs_est_pause"][held].max() == pytest.approx(0.5 - BENCH_DT)  # after its step
    before = (t >= SHUT_AT_S - 1.0) & (t < SHUT_AT_S)
    after = (t >= SHUT_AT_S) & (t < SHUT_AT_S + 2.5)

    def excursion(d):
        return np.max(np.abs(d["theta1_hat"][after] - np.mean(d["theta1_hat"][before])))

    # without the pause the estimator reads the missing load emulation as a lighter mass
    assert excursion(off) > 200.0
    assert excursion(on) < 0.5 * excursion(off)
    assert np.all(off["cs_est_pause"] == 0.0)


def test_a_measurement_gap_pauses_the_estimator_when_data_return(ctrl):
    d = run(ctrl, 0.5, silent=True, length=0.010)  # 10 periods, inside lost_periods_max
    gap = d["new_meas"] == 0
    assert 8 <= np.count_nonzero(gap) <= 12
    first_back = int(np.flatnonzero(gap)[-1]) + 1
    assert d["cs_est_pause"][first_back] == pytest.approx(0.5 - BENCH_DT, abs=1e-12)
    assert d["cs_est_pause"][first_back - 1 - int(np.count_nonzero(gap))] == 0.0


def test_the_api_pause_counts_down_and_refuses_bad_input():
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.control import api
    from hydraulic_ftc.control.settings import IarcOptions
    from hydraulic_ftc.design import controller_settings

    opts = iarc_options(CampaignOptions())
    opts = IarcOptions(**{**opts.__dict__,
                          "initial": load_scenario("nominal").initial_estimates})
    params = api.build(controller_settings(BENCH, "iarc", iarc=opts))
    state = api.init(params)
    api.pause_estimation(params, state, 0.004)
    api.pause_estimation(params, state, 0.002)  # a shorter one does not cut it
    assert state.cs[ic.S_PAUSE] == pytest.approx(0.004)
    y = np.zeros(ix.N_MEAS)
    y[[ix.Y_P1, ix.Y_P2, ix.Y_P3, ix.Y_P4]] = 70e5
    y[ix.Y_PS] = 140e5
    for _ in range(5):
        api.step(params, state, y, np.zeros(4))
    assert state.cs[ic.S_PAUSE] == 0.0
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="seconds"):
            api.pause_estimation(params, state, bad)
    base = api.build(controller_settings(BENCH, "baseline"))
    bs = api.init(base)
    before = bs.cs.copy()
    api.pause_estimation(base, bs, 1.0)  # no estimator: nothing changes
    assert np.array_equal(bs.cs, before)


def test_bad_pause_settings_name_the_field():
    with pytest.raises(ValueError, match="estimator_pause_s"):
        RigSettings.model_validate({"disturbance": {"estimator_pause_s": -0.1}})
    with pytest.raises(ValueError, match="gap_periods"):
        RigSettings.model_validate({"disturbance": {"gap_periods": 0}})
