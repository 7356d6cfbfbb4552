"""Friction from constant-velocity runs (thesis app. C.1.1, eq. (C.4), table C.1.1)."""

from __future__ import annotations

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.identify import experiment as ex
from hydraulic_ftc.identify.fit import bench_for
from hydraulic_ftc.identify.friction import area_vector, identify_friction
from hydraulic_ftc.identify.recording import Recording

BENCH = load_bench()

# table C.1.1: F_c per direction, with the +-0.75 bar calibration extremes, and B
TABLE_C11 = {"positive": {"fc": 1384.0, "fc_min": 572.0, "fc_max": 2195.0, "b": 859.0},
             "negative": {"fc": 198.0, "fc_min": -613.0, "fc_max": 1010.0, "b": 7670.0}}


def _synthetic(fc_pos, b_pos, fc_neg, b_neg, speeds, offset_pa=0.0, stribeck=None):
    """Runs at constant speed whose pressures give exactly F = B v + F_c sign(v) (C.4):
    the force is put on p1 over a constant p2, p3, p4; 1 kHz, 1.5 s per run, 0.5 s rests."""
    a = area_vector(BENCH)
    dt = 1e-3
    xs, f = [0.0], []
    for v in list(speeds) + [-s for s in speeds]:
        sp = abs(v)
        fc, b = (fc_pos, b_pos) if v > 0 else (fc_neg, b_neg)
        ff = fc + b * sp + (stribeck(sp) if stribeck else 0.0)
        n_run, n_rest = 1500, 500
        xs += list(xs[-1] + v * dt * np.arange(1, n_run + 1))
        f += [np.sign(v) * ff] * n_run
        xs += [xs[-1]] * n_rest
        f += [0.0] * n_rest
    x = np.array(xs[1:])
    f = np.array(f)
    p2 = np.full_like(x, 80e5)
    p3 = np.full_like(x, 40e5)
    p4 = p3 * a[2] / -a[3]  # load force p3 A3 - p4 A4 = 0
    p1 = (f - a[1] * p2) / a[0]
    sig = {"x": x, "p1": p1 + offset_pa, "p2": p2 - offset_pa, "p3": p3 - offset_pa,
           "p4": p4 + offset_pa}
    return Recording(np.arange(len(x)) * dt, sig, "synthetic")


def test_calibration_sensitivity_is_the_table_c11_spread():
    """+-0.75 bar on all four pressures in the worst-case sense moves F_c by
    0.75 bar * (A1 + A2 + A3 + A4); table C.1.1: 2195 - 1384 = 811, 1384 - 572 = 812,
    1010 - 198 = 812, 198 - (-613) = 811 N."""
    res = identify_friction([_synthetic(1384, 859, 198, 7670, [0.05, 0.1, 0.18])], BENCH)
    for d in ("positive", "negative"):
        t = TABLE_C11[d]
        for spread in (t["fc_max"] - t["fc"], t["fc"] - t["fc_min"]):
            assert res.calibration_sensitivity_n == pytest.approx(spread, abs=1.5)


def test_regression_recovers_table_c11_values_per_direction_exactly():
    """Noise-free runs at +-[50:180] mm/s built from the table's values come back exactly;
    a worst-case +0.75 bar calibration offset shifts F_c by the sensitivity, not B (C.1.1:
    "an offset on the measured pressures only results in an offset of the average force")."""
    speeds = [0.05, 0.08, 0.11, 0.14, 0.18]
    res = identify_friction([_synthetic(1384, 859, 198, 7670, speeds)], BENCH)
    assert len(res.segments) == 10
    assert res.positive.coulomb_n == pytest.approx(1384, abs=0.5)
    assert res.positive.viscous_ns_m == pytest.approx(859, rel=1e-3)
    assert res.negative.coulomb_n == pytest.approx(198, abs=0.5)
    assert res.negative.viscous_ns_m == pytest.approx(7670, rel=1e-3)
    off = identify_friction([_synthetic(1384, 859, 198, 7670, speeds, offset_pa=0.75e5)], BENCH)
    assert off.positive.coulomb_n - res.positive.coulomb_n == pytest.approx(
        res.calibration_sensitivity_n, abs=1.0)
    assert off.positive.viscous_ns_m == pytest.approx(859, rel=1e-3)
    assert not res.positive.stribeck["determined"]  # no slow runs: not claimed


def test_stribeck_is_reported_only_when_slow_runs_support_it():
    speeds = [0.004, 0.007, 0.012, 0.05, 0.1, 0.18]
    with_s = identify_friction([_synthetic(300, 9000, 300, 9000, speeds,
                                           stribeck=lambda v: 400 * np.exp(-(v / 0.006) ** 2))],
                               BENCH, min_speed_m_s=0.002)
    s = with_s.positive.stribeck
    assert s["determined"] and s["stribeck_force_n"] == pytest.approx(400, rel=0.1)
    without = identify_friction([_synthetic(300, 9000, 300, 9000, speeds)], BENCH,
                                min_speed_m_s=0.002)
    assert not without.positive.stribeck["determined"]


def test_one_speed_per_direction_is_not_enough():
    res = identify_friction([_synthetic(300, 9000, 300, 9000, [0.1])], BENCH)
    assert not res.determined
    assert "not determined" in res.positive.note


def test_friction_experiment_on_a_bench_with_more_coulomb_friction():
    """Truth test: the simulator's closed loop runs the C.1 experiment on a bench with
    Coulomb friction +30 % (260 N), sensor noise on; the regression finds it."""
    truth = bench_for(BENCH, {"coulomb_friction_n": 260.0})
    traj = ex.friction_experiment(BENCH)  # +-50, 80, 110, 140, 180 mm/s
    res = hf.simulate(truth, trajectory=traj, noise=True, seed=11)
    from hydraulic_ftc.identify.recording import _assemble

    sig = {k: (k, res[f"{k}_meas"]) for k in ("x", "p1", "p2", "p3", "p4")}
    rec = _assemble("sim", res["t"], sig)
    fr = identify_friction([rec], BENCH)
    for d in (fr.positive, fr.negative):
        assert d.n_runs >= 5
        assert d.coulomb_n == pytest.approx(260.0, abs=40.0)  # tolerance +-15 %
        assert d.viscous_ns_m == pytest.approx(18000.0, rel=0.03)
        assert d.coulomb_ci95_n < 80.0
    assert fr.combined()["coulomb_friction_n"] == pytest.approx(260.0, abs=30.0)
