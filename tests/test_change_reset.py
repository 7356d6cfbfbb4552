"""Vector forgetting of the RLS and estimator 1's change reset (issue 10, mass re-convergence).

References:
* vector forgetting, Γ̇ = ½(AΓ + ΓA) − ΓφφᵀΓ/(1 + νφᵀΓφ), A = diag(α_i): the continuous-time
  form of the multiple forgetting of Vahidi, Stefanopoulou & Peng (2005); (7.88) when all
  α_i = α. Checked against scipy's solve_ivp of that matrix ODE (an independent path).
* the change reset (config.estimator.ChangeReset): Γ1[i, i] += Γ1(0)[i, i] for a watched
  parameter whose estimate leaves its own mean by more than the threshold; checked on the
  packed estimator state, and on the campaign's mass step (ch. 11.3.2, scenario mass_step).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hydraulic_ftc.config.estimator import load_estimator
from hydraulic_ftc.config.presets import estimator_preset, estimator_preset_path
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.estimation.rls import FLAG_RATE_LIMITED, make_rls_state, rls_step

DT = 1e-3


def test_vector_forgetting_matches_solve_ivp():
    # a fixed regressor and a full (correlated) Γ: Euler steps of rls_step against the ODE
    alpha = np.array([0.5, 0.979, 2.0])
    phi = np.array([0.3, -0.2, 1.0])
    nu = 0.148
    g0 = np.array([[40.0, 3.0, -1.0], [3.0, 20.0, 0.5], [-1.0, 0.5, 2.0]])

    def rhs(_t, gv):
        g = gv.reshape(3, 3)
        gp = g @ phi
        a = np.diag(alpha)
        return (0.5 * (a @ g + g @ a) - np.outer(gp, gp) / (1.0 + nu * phi @ gp)).ravel()

    ref = solve_ivp(rhs, (0.0, 2.0), g0.ravel(), rtol=1e-10, atol=1e-12).y[:, -1].reshape(3, 3)
    theta, _, work, td, info = make_rls_state(np.zeros(3), np.ones(3))
    gamma = g0.copy()
    inf = np.full(3, np.inf)
    for _ in range(2000):
        rls_step(theta, gamma, phi, 0.0, DT, nu, alpha, np.inf, 0.0, np.ones(3), -inf, inf,
                 inf, True, work, td, info)
    np.testing.assert_allclose(gamma, ref, rtol=5e-3)  # Euler at 1 ms over 2 s
    np.testing.assert_array_equal(gamma, gamma.T)


def test_equal_alphas_are_the_scalar_forgetting_of_7_88():
    # without data (φ = 0) Γ̇ = αΓ: Γ(t) = Γ(0) e^{αt}; each diagonal entry at its own α_i
    alpha = np.array([0.5, 2.0])
    theta, gamma, work, td, info = make_rls_state(np.zeros(2), [3.0, 5.0])
    inf = np.full(2, np.inf)
    for _ in range(1000):
        rls_step(theta, gamma, np.zeros(2), 0.0, DT, 0.0, alpha, np.inf, 0.0, np.ones(2), -inf,
                 inf, inf, True, work, td, info)
    np.testing.assert_allclose(np.diag(gamma), [3.0 * np.exp(0.5), 5.0 * np.exp(2.0)],
                               rtol=2e-3)


def _packed(settings):
    tmin = np.array([1000.0, 1000.0, 0.0, -1e4, 1e-10, -1e-3, -1e-3])
    tmax = np.array([9000.0, 1e5, 2000.0, 1e4, 1e-8, 1e-3, 1e-3])
    ep = est.params(settings, tmin, tmax, DT)
    es = est.STATE.zeros()
    est.set_initial(ep, es, np.array([7000.0, 16500.0, 120.0, 0.0, 1 / 7.5e8, 0.0, 0.0]))
    return ep, es


def _gamma1(es):
    return est.STATE.view(es, "rls1.gamma").reshape(4, 4).copy()


def _theta1(es):
    return est.STATE.view(es, "rls1.theta")


def test_reset_adds_gamma0_to_the_watched_parameter_only():
    s = estimator_preset("robust")
    cr = s.change_reset
    assert cr is not None and cr.threshold[0] == 150.0
    ep, es = _packed(s)
    g = np.array([[30.0, 2.0, 0.1, 0.0], [2.0, 200.0, 1.0, 0.0], [0.1, 1.0, 1.5, 0.2],
                  [0.0, 0.0, 0.2, 1.0]])
    est.STATE.view(es, "rls1.gamma")[:] = g.ravel()
    # the start hold: nothing fires before hold_s has passed
    _theta1(es)[0] += 1000.0
    est.change_reset(ep, es, DT, True)
    np.testing.assert_array_equal(_gamma1(es), g)
    es[est.S_CD_H] = 0.0  # hold over; the mean is where theta was
    est.STATE.view(es, "cd_mean")[:] = _theta1(es)
    _theta1(es)[0] += 149.0  # below the threshold: no reset
    est.change_reset(ep, es, DT, True)
    assert est.change_resets(es) == 0
    _theta1(es)[0] += 10.0  # beyond it
    est.change_reset(ep, es, DT, True)
    assert est.change_resets(es) == 1
    want = g.copy()
    want[0, 0] += s.estimator1.gamma0[0]  # Γ1[0, 0] += Γ1(0)[0, 0]; the rest kept
    np.testing.assert_array_equal(_gamma1(es), want)
    np.testing.assert_array_equal(est.STATE.view(es, "cd_mean"), _theta1(es))
    assert es[est.S_CD_H] == cr.hold_s
    # within the hold a second departure does not fire
    _theta1(es)[0] += 1000.0
    est.change_reset(ep, es, DT, True)
    assert est.change_resets(es) == 1


def _armed(settings):
    ep, es = _packed(settings)
    es[est.S_CD_H] = 0.0
    est.STATE.view(es, "cd_mean")[:] = _theta1(es)
    return ep, es


def test_veto_and_rate_limit_hold_the_reset():
    s = estimator_preset("robust")
    # the Coulomb estimate moving by more than the veto: a friction change, no mass reset
    ep, es = _armed(s)
    _theta1(es)[0] += 500.0
    _theta1(es)[2] += s.change_reset.veto[2] * 1.5
    g = _gamma1(es)
    est.change_reset(ep, es, DT, True)
    assert est.change_resets(es) == 0 and es[est.S_CD_H] == s.change_reset.hold_s
    np.testing.assert_array_equal(_gamma1(es), g)
    # a rate limit of (7.91) binding: a transient, no reset
    ep, es = _armed(s)
    est.STATE.view(es, "rls1.info")[1] = FLAG_RATE_LIMITED
    _theta1(es)[0] += 500.0
    est.change_reset(ep, es, DT, True)
    assert est.change_resets(es) == 0
    # gated (no update): the mean follows the estimate, nothing fires
    ep, es = _armed(s)
    _theta1(es)[0] += 500.0
    est.change_reset(ep, es, DT, False)
    assert est.change_resets(es) == 0
    np.testing.assert_array_equal(est.STATE.view(es, "cd_mean"), _theta1(es))


def test_thesis_estimator_has_no_change_reset():
    s = load_estimator()  # table 8.3
    assert s.change_reset is None and s.estimator1.alpha_per_parameter is None
    ep, _ = _packed(s)
    assert ep[est.E_CD_A] == 0.0  # the step never calls change_reset
    np.testing.assert_array_equal(est.PARAMS.view(ep, "rls1.alpha"), np.full(4, 0.979))


def test_bad_settings_name_the_field(tmp_path):
    src = estimator_preset("robust").model_dump()
    src["estimator1"]["alpha_per_parameter"] = [0.5, 0.979]  # 2 values for 4 parameters
    with pytest.raises(ValueError, match="alpha_per_parameter"):
        type(estimator_preset("robust")).model_validate(src)
    bad = tmp_path / "bad.toml"
    text = open(estimator_preset_path("robust")).read()
    bad.write_text(text.replace("tau_s = 2.0", "tau_s = -1.0"))
    with pytest.raises(ConfigError, match="tau_s"):
        load_estimator(bad)


@pytest.mark.parametrize("seed,load_mode,faster_than_plain", [
    (14, "force_controller", True), (14, "ideal", True), (17, "ideal", False)])
def test_mass_step_reconverges_within_5_s_on_a_held_out_seed(seed, load_mode,
                                                              faster_than_plain):
    # issue 10 item 6: after the +-2000 kg steps of mass_step (sine) the estimate is inside
    # the campaign's band (5 % of the change, 2 s hold) within 5 s. Seeds 14 and 17 were not
    # used to choose the settings (seeds 2-11 were); the same preset without the change reset
    # and the vector forgetting is slower on seed 14 (on 17, ideal, it is not: 3.22 against
    # 3.66 s up, but 4.71 against 1.49 s down). Seed 17, ideal load: 6.43 s up with the
    # reset's 1 s hold, 3.66 s with 2 s (measured; the preset's header).
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.campaign import CampaignOptions, case_metrics, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario("mass_step").model_copy(update={"seed": seed, "load_mode": load_mode})
    robust = estimator_preset("robust")
    plain = robust.model_copy(update={
        "change_reset": None,
        "estimator1": robust.estimator1.model_copy(update={"alpha_per_parameter": None})})
    times = {}
    for name, s in (("robust", robust), ("plain", plain)):
        res = hf.simulate(trajectory="sine", controller="iarc", scenario=sc,
                          iarc=iarc_options(CampaignOptions(estimator=s)))
        times[name] = [e["time_s"] for e in case_metrics(res, sc)["reconvergence"]["mass"]]
    assert all(t is not None and t <= 5.0 for t in times["robust"]), times
    if faster_than_plain:
        assert times["robust"][0] < times["plain"][0], times  # the up-step


def test_estimator_tuning_refuses_a_base_with_vector_forgetting():
    # the GA tunes the scalar alpha1..3 (table D.13); with alpha_per_parameter in the base
    # those would silently do nothing
    from hydraulic_ftc.tuning.problems import EstimatorProblem

    with pytest.raises(ConfigError, match="alpha_per_parameter"):
        EstimatorProblem(base_estimator="robust").validate()
