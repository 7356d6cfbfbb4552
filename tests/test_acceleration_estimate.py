"""The law's acceleration estimate in the calculable derivative alpha2c' (7.35).

``acceleration_estimate = "model"`` is the thesis's x2' of (7.44); ``"none"`` leaves x2' out
of (7.35), so its term d alpha2/d x2 * x2' becomes uncalculable and is covered by h3
(7.36), (7.55). The default gains (`robust`) carry ``"none"`` (docs/iarc.md).
"""

import dataclasses
import math

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.control import iarc as law
from hydraulic_ftc.control.settings import iarc_options


def _params(form):
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.derived import plant_params

    s = iarc_settings(gains="robust", acceleration_estimate=form)
    return law.law_params(s, plant_params(load_bench(None)))


def test_the_two_forms_differ_by_exactly_d_alpha2_d_x2_times_the_model_acceleration():
    # independent evaluation of (7.40) x (7.44) at one operating point
    th = np.array([6800.0, 17000.0, 150.0, 20.0, 1 / 7e8, 0.0, 0.0])
    dth = np.array([30.0, -5.0, 1.0, 0.5, 0.0, 0.0, 0.0])
    x1, x2, p1, p2, ps, pt = 0.01, 0.05, 80e5, 60e5, 160e5, 1e5
    r = np.zeros(4)
    r[:4] = [0.0105, 0.06, 0.2, 1.0]
    out_m, out_n = np.zeros(law.N_LO), np.zeros(law.N_LO)
    lp_m, lp_n = _params("model"), _params("none")
    law.iarc_law(lp_m, th, dth, x1, x2, p1, p2, ps, pt, r, out_m)
    law.iarc_law(lp_n, th, dth, x1, x2, p1, p2, ps, pt, r, out_n)
    k1, k2, h2, eps2, kc = (lp_m[law.IP_K1], lp_m[law.IP_K2], lp_m[law.IP_H2],
                            lp_m[law.IP_EPS2], lp_m[law.IP_KC])
    a1, a2 = lp_m[law.IP_A1], lp_m[law.IP_A2]
    z2 = x2 - (r[1] - k1 * (x1 - r[0]))
    ks = h2 * h2 / eps2 * (1 - math.tanh(h2 * z2 / eps2) ** 2)
    s = math.tanh(x2 / kc)
    da_dx2 = -th[0] * k1 + th[1] + th[2] * (1 - s * s) / kc - (k2 + ks)  # (7.40)
    x2dot = (p1 * a1 - p2 * a2 - th[1] * x2 - th[2] * s + th[3]) / th[0]  # (7.44)
    assert out_m[law.LO_DALPHA2C] - out_n[law.LO_DALPHA2C] == pytest.approx(da_dx2 * x2dot,
                                                                          rel=1e-9)
    # alpha2 and z3 themselves do not depend on the form
    assert out_m[law.LO_ALPHA2] == out_n[law.LO_ALPHA2]


def test_gain_sets_carry_their_law_form():
    assert iarc_settings(gains="robust").acceleration_estimate == "none"
    for g in ("robust_model", "tuned", "ga", "table_9_2", "table_12_1"):  # tuned with (7.44)
        assert iarc_settings(gains=g).acceleration_estimate == "model"
    assert iarc_settings(gains="robust", acceleration_estimate="model"
                         ).acceleration_estimate == "model"


def _pulse(scenario, form=None, gains="robust"):
    o = iarc_options(gains=gains)
    if form is not None:
        o = dataclasses.replace(o, settings=o.settings.model_copy(
            update={"acceleration_estimate": form}))
    return hf.simulate(controller="iarc", scenario=scenario, trajectory="pulse", iarc=o,
                       duration=30.0)


def test_the_real_25_kg_is_controlled_once_the_mass_estimate_has_converged():
    """Thesis 11.3.2 'No Mass Emulation' (fig. 11.13): the mass estimate converges from
    7000 kg to the bench's 25 kg and "after the mass has converged, position error is similar
    to the nominal conditions". Issue 10: each fault <= 1.5x nominal."""
    nominal = _pulse("nominal")
    res = _pulse("no_mass_emulation")
    late = res["t"] > 15.0  # theta1_hat is near 25 kg from ~10 s on
    assert np.median(res["theta1_hat"][late]) < 300.0
    e = res["x_ref"] - res["x"]
    e0 = nominal["x_ref"] - nominal["x"]
    rms, rms0 = np.sqrt(np.mean(e ** 2)), np.sqrt(np.mean(e0 ** 2))
    assert rms <= 1.5 * rms0
    # the thesis's form (7.44) with the gains tuned in it (robust_model): once theta1_hat
    # is small, the model acceleration (F - theta2 x2) / theta1_hat drives a limit cycle
    # (measured 45 Hz, the valve saturated) -- the check can fail
    res_m = _pulse("no_mass_emulation", "model", "robust_model")
    e_m = (res_m["x_ref"] - res_m["x"])[late]
    assert np.sqrt(np.mean(e_m ** 2)) > 5 * rms0
