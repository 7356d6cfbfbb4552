"""The damping mass floor of the IARC law alone (Gains.mass_schedule.damping_floor_kg with
the default rate k1, no k_scale blend): a schedule on the `robust` gains in place of their own
(whose floor fades out by 250 kg at 700 N s/m per kg; tests/test_mass_schedule.py).

Why it exists (docs/robustness.md "What is still open"): in the backstepping law (7.15)-(7.17)
the velocity-error damping is theta1_hat k1 + k2; with the 25 kg of `no_mass_emulation` it
falls from ~133 to ~3.5 kN s/m and the force loop's lag error reaches the position ~7x more.
Below the floor the law uses k2 + k1 (m_floor - theta1_hat) in place of k2. It is not the
default: it makes a real 1-3 t inertia worse (measured 2.76 -> 3.84 mm at 1.5 t).

References: the law with k2 replaced by hand (the same formula, another code path), and a
central finite difference of alpha2 over theta1 for the d alpha2 / d theta1 term of (7.41).
"""

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.config.iarc import MassSchedule, load_gains
from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control import iarc as law
from hydraulic_ftc.control.settings import iarc_options
from law_probe import evaluate as _eval
from law_probe import theta1_rate_term


def _floor_gains(floor: float, **update):
    """`robust` with only a k1-rate floor at ``floor`` kg (0: no schedule at all)."""
    ms = MassSchedule(damping_floor_kg=floor) if floor > 0.0 else None
    return load_gains("robust").model_copy(update={"mass_schedule": ms, **update})


def _lp(floor: float, k2: float | None = None):
    g = _floor_gains(floor) if k2 is None else _floor_gains(floor, k2_ns_m=k2)
    return law.law_params(iarc_settings(gains=g), plant_params(load_bench()))



def test_off_by_default_and_inactive_above_the_floor():
    assert MassSchedule().damping_floor_kg == 0.0  # a schedule has no floor unless set
    assert load_gains("table_9_2").mass_schedule is None  # the thesis's gains: none
    u0, out0 = _eval(_lp(0.0), 6500.0)
    u1, out1 = _eval(_lp(4500.0), 6500.0)  # theta1_hat above the floor: the same law
    assert u0 == u1 and np.array_equal(out0, out1)


def test_below_the_floor_k2_grows_by_k1_times_the_missing_mass():
    lp = _lp(4500.0)
    k1, k2 = lp[law.IP_K1], lp[law.IP_K2]
    theta1 = 25.0
    _, out = _eval(lp, theta1)
    _, out_ref = _eval(_lp(0.0, k2=k2 + k1 * (4500.0 - theta1)), theta1)
    # alpha2 (7.15) and its calculable derivative (7.35) as with that k2; the command differs
    # through h3 (7.55), which stays sized from the preset's k2 (robust_gains)
    for i in (law.LO_ALPHA2, law.LO_DALPHA2C, law.LO_Z3):
        assert out[i] == pytest.approx(out_ref[i], rel=1e-12)


def test_the_theta1_rate_term_is_the_derivative_of_alpha2():
    """(7.35), (7.41): dalpha2c carries d alpha2 / d theta1 x theta1_dot; with the floor alpha2
    depends on theta1 also through k2. Checked against a central difference of alpha2."""
    analytic, fd = theta1_rate_term(_lp(4500.0), 300.0)
    assert analytic == pytest.approx(fd, rel=1e-6)
    # and without the floor it is the thesis's term, d alpha2 / d theta1 = dx2eq
    analytic0, fd0 = theta1_rate_term(_lp(0.0), 300.0)
    assert analytic0 == pytest.approx(fd0, rel=1e-6)
    assert abs(analytic - fd0) > 1e-3 * abs(fd0)  # the floor's term is not negligible here


def test_the_floor_stiffens_the_loop_without_the_mass():
    """no_mass_emulation, sine, 20 s, emulated load, noise (campaign seed): measured over
    50 s 0.094 mm without the floor and 0.048 mm with 4500 kg (docs/robustness.md)."""
    def rms(floor):
        opt = iarc_options(gains=_floor_gains(floor))
        sc = load_scenario("no_mass_emulation")
        r = hf.simulate(trajectory="sine", duration=20.0, controller="iarc", scenario=sc,
                        iarc=opt)
        t = r["t"]
        e = (r["x_ref"] - r["x"])[t > 5.0]
        return float(np.sqrt(np.mean(e ** 2)))

    assert rms(4500.0) < 0.7 * rms(0.0)


def test_a_bad_floor_names_the_field():
    from hydraulic_ftc.config.iarc import Gains
    from hydraulic_ftc.config.loader import validate_dict
    from hydraulic_ftc.errors import ConfigError

    d = _floor_gains(4500.0).model_dump()
    d["mass_schedule"]["damping_floor_kg"] = -1.0
    with pytest.raises(ConfigError, match="damping_floor_kg"):
        validate_dict(Gains, d, source="test")
