"""The test valve's flow-gain estimate (config.estimator.FlowGainEstimate, issue 10).

The thesis's continuity equations (7.2)-(7.3) take the valve flow from the controller's bench.
A plant whose valve passes kappa x that flow leaves (1 - kappa) Q A / V in y2, y3 (7.71)-(7.72);
estimators 2 and 3 then carry theta8 = 1 - kappa with regressor (Q A / V)_f, and the law's
valve inversion (7.56)-(7.58) divides by kappa_hat kq. Reference figures: the same controller
built from the plant's own bench (an oracle for the flow gain, bench/limits_diagnosis.py).
"""

import functools

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config.estimator import FlowGainEstimate
from hydraulic_ftc.config.presets import estimator_preset
from hydraulic_ftc.config.scenario import apply_mismatch, load_scenario
from hydraulic_ftc.control import iarc as law
from hydraulic_ftc.control.settings import iarc_options
from hydraulic_ftc.errors import ConfigError


@functools.cache
def _run(kappa: float, estimate: bool, oracle: bool = False, seed: int = 11,
         start_factor: float | None = None):
    """nominal, sine, 10 s, emulated load, noise; the plant's flow gain kappa x the bench's.
    ``start_factor`` None: the preset's (FlowGainEstimate.start_factor)."""
    b0 = hf.load_bench()
    plant = apply_mismatch(b0, {"test_valve_flow_gain_factor": kappa})
    est = estimator_preset("robust")
    if not estimate:
        est = est.model_copy(update={"flow_gain": None})
    elif start_factor is not None:
        fg = est.flow_gain.model_copy(update={"start_factor": start_factor})
        est = est.model_copy(update={"flow_gain": fg})
    sc = load_scenario("nominal").model_copy(update={"seed": seed,
                                                     "load_mode": "force_controller"})
    r = hf.simulate(trajectory="sine", duration=10.0, controller="iarc", scenario=sc,
                    iarc=iarc_options(estimator=est), noise=True, bench=plant,
                    controller_bench=plant if oracle else b0)
    e = r["x_ref"] - r["x"]
    return 1e3 * float(np.sqrt(np.mean(e ** 2))), np.asarray(r["flow_gain_hat"])


def test_the_default_estimates_the_flow_gain():
    assert estimator_preset("robust").flow_gain is not None
    assert estimator_preset("table_8_3").flow_gain is None  # the thesis: kq taken as exact


def test_without_the_estimate_kappa_hat_stays_one():
    rms, k = _run(0.85, estimate=False)
    assert np.all(k == 1.0)
    assert rms > 0.15  # measured 0.209 mm: the tail of the Monte Carlo study


@pytest.mark.parametrize("kappa", [0.85, 1.15])
def test_a_wrong_flow_gain_is_estimated_and_most_of_its_error_removed(kappa):
    rms_off, _ = _run(kappa, estimate=False)
    rms_on, k = _run(kappa, estimate=True)
    rms_oracle, _ = _run(kappa, estimate=False, oracle=True)
    # the estimate moves from 1 towards kappa by more than half the way (measured 0.879 for
    # 0.85, 1.133 for 1.15; on the exact plant 1.025, from the unmodelled spool dynamics:
    # docs/iarc.md)
    assert abs(k[-1] - kappa) < 0.5 * abs(1.0 - kappa)
    # and most of the tracking error goes (measured 0.208 -> 0.051, 0.144 -> 0.045 mm,
    # the oracle 0.033 mm)
    assert rms_on < 0.5 * rms_off
    assert rms_on < 3.0 * rms_oracle


def test_on_the_exact_plant_the_estimate_costs_little():
    rms_off, _ = _run(1.0, estimate=False)
    rms_on, k = _run(1.0, estimate=True)
    assert abs(k[-1] - 1.0) < 0.05  # measured 1.025
    assert rms_on < 1.2 * rms_off  # measured 0.0325 vs 0.0329 mm


def test_the_law_divides_the_valve_flow_by_kappa():
    """(7.56)-(7.58): u = Q_L / (kappa kq (...)); at kappa = 1 the thesis's law bit for bit."""
    from hydraulic_ftc.config import load_bench, plant_params
    from hydraulic_ftc.config.presets import iarc_settings

    lp = law.law_params(iarc_settings(), plant_params(load_bench()))
    th = np.array([6525.0, 16500.0, 120.0, 0.0, 1 / 7e8, 0.0, 0.0])
    dth = np.zeros(7)
    r = np.array([0.01, 0.05, 0.2, 0.0])
    out1, out2, out3 = (np.zeros(law.N_LO) for _ in range(3))
    args = (0.0102, 0.049, 80e5, 100e5, 180e5, 1e5, r)
    u_thesis = law.iarc_law(lp, th, dth, *args, out1)
    u1 = law.iarc_law(lp, th, dth, *args, out2, 1.0)
    u085 = law.iarc_law(lp, th, dth, *args, out3, 0.85)
    assert u1 == u_thesis
    assert u085 == pytest.approx(u_thesis / 0.85, rel=1e-12)
    assert out3[law.LO_QL] == out1[law.LO_QL]  # the same desired flow, a larger opening


def test_bad_flow_gain_settings_name_the_field():
    with pytest.raises(ValueError, match="factor_min"):
        FlowGainEstimate(gamma0=[1.0, 1.0], theta_dot_max=1.0, factor_min=1.2)
    with pytest.raises(ValueError, match="gamma0"):
        FlowGainEstimate(gamma0=[1.0], theta_dot_max=1.0)
    with pytest.raises(ValueError, match="start_factor"):
        FlowGainEstimate(gamma0=[1.0, 1.0], theta_dot_max=1.0, start_factor=0.5)
    base = estimator_preset("robust").model_dump()
    base["flow_gain"]["factor_max"] = 0.9
    from hydraulic_ftc.config.estimator import EstimatorSettings
    from hydraulic_ftc.config.loader import validate_dict

    with pytest.raises(ConfigError, match="factor_max"):
        validate_dict(EstimatorSettings, base, source="test")


def test_theta8_gain_decays_like_least_squares():
    """iarc_estimator.g8_decay is one step of the least-squares gain update (7.89)
    without forgetting for theta8's diagonal entry, dg/dt = -g^2 phi8^2 / (1 + nu phi' Gamma
    phi), held at its floor gamma0 once it gets there. Reference: scipy solve_ivp of the same
    ODE; the regressors are of the size of the nominal sine (s x3f ~ 2e5 N/s, A1/V1 = 1.8 1/m,
    Q1 A1/V1 ~ 7e-4 m2/s), the gains the `robust` preset's."""
    from scipy.integrate import solve_ivp

    from hydraulic_ftc.control.iarc_estimator import g8_decay

    nu, dt = 0.010, 1e-3
    phi = np.array([2.0e5, 1.8, 7.0e-4])
    g11, g22, floor = 4.84e-11, 10.35, 5.4e6
    g_start = 100.0 * floor

    def rhs(_t, y):
        q = g11 * phi[0] ** 2 + g22 * phi[1] ** 2 + y[0] * phi[2] ** 2
        return [-y[0] ** 2 * phi[2] ** 2 / (1.0 + nu * q)]

    t_end = 2.0
    n = int(round(t_end / dt))
    ref = solve_ivp(rhs, (0.0, t_end), [g_start], rtol=1e-10, atol=1e-3,
                    t_eval=dt * np.arange(1, n + 1)).y[0]
    g, out = g_start, np.empty(n)
    for k in range(n):
        g = g8_decay(g, floor, np.diag([g11, g22, g]).ravel(), phi, nu, dt)
        out[k] = g
    above = ref > 1.05 * floor
    assert above[:100].all() and not above[-100:].any()  # it reaches the floor within 2 s
    # the information-form step (exact for q held over a sample) against the ODE: within
    # 2 % while it decays (q, taken at the start of each 1 ms sample, moves with g; measured
    # 1.2 % at most, in the first 20 ms)
    np.testing.assert_allclose(out[above], ref[above], rtol=0.02)
    assert np.all(out[~above] <= 1.05 * floor) and out[-1] == floor  # held at gamma0
    assert np.all(np.diff(out) <= 0.0)
    # at or below the floor it is the floor: the constant-gain estimator of start_factor 1
    assert g8_decay(floor, floor, np.diag([g11, g22, floor]).ravel(), phi, nu, dt) == floor


def test_a_large_start_gain_learns_the_flow_gain_sooner():
    """FlowGainEstimate.start_factor (issue 10, Monte Carlo tail): theta8 starts at
    start_factor x gamma0 and slows to gamma0 by the least-squares update. On a plant at
    0.85 x the flow gain the first seconds, while the estimate is still far, carry most of
    the error of a 10 s run (measured by window, start_factor 1, before the valve-leakage
    model: 0-1 s 0.052, 1-2 s 0.190, 5-10 s 0.043 mm). Compared with the same estimator at
    start_factor 1."""
    sf = estimator_preset("robust").flow_gain.start_factor
    assert sf > 1.0
    for kappa in (0.85, 1.15):
        rms_slow, k_slow = _run(kappa, estimate=True, start_factor=1.0)
        rms_fast, k_fast = _run(kappa, estimate=True)
        # kappa_hat after 2 s nearer kappa (measured 0.932 -> 0.909 at 0.85, 1.051 -> 1.100
        # at 1.15)
        assert abs(k_fast[1999] - kappa) < abs(k_slow[1999] - kappa) - 0.01
        assert rms_fast < 0.85 * rms_slow  # measured 0.0735 -> 0.0507, 0.0594 -> 0.0445 mm
        # the gain has decayed to gamma0 by the end: the same kappa_hat within 0.01
        # (measured 0.879 / 0.879, 1.126 / 1.133)
        assert abs(k_fast[-1] - k_slow[-1]) < 0.01
    rms_slow, _ = _run(1.0, estimate=True, start_factor=1.0)
    rms_fast, _ = _run(1.0, estimate=True)
    assert rms_fast < 1.05 * rms_slow  # on the exact plant: measured 0.0330 -> 0.0325 mm


def test_without_a_velocity_sensor_the_flow_gain_is_held():
    """theta8 is identified from the balance of valve flow and measured piston velocity in
    (7.2)-(7.3); once the velocity is the observer's (sensor failed, issue 13) it is held at
    its last value, and estimators 2 and 3 go on with theta5 and the leak."""
    b0 = hf.load_bench()
    plant = apply_mismatch(b0, {"test_valve_flow_gain_factor": 0.85})
    sc = load_scenario("velocity_sensor_failure")
    t_f = sc.sensor_faults.velocity_fails_at_s
    r = hf.simulate(controller="iarc", scenario=sc, iarc=iarc_options(), bench=plant,
                    controller_bench=b0)
    t, k = r["t"], np.asarray(r["flow_gain_hat"])
    i_f = int(np.searchsorted(t, t_f))
    assert k[i_f - 1] < 0.95  # it had moved towards 0.85 while the sensor worked
    after = k[i_f + 1:]
    assert np.all(after == after[0]) and abs(after[0] - k[i_f - 1]) < 1e-3
    assert np.all(np.isfinite(r["theta6_hat"][i_f:]))
    assert np.ptp(r["theta6_hat"][i_f:]) > 0.0  # the leak estimate still runs


def test_the_campaign_reports_kappa_hat():
    """campaign.json carries the final flow-gain factor estimate per case and the decimated
    series for the estimates figure; 1 exactly with the thesis's estimator."""
    from hydraulic_ftc.analysis.campaign import CampaignOptions, run_case

    for est, moves in (("robust", True), ("table_8_3", False)):
        r = run_case(("nominal", "sine", CampaignOptions(estimator=est, duration_s=10.0)))
        k = r["metrics"]["final_flow_gain_factor"]
        assert (k != 1.0) == moves and 0.7 <= k <= 1.3
        assert np.all((r["series"]["flow_gain_hat"] != 1.0)[-10:] == moves)
