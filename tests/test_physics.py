"""Physics of the bench model, ch. 5 of the thesis: conservation, balance, bulk modulus."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import bench_with, load_bench, natural_frequency, plant_params
from hydraulic_ftc.config.derived import areas, constant_schedule_row
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import (
    chamber_volumes,
    derivative,
    effective_bulk_modulus,
    reg_sqrt,
)

BAR = 1e5


@pytest.fixture(scope="module")
def tight_bench():
    """The AAU bench with every leakage path closed (valve leakage included)."""
    b = load_bench()
    return bench_with(b, test_valve={"leakage_l_min": 0.0}, load_valve={"leakage_l_min": 0.0})


def _hold(bench, duration=2.0, inputs=None):
    traj = tr.constant(duration=duration)
    n = len(traj.t)
    return hf.simulate(
        bench, trajectory=traj, controller="open_loop",
        valve_profile=np.zeros((n, 2)), noise=False, inputs=inputs,
    )


def test_areas_match_max_forces():
    # (B.3)-(B.4) / THESIS-NOTES: 90 kN / 68 kN test, 22 kN / 13.8 kN load at 180 bar
    b = load_bench()
    a1, a2 = areas(b.test_cylinder)
    a3, a4 = areas(b.load_cylinder)
    ps = 180 * BAR
    assert a1 * ps == pytest.approx(90.5e3, rel=0.01)
    assert a2 * ps == pytest.approx(67.9e3, rel=0.01)
    assert a3 * ps == pytest.approx(22.6e3, rel=0.01)
    assert a4 * ps == pytest.approx(13.8e3, rel=0.01)


def test_closed_valves_without_leakage_hold_the_piston(tight_bench):
    res = _hold(tight_bench, duration=2.0)
    # nothing flows: the rod stays put and the pressures stay at their start values
    assert np.max(np.abs(res["x"])) < 1e-9
    for c in ("p1", "p2", "p3", "p4"):
        assert np.ptp(res[c]) < 1.0  # Pa


def test_internal_leakage_conserves_oil_volume_in_the_derivative(tight_bench):
    """(5.4)+(5.5): the internal leak leaves chamber 1 and enters chamber 2 unchanged,
    so sum_i (V_i / beta_i) dp_i/dt + dV_i/dt = 0 with valves closed."""
    p = plant_params(tight_bench)
    row = constant_schedule_row(tight_bench)
    row[ix.S_ALI] = 2e-6  # m2
    rng = np.random.default_rng(1)
    ds = np.zeros(ix.N_STATE)
    q = np.zeros(4)
    for _ in range(50):
        s = np.zeros(ix.N_STATE)
        s[ix.X_POS] = rng.uniform(-0.15, 0.15)
        s[ix.X_VEL] = rng.uniform(-0.2, 0.2)
        s[ix.P1], s[ix.P2] = rng.uniform(5, 175, 2) * BAR
        derivative(s, 0.0, 0.0, row, p, ds, q)
        v1, v2, _, _ = chamber_volumes(s[ix.X_POS], p)
        beta = p[ix.BETA_F]  # eps_A0 = 0, pressures above the cavitation range
        dv1 = p[ix.A1] * s[ix.X_VEL]
        dv2 = -p[ix.A2] * s[ix.X_VEL]
        total = v1 / beta * ds[ix.P1] + dv1 + v2 / beta * ds[ix.P2] + dv2
        assert abs(total) < 1e-12 * p[ix.A1] * 0.2 + 1e-15
        assert q[0] == pytest.approx(-q[1], rel=1e-12)


def test_internal_leakage_conserves_oil_volume_over_a_run(tight_bench):
    """An external force drives oil through the internal leak with the valves closed; the
    oil volume sum V_i (1 + p_i / beta) of the test cylinder changes only at second order."""
    res = _hold(tight_bench, duration=1.0,
                inputs={"a_leak_int": 0.5e-6, "f_ext": 2000.0})
    p = plant_params(tight_bench)
    x = res["x"]
    assert abs(x[-1] - x[0]) > 1e-3  # the leak really let the rod move (> 1 mm)
    beta = p[ix.BETA_F]
    v1 = p[ix.V01] + p[ix.A1] * x
    v2 = p[ix.V02] - p[ix.A2] * x
    oil = v1 * (1 + res["p1"] / beta) + v2 * (1 + res["p2"] / beta)
    # swept volume (A1 - A2) dx is ~1e-6 m3: the leak passes it on without loss
    swept = (p[ix.A1] - p[ix.A2]) * abs(x[-1] - x[0])
    assert abs(oil[-1] - oil[0]) < 0.01 * swept + 1e-9


def test_static_force_balance(tight_bench):
    """(5.1) at rest: p1 A1 - p2 A2 - (p3 A3 - p4 A4) = F_ext once the rod has settled."""
    f_ext = 3000.0
    res = _hold(tight_bench, duration=2.0, inputs={"f_ext": f_ext})
    p = plant_params(tight_bench)
    f = (res["p1"] * p[ix.A1] - res["p2"] * p[ix.A2]
         - res["p3"] * p[ix.A3] + res["p4"] * p[ix.A4])
    assert abs(res["v"][-1]) < 1e-6
    # residual is the Coulomb friction the rod can hold at rest (|F_c tanh(v/kc)| <= F_c)
    assert abs(f[-1] - f_ext) < 1.0 + p[ix.F_COUL] * abs(math.tanh(res["v"][-1] / p[ix.K_C]))
    # and the compression it took follows the hydraulic stiffness (5.23)
    from hydraulic_ftc.config.derived import stiffness

    dx_expected = -f_ext / stiffness(tight_bench, 0.0, include_load=True)
    assert res["x"][-1] == pytest.approx(dx_expected, rel=0.05)


@pytest.mark.parametrize("p_bar", [1.0, 10.0, 100.0])
def test_effective_bulk_modulus_hand_values(p_bar):
    """(5.12)-(5.15) with eps_A0 = 0.01, beta_F = 7000 bar, c_ad = 1.4, p_atm = 1.01325 bar.

    p_bar is the absolute pressure. Hand computation:
      eps_A = 1 / ((1 - 0.01)/0.01 * (p/p_atm)^(1/1.4) + 1)           (5.15)
      beta_eff = 1 / (1/beta_F + eps_A (1/(1.4 p) - 1/beta_F))         (5.12), (5.13)
    """
    hand = {  # computed with the formulas above, values in bar
        1.0: 1.0 / (1 / 7000 + (1 / (99 * (1 / 1.01325) ** (1 / 1.4) + 1)) * (1 / 1.4 - 1 / 7000)),
        10.0: 1.0 / (1 / 7000 + (1 / (99 * (10 / 1.01325) ** (1 / 1.4) + 1))
                     * (1 / 14 - 1 / 7000)),
        100.0: 1.0 / (1 / 7000 + (1 / (99 * (100 / 1.01325) ** (1 / 1.4) + 1))
                      * (1 / 140 - 1 / 7000)),
    }
    got = effective_bulk_modulus(p_bar * BAR, 0.01, 7000 * BAR, 1.4, 1.01325 * BAR) / BAR
    assert got == pytest.approx(hand[p_bar], rel=1e-12)
    # magnitudes: air dominates at 1 bar, almost pure oil at 100 bar
    lo, hi = {1.0: (100, 200), 10.0: (3000, 4000), 100.0: (6500, 7000)}[p_bar]
    assert lo < got < hi


def test_bulk_modulus_without_air_is_constant():
    for p in (1e5, 1e6, 1e7):
        assert effective_bulk_modulus(p, 0.0, 7e8, 1.4, 1.01325e5) == 7e8


def test_natural_frequency_calibration():
    """5.1.3: test cylinder omega_n(25 mm) ~ 640 rad/s with (5.22)-(5.23), M = 25 kg."""
    b = load_bench()
    w = natural_frequency(b, 0.025)
    assert w == pytest.approx(640.0, rel=0.005)
    # hand computation of (5.23) from the bench geometry (x measured from mid-stroke)
    a1 = math.pi / 4 * 0.08**2
    a2 = a1 - math.pi / 4 * 0.04**2
    vd = b.test_cylinder.dead_volume_piston_l * 1e-3
    v1 = vd + a1 * (0.25 + 0.025)
    v2 = b.test_cylinder.dead_volume_rod_l * 1e-3 + a2 * (0.25 - 0.025)
    kh = 7000e5 * (a1**2 / v1 + a2**2 / v2)
    assert w == pytest.approx(math.sqrt(kh / 25.0), rel=1e-12)
    # the emulated masses of fig. 5.7 bring it far below the valve (377 rad/s)
    assert natural_frequency(b, 0.025, mass=6000.0, include_load=True) < 60.0


def test_regularised_orifice():
    dp_tr = 1e5
    # turbulent above the transition: sqrt law within 0.1 % at 20 bar
    assert reg_sqrt(20e5, dp_tr) == pytest.approx(math.sqrt(20e5), rel=1e-3)
    # odd, finite slope at zero (laminar): dp / sqrt(dp_tr)
    assert reg_sqrt(-20e5, dp_tr) == -reg_sqrt(20e5, dp_tr)
    assert reg_sqrt(1.0, dp_tr) == pytest.approx(1.0 / math.sqrt(dp_tr), rel=1e-9)
    assert reg_sqrt(0.0, dp_tr) == 0.0


def test_no_nan_for_any_admissible_input():
    """Valve commands in [-1, 1] (held hard over into the end stops), leakage areas and
    air ratio in [0, 0.05] never produce NaN or infinity; absolute pressures stay >= 0."""
    b = load_bench()
    rng = np.random.default_rng(7)
    traj = tr.constant(duration=1.5)
    n = len(traj.t)
    t = traj.t
    for case in range(6):
        u = np.zeros((n, 2))
        u[:, 0] = rng.choice([-1.0, 1.0]) * np.where(t < 0.75, 1.0, -1.0)
        u[:, 1] = -u[:, 0] * rng.uniform(0.2, 1.0)  # load valve lets the rod through
        inputs = {
            "a_leak_int": float(rng.uniform(0, 20e-6)),
            "a_leak_ext1": float(rng.uniform(0, 20e-6)),
            "a_leak_ext2": float(rng.uniform(0, 20e-6)),
            "air_ratio": float([0.0, 0.05, 0.01, 1e-4, 0.05, 0.03][case]),
        }
        res = hf.simulate(b, trajectory=traj, controller="open_loop",
                          valve_profile=u, noise=False, inputs=inputs)
        assert np.all(np.isfinite(res.data))
        p_atm = b.fluid.atmospheric_pressure_bar * BAR
        for c in ("p1", "p2", "p3", "p4"):
            assert res[c].min() >= -p_atm
        lo, hi = -0.2, 0.2
        # the rod reached an end stop and did not pass it by more than a few mm
        assert res["x"].min() > lo - 0.005 and res["x"].max() < hi + 0.005
        assert max(abs(res["x"].min()), res["x"].max()) > 0.15
