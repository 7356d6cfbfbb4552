"""The default estimator (`robust`) estimates the leakage while the rod stands still (issue 10).

Source of the expected values: the continuity equations of the thesis, (7.2)-(7.3), in the
estimator's parametrisation (7.75)-(7.76), (7.78)-(7.79):

    theta5 p1' V1 = Q1 - A1 x2 - D21n,    theta5 p2' V2 = Q2 + A2 x2 + D22n.

With the rod at rest (x2 = 0) and steady pressures (p1' = p2' = 0) they give D21n = Q1 and
D22n = -Q2: the valve flows that hold the pressures are the leak, and the leakage regressors
A1/V1, A2/V2 do not vanish, so theta6 and theta7 are identifiable without motion. Q1, Q2 are
the valve orifice flows (5.16)-(5.20) at the held opening plus, with the default
``valve_leakage_model``, the valve's own laminar leakage (C.2.1): the estimator's valve model
is then the plant's (physics.rig.chamber_flows).

The thesis gates all three estimators on motion (ch. 11.3.1: "anti-wind up ... prevents it from
updating parameters when the velocity and/or acceleration are equal to zero"); on the pulse,
which stands still half of the time while the leak flows, that left the leakage pulse at
3.8 x the nominal RMS (docs/tuning.md "Leakage estimation at standstill").
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.config.presets import estimator_preset, iarc_settings
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control.iarc import law_params
from hydraulic_ftc.control.settings import iarc_options
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import valve_flows, valve_leakage

DT = 1e-3
L_MIN = 1e-3 / 60.0


def _hold_at_rest(settings, seconds=2.0, u=-0.02, p1=80e5, p2=100e5, ps=180e5, pt=1e5):
    """Run the estimator on a rod at rest with the valve held at ``u``; returns
    (theta_hat history, expected D21n, expected D22n, theta_hat(0), gate flags)."""
    p = plant_params(load_bench())
    s = iarc_settings()
    lo, hi = s.bounds.si()
    lp = law_params(s, p)
    ep = est.params(settings, lo, hi, DT)
    es = est.STATE.zeros()
    ew = est.SCRATCH.zeros()
    theta0 = 0.5 * (lo + hi)
    theta0[5] = theta0[6] = 0.0
    est.set_initial(ep, es, theta0)
    y = np.zeros(ix.N_MEAS)
    y[ix.Y_POS], y[ix.Y_VEL] = 0.0, 0.0
    y[ix.Y_P1], y[ix.Y_P2], y[ix.Y_PS], y[ix.Y_PT] = p1, p2, ps, pt
    est.init_state(ep, es, ew, y, lp)
    th, dth, eps = np.zeros(7), np.zeros(7), np.zeros(3)
    hist, gate = [], []
    for _ in range(int(round(seconds / DT))):
        gate.append(est.step(ep, es, ew, y, u, lp, DT, th, dth, eps, np.ones(1), 0.0, 0.0))
        hist.append(th.copy())
    q1, q2 = valve_flows(u, p1, p2, ps, pt, p[ix.KQ_T], p[ix.DP_TR])
    assert s.valve_leakage_model  # the default: the valve's own leakage is in its model
    q1 += valve_leakage(p[ix.KLEAK_T], p1, ps, pt)
    q2 += valve_leakage(p[ix.KLEAK_T], p2, ps, pt)
    return np.array(hist), q1, -q2, theta0, np.array(gate)


def test_default_estimates_the_leak_with_the_rod_at_rest():
    hist, d21n, d22n, theta0, gate = _hold_at_rest(estimator_preset("robust"))
    assert d21n < -0.5 * L_MIN and d22n < -0.5 * L_MIN  # a leak of ~1 L/min each, in range
    assert np.all(gate == 0.0)  # estimator 1 (mass, friction) stays gated at rest
    np.testing.assert_allclose(hist[-1, :4], theta0[:4], rtol=0, atol=0)
    # D21n = Q1, D22n = -Q2 (7.2)-(7.3) at rest, to 2 %
    assert hist[-1, 5] == pytest.approx(d21n, rel=0.02)
    assert hist[-1, 6] == pytest.approx(d22n, rel=0.02)
    # the design rule puts the estimate's rate at the SVF cut-off (4 Hz, tau = 40 ms): with
    # the filter's own settling (~0.3 s) the estimate is there well within 1 s
    assert hist[999, 5] == pytest.approx(d21n, rel=0.05)
    assert hist[999, 6] == pytest.approx(d22n, rel=0.05)


def test_thesis_gating_holds_the_leak_estimates_at_rest():
    # the same settings with the thesis's gating of all three estimators (ch. 11.3.1)
    gated = estimator_preset("robust").model_copy(update={"flow_velocity_gate_mm_s": None})
    hist, d21n, d22n, theta0, _ = _hold_at_rest(gated)
    assert np.all(hist[:, 5] == theta0[5]) and np.all(hist[:, 6] == theta0[6])
    # and the table 8.3 / cutoff_4hz preset (no flow gate given) behaves the same
    hist2, *_ = _hold_at_rest(estimator_preset("cutoff_4hz"))
    assert np.all(hist2[:, 5] == theta0[5]) and np.all(hist2[:, 6] == theta0[6])


@functools.cache
def _rms(scenario, load_mode):
    sc = load_scenario(scenario).model_copy(update={"load_mode": load_mode})
    res = hf.simulate(controller="iarc", scenario=sc, trajectory="pulse", iarc=iarc_options())
    return res.summary()["rms_position_error_mm"]


@pytest.mark.parametrize("load_mode", ["force_controller", "ideal"])
def test_leakage_on_the_pulse_within_1_5_x_nominal(load_mode):
    # issue 10: "each fault <= 1.5x nominal after re-estimation, both load modes"; measured
    # 0.0764 / 0.0519 mm (emulated) and 0.0757 / 0.0512 mm (real 6.5 t inertia); before
    # (leak estimates gated, table 8.3 rates): 0.223 / 0.059 mm, 3.8 x
    assert _rms("leakage", load_mode) <= 1.5 * _rms("nominal", load_mode)
