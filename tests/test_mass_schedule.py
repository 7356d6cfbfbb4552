"""Gains scheduled on the mass estimate (Gains.mass_schedule; the default `robust` gains
carry one). Beyond the thesis, whose gains are fixed.

Why (docs/robustness.md "Gains scheduled on the mass estimate"): with fixed `robust` gains a
real 0.25-2 t inertia limit-cycles at 15-19 Hz (2.6 mm at 1.5 t, measured) and the 25 kg of
`no_mass_emulation` loses the law's damping theta1_hat k1 + k2 (2.7x nominal on the sine).
Below `full_mass_kg` the z2 coupling 1/k_scale of (7.118) is blended linearly to
1/k_scale_light; below `damping_floor_kg` k2 grows by damping_floor_rate_1_s per missing kg.

References: the same law evaluated with the scheduled values written into plain gains (another
code path), a central finite difference of alpha2 over theta1 for the (7.41) term, and runs on
seeds and trajectories the schedule was not chosen on (it was chosen on seed 31, sine).
"""

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.config.iarc import Gains, MassSchedule, load_gains
from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control import iarc as law
from hydraulic_ftc.control.settings import iarc_options
from law_probe import evaluate as _eval
from law_probe import theta1_rate_term

P = plant_params(load_bench())


def _lp(gains: Gains):
    s = iarc_settings(gains=gains)
    return law.law_params(s, P)



def _fixed(**update) -> Gains:
    """The default gains without their schedule, with ``update`` written in."""
    return load_gains("robust").model_copy(update={"mass_schedule": None, **update})


def test_the_default_gains_carry_the_schedule_and_the_thesis_presets_do_not():
    ms = load_gains("robust").mass_schedule
    assert ms is not None and ms.k_scale_light_1_m > 0 and ms.damping_floor_kg > 0
    for name in ("table_9_2", "table_12_1", "tuned", "ga", "robust_light"):
        assert load_gains(name).mass_schedule is None, name


def test_at_and_above_the_full_mass_it_is_the_fixed_law_bit_for_bit():
    g = load_gains("robust")
    for theta1 in (g.mass_schedule.full_mass_kg, 6500.0, 8500.0):
        u1, o1 = _eval(_lp(g), theta1)
        u0, o0 = _eval(_lp(_fixed()), theta1)
        assert u1 == u0 and np.array_equal(o1, o0)


def test_the_z2_coupling_is_blended_linearly_in_one_over_k_scale():
    g = load_gains("robust")
    ms = g.mass_schedule
    # above the floor, so only the coupling is scheduled
    assert ms.damping_floor_kg < ms.light_mass_kg
    cases = [(ms.light_mass_kg, ms.k_scale_light_1_m),
             (ms.light_mass_kg - 500.0, ms.k_scale_light_1_m),
             (0.5 * (ms.light_mass_kg + ms.full_mass_kg),
              1.0 / (0.5 / g.k_scale_1_m + 0.5 / ms.k_scale_light_1_m))]
    for theta1, k_scale in cases:
        u1, o1 = _eval(_lp(g), theta1)
        u0, o0 = _eval(_lp(_fixed(k_scale_1_m=k_scale)), theta1)
        assert u1 == pytest.approx(u0, rel=1e-12), theta1
        assert o1[law.LO_QL] == pytest.approx(o0[law.LO_QL], rel=1e-12)


def test_below_the_floor_k2_grows_by_the_rate_times_the_missing_mass():
    g = load_gains("robust")
    ms = g.mass_schedule
    theta1 = 25.0
    _, out = _eval(_lp(g), theta1)
    k2 = g.k2_ns_m + ms.damping_floor_rate_1_s * (ms.damping_floor_kg - theta1)
    _, ref = _eval(_lp(_fixed(k2_ns_m=k2, k_scale_1_m=ms.k_scale_light_1_m)), theta1)
    # alpha2 (7.15), its calculable derivative (7.35) and z3 as with that k2 (h3 (7.55) stays
    # sized from the preset's k2, so the command itself differs)
    for i in (law.LO_ALPHA2, law.LO_DALPHA2C, law.LO_Z3):
        assert out[i] == pytest.approx(ref[i], rel=1e-12)


def test_the_theta1_rate_term_is_the_derivative_of_alpha2_below_the_floor():
    """(7.35), (7.41): with the floor alpha2 depends on theta1 also through k2; the coupling
    schedule acts after the last differentiated step and adds no term."""
    analytic, fd = theta1_rate_term(_lp(load_gains("robust")), 200.0)
    assert analytic == pytest.approx(fd, rel=1e-6)
    # below the floor the term differs from the fixed law's (the floor's part is not small)
    fixed, _ = theta1_rate_term(_lp(_fixed()), 200.0)
    assert abs(analytic - fixed) > 1e-3 * abs(fixed)


def _real_inertia(mass_kg, gains, seed, trajectory="sine", seconds=14.0):
    sc = load_scenario("no_mass_emulation").model_copy(update={"load_mode": "ideal",
                                                               "seed": seed})
    sig = sc.signals.model_copy(update={"emulated_mass_kg": sc.signals.emulated_mass_kg
                                        .model_copy(update={"value": mass_kg})})
    sc = sc.model_copy(update={"signals": sig})
    r = hf.simulate(trajectory=trajectory, duration=seconds, controller="iarc", scenario=sc,
                    iarc=iarc_options(gains=gains))
    late = r["t"] > 6.0
    e = (r["x_ref"] - r["x"])[late]
    return 1e3 * float(np.sqrt(np.mean(e ** 2))), float(np.mean(np.abs(r["u_t"][late]) > 0.99))


@pytest.mark.parametrize("mass_kg", [1500.0, 500.0])
def test_a_light_real_inertia_no_longer_limit_cycles(mass_kg):
    """Seed 41 (the schedule was chosen on seed 31). Measured on seed 31 after 10 s of 30 s:
    1.5 t 2.64 mm fixed -> 0.107 mm scheduled, 0.5 t 2.90 -> 0.115 mm."""
    rms_fixed, sat_fixed = _real_inertia(mass_kg, _fixed(), 41)
    rms, sat = _real_inertia(mass_kg, "robust", 41)
    assert rms_fixed > 1.0 and sat_fixed > 0.1  # the limit cycle of the fixed gains
    assert rms < 0.15 and sat < 0.01


def test_without_the_mass_the_error_stays_within_the_issue_ratio_of_nominal():
    """no_mass_emulation (25 kg), sine, the scenario's own seed, emulated load (the schedule
    was chosen on the ideal load, seed 31): issue 10's target is <= 1.5 x nominal. The fixed
    gains gave 2.7 x on 50 s (docs/robustness.md)."""
    def rms(scenario, gains):
        sc = load_scenario(scenario).model_copy(update={"load_mode": "force_controller"})
        r = hf.simulate(trajectory="sine", duration=20.0, controller="iarc", scenario=sc,
                        iarc=iarc_options(gains=gains))
        e = (r["x_ref"] - r["x"])[r["t"] > 5.0]
        return float(np.sqrt(np.mean(e ** 2)))

    nominal = rms("nominal", "robust")
    assert rms("no_mass_emulation", "robust") < 1.5 * nominal
    assert rms("no_mass_emulation", _fixed()) > 2.0 * nominal


def test_a_bad_schedule_names_the_field():
    from hydraulic_ftc.config.loader import validate_dict
    from hydraulic_ftc.errors import ConfigError

    d = load_gains("robust").model_dump()
    d["mass_schedule"]["light_mass_kg"] = 5000.0
    with pytest.raises(ConfigError, match="light_mass_kg"):
        validate_dict(Gains, d, source="test")
    d = load_gains("robust").model_dump()
    d["mass_schedule"]["damping_floor_rate_1_s"] = -3.0
    with pytest.raises(ConfigError, match="damping_floor_rate_1_s"):
        validate_dict(Gains, d, source="test")
    with pytest.raises(ValueError, match="light_mass_kg"):
        MassSchedule(light_mass_kg=4000.0, full_mass_kg=4000.0)
