"""Estimator 1 with the pressure transducers' lag matched on its velocity channels (issue 10).

Source of the expected numbers: the regression model (7.74)/(7.77),
y1 = p1 A1 - p2 A2 = theta1 x2' + theta2 x2 + theta3 S(x2) - theta4, and the transducers'
first-order lag of ch. 11 (10-90 % rise time 4 ms, tau_p = 4 ms / ln 9, the bench's
sensors.pressure_rise_time_ms). A lag on y1 alone gives y1_meas = y1 - tau_p y1' + O(tau_p^2),
and y1' contains theta2 x2'': on a sine the least-squares mass comes out low by tau_p theta2
(= 1.82 ms x 18000 Ns/m = 33 kg). The same lag on the velocity channels removes it.
Synthetic, noise-free data, so the estimates must converge to the model's values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.config.derived import pressure_time_constant
from hydraulic_ftc.config.presets import estimator_preset, iarc_settings
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control.iarc import law_params
from hydraulic_ftc.physics import indices as ix

DT = 1e-3
M, B, FC, KC = 6525.0, 18000.0, 200.0, 5e-3  # table 11.1's plant: bench 25 kg + 6500 kg
AMP, F0 = 0.035, 0.5  # the campaign's sine (ch. 11.3.2): 35 mm at 0.5 Hz


def _mass_estimate(match: bool, seconds: float = 40.0) -> float:
    bench = load_bench()
    p = plant_params(bench)
    s = iarc_settings()
    lo, hi = s.bounds.si()
    lp = law_params(s, p)
    tau = pressure_time_constant(bench.sensors.pressure_rise_time_ms * 1e-3)
    settings = estimator_preset("robust").model_copy(update={"match_pressure_lag": match})
    ep = est.params(settings, lo, hi, DT, tau)
    es, ew = est.STATE.zeros(), est.SCRATCH.zeros()
    theta0 = np.array([7000.0, 16500.0, 120.0, 0.0, 1 / 7.5e8, 0.0, 0.0])  # table 11.1
    est.set_initial(ep, es, theta0)
    a_lag = -math.expm1(-DT / tau)
    w = 2 * math.pi * F0
    a1, a2, p2 = p[ix.A1], p[ix.A2], 80e5
    y = np.zeros(ix.N_MEAS)
    y[ix.Y_PS], y[ix.Y_PT] = 180e5, 1e5
    th, dth, eps = np.zeros(7), np.zeros(7), np.zeros(3)
    p1m = None
    for k in range(int(round(seconds / DT))):
        t = k * DT
        x, v, acc = AMP * math.sin(w * t), AMP * w * math.cos(w * t), -AMP * w * w * math.sin(w * t)
        f = M * acc + B * v + FC * math.tanh(v / KC)  # (7.74) with theta4 = 0
        p1 = (f + p2 * a2) / a1
        p1m = p1 if p1m is None else p1m + a_lag * (p1 - p1m)  # the transducer's lag
        y[ix.Y_POS], y[ix.Y_VEL], y[ix.Y_P1], y[ix.Y_P2] = x, v, p1m, p2
        if k == 0:
            est.init_state(ep, es, ew, y, lp)
        est.step(ep, es, ew, y, 0.0, lp, DT, th, dth, eps, np.ones(1), 0.0, 0.0)
    return float(th[0]), tau


def test_lag_on_y1_alone_biases_the_mass_low_by_tau_b():
    m_hat, tau = _mass_estimate(match=False)
    assert m_hat - M == pytest.approx(-tau * B, rel=0.3)  # -33 kg, the first-order bias


def test_matched_lag_removes_the_bias():
    m_hat, tau = _mass_estimate(match=True)
    assert abs(m_hat - M) < 0.15 * tau * B  # < 5 kg of 6525


def test_default_matches_the_lag():
    assert estimator_preset("robust").match_pressure_lag
    assert not estimator_preset("cutoff_4hz").match_pressure_lag  # the thesis's estimator
