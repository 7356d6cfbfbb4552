"""The IARC controller in closed loop (thesis ch. 7, 8, 11; app. E.1.2)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import bench_with, load_bench, plant_params
from hydraulic_ftc.config.iarc import InitialEstimates
from hydraulic_ftc.config.scenario import Scenario, load_scenario
from hydraulic_ftc.control.iarc import robust_gains
from hydraulic_ftc.control.setup import IarcOptions, iarc_settings
from hydraulic_ftc.errors import ConfigError

TRUE = InitialEstimates(mass_kg=6525.0, viscous_ns_m=18000.0, coulomb_n=200.0, d1n_n=0.0,
                        bulk_modulus_bar=7000.0, d21n_l_min=0.0, d22n_l_min=0.0)


def _nominal(load_mode="ideal") -> Scenario:
    return load_scenario("nominal").model_copy(update={"load_mode": load_mode})


def test_true_parameters_no_noise_track_the_sine_within_0p1_mm():
    """Issue 3: with the true parameters handed to the law (estimation off), no noise and
    the ideal load, the 0.5 Hz / 35 mm sine (11.3.2) is tracked within 0.1 mm."""
    opt = IarcOptions(settings=iarc_settings(gains="tuned", input_filter_hz=0.0,
                                             pressure_filter_hz=0.0),
                      initial=TRUE, estimate=False)
    res = hf.simulate(trajectory="sine", duration=12.0, controller="iarc", scenario=_nominal(),
                      iarc=opt, noise=False)
    e = res["x_ref"] - res["x"]
    m = res["t"] > 2.0  # after the 2 s fade-in of the sine
    assert np.max(np.abs(e[m])) < 0.1e-3
    assert np.sqrt(np.mean(e[m] ** 2)) < 0.05e-3


@pytest.mark.parametrize("corner", ["low", "high", "mixed"])
def test_estimates_held_at_range_corners_stay_bounded(corner):
    """7.3: with estimation off and theta_hat at a corner of the ranges (table 9.1) the
    loop stays bounded (the Lyapunov bound (7.122)); it tracks worse but does not diverge."""
    s = iarc_settings(gains="tuned")
    lo, hi = s.bounds.si()
    pick = {"low": lo, "high": hi, "mixed": np.where(np.arange(7) % 2 == 0, lo, hi)}[corner]
    init = InitialEstimates(mass_kg=pick[0], viscous_ns_m=pick[1], coulomb_n=pick[2],
                            d1n_n=pick[3], bulk_modulus_bar=1e-5 / pick[4],
                            d21n_l_min=pick[5] * 6e4, d22n_l_min=pick[6] * 6e4)
    opt = IarcOptions(settings=s, initial=init, estimate=False)
    res = hf.simulate(trajectory="sine", duration=15.0, controller="iarc",
                      scenario=_nominal("force_controller"), iarc=opt, noise=True)
    assert np.all(np.isfinite(res.data))
    e = np.abs(res["x_ref"] - res["x"])
    t = res["t"]
    mid, late = e[(t > 5.0) & (t <= 10.0)], e[t > 10.0]
    assert np.max(e) < 0.035  # never as large as the 35 mm sine itself
    assert np.max(late) < 1.25 * np.max(mid) + 1e-3  # and not growing (7.122)
    for c in ("p1", "p2"):
        assert res[c].min() > -1e5 and res[c].max() < 181e5


@pytest.mark.parametrize("gains, input_filter_hz", [
    ("tuned", 15.0),  # the gains with the filter they were tuned with (the thesis's, 11.2)
    ("robust", None),  # the default configuration
])
def test_discrete_1khz_agrees_with_a_10khz_reference(gains, input_filter_hz):
    """App. E.1.2 checked the discrete controller against the continuous one; here the
    1 kHz IARC (estimator, force controller, filters) against the same loop sampled at
    10 kHz, which stands in for continuous time. No noise. (Measured: the `tuned` gains
    with a 20 Hz input filter leave this bound, 0.36 mm: they were tuned at 15 Hz.)"""
    runs = {}
    for fs in (1000.0, 10000.0):
        b = bench_with(load_bench(), sensors={"sample_rate_hz": fs})
        dt = 1.0 / fs
        traj = tr.sine(duration=8.0, dt=dt)
        kw = {} if input_filter_hz is None else {"input_filter_hz": input_filter_hz}
        opt = IarcOptions(settings=iarc_settings(gains=gains, **kw))
        runs[fs] = hf.simulate(b, trajectory=traj, controller="iarc",
                               scenario=_nominal("force_controller"), iarc=opt, noise=False)
    a, c = runs[1000.0], runs[10000.0]
    x_fast = np.interp(a["t"], c["t"], c["x"])
    e_a = a["x_ref"] - a["x"]
    e_c = np.interp(a["t"], c["t"], c["x_ref"] - c["x"])
    m = a["t"] > 2.0
    assert np.max(np.abs(a["x"][m] - x_fast[m])) < 0.2e-3
    assert np.sqrt(np.mean(e_a[m] ** 2)) < 1.5 * np.sqrt(np.mean(e_c[m] ** 2)) + 0.02e-3
    th_a = a["theta1_hat"][-1]
    th_c = np.interp(a["t"][-1], c["t"], c["theta1_hat"])
    assert th_a == pytest.approx(th_c, rel=0.05)


def test_robust_gains_follow_the_ranges():
    """(7.24): h2 = sum |phi2,max,i| theta_range,i + D1,max with phi2 of (7.20)."""
    s = iarc_settings(gains="table_9_2")
    p = plant_params(load_bench())
    h2, h3 = robust_gains(s, p)
    d = s.design
    xdot2eq = d.acceleration_max_m_s2 + s.gains.k1_1_s * d.velocity_error_max_m_s
    hand = 8990.0 * xdot2eq + 30000.0 * d.velocity_max_m_s + 1500.0 + 1000.0 + d.d1_max_n
    assert h2 == pytest.approx(hand, rel=1e-12)
    # wider leakage ranges (table 8.1 range 1 -> 3) need a larger h3 (8.2, app. D)
    h3_r1 = robust_gains(iarc_settings(gains="table_9_2", ranges="table_8_1_range1"), p)[1]
    assert h3 > h3_r1 > 0


def test_scenario_files_with_unknown_keys_or_bad_values_are_refused(tmp_path):
    from hydraulic_ftc.config.scenario import SCENARIO_DIR

    text = (SCENARIO_DIR / "mass_step.toml").read_text()
    bad = tmp_path / "bad_key.toml"
    bad.write_text(text.replace("[signals]", "[signals]\nemulated_mas_kg = 5.0"))
    with pytest.raises(ConfigError, match="signals.emulated_mas_kg"):
        load_scenario(bad)
    bad2 = tmp_path / "bad_air.toml"
    bad2.write_text(text.replace("[signals]",
                                 '[signals]\nair_ratio = {kind = "constant", value = 0.2}'))
    sc = load_scenario(bad2)
    with pytest.raises(ConfigError, match="signals.air_ratio"):
        sc.sampled(np.linspace(0, 1, 11))
    bad3 = tmp_path / "bad_step.toml"
    bad3.write_text(text.replace("values = [6500.0, 8500.0, 6500.0]", "values = [6500.0]"))
    with pytest.raises(ConfigError, match="signals.emulated_mass_kg"):
        load_scenario(bad3)
    bad4 = tmp_path / "bad_init.toml"
    bad4.write_text(text.replace("mass_kg = 7000.0", "mass_kg = -7000.0"))
    with pytest.raises(ConfigError, match="initial_estimates.mass_kg"):
        load_scenario(bad4)


def test_initial_estimates_outside_the_ranges_are_refused():
    init = TRUE.model_copy(update={"mass_kg": 20000.0})
    with pytest.raises(ConfigError, match="outside the parameter ranges"):
        hf.simulate(trajectory="sine", duration=3.0, controller="iarc", scenario=_nominal(),
                    iarc=IarcOptions(settings=iarc_settings(gains="tuned"), initial=init))


def test_every_shipped_scenario_loads_and_samples():
    from hydraulic_ftc.config.scenario import list_scenarios

    names = list_scenarios()
    assert {"nominal", "mass_step", "leakage", "no_mass_emulation", "all_parameters"} <= set(names)
    t = np.arange(0, 50.0, 0.01)
    for name, in itertools.product(names):
        sig = load_scenario(name).sampled(t)
        assert all(np.all(np.isfinite(v)) for v in sig.values())
