"""Linear analysis (app. A, 5.1.3): operating point, Jacobian model, natural frequencies.

Sources: (A.1)-(A.5) operating point and Taylor coefficients, (A.6)-(A.12) the state-space
model, (5.22)-(5.23) natural frequencies (computed here by hand from areas and volumes),
fig. A.2 the linear/nonlinear comparison; 5.1.3 the calibration 640 rad/s at 25 mm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydraulic_ftc.analysis import linear as lin
from hydraulic_ftc.config import bench_with, load_bench, natural_frequency
from hydraulic_ftc.errors import ConfigError, SimulationError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import derivative

BAR = 1e5


@pytest.fixture(scope="module")
def bench():
    return load_bench()


@pytest.fixture(scope="module")
def lossless(bench):
    """No friction and no valve leakage: the oil column is the only dynamics (5.22)."""
    return bench_with(
        bench,
        mechanics={"viscous_friction_ns_m": 0.0, "coulomb_friction_n": 0.0},
        test_valve={"leakage_l_min": 0.0},
        load_valve={"leakage_l_min": 0.0},
    )


@pytest.mark.parametrize("model", ["test", "load", "coupled"])
def test_operating_point_is_a_steady_state(bench, model):
    # (A.3)-(A.5): every pressure and the velocity are stationary, the spool rests at u
    op = lin.operating_point(bench, 0.025, 0.03, model)
    ds = np.zeros(ix.N_STATE)
    derivative(op.s, op.u[0], op.u[1], op.sched, op.p, ds, np.zeros(4))
    assert op.s[ix.X_VEL] == 0.03
    for k in (ix.P1, ix.P2, ix.P3, ix.P4):
        assert abs(ds[k]) < 1e-3  # Pa/s, against ~1e9 Pa/s per m/s of piston speed
    assert abs(ds[ix.X_VEL]) < 1e-9
    assert ds[ix.XV_T] == 0.0 and ds[ix.XVD_T] == pytest.approx(0.0, abs=1e-9)


def test_operating_point_matches_the_turbulent_closed_form(bench):
    # (A.3)-(A.5) with the friction of (5.3) and the valve leakage of C.2.1:
    # A1 p1 - A2 p2 = B v + F_c tanh(v / k_c),
    # Q1 = A1 v = kq xv sqrt(ps - p1) + K (ps + pt - 2 p1)   (leakage: one land each way)
    # Q2 = -A2 v = -kq xv sqrt(p2 - pt) + K (ps + pt - 2 p2)
    # (the orifice's laminar regularisation below 1 bar changes sqrt by < 1e-4 here)
    op = lin.operating_point(bench, 0.025, 0.03, "test")
    p = op.p
    s = op.s
    ps, pt = op.sched[ix.S_PS], op.sched[ix.S_PT]
    v = 0.03
    f = p[ix.A1] * s[ix.P1] - p[ix.A2] * s[ix.P2]
    fric = p[ix.B_VISC] * v + p[ix.F_COUL] * math.tanh(v / p[ix.K_C])
    assert f == pytest.approx(fric, rel=1e-9)
    xv, k = s[ix.XV_T], p[ix.KLEAK_T]
    q1 = p[ix.KQ_T] * xv * math.sqrt(ps - s[ix.P1]) + k * (ps + pt - 2 * s[ix.P1])
    q2 = -p[ix.KQ_T] * xv * math.sqrt(s[ix.P2] - pt) + k * (ps + pt - 2 * s[ix.P2])
    assert q1 == pytest.approx(p[ix.A1] * v, rel=1e-3)
    assert q2 == pytest.approx(-p[ix.A2] * v, rel=1e-3)


def test_jacobian_has_the_structure_and_entries_of_A10(bench):
    # (A.10)-(A.12) with (A.1)-(A.2): states [p1 p2 v x xv_dot xv]
    sys = lin.linearise(bench, 0.025, 0.03, "test")
    a, b, c = sys.A, sys.B, sys.C
    p, s, sched = sys.op.p, sys.op.s, sys.op.sched
    assert list(sys.state_labels) == ["p1", "p2", "v", "x", "xv_dot", "xv"]
    x = s[ix.X_POS]
    v1 = p[ix.V01] + p[ix.A1] * x
    v2 = p[ix.V02] - p[ix.A2] * x
    beta, m = p[ix.BETA_F], p[ix.MASS]
    kqx1 = p[ix.KQ_T] * math.sqrt(sched[ix.S_PS] - s[ix.P1])  # (A.1)
    kqx2 = p[ix.KQ_T] * math.sqrt(s[ix.P2] - sched[ix.S_PT])  # (A.2)
    assert a[0, 2] == pytest.approx(-beta * p[ix.A1] / v1, rel=1e-6)
    assert a[1, 2] == pytest.approx(beta * p[ix.A2] / v2, rel=1e-6)
    assert a[0, 5] == pytest.approx(kqx1 * beta / v1, rel=1e-3)
    # Q2 = -kq xv sqrt(p2 - pt) (5.17): the thesis prints +k_qx2 in (A.10), a sign slip
    assert a[1, 5] == pytest.approx(-kqx2 * beta / v2, rel=1e-3)
    assert a[2, 0] == pytest.approx(p[ix.A1] / m, rel=1e-6)
    assert a[2, 1] == pytest.approx(-p[ix.A2] / m, rel=1e-6)
    # friction damps: -B/M (the thesis's +B/M in (A.10) is a sign slip); tanh saturated
    assert a[2, 2] == pytest.approx(-p[ix.B_VISC] / m, rel=1e-3)
    assert a[3, 2] == pytest.approx(1.0) and a[5, 4] == pytest.approx(1.0)
    wv, zv = p[ix.WN_T], p[ix.ZETA_T]
    assert a[4, 4] == pytest.approx(-2 * zv * wv, rel=1e-6)
    assert a[4, 5] == pytest.approx(-wv**2, rel=1e-6)
    assert b[:, 0] == pytest.approx([0, 0, 0, 0, wv**2, 0], abs=1e-3)  # (A.11)
    # (A.10) zeros: no position column at a steady state, no pressure cross-coupling
    assert np.allclose(a[:, 3], 0.0, atol=1e-6)
    assert a[0, 1] == 0.0 and a[1, 0] == 0.0
    # (A.12): force, velocity, position
    assert c[0, :2] == pytest.approx([p[ix.A1], -p[ix.A2]], rel=1e-9)
    assert c[1, 2] == 1.0 and c[2, 3] == 1.0  # selectors, exact


def test_natural_frequency_by_hand_at_25mm(bench, lossless):
    # (5.22)-(5.23) by hand: A from the diameters of 1.2, V0 = half stroke + dead volume
    a1 = math.pi / 4 * 0.080**2
    a2 = a1 - math.pi / 4 * 0.040**2
    a3 = math.pi / 4 * 0.040**2
    a4 = a3 - math.pi / 4 * 0.025**2
    vd = 1.534e-3
    x = 0.025
    v1 = a1 * 0.25 + vd + a1 * x
    v2 = a2 * 0.25 + vd - a2 * x
    v3 = a3 * 0.20 + vd - a3 * x
    v4 = a4 * 0.20 + vd + a4 * x
    beta, m = 7000 * BAR, 25.0
    w_test = math.sqrt(beta * (a1**2 / v1 + a2**2 / v2) / m)
    w_coupled = math.sqrt(beta * (a1**2 / v1 + a2**2 / v2 + a3**2 / v3 + a4**2 / v4) / m)
    assert w_test == pytest.approx(640.0, rel=1e-3)  # 5.1.3 (the bench is calibrated to it)
    assert natural_frequency(bench, x) == pytest.approx(w_test, rel=1e-9)
    assert natural_frequency(bench, x, include_load=True) == pytest.approx(w_coupled, rel=1e-9)
    # the Jacobian of the plant derivative has the same oil-column mode when nothing damps it
    assert lin.hydraulic_natural_frequency(
        lin.linearise(lossless, x, 0.03, "test")) == pytest.approx(w_test, rel=1e-5)
    assert lin.hydraulic_natural_frequency(
        lin.linearise(lossless, x, 0.03, "coupled")) == pytest.approx(w_coupled, rel=1e-5)
    # with the bench's friction and leakage the mode stays within 1 % (damped, ζ ~ 0.57)
    wn, zeta = lin.hydraulic_mode(lin.linearise(bench, x, 0.03, "test"))
    assert wn == pytest.approx(w_test, rel=0.01)
    assert 0.4 < zeta < 0.7


def test_emulated_mass_lowers_the_natural_frequency_as_sqrt_of_mass(lossless):
    # fig. 5.7: 6000 and 9000 kg
    for m in (6000.0, 9000.0):
        b = bench_with(lossless, mechanics={"moving_mass_kg": m})
        w = lin.hydraulic_natural_frequency(lin.linearise(b, 0.025, 0.03, "coupled"))
        assert w == pytest.approx(natural_frequency(lossless, 0.025, mass=m, include_load=True),
                                  rel=1e-4)
        assert w == pytest.approx(
            natural_frequency(lossless, 0.025, include_load=True) * math.sqrt(25.0 / m), rel=1e-4)


def test_natural_frequency_curves_reuse_5_22(bench):
    c = lin.natural_frequency_curves(bench, np.array([-0.1, 0.025]), masses=(6000.0,))
    assert c["test"][1] == pytest.approx(natural_frequency(bench, 0.025))
    assert c["coupled_6000"][0] == pytest.approx(
        natural_frequency(bench, -0.1, mass=6000.0, include_load=True))
    assert np.all(c["coupled"] > c["test"])  # (5.23) adds stiffness


def test_linear_model_follows_the_nonlinear_one_for_a_small_valve_step(bench):
    # fig. A.2: both models from the operating point (A.7), valve step of 0.01 (~9 % of x_v0)
    r = lin.step_comparison(bench, 0.025, 0.03, du=0.01, duration=0.04, n=201)
    for k in ("f_test", "v", "x"):
        span = np.max(np.abs(r[f"{k}_nl"]))
        assert span > 0
        assert np.max(np.abs(r[f"{k}_nl"] - r[f"{k}_lin"])) < 0.01 * span
    # the difference is the model's nonlinearity: it grows with the step (about as du^2)
    r4 = lin.step_comparison(bench, 0.025, 0.03, du=0.04, duration=0.04, n=201)
    e1 = np.max(np.abs(r["v_nl"] - r["v_lin"])) / np.max(np.abs(r["v_nl"]))
    e4 = np.max(np.abs(r4["v_nl"] - r4["v_lin"])) / np.max(np.abs(r4["v_nl"]))
    assert e4 > 2.0 * e1


def test_coupled_model_names_and_load_force_output(bench):
    sys = lin.linearise(bench, 0.0, 0.03, "coupled")
    assert list(sys.input_labels) == ["u_t", "u_l"]
    assert list(sys.output_labels) == ["f_test", "v", "x", "f_load"]
    p = sys.op.p
    row = sys.C[sys.output_labels.index("f_load")]
    assert row[sys.state_labels.index("p3")] == pytest.approx(p[ix.A3])
    assert row[sys.state_labels.index("p4")] == pytest.approx(-p[ix.A4])
    # the load force at the operating point is what was asked (default 0 N)
    assert sys.op.summary()["f_load_n"] == pytest.approx(0.0, abs=1e-6)


def test_coulomb_option_changes_only_the_slope_at_standstill(bench):
    # at v0 = 0 the tanh of (5.3) has slope F_c / k_c = 2e5 Ns/m; "ignore" leaves B only
    m = bench.mechanics.moving_mass_kg
    s_model = lin.linearise(bench, 0.0, 0.0, "test")
    s_ign = lin.linearise(bench, 0.0, 0.0, "test", coulomb="ignore")
    fc_kc = bench.mechanics.coulomb_friction_n / (bench.mechanics.coulomb_velocity_mm_s * 1e-3)
    b = bench.mechanics.viscous_friction_ns_m
    assert s_model.A[2, 2] == pytest.approx(-(b + fc_kc) / m, rel=1e-4)
    assert s_ign.A[2, 2] == pytest.approx(-b / m, rel=1e-4)


def test_invalid_requests_raise_named_errors(bench):
    with pytest.raises(SimulationError, match="valve"):
        lin.operating_point(bench, 0.0, 1.0, "test")  # 1 m/s: far beyond 40 L/min
    with pytest.raises(ConfigError, match="x0"):
        lin.operating_point(bench, 0.3, 0.03, "test")
    with pytest.raises(ConfigError, match="model"):
        lin.linearise(bench, model="both")
    with pytest.raises(ConfigError, match="coulomb"):
        lin.linearise(bench, coulomb="sign")
