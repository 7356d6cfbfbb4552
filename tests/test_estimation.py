"""Estimator building blocks, thesis ch. 7.2: SVF bank (7.73)-(7.76), RLS (7.84)-(7.91).

References used below: scipy.signal (butter, lsim, lfilter, cont2discrete, freqs) for the
filter; the regression models (7.74)-(7.76) for the synthetic estimator data; table 8.3
(= table D.14) for the gains; table 8.1 for the nominal values, initial estimates and ranges.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from scipy import signal

from hydraulic_ftc.config.estimator import (
    DEFAULT_ESTIMATOR,
    EstimatorSettings,
    load_estimator,
)
from hydraulic_ftc.config.loader import validate_dict
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.estimation.filters import (
    butter_svf,
    svf_bank_step,
    svf_steady_state,
    svf_step,
)
from hydraulic_ftc.estimation.rls import (
    FLAG_GAMMA_HELD,
    FLAG_GATED,
    FLAG_NONFINITE,
    FLAG_PROJECTED,
    FLAG_RATE_LIMITED,
    FLAG_RESET,
    INFO_FLAGS,
    INFO_RESETS,
    fuse_theta5,
    make_rls_state,
    rls_step,
)

DT = 1e-3  # 1 kHz loop (ch. 10)
FC = 15.0  # estimator filter cut-off of ch. 12 [Hz]
INF4 = np.full(4, np.inf)
INF2 = np.full(2, np.inf)


@pytest.fixture(scope="module")
def preset() -> EstimatorSettings:
    return load_estimator()


# ----------------------------------------------------------------------------------------
# state-variable filter, (7.73)-(7.76)
# ----------------------------------------------------------------------------------------


def _run_svf(Ad, Bd, u, z0=None):
    """States after each sample: row k is ξ(t_{k+1}) after input u[k] was held over dt."""
    n = Bd.shape[0]
    z = np.zeros(n) if z0 is None else z0.copy()
    out = np.empty((len(u), n))
    for k, uk in enumerate(u):
        svf_step(Ad, Bd, z, uk)
        out[k] = z
    return out


def _zoh_sine(order, f_hz, n_samples=4000):
    """Steady-state discrete response to sin(ωt_k) vs the analog response, (7.73).

    A held sine is, at its fundamental, sinc(ω dt/2)·sin(ω(t − dt/2)); the rest lies at
    multiples of the 1 kHz sampling rate, where the Butterworth has fallen by > 100 dB.
    """
    Ad, Bd = butter_svf(FC, DT, order=order)
    t = np.arange(n_samples) * DT
    w = 2 * math.pi * f_hz
    out = _run_svf(Ad, Bd, np.sin(w * t))
    b, a = signal.butter(order, 2 * math.pi * FC, analog=True)
    _, h = signal.freqs(b, a, worN=[w])
    h = h[0] * math.sin(w * DT / 2) / (w * DT / 2)
    tt = t + DT - DT / 2  # row k is at t_{k+1}; minus the half-sample hold delay
    # d^m/dt^m of Im(h e^{jωt}) = Im((jω)^m h e^{jωt})
    ref = np.stack([np.imag((1j * w) ** m * h * np.exp(1j * w * tt)) for m in range(order)], 1)
    keep = t > 1.0  # poles at ≥ 0.5·ωc = 47 1/s: the start transient is gone after 1 s
    return out[keep], ref[keep], abs(h)


def test_butter_svf_poles_are_the_zoh_map_of_scipy_butterworth():
    # ZOH maps each analog pole p to exp(p dt) exactly (scipy.signal.cont2discrete)
    for order in (2, 3, 4):
        Ad, Bd = butter_svf(FC, DT, order=order)
        assert Ad.shape == (order, order) and Bd.shape == (order,)
        assert Ad.flags.c_contiguous and Bd.flags.c_contiguous and Ad.dtype == np.float64
        _, p, _ = signal.butter(order, 2 * math.pi * FC, analog=True, output="zpk")
        np.testing.assert_allclose(
            np.sort_complex(np.linalg.eigvals(Ad)), np.sort_complex(np.exp(p * DT)), rtol=1e-12
        )


@pytest.mark.parametrize("order", [2, 3, 4])
def test_svf_states_match_scipy_lsim_and_lfilter(order):
    # state m of the discrete SVF == scipy.signal.lsim (ZOH input) of s^m·H_f, the analog
    # Butterworth (7.73) times s^m, realised by scipy's own tf->ss conversion: so ξ_m is
    # exactly s^m·y_f of the held input, (7.74)-(7.76). y_f also == lfilter of the ZOH
    # transfer function from cont2discrete.
    rng = np.random.default_rng(1)
    t = np.arange(3000) * DT
    u = np.sin(2 * math.pi * 2.0 * t) + 0.3 * np.sign(np.sin(2 * math.pi * 0.7 * t))
    u += 0.1 * rng.standard_normal(t.size)
    Ad, Bd = butter_svf(FC, DT, order=order)
    out = _run_svf(Ad, Bd, u)  # row k is at t_{k+1}
    b, a = signal.butter(order, 2 * math.pi * FC, analog=True)
    for m in range(order):
        num = np.concatenate([b, np.zeros(m)])  # b·s^m
        _, y_lsim, _ = signal.lsim((num, a), u, t, interp=False)
        scale = np.abs(y_lsim).max()
        np.testing.assert_allclose(out[:-1, m], y_lsim[1:], rtol=0, atol=1e-9 * scale)
    bd, ad, _ = signal.cont2discrete((b, a), DT, method="zoh")
    y_lf = signal.lfilter(np.ravel(bd), ad, u)
    np.testing.assert_allclose(out[:-1, 0], y_lf[1:], rtol=0, atol=1e-9)


@pytest.mark.parametrize("order", [3, 4])
def test_svf_derivative_is_the_derivative_of_the_filtered_signal(order):
    # y_f and s·y_f (the states (7.74)-(7.76) use) against the analytic steady-state response
    # d^m/dt^m Im[H_f(jω) e^{jωt}] of a smooth sine, H_f from scipy.signal.freqs. Only the
    # highest state ξ_{order-1} is left out here: it also carries the ripple of the sample
    # hold (≈1 % at 1 Hz), which the lsim test above checks exactly.
    for f_hz in (1.0, 5.0, 12.0):
        out, ref, _ = _zoh_sine(order, f_hz)
        for m in range(order - 1):
            amp = np.abs(ref[:, m]).max()
            assert np.abs(out[:, m] - ref[:, m]).max() < 1e-5 * amp, (f_hz, m)


def test_svf_dc_gain_is_one_and_cutoff_is_minus_3_db():
    Ad, Bd = butter_svf(FC, DT)
    z_dc = np.linalg.solve(np.eye(3) - Ad, Bd)  # fixed point for u = 1
    np.testing.assert_allclose(z_dc, [1.0, 0.0, 0.0], atol=1e-9)
    b, a = signal.butter(3, 2 * math.pi * FC, analog=True)
    _, h = signal.freqs(b, a, worN=[2 * math.pi * FC])
    assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-12)  # analog design, freqs
    out, _, h_zoh = _zoh_sine(3, FC)  # measured on the discrete filter at the cut-off
    amp = 0.5 * (out[:, 0].max() - out[:, 0].min())
    assert 20 * math.log10(amp) == pytest.approx(-3.01, abs=0.01)
    assert amp == pytest.approx(h_zoh, rel=1e-3)


def test_svf_steady_state_start_has_no_transient():
    Ad, Bd = butter_svf(FC, DT)
    z = svf_steady_state(3, 3.7)
    np.testing.assert_array_equal(z, [3.7, 0.0, 0.0])
    out = _run_svf(Ad, Bd, np.full(2000, 3.7), z0=z)
    np.testing.assert_allclose(out[:, 0], 3.7, rtol=1e-12)
    assert np.abs(out[:, 1:]).max() < 1e-9
    # bank form, including the constant (−1)_f channel of (7.74), which stays −1
    u0 = np.array([0.2, -1.0, 5e4])
    Z = svf_steady_state(3, u0)
    assert Z.shape == (3, 3)
    for _ in range(2000):
        svf_bank_step(Ad, Bd, Z, u0)
    np.testing.assert_allclose(Z[:, 0], u0, rtol=1e-12)


@pytest.mark.parametrize("order", [3, 4])
def test_bank_step_equals_single_channel_step(order):
    Ad, Bd = butter_svf(FC, DT, order=order)
    rng = np.random.default_rng(2)
    U = rng.standard_normal((500, 5))
    Z = np.zeros((5, order))
    ref = [np.zeros(order) for _ in range(5)]
    for k in range(500):
        svf_bank_step(Ad, Bd, Z, U[k])
        for c in range(5):
            svf_step(Ad, Bd, ref[c], U[k, c])
    np.testing.assert_allclose(Z, np.array(ref), rtol=1e-14, atol=0)


def test_butter_svf_rejects_bad_arguments():
    for bad in (0.0, -1.0, 500.0, 800.0, math.nan):  # Nyquist of 1 kHz is 500 Hz
        with pytest.raises(ValueError, match="cutoff_hz"):
            butter_svf(bad, DT)
    with pytest.raises(ValueError, match="dt"):
        butter_svf(FC, 0.0)
    with pytest.raises(ValueError, match="method"):
        butter_svf(FC, DT, method="bilinear")  # changes C, D: state ≠ [y_f, s·y_f, ...]


# ----------------------------------------------------------------------------------------
# RLS (7.84)-(7.91) on synthetic data from the regression models (7.74)-(7.76)
# ----------------------------------------------------------------------------------------


def _settling_time(t, est, target, step, t_step, frac=0.05):
    """Time after t_step until |est − target| stays within frac·|step|."""
    bad = np.nonzero((t >= t_step) & (np.abs(est - target) > frac * abs(step)))[0]
    return 0.0 if bad.size == 0 else t[bad[-1]] + (t[1] - t[0]) - t_step


def _estimate(raw, build_phi, theta0, arr, tmin, tmax, gate=None, rho_min=None):
    """Filter the raw signals with the SVF bank, form φ_f and y_f, run rls_step per sample.

    ``raw`` is (n_samples, n_channels) with the output y as last channel; ``build_phi(Z, phi)``
    fills φ_f from the bank state. Returns the estimate history, Γ, info, and the update mask.
    """
    Ad, Bd = butter_svf(FC, DT)
    Z = svf_steady_state(3, raw[0])
    theta, gamma, work, theta_dot, info = make_rls_state(theta0, arr.gamma0)
    n = theta.size
    phi = np.empty(n)
    hist = np.empty((raw.shape[0], n))
    upd = np.empty(raw.shape[0], dtype=bool)
    rl = arr.rho_min if rho_min is None else rho_min
    for k in range(raw.shape[0]):
        svf_bank_step(Ad, Bd, Z, raw[k])
        build_phi(Z, phi)
        upd[k] = True if gate is None else gate(Z)
        rls_step(
            theta, gamma, phi, Z[-1, 0], DT, arr.nu, arr.alpha, arr.rho_max, rl, arr.gamma0,
            tmin, tmax, arr.theta_dot_max, upd[k], work, theta_dot, info,
        )  # fmt: skip
        hist[k] = theta
        assert np.all(tmin <= theta) and np.all(theta <= tmax)  # projection
    return hist, gamma, info, upd


# table 8.1: nominal values, initial estimates, range θ_range,3
THETA1_NOM = np.array([6500.0, 18000.0, 200.0, 50.0])  # D1n = 50 N instead of 0: checkable
THETA1_INI = np.array([7000.0, 16500.0, 120.0, 0.0])
THETA1_MIN = np.array([10.0, 0.0, 0.0, -500.0])
THETA1_MAX = np.array([9000.0, 30000.0, 1500.0, 500.0])
THETA5_NOM, THETA5_INI = 1 / 7000e5, 1 / 7500e5  # 1/β [1/Pa]
THETA5_MIN, THETA5_MAX = 1 / 10000e5, 1 / 4000e5
LEAK_MIN, LEAK_MAX = -9 / 60000, 1 / 60000  # [m³/s]
A1, A2 = math.pi * 0.04**2, math.pi * (0.04**2 - 0.02**2)  # Ø80/Ø40 test cylinder (1.2)


def _force_signals(t, t_step, mass_after):
    """Raw x2, S(x2), y1 = θ1 ẋ2 + θ2 x2 + θ3 S(x2) − θ4 (7.70), two-tone velocity."""
    w1, w2 = 2 * math.pi * 0.5, 2 * math.pi * 1.3
    v = 0.1 * np.sin(w1 * t) + 0.05 * np.sin(w2 * t)
    acc = 0.1 * w1 * np.cos(w1 * t) + 0.05 * w2 * np.cos(w2 * t)
    s = np.tanh(v / 1e-3)  # S(x2) of (5.3), k_c = 1 mm/s
    th = np.tile(THETA1_NOM, (t.size, 1))
    th[t >= t_step, 0] = mass_after
    y = th[:, 0] * acc + th[:, 1] * v + th[:, 2] * s - th[:, 3]
    return np.stack([v, s, y], 1), th


def _phi1(Z, phi):  # (7.77): [s·x2f, x2f, S(x2)_f, (−1)_f = −1]
    phi[0] = Z[0, 1]
    phi[1] = Z[0, 0]
    phi[2] = Z[1, 0]
    phi[3] = -1.0


def test_estimator1_converges_and_tracks_a_mass_step(preset):
    # estimator 1 alone with the table 8.3 gains; velocity gate 5 mm/s (ch. 11.3.1)
    t = np.arange(0.0, 30.0, DT)
    t_step, m_after = 15.0, 7500.0
    raw, th = _force_signals(t, t_step, m_after)
    gate_v = preset.velocity_gate_m_s
    hist, gamma, info, upd = _estimate(
        raw, _phi1, THETA1_INI, preset.arrays()[0], THETA1_MIN, THETA1_MAX,
        gate=lambda Z: abs(Z[0, 0]) >= gate_v,
    )  # fmt: skip
    assert 0.8 < upd.mean() < 1.0  # the gate did act around velocity reversals
    k = np.searchsorted(t, t_step) - 1
    np.testing.assert_allclose(hist[k], THETA1_NOM, rtol=0.01)  # within 1 % before the step
    ts = _settling_time(t, hist[:, 0], m_after, m_after - THETA1_NOM[0], t_step)
    print(f"estimator 1: mass step 6500 -> 7500 kg reaches 5 % band after {ts:.2f} s")
    assert ts < 5.0  # fig. 8.5: "2-5 seconds delay for a step variation"
    np.testing.assert_allclose(hist[-1], th[-1], rtol=0.01)
    np.testing.assert_array_equal(gamma, gamma.T)  # kept exactly symmetric
    assert np.linalg.eigvalsh(gamma).min() > preset.estimator1.rho_min
    assert info[INFO_RESETS] == 0


def _pressure_signals(t, t_step, leak_after, chamber):
    """Raw x3 (or x4), ∓A/V, y = θ5 ẋ + θ_leak·(∓A/V): (7.71)/(7.72) with the sign of (7.71).

    x3 = A1 p1 [N]: its rate is 1e5..2e5 N/s, the magnitude the thesis's scales imply.
    """
    w1, w2 = 2 * math.pi * 1.0, 2 * math.pi * 3.1
    p = 50e5 + 30e5 * np.sin(w1 * t) + 10e5 * np.sin(w2 * t)
    dp = 30e5 * w1 * np.cos(w1 * t) + 10e5 * w2 * np.cos(w2 * t)
    xp = 0.25 + 0.1 * np.sin(2 * math.pi * 0.5 * t)  # piston position [m]
    if chamber == 1:
        area, vol, sign = A1, 5e-4 + A1 * xp, -1.0  # (7.71): −θ6 A1/V1
    else:
        area, vol, sign = A2, 5e-4 + A2 * (0.5 - xp), 1.0  # (7.72): +θ7 A2/V2
    r = sign * area / vol
    th = np.tile([THETA5_NOM, 1e-5], (t.size, 1))
    th[t >= t_step, 1] = leak_after
    y = th[:, 0] * area * dp + th[:, 1] * r
    return np.stack([area * p, r, y], 1), th


def _phi23(Z, phi):  # (7.78)/(7.79): [s·x3f, (∓A/V)_f]
    phi[0] = Z[0, 1]
    phi[1] = Z[1, 0]


@pytest.mark.parametrize("chamber", [1, 2])
@pytest.mark.parametrize("reset", ["table", "off"])
def test_estimators_2_and_3_converge_and_track_a_leakage_step(preset, chamber, reset):
    # estimator 2 (chamber 1) / 3 (chamber 2) alone, table 8.3 gains, θ5 ≈ 1.43e-9 1/Pa,
    # leakage 1e-5 m³/s stepping to 1.5e-5 m³/s. "table": ρ_l of table 8.3, which lies above
    # λ_min(Γ(0)) so the reset (7.90) fires on every sample and Γ stays Γ(0); "off": ρ_l tiny,
    # so Γ evolves by (7.88) like a true RLS.
    arr = preset.arrays()[chamber]
    t = np.arange(0.0, 30.0, DT)
    t_step, leak_after = 15.0, 1.5e-5
    raw, th = _pressure_signals(t, t_step, leak_after, chamber)
    hist, gamma, info, _ = _estimate(
        raw, _phi23, [THETA5_INI, 0.0], arr,
        np.array([THETA5_MIN, LEAK_MIN]), np.array([THETA5_MAX, LEAK_MAX]),
        rho_min=None if reset == "table" else 1e-14,
    )  # fmt: skip
    k = np.searchsorted(t, t_step) - 1
    np.testing.assert_allclose(hist[k], th[k], rtol=0.01)
    ts = _settling_time(t, hist[:, 1], leak_after, leak_after - 1e-5, t_step)
    print(f"estimator {chamber + 1} ({reset} reset): leakage step reaches 5 % band in {ts:.2f} s")
    assert ts < 6.0
    np.testing.assert_allclose(hist[-1], th[-1], rtol=0.01)
    if reset == "table":
        assert info[INFO_RESETS] == t.size and info[INFO_FLAGS] & FLAG_RESET
        np.testing.assert_array_equal(gamma, np.diag(arr.gamma0))
    else:
        assert info[INFO_RESETS] == 0
        assert np.linalg.eigvalsh(gamma).min() > 0


def _call(theta, gamma, phi, y, *, nu=0.0, alpha=0.0, rho_max=np.inf, rho_min=0.0,
          gamma0=None, tmin=None, tmax=None, tdm=None, update=True, info=None):  # fmt: skip
    n = theta.size
    td = np.zeros(n)
    info = np.zeros(2, dtype=np.int64) if info is None else info
    eps = rls_step(
        theta, gamma, np.asarray(phi, float), y, DT, nu, np.full(n, float(alpha)), rho_max,
        rho_min,
        np.ones(n) if gamma0 is None else gamma0,
        np.full(n, -np.inf) if tmin is None else tmin,
        np.full(n, np.inf) if tmax is None else tmax,
        np.full(n, np.inf) if tdm is None else tdm,
        update, np.empty(0), td, info,
    )  # fmt: skip
    return eps, td, info


def test_single_step_follows_7_87_and_7_88():
    # one Euler step of (7.87)-(7.88) computed by hand
    theta = np.array([1.0, -2.0])
    gamma = np.array([[2.0, 0.3], [0.3, 1.0]])
    phi, y, nu, alpha = np.array([0.5, 1.5]), 0.7, 0.2, 0.4
    g = gamma @ phi
    nrm = 1 + nu * phi @ g
    eps_ref = phi @ theta - y  # (7.84)
    th_ref = theta - DT * g * eps_ref / nrm  # (7.87)
    gam_ref = gamma + DT * (alpha * gamma - np.outer(g, g) / nrm)  # (7.88)
    eps, td, info = _call(theta, gamma, phi, y, nu=nu, alpha=alpha)
    assert eps == pytest.approx(eps_ref, rel=1e-15)
    np.testing.assert_allclose(theta, th_ref, rtol=1e-14)
    np.testing.assert_allclose(td, -g * eps_ref / nrm, rtol=1e-9)
    np.testing.assert_allclose(gamma, gam_ref, rtol=1e-14)
    assert info[INFO_FLAGS] == 0


@pytest.mark.parametrize("n", [1, 3, 7])
def test_any_parameter_count_converges(n):
    # rls_step is generic in n (1..7): white regressors are persistently exciting
    rng = np.random.default_rng(10 + n)
    theta_true = rng.normal(size=n)
    theta, gamma, work, td, info = make_rls_state(np.zeros(n), np.full(n, 50.0))
    inf = np.full(n, np.inf)
    for _ in range(8000):
        phi = rng.normal(size=n)
        rls_step(
            theta, gamma, phi, phi @ theta_true, DT, 0.1, np.full(n, 2.0), 1e4, 1e-6,
            np.full(n, 50.0),
            -inf, inf, inf, True, work, td, info,
        )  # fmt: skip
    np.testing.assert_allclose(theta, theta_true, atol=1e-3)
    np.testing.assert_array_equal(gamma, gamma.T)


def test_projection_keeps_estimate_in_range():
    # true mass 9500 kg lies above θ_max = 9000 kg (table 8.1): θ̂1 rests on the bound
    rng = np.random.default_rng(3)
    theta_true = np.array([9500.0, 18000.0, 200.0, 50.0])
    theta, gamma, work, td, info = make_rls_state(THETA1_INI, [4250, 2690, 2890, 2140])
    projected = 0
    for _ in range(20000):
        phi = np.array([rng.normal(0, 1.0), rng.normal(0, 0.1), rng.choice([-1, 1]), -1.0])
        rls_step(
            theta, gamma, phi, phi @ theta_true, DT, 0.148, np.full(4, 0.979), 1.19e7, 0.0932,
            np.array([4250.0, 2690, 2890, 2140]), THETA1_MIN, THETA1_MAX, INF4, True,
            work, td, info,
        )  # fmt: skip
        assert np.all(theta >= THETA1_MIN) and np.all(theta <= THETA1_MAX)
        projected += bool(info[INFO_FLAGS] & FLAG_PROJECTED)
    assert theta[0] == THETA1_MAX[0]
    assert projected > 1000


def test_covariance_reset_when_lambda_min_reaches_rho_l():
    # α = 0 and steady excitation make Γ shrink; the reset (7.90) must happen on the first
    # step whose updated Γ has λ_min ≤ ρ_l (reference: numpy.linalg.eigvalsh), to diag(γ0)
    rng = np.random.default_rng(4)
    g0 = np.array([4.0, 1.0])
    rho_l = 0.05
    theta, gamma = np.zeros(2), np.diag(g0)
    info = np.zeros(2, dtype=np.int64)
    resets = 0
    for _ in range(20000):
        phi = rng.normal(size=2) * [1.0, 3.0]
        before = gamma.copy()
        _call(theta, gamma, phi, 1.0, rho_min=rho_l, gamma0=g0, info=info)
        g = before @ phi
        after_788 = before + DT * (-np.outer(g, g) / (1 + 0.0))  # (7.88), α = ν = 0
        should_reset = np.linalg.eigvalsh(after_788).min() <= rho_l
        assert bool(info[INFO_FLAGS] & FLAG_RESET) == should_reset
        if should_reset:
            resets += 1
            np.testing.assert_array_equal(gamma, np.diag(g0))
        else:
            np.testing.assert_allclose(gamma, after_788, rtol=1e-12, atol=1e-15)
    assert resets >= 2 and info[INFO_RESETS] == resets


def test_gamma_held_when_lambda_max_exceeds_rho_max():
    # no excitation (φ = 0) with forgetting: Γ grows as (1 + α dt)^k until λ_max > ρ_M,
    # then (7.91) stops it
    gamma = np.diag([1.0, 2.0])
    theta = np.zeros(2)
    held = 0
    for _ in range(3000):
        _, _, info = _call(theta, gamma, [0.0, 0.0], 0.0, alpha=5.0, rho_max=100.0)
        held += bool(info[INFO_FLAGS] & FLAG_GAMMA_HELD)
    lmax = np.linalg.eigvalsh(gamma).max()
    assert 100.0 < lmax <= 100.0 * (1 + 5.0 * DT)
    assert held > 2000


def test_gating_freezes_estimate_and_gain_but_returns_the_error():
    theta = np.array([1.0, 2.0, 3.0, 4.0])
    gamma = np.diag([1.0, 2.0, 3.0, 4.0]) + 0.1
    t0, g0 = theta.copy(), gamma.copy()
    phi = np.array([0.1, -0.2, 1.0, -1.0])
    eps, td, info = _call(theta, gamma, phi, 0.5, alpha=1.0, rho_min=10.0, update=False)
    assert eps == pytest.approx(phi @ t0 - 0.5)  # (7.84) still computed
    np.testing.assert_array_equal(theta, t0)
    np.testing.assert_array_equal(gamma, g0)
    np.testing.assert_array_equal(td, 0.0)
    assert info[INFO_FLAGS] == FLAG_GATED and info[INFO_RESETS] == 0


def test_nonfinite_sample_changes_nothing():
    theta, gamma = np.array([1.0, 2.0]), np.eye(2)
    eps, _, info = _call(theta, gamma, [np.nan, 1.0], 0.0)
    assert math.isnan(eps) and info[INFO_FLAGS] & FLAG_NONFINITE
    np.testing.assert_array_equal(theta, [1.0, 2.0])
    np.testing.assert_array_equal(gamma, np.eye(2))


def test_rate_limit_is_respected_and_holds_gamma():
    # a large error drives θ̂̇ far beyond θ̇_M: each component moves at most dt·θ̇_M (7.91),
    # and Γ is not integrated while a rate is clipped
    theta = np.array([7000.0, 16500.0, 120.0, 0.0])
    gamma = np.diag([4250.0, 2690, 2890, 2140])
    tdm = np.array([5580.0, 16800, 640, 3940])  # table 8.3 θ̇_M;1..4
    theta_true = np.array([9000.0, 30000.0, 1500.0, 500.0])
    rng = np.random.default_rng(5)
    limited = 0
    for _ in range(2000):
        phi = np.array([rng.normal(0, 1), rng.normal(0, 0.1), rng.choice([-1, 1]), -1.0])
        before, g_before = theta.copy(), gamma.copy()
        _, td, info = _call(theta, gamma, phi, phi @ theta_true, nu=0.148, tdm=tdm)
        assert np.all(np.abs(theta - before) <= DT * tdm * (1 + 1e-12))
        assert np.all(np.abs(td) <= tdm * (1 + 1e-9))
        if info[INFO_FLAGS] & FLAG_RATE_LIMITED:
            limited += 1
            assert info[INFO_FLAGS] & FLAG_GAMMA_HELD
            np.testing.assert_array_equal(gamma, g_before)
    assert limited > 100


def test_fuse_theta5_is_information_weighted():
    # weights 1/Γ11: θ = (θa/Γa + θb/Γb) / (1/Γa + 1/Γb)
    assert fuse_theta5(1.4e-9, 1e-11, 1.5e-9, 1e-11) == pytest.approx(1.45e-9, rel=1e-14)
    ref = (1.4e-9 / 1e-11 + 1.6e-9 / 3e-11) / (1 / 1e-11 + 1 / 3e-11)
    assert fuse_theta5(1.4e-9, 1e-11, 1.6e-9, 3e-11) == pytest.approx(ref, rel=1e-14)
    assert fuse_theta5(1.4e-9, 1e-20, 1.6e-9, 1.0) == pytest.approx(1.4e-9, rel=1e-12)
    assert fuse_theta5(1.4e-9, 0.0, 1.6e-9, 1e-11) == 1.6e-9  # only b is usable
    assert fuse_theta5(1.4e-9, 0.0, 1.6e-9, 0.0) == pytest.approx(1.5e-9)


# ----------------------------------------------------------------------------------------
# settings: table 8.3 preset and validation
# ----------------------------------------------------------------------------------------


def test_preset_is_table_8_3_in_si(preset):
    e1, e2, e3 = preset.arrays()
    # value × normalisation scale, table 8.3
    np.testing.assert_allclose(e1.gamma0, [4250, 2690, 2890, 2140])
    np.testing.assert_allclose(e1.theta_dot_max, [279 * 20, 240 * 70, 320 * 2, 197 * 20])
    np.testing.assert_allclose(e2.gamma0, [48.4e-12, 3140e-4])
    np.testing.assert_allclose(e3.gamma0, [48.4e-12, 3060e-4])  # Γ3;1,1(0) := Γ2;1,1(0)
    np.testing.assert_allclose(e2.theta_dot_max, [164e-8, 198e-6])
    np.testing.assert_allclose(e3.theta_dot_max, [164e-8, 159e-6])
    assert (e1.nu, e2.nu, e3.nu) == (0.148, 0.010, 0.023)
    assert (preset.estimator1.alpha, preset.estimator2.alpha, preset.estimator3.alpha) == (
        0.979, 0.639, 0.621)
    for e, a in ((e1, 0.979), (e2, 0.639), (e3, 0.621)):  # one alpha for all parameters (7.88)
        np.testing.assert_array_equal(e.alpha, np.full(e.gamma0.size, a))
    np.testing.assert_allclose([e1.rho_max, e2.rho_max, e3.rho_max], [1190e4, 1290e4, 1030e4])
    np.testing.assert_allclose([e1.rho_min, e2.rho_min, e3.rho_min], [9.32e-2, 6.86e-10, 14.3e-10])
    assert preset.cutoff_hz == 15.0 and preset.velocity_gate_m_s == pytest.approx(5e-3)
    for line in DEFAULT_ESTIMATOR.read_text().splitlines():
        s = line.strip()
        if s and not s.startswith(("#", "[")) and s not in ("]",) and not s.endswith("["):
            assert "#" in s, f"no source comment on: {s}"


def _preset_dict() -> dict:
    with DEFAULT_ESTIMATOR.open("rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize(
    ("section", "key", "value", "match"),
    [
        ("estimator2", "gamma0", [1e-11, 0.3, 0.1], r"estimator2\.gamma0"),
        ("estimator1", "theta_dot_max", [1.0, 2.0], r"estimator1\.theta_dot_max"),
        ("estimator3", "gamma0", [-1e-11, 0.3], r"estimator3\.gamma0\.0"),
        ("estimator1", "nu", -0.1, r"estimator1\.nu"),
        ("estimator2", "rho_min", 1e9, r"rho_min .* must be smaller than rho_max"),
        ("estimator1", "typo", 1.0, r"estimator1\.typo: unknown field"),
        (None, "cutoff_hz", 0.0, r"cutoff_hz"),
        (None, "velocity_gate_mm_s", -1.0, r"velocity_gate_mm_s"),
    ],
)
def test_settings_validation_names_the_field(section, key, value, match):
    d = _preset_dict()
    (d if section is None else d[section])[key] = value
    with pytest.raises(ConfigError, match=match):
        validate_dict(EstimatorSettings, d, source="test")


def test_load_estimator_names_missing_fields(tmp_path):
    path = tmp_path / "est.toml"
    path.write_text("cutoff_hz = 15.0\n")
    with pytest.raises(ConfigError, match=r"estimator1: required field is missing"):
        load_estimator(path)
