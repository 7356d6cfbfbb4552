"""The test valve's laminar leakage in the controller's valve model (issue 10, long runs).

The plant model has the MOOG D633's internal leakage, C.2.1: 1.2 L/min at 140 bar, one land
from supply and one to tank per port, k (ps - p) - k (p - pt) into each chamber
(physics.rig.chamber_flows). The thesis's law inverts (7.56)-(7.58) and its estimator computes
y2, y3 (7.71)-(7.72) with the orifice flows alone. With ``IarcSettings.valve_leakage_model``
(the default) both use the plant's valve model: the leak the valve itself passes no longer
has to be taken up by the leak estimates theta6, theta7 (which then read the *fault* leak), and
theta5 no longer drifts away from the oil's bulk modulus on long runs (docs/iarc.md
"Valve leakage").

References: the plant's own chamber_flows (an independent code path, the simulator's), the
bench's 7000 bar oil (configs/aau_bench.toml) for beta_hat.
"""

import dataclasses
import functools

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control import iarc as law
from hydraulic_ftc.control.settings import iarc_options
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import chamber_flows

L_MIN = 1e-3 / 60.0


def _law_and_plant_flow(model: bool, p1, p2, ps=180e5, pt=1e5):
    """(q_l the law wants, the A/V-weighted flow the plant's valve delivers at the law's u)."""
    p = plant_params(load_bench())
    lp = law.law_params(iarc_settings(gains="robust", valve_leakage_model=model), p)
    th = np.array([6525.0, 16500.0, 120.0, 0.0, 1 / 7e8, 0.0, 0.0])
    out = np.zeros(law.N_LO)
    x1 = 0.0102
    u = law.iarc_law(lp, th, np.zeros(7), x1, 0.049, p1, p2, ps, pt,
                     np.array([0.01, 0.05, 0.2, 0.0]), out)
    assert abs(u) < 1.0  # inside the valve range: the plant's valve follows the command
    s = np.zeros(ix.N_STATE)
    s[ix.P1], s[ix.P2], s[ix.XV_T] = p1, p2, u
    s[ix.P3] = s[ix.P4] = 50e5
    sched = np.zeros(ix.N_SCHED)
    sched[ix.S_PS], sched[ix.S_PT] = ps, pt
    q = np.zeros(4)
    chamber_flows(s, sched, p, q)  # no fault orifices; relief valves closed at these pressures
    a1v1 = p[ix.A1] / (p[ix.V01] + p[ix.A1] * x1)
    a2v2 = p[ix.A2] / (p[ix.V02] - p[ix.A2] * x1)
    return out[law.LO_QL], a1v1 * q[0] - a2v2 * q[1]


@pytest.mark.parametrize("p1, p2", [(80e5, 100e5), (120e5, 60e5), (30e5, 150e5)])
def test_the_law_inverts_the_plants_valve(p1, p2):
    q_l, delivered = _law_and_plant_flow(True, p1, p2)
    assert delivered == pytest.approx(q_l, rel=1e-9)
    # the thesis's inversion misses the leak: by k (A1/V1 (ps + pt - 2 p1) - A2/V2 (...))
    q_l0, delivered0 = _law_and_plant_flow(False, p1, p2)
    p = plant_params(load_bench())
    assert p[ix.KLEAK_T] == pytest.approx(1.2 * L_MIN / 140e5, rel=1e-12)  # C.2.1
    assert abs(delivered0 - q_l0) > 1e-3 * abs(q_l0)  # measured 1.3-1.4 % of q_l here


def test_without_the_model_the_law_is_the_thesis_bit_for_bit():
    p = plant_params(load_bench())
    on = law.law_params(iarc_settings(valve_leakage_model=True), p)
    off = law.law_params(iarc_settings(valve_leakage_model=False), p)
    assert on[law.IP_KLEAK] == p[ix.KLEAK_T] and off[law.IP_KLEAK] == 0.0
    np.testing.assert_array_equal(np.delete(on, law.IP_KLEAK), np.delete(off, law.IP_KLEAK))


@functools.cache
def _long_run(model: bool, seconds: float = 240.0):
    """nominal, sine, emulated load, no noise (the drift is not noise), the exact plant."""
    opt = iarc_options()
    opt = dataclasses.replace(opt, settings=opt.settings.model_copy(
        update={"valve_leakage_model": model}))
    sc = load_scenario("nominal").model_copy(update={"load_mode": "force_controller"})
    r = hf.simulate(trajectory="sine", duration=seconds, controller="iarc", scenario=sc,
                    iarc=opt, noise=False)
    t = r["t"]
    late = t > seconds - 60.0
    e = (r["x_ref"] - r["x"])[late]
    return (1e3 * float(np.sqrt(np.mean(e ** 2))),
            float(np.mean(r["theta6_hat"][late])) / L_MIN,
            float(np.mean(r["theta7_hat"][late])) / L_MIN,
            1e-5 / float(r["theta5_hat"][-1]))


def test_the_leak_estimates_read_the_fault_leak_only():
    """No fault leak on the nominal plant: with the valve's own leakage in the model the leak
    estimates settle near 0 (measured 0.009 / -0.025 L/min over the fourth minute); without
    it they carry the valve's leakage (measured -0.256 / -0.186 L/min; 1.2 L/min at 140 bar,
    C.2.1, over the ~25 bar that drive each port's two lands at the sine's pressures)."""
    _, d21_on, d22_on, _ = _long_run(True)
    _, d21_off, d22_off, _ = _long_run(False)
    assert abs(d21_on) < 0.06 and abs(d22_on) < 0.06
    assert d21_off < -0.15 and d22_off < -0.12


def test_beta_hat_does_not_drift_away_on_a_long_run():
    """Over 4 min of the sine the thesis's valve model drives beta_hat from 7500 bar (table
    11.1) away from the oil's 7000 bar (measured 8026 bar after 4 min) and the error up
    (0.049 mm RMS over the fourth minute; 0.028 mm over the first); with the valve leakage
    modelled beta_hat stays nearer 7000 (measured 7631 bar; it turns back towards 7000 after
    about 4 min, 7196 bar at 10 min) and the error is 0.034 mm over the fourth minute."""
    rms_on, _, _, beta_on = _long_run(True)
    rms_off, _, _, beta_off = _long_run(False)
    assert abs(beta_on - 7000.0) < abs(beta_off - 7000.0) - 200.0
    assert rms_on < 0.8 * rms_off
