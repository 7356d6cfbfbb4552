"""Sensor model of ch. 10 / 11 (intro) and app. E.2.1."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import bench_with, load_bench


@pytest.fixture(scope="module")
def tight_bench():
    b = load_bench()
    return bench_with(b, test_valve={"leakage_l_min": 0.0}, load_valve={"leakage_l_min": 0.0})


def _hold(bench, duration, noise=True, inputs=None, u=None, seed=0):
    traj = tr.constant(duration=duration)
    if u is None:
        u = np.zeros((len(traj.t), 2))
    return hf.simulate(bench, trajectory=traj, controller="open_loop", valve_profile=u,
                       noise=noise, inputs=inputs, seed=seed)


def test_noise_standard_deviations(tight_bench):
    """11 intro: sigma_x 0.1 mm, sigma_v 5 mm/s, p_test 0.75 bar, p_load 1.2 bar."""
    res = _hold(tight_bench, 8.0)
    expect = {"x": 0.1e-3, "v": 5e-3, "p1": 0.75e5, "p2": 0.75e5, "p3": 1.2e5, "p4": 1.2e5}
    for c, sigma in expect.items():
        err = res[f"{c}_meas"] - res[c]
        assert abs(np.mean(err)) < 0.05 * sigma  # zero mean
        assert np.std(err) == pytest.approx(sigma, rel=0.04)


def test_pressure_lag_rise_time(tight_bench):
    """10: transducer response time 4 ms, emulated as a first-order lag (10-90 % rise)."""
    traj = tr.constant(duration=0.3)
    ps = np.where(traj.t < 0.1, 180e5, 150e5)
    res = _hold(tight_bench, 0.3, noise=False, inputs={"ps": ps})
    y = res["ps_meas"]
    t = res["t"]
    frac = (180e5 - y) / 30e5
    t10 = t[np.argmax(frac >= 0.1)]
    t90 = t[np.argmax(frac >= 0.9)]
    assert t90 - t10 == pytest.approx(4e-3, abs=1.01e-3)  # 1 kHz sampling resolution
    # exact first-order response at the samples: 1 - exp(-t / tau), tau = 4 ms / ln 9
    tau = 4e-3 / math.log(9)
    k = np.searchsorted(t, 0.1)
    for j in range(1, 10):
        assert frac[k + j] == pytest.approx(1 - math.exp(-j * 1e-3 / tau), abs=1e-9)


def test_one_sample_control_delay(tight_bench):
    """10: the command computed at sample k is applied from sample k + 1."""
    traj = tr.constant(duration=0.05)
    u = np.zeros((len(traj.t), 2))
    u[20:, 0] = 0.1
    res = _hold(tight_bench, 0.05, noise=False, u=u)
    assert res["u_t_cmd"][20] == 0.1 and res["u_t"][20] == 0.0
    assert res["u_t"][21] == 0.1
    # and a delay of 3 samples when configured so
    b3 = bench_with(tight_bench, sensors={"control_delay_samples": 3})
    res3 = _hold(b3, 0.05, noise=False, u=u)
    assert res3["u_t"][22] == 0.0 and res3["u_t"][23] == 0.1


def test_velocity_from_filtered_position():
    """E.2.1: velocity from position through a 2nd-order filter with corners 15 and 5 Hz.

    On the 0.5 Hz sine (11.3.2) the steady-state gain from true to derived velocity is the
    continuous filter's |H(j w)| / w = 1 / sqrt((1 + (w/w1)^2)(1 + (w/w2)^2)).
    """
    b = bench_with(load_bench(), sensors={"velocity_from_position": True})
    res = hf.simulate(b, trajectory="sine", duration=12.0, noise=False)
    m = res["t"] > 6.0
    w = 2 * math.pi * 0.5
    gain = 1 / math.sqrt((1 + (w / (2 * math.pi * 15)) ** 2) * (1 + (w / (2 * math.pi * 5)) ** 2))
    ratio = np.std(res["v_meas"][m]) / np.std(res["v"][m])
    assert ratio == pytest.approx(gain, rel=0.01)
    # with noise the derived velocity is much quieter than raw differencing of 0.1 mm noise
    resn = hf.simulate(b, trajectory="sine", duration=12.0, noise=True)
    raw = np.diff(resn["x_meas"]) / 1e-3
    raw_err = raw - np.diff(resn["x"]) / 1e-3
    assert np.std(resn["v_meas"][m] - res["v_meas"][m]) < 0.1 * np.std(raw_err)
