"""Honest intervals and V/beta reporting of the simulation-error fit (issue 23).

Fast: the covariance on a synthetic linear regression with AR(1) residuals, the chamber
capacitance and the refusal rule on constructed estimates, the friction without interval.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from hydraulic_ftc.config import load_bench
from hydraulic_ftc.config.derived import chamber_volumes_at_zero
from hydraulic_ftc.identify import fit as ft
from hydraulic_ftc.identify.friction import identify_friction

BENCH = load_bench()


def _ar1_regression(rng, n_win=40, n_per=150, phi=0.95):
    """y = X b + e: a constant and a slow regressor, e AR(1) (phi) inside each window and
    independent between windows, as the replay residuals (restarted each window)."""
    m = n_win * n_per
    t = np.arange(n_per) / n_per
    X = np.column_stack([np.ones(m), np.tile(np.sin(np.pi * t), n_win)
                         * rng.normal(1.0, 0.3, n_win).repeat(n_per)])
    z = rng.normal(size=(n_win, n_per))
    z[:, 0] /= np.sqrt(1 - phi**2)  # stationary start in every window
    e = (lfilter([1.0], [1.0, -phi], z, axis=1) * np.sqrt(1 - phi**2)).ravel()
    return X, e, np.repeat(np.arange(n_win), n_per)


def test_window_sandwich_covers_on_ar1_residuals_where_the_independent_formula_does_not():
    """Issue 23, honest intervals: residuals correlated within windows (AR(1), phi 0.95)
    make s^2 (J^T J)^-1 far too narrow (coverage well below 95 %); the cluster-robust
    sandwich over windows the fit now reports covers the truth in ~95 % of 300 draws."""
    rng = np.random.default_rng(23)
    truth = np.array([1.0, -0.5])
    cov_sand, cov_ind, n = np.zeros(2), np.zeros(2), 300
    for _ in range(n):
        X, e, g = _ar1_regression(rng)
        y = X @ truth + e
        b = np.linalg.lstsq(X, y, rcond=None)[0]
        r = X @ b - y  # residuals as the fit's (model - measured); J = X
        s2 = float(r @ r) / (len(r) - 2)
        ci_ind = 1.96 * np.sqrt(np.diag(ft._covariance(X, s2)))
        cov, q = ft._sandwich(X, r, g)
        ci = q * np.sqrt(np.diag(cov))
        cov_ind += np.abs(b - truth) <= ci_ind
        cov_sand += np.abs(b - truth) <= ci
    # per parameter (measured: 0.95 / 0.95 against 0.30 / 0.30)
    assert np.all((cov_sand / n >= 0.91) & (cov_sand / n <= 0.99))
    assert np.all(cov_ind / n <= 0.5)


def test_sandwich_keeps_unseen_directions_infinite():
    """A parameter the data do not see has no interval (inf), never a small one."""
    X = np.column_stack([np.ones(100), np.zeros(100)])
    r = np.random.default_rng(0).normal(size=100)
    cov, q = ft._sandwich(X, r, np.repeat(np.arange(10), 10))
    assert np.isfinite(cov[0, 0]) and not np.isfinite(cov[1, 1])


def test_capacitance_is_v0_over_beta_with_a_delta_method_interval():
    """V0_i/beta_F at mid-stroke for each chamber, dead volume scaled by the fitted factor;
    the interval from the covariance of (factor, beta) matches a Monte-Carlo spread."""
    names = ["dead_volume_test", "bulk_modulus_bar"]
    est = np.array([1.3, 6000.0])
    cov = np.array([[0.03**2, 0.9 * 0.03 * 150.0], [0.9 * 0.03 * 150.0, 150.0**2]])
    caps = ft.capacitances(BENCH, names, est, cov, 1.96)
    # beta fitted: every chamber's capacitance is estimated (the load's through beta)
    assert [c["chamber"][0] for c in caps] == ["1", "2", "3", "4"]
    v0 = chamber_volumes_at_zero(ft.bench_for(BENCH, {"dead_volume_test": 1.3}))
    assert caps[0]["estimate"] == pytest.approx(v0[0] / 6000.0 * 1e6, rel=1e-9)
    rng = np.random.default_rng(1)
    draws = rng.multivariate_normal(est, cov, 20000)
    vd = BENCH.test_cylinder.dead_volume_piston_l * 1e-3
    base_v0 = chamber_volumes_at_zero(BENCH)[0]
    c = (base_v0 + (draws[:, 0] - 1) * vd) / draws[:, 1] * 1e6
    assert caps[0]["ci95"] == pytest.approx(1.96 * c.std(), rel=0.05)
    assert all(x["determined"] for x in caps) and caps[0]["beta"] == "fitted"


def test_capacitance_with_beta_held_is_reported_but_not_determined():
    """Issue 23, V/beta: with beta held the capacitance is conditional on it (a beta error
    biases each chamber differently); value and interval reported, not determined."""
    caps = ft.capacitances(BENCH, ["dead_volume_load"], np.array([1.2]),
                           np.array([[0.005**2]]), 1.96)
    assert [c["chamber"][0] for c in caps] == ["3", "4"]
    assert all(not c["determined"] and "bulk_modulus_bar held at 7000" in c["reason"]
               and c["ci95"] > 0 for c in caps)


def test_dead_volume_with_beta_held_is_refused_and_says_why():
    """Issue 23, V/beta: a dead volume fitted with beta held absorbs beta's error (+25 %
    with beta 6000 bar in the plant); the rule that refuses it, and its reason, name
    bulk_modulus_bar; with beta fitted the rule does not apply."""
    for n in ("dead_volume_test", "dead_volume_load"):
        assert ft.HELD_BIAS[n] == ("bulk_modulus_bar",)
        assert "bulk_modulus_bar" in ft.HELD_REASON[n]
        assert "V/beta" in ft.HELD_REASON[n]
    from hydraulic_ftc.identify.workflow import DEFAULT_FIT

    assert "bulk_modulus_bar" in DEFAULT_FIT and "dead_volume_test" in DEFAULT_FIT


def test_friction_from_two_runs_has_no_interval_and_is_not_determined():
    """Issue 23, "F_c positive 182 +-0, determined yes": two runs per direction leave no
    degree of freedom for an interval; the value is reported with the reason, not as
    determined, and not written (FrictionResult.combined is None)."""
    from test_identify_friction import _synthetic

    res = identify_friction([_synthetic(300, 5000, 300, 5000, [0.05, 0.15])], BENCH)
    for d in (res.positive, res.negative):
        assert d.coulomb_n == pytest.approx(300, abs=1)
        assert d.coulomb_ci95_n is None and not d.determined
        assert "no degree of freedom" in d.note
    assert not res.determined and res.combined() is None
    res3 = identify_friction([_synthetic(300, 5000, 300, 5000, [0.05, 0.1, 0.15])], BENCH)
    assert res3.determined and res3.positive.coulomb_ci95_n is not None
