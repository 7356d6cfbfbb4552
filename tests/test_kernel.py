"""The compiled kernel against the scipy solve_ivp reference path, determinism, sub-steps."""

from __future__ import annotations

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import bench_with, load_bench, plant_params
from hydraulic_ftc.config.derived import constant_schedule_row, required_substeps
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import coulomb_stiff_part, friction_force, friction_substep
from hydraulic_ftc.sim.reference import run_reference
from hydraulic_ftc.sim.simulate import prepare, run_prepared


def _valve_sequence(t):
    """Steps both ways, a 10 Hz sine and a hold; the load valve drains what the test pushes."""
    u = np.zeros((len(t), 2))
    u[:, 0] = np.select(
        [t < 0.2, t < 0.4, t < 0.6, t < 0.8], [0.3, -0.5, 0.1 * np.sin(2 * np.pi * 10 * t), -0.2],
        0.0,
    )
    u[:, 1] = -0.5 * u[:, 0]
    return u


@pytest.fixture(scope="module")
def open_loop_pair():
    traj = tr.constant(duration=1.0)
    prep = prepare(trajectory=traj, controller="open_loop", valve_profile=_valve_sequence(traj.t),
                   noise=False)
    return run_prepared(prep), run_reference(prep)


def test_kernel_matches_solve_ivp_open_loop(open_loop_pair):
    """Issue 2 acceptance: position within 0.5 % of the stroke travelled, pressures 1 bar.
    Reference: scipy solve_ivp (Radau, rtol 1e-8) on the same derivative and inputs."""
    k, r = open_loop_pair
    travel = np.ptp(r["x"])
    assert travel > 0.02  # the sequence really moves the rod (> 20 mm)
    assert np.max(np.abs(k["x"] - r["x"])) < 0.005 * travel
    for c in ("p1", "p2", "p3", "p4"):
        assert np.max(np.abs(k[c] - r[c])) < 1e5
    # and the default sub-step is far inside those limits (measured: 0.06 %, 0.2 bar)
    assert np.max(np.abs(k["x"] - r["x"])) < 0.002 * travel


def test_kernel_matches_solve_ivp_closed_loop_with_noise():
    """Same sensors, noise, delay and controller step in both paths (shared control_sample)."""
    prep = prepare(trajectory=tr.sine(duration=0.4, ramp_time=0.2), noise=True, seed=3)
    k = run_prepared(prep)
    r = run_reference(prep)
    travel = np.ptp(r["x"])
    assert travel > 0.01
    assert np.max(np.abs(k["x"] - r["x"])) < 0.005 * travel  # same limit as open loop
    assert np.max(np.abs(k["u_t"] - r["u_t"])) < 0.01


def test_substep_refinement_converges(open_loop_pair):
    """Halving the sub-step brings the kernel closer to the reference (order > 1)."""
    _, r = open_loop_pair
    traj = tr.constant(duration=1.0)
    errs = []
    for n_sub in (1, 2, 4):
        prep = prepare(trajectory=traj, controller="open_loop",
                       valve_profile=_valve_sequence(traj.t), noise=False, substeps=n_sub)
        k = run_prepared(prep)
        errs.append(np.max(np.abs(k["p1"] - r["p1"])))
    assert errs[0] > errs[1] > errs[2]
    assert errs[0] / errs[2] > 4.0


def test_seeded_runs_repeat_exactly():
    a = hf.simulate(trajectory="sine", duration=2.0, seed=11)
    b = hf.simulate(trajectory="sine", duration=2.0, seed=11)
    c = hf.simulate(trajectory="sine", duration=2.0, seed=12)
    assert np.array_equal(a.data, b.data)
    assert not np.array_equal(a["x_meas"], c["x_meas"])


def test_friction_split_reassembles_the_model():
    """(5.3) = [B v + F_c tanh(v / k_s)] + S(v): the split changes no force."""
    p = plant_params(load_bench())
    b, fc, kc, ks = p[ix.B_VISC], p[ix.F_COUL], p[ix.K_C], p[ix.K_SPLIT]
    for v in (-0.3, -1e-3, 0.0, 5e-4, 0.02, 0.15):
        assert friction_force(v, b, fc, ks) + coulomb_stiff_part(v, fc, p) == pytest.approx(
            friction_force(v, b, fc, kc), abs=1e-9)
    assert abs(coulomb_stiff_part(0.03, fc, p)) < 2.0  # negligible in the motion phases


def test_friction_substep_is_the_trapezoidal_rule():
    """The implicit step solves M (v1 - v0) = -tau/2 (S(v0) + S(v1)) exactly."""
    p = plant_params(load_bench())
    m, fc = p[ix.MASS], p[ix.F_COUL]
    sched = constant_schedule_row(load_bench())
    for v0 in (-0.2, -1e-3, -1e-5, 0.0, 2e-4, 0.05, 0.3):
        for tau in (1e-4, 5e-4, 1e-3):
            v1 = friction_substep(v0, tau, sched, p)
            res = m * (v1 - v0) + 0.5 * tau * (coulomb_stiff_part(v0, fc, p)
                                               + coulomb_stiff_part(v1, fc, p))
            assert abs(res) < 1e-9
            assert abs(v1) <= abs(v0) + 1e-15  # friction only dissipates


def test_required_substeps_rise_for_a_stiffer_bench():
    """A light rod on small dead volumes stiffens the oil column (5.22)-(5.23) and the end
    stops: the kernel refines its sub-step to stay stable."""
    b = load_bench()
    assert required_substeps(b) == 1
    stiff = bench_with(b, test_cylinder={"dead_volume_piston_l": 0.05, "dead_volume_rod_l": 0.05},
                       mechanics={"moving_mass_kg": 5.0})
    assert required_substeps(stiff) > 1
    res = hf.simulate(stiff, trajectory="sine", duration=3.0)
    assert res.meta["plant_substeps"] == required_substeps(stiff)
    assert np.all(np.isfinite(res.data))


def test_recorded_velocity_is_the_derivative_of_position():
    """The friction splitting must not bias the velocity seen at the samples."""
    res = hf.simulate(trajectory="sine", duration=8.0, noise=False)
    m = res["t"] > 3.0
    dxdt = np.gradient(res["x"], res["t"])
    err = dxdt[m] - res["v"][m]
    # (a splitting of the whole friction force biased v by 7 % here; the stiff-part split
    # leaves ~1e-7 m/s away from reversals)
    assert np.sqrt(np.mean(err**2)) < 0.005 * np.sqrt(np.mean(res["v"][m] ** 2))
    assert np.median(np.abs(err)) < 1e-5
