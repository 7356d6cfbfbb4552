"""Replay, verification (thesis 11.1) and the simulation-error fit, tested against truth:
recordings made by the simulator from benches whose parameters differ from the default."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import load_bench, plant_params
from hydraulic_ftc.identify import experiment as ex
from hydraulic_ftc.identify.fit import bench_for, fit
from hydraulic_ftc.identify.recording import _assemble
from hydraulic_ftc.identify.replay import mechanical_replay, replay
from hydraulic_ftc.identify.workflow import verify, write_verification
from hydraulic_ftc.physics import indices as ix

BENCH = load_bench()
#: the perturbed "real" bench of the truth tests (issue 12)
TRUTH = {"flow_gain_test": 0.88, "flow_gain_load": 0.88, "dead_volume_test": 1.4,
         "dead_volume_load": 1.4, "coulomb_friction_n": 260.0, "leak_internal_mm2": 0.3}


def as_recording(res, measured=True):
    names = ("x", "v", "p1", "p2", "p3", "p4", "ps", "pt")
    sig = {k: (k, res[f"{k}_meas"] if measured else res[k]) for k in names}
    sig["u_t"] = ("u_t_cmd", res["u_t_cmd"])
    sig["u_l"] = ("u_l_cmd", res["u_l_cmd"])
    return _assemble("sim", res["t"], sig)


@pytest.fixture(scope="module")
def step_recording():
    t, u = ex.step_experiment(BENCH)
    z = np.zeros(len(t))
    res = hf.simulate(bench_for(BENCH, TRUTH), trajectory=tr.Trajectory("step", t, z, z, z, z),
                      controller="open_loop", valve_profile=u, noise=True, seed=3)
    return as_recording(res)


def test_replay_of_a_noise_free_recording_is_the_simulator_itself():
    """Same bench, noise off: the open-loop replay reproduces the closed-loop run."""
    res = hf.simulate(BENCH, trajectory="sine", duration=3.0, noise=False)
    rec = as_recording(res)
    out = replay(BENCH, rec)
    assert np.max(np.abs(out["x"] - rec["x"])) < 1e-6
    for c in ("p1", "p2", "p3", "p4"):
        assert np.max(np.abs(out[c] - rec[c])) < 0.05e5
    v = verify(BENCH, rec)
    assert v.metrics["model"]["x"]["nrmse"] < 1e-4
    assert v.metrics["model"]["p1"]["nrmse"] < 1e-3


def test_mechanical_equation_mode_matches_solve_ivp():
    """(5.1)-(5.3) driven by pressures held over each sample, against scipy Radau."""
    res = hf.simulate(BENCH, trajectory="sine", duration=2.5, noise=False)
    i0, i1 = 900, 1300  # through a velocity reversal (the stiff Coulomb tanh)
    rec = as_recording(res, measured=False).slice(i0, i1)
    rec.signals["v"] = res["v"][i0:i1]  # exact initial velocity for the comparison
    mech = mechanical_replay(BENCH, rec)
    p = plant_params(BENCH)
    a = (p[ix.A1], p[ix.A2], p[ix.A3], p[ix.A4])
    y = [rec["x"][0], rec["v"][0]]
    xs = [y[0]]
    for k in range(len(rec.t) - 1):
        f = (a[0] * rec["p1"][k] - a[1] * rec["p2"][k] - a[2] * rec["p3"][k]
             + a[3] * rec["p4"][k])

        def rhs(_t, s, f=f):
            fr = p[ix.B_VISC] * s[1] + p[ix.F_COUL] * np.tanh(s[1] / p[ix.K_C])
            return [s[1], (f - fr) / p[ix.MASS]]

        y = solve_ivp(rhs, (0, 1e-3), y, method="Radau", rtol=1e-10, atol=1e-12).y[:, -1]
        xs.append(y[0])
    assert np.max(np.abs(mech["x"] - np.array(xs))) < 2e-6
    # and it follows the true motion (the plant's own Newton law) closely
    assert np.max(np.abs(mech["x"] - rec["x"])) < 1e-4


def test_verify_shows_the_perturbed_bench_and_writes_figures(step_recording, tmp_path):
    v0 = verify(BENCH, step_recording)
    v1 = verify(bench_for(BENCH, TRUTH), step_recording)
    for k in ("x", "p1", "p2"):  # the true model explains the recording far better
        assert v1.metrics["model"][k]["nrmse"] < 0.5 * v0.metrics["model"][k]["nrmse"]
    assert v1.metrics["model"]["x"]["nrmse"] < 0.02
    files = write_verification(v1, tmp_path / "ver")
    for name in ("fig_11_1", "fig_11_2", "fig_11_3", "verify.json", "verify.md"):
        assert files[name].stat().st_size > 500


def test_flow_gains_and_dead_volumes_from_valve_steps(step_recording):
    """Truth: flow gain -12 % (both valves), hose/dead volume +40 %; noise on.
    Tolerances: flow gains +-2 %, dead volumes +-5 %, direction ratio +-2 %."""
    base = bench_for(BENCH, {"coulomb_friction_n": 260.0, "leak_internal_mm2": 0.3})
    r = fit(base, [step_recording], ["flow_gain_test", "flow_gain_test_neg", "flow_gain_load",
                                     "dead_volume_test", "dead_volume_load"])
    est = dict(zip(r.names, r.estimate, strict=True))
    assert est["flow_gain_test"] == pytest.approx(0.88, rel=0.02)
    assert est["flow_gain_test_neg"] == pytest.approx(1.0, rel=0.02)
    assert est["flow_gain_load"] == pytest.approx(0.88, rel=0.02)
    assert est["dead_volume_test"] == pytest.approx(1.4, rel=0.05)
    assert est["dead_volume_load"] == pytest.approx(1.4, rel=0.05)
    det = dict(zip(r.names, r.determined, strict=True))
    why = dict(zip(r.names, r.reasons, strict=True))
    assert det["flow_gain_test"] and det["flow_gain_test_neg"] and det["flow_gain_load"]
    # issue 23, V/beta: beta held, so the dead volumes are not written as determined (a
    # beta error would go into them); the capacitances V0/beta are reported instead
    assert not det["dead_volume_test"] and not det["dead_volume_load"]
    assert "bulk_modulus_bar held at 7000 bar" in why["dead_volume_test"]
    assert len(r.capacitance) == 4 and all(c["ci95"] > 0 for c in r.capacitance)
    assert all(np.isfinite(r.ci95)) and all(r.ci95 > r.ci95_independent)
    assert r.rms_scaled_residual == pytest.approx(1.0, abs=0.1)  # down to the sensor noise
    assert r.cost < 0.1 * r.cost_start


def test_dead_volumes_with_beta_held_are_not_written_and_all_reports_agree(step_recording):
    """Issue 23, V/beta: fitted with beta held, the dead volumes are not written to the
    bench; the table (.md), the notes, the JSON and the bench file say the same, and the
    capacitances V0/beta are reported with intervals, conditional on the held beta."""
    from hydraulic_ftc.identify.workflow import identification_md, identify, written_values

    base = bench_for(BENCH, {"coulomb_friction_n": 260.0, "leak_internal_mm2": 0.3})
    idn = identify([step_recording], base, names=["flow_gain_test", "flow_gain_load",
                                                  "dead_volume_test", "dead_volume_load"],
                   max_nfev=40)
    w = written_values(idn)
    assert "test_valve.rated_flow_l_min" in w
    assert not any("dead_volume" in k for k in w)  # bench file: volumes not written
    doc = idn.as_dict()
    ps = {p["name"]: p for p in doc["fit"]["parameters"]}
    assert not ps["dead_volume_test"]["determined"]
    assert "bulk_modulus_bar held" in ps["dead_volume_test"]["reason"]
    assert all(not c["determined"] and c["ci95"] > 0 for c in doc["fit"]["capacitance"])
    assert any(n.startswith("dead_volume_test: not determined (bulk_modulus_bar held")
               for n in idn.notes)
    md = identification_md(idn, ["step"])
    assert "| dead_volume_test |" in md and "NO: bulk_modulus_bar held at 7000 bar" in md
    assert "+-0 |" not in md and "+-0 " not in md


def test_undeterminable_parameters_are_reported_not_invented(step_recording):
    """Volumes and the bulk modulus enter the pressure build-up as V/beta (5.4)-(5.5):
    with little stroke change the data determine mainly their combination (|rho| > 0.9);
    the air ratio has no visible effect at these pressures: not determined."""
    base = bench_for(BENCH, {k: v for k, v in TRUTH.items() if "dead" not in k})
    r = fit(base, [step_recording], ["dead_volume_test", "dead_volume_load",
                                     "bulk_modulus_bar", "air_ratio"], max_nfev=30)
    pairs = {(a, b) for a, b, _ in r.correlated_pairs(0.9)}
    assert ("dead_volume_test", "bulk_modulus_bar") in pairs
    est = dict(zip(r.names, r.determined, strict=True))
    assert not est["air_ratio"]


def test_internal_leakage_from_position_holds():
    """Truth: one leakage needle opened (A_LeakInt = 0.3 mm2) on the perturbed bench; the
    hold commands of the C.2 experiment carry the leak flow. Tolerance +-10 %."""
    truth = bench_for(BENCH, TRUTH)
    traj = ex.leakage_experiment(BENCH, positions_mm=(-80, 0, 80), hold_s=1.5)
    res = hf.simulate(truth, trajectory=traj, noise=True, seed=5)
    # factors are relative to the base bench: the test valve's is unknown here too
    base = bench_for(BENCH, {k: v for k, v in TRUTH.items()
                             if k not in ("leak_internal_mm2", "flow_gain_test")})
    r = fit(base, [as_recording(res)], ["leak_internal_mm2", "flow_gain_test"])
    est = dict(zip(r.names, r.estimate, strict=True))
    assert est["leak_internal_mm2"] == pytest.approx(0.3, rel=0.1)
    assert est["flow_gain_test"] == pytest.approx(0.88, rel=0.02)
    assert all(r.determined)


@pytest.fixture(scope="module")
def step_plan():
    t, u = ex.step_experiment(BENCH)
    z = np.zeros(len(t))
    return tr.Trajectory("step", t, z, z, z, z), u


@pytest.mark.parametrize("truth, name, tol", [
    ({"spool_bandwidth_test": 300.0}, "spool_bandwidth_test", 30.0),  # +-10 %
    ({"bulk_modulus_bar": 5500.0}, "bulk_modulus_bar", 275.0),  # +-5 %
    ({"air_ratio": 0.01}, "air_ratio", 0.003),  # absolute
])
def test_spool_bandwidth_bulk_modulus_and_air_from_valve_steps(step_plan, truth, name, tol):
    """One quantity differs from the default at a time; fitted with the test flow gain."""
    traj, u = step_plan
    res = hf.simulate(bench_for(BENCH, truth), trajectory=traj, controller="open_loop",
                      valve_profile=u, noise=True, seed=3)
    r = fit(BENCH, [as_recording(res)], ["flow_gain_test", name])
    est = dict(zip(r.names, r.estimate, strict=True))
    assert est[name] == pytest.approx(truth[name], abs=tol)
    assert est["flow_gain_test"] == pytest.approx(1.0, abs=0.005)
    assert all(r.determined)


def test_flow_gain_per_direction(step_plan):
    """A valve whose negative spool direction passes 10 % less flow: the plant receives
    the negative commands scaled by 0.9, the recording holds the commands sent."""
    traj, u = step_plan
    ua = u.copy()
    ua[ua[:, 0] < 0, 0] *= 0.9
    res = hf.simulate(BENCH, trajectory=traj, controller="open_loop", valve_profile=ua,
                      noise=True, seed=3)
    rec = as_recording(res)
    rec.signals["u_t"] = u[:, 0].copy()
    r = fit(BENCH, [rec], ["flow_gain_test", "flow_gain_test_neg"])
    est = dict(zip(r.names, r.estimate, strict=True))
    assert est["flow_gain_test"] == pytest.approx(1.0, abs=0.01)
    assert est["flow_gain_test_neg"] == pytest.approx(0.9, abs=0.01)


def test_which_leakage_needle_is_open_and_the_valve_leakage():
    """External needle 1 opened (0.2 mm2), internal closed, valve leakage at its nominal
    1.2 L/min at 140 bar (C.2.1): all three fitted from the holds, each recovered."""
    traj = ex.leakage_experiment(BENCH, positions_mm=(-80, 0, 80), hold_s=1.5)
    res = hf.simulate(bench_for(BENCH, {"leak_external_1_mm2": 0.2}), trajectory=traj,
                      noise=True, seed=5)
    r = fit(BENCH, [as_recording(res)], ["leak_internal_mm2", "leak_external_1_mm2",
                                         "valve_leakage_test_l_min"])
    est = dict(zip(r.names, r.estimate, strict=True))
    assert est["leak_external_1_mm2"] == pytest.approx(0.2, rel=0.1)
    assert est["leak_internal_mm2"] < 0.02  # closed: within the absolute tolerance of 0
    assert est["valve_leakage_test_l_min"] == pytest.approx(1.2, abs=0.1)
    assert all(r.determined)


def test_a_fit_the_model_cannot_explain_determines_nothing(step_recording):
    """Fitting the test flow gain alone while the volumes, the load valve and the leak of
    the recording's bench are wrong: the optimum leaves residuals far above the sensor
    noise, so no estimate is taken (the small interval would be invented precision)."""
    r = fit(BENCH, [step_recording], ["flow_gain_test"])
    assert r.misfit and r.rms_scaled_residual > 1.5
    assert not any(r.determined) and "does not explain" in r.message
