"""Model defects of issue 10, item 5, each against a number with a source.

a. the sub-step choice counts the leak orifices (checked against scipy solve_ivp Radau on
   the same derivative) and refuses a bench stiffer than its cap, naming the field;
b. cavitation conserves oil: integrated flows = volume change (continuity (5.4)-(5.7));
c. the load cylinder's dead volumes are bench fields of their own (the test side stays
   calibrated to (5.22), tested in test_physics / test_linear);
d. port relief valves keep a locked load cylinder below the D633's rating;
e. a lost pump (supply at tank pressure) runs and the rod cannot gain motion;
f. a valve CSV reaches the valve at its time stamps (plus the control delay for commands).
"""

from __future__ import annotations

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import bench_with, load_bench, plant_params
from hydraulic_ftc.config.derived import (
    MAX_AUTO_SUBSTEPS,
    explicit_rates,
    relief_characteristic,
    required_substeps,
)
from hydraulic_ftc.errors import ConfigError, HftcError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import chamber_bulk_modulus, chamber_flows, chamber_volumes
from hydraulic_ftc.sim.reference import run_reference
from hydraulic_ftc.sim.simulate import build_schedule, prepare, run_prepared

BAR = 1e5
L_MIN = 1e-3 / 60


def _open_loop(bench, u, duration, inputs=None, substeps=None):
    traj = tr.constant(duration=duration)
    prof = np.tile(np.asarray(u, dtype=float), (len(traj.t), 1))
    return prepare(bench, trajectory=traj, controller="open_loop", valve_profile=prof,
                   noise=False, inputs=inputs, substeps=substeps)


# --- a. sub-steps and leak orifices ------------------------------------------------------


def test_big_internal_leak_raises_substeps_and_matches_radau():
    """100 mm2 internal leak (the schedule's limit, 1e-4 m2), u_t = 0.3, 0.3 s open loop.

    Reference: scipy solve_ivp Radau (rtol 1e-8) on the same derivative (sim/reference.py).
    Before the fix the kernel ran one 1 ms RK4 step and settled at -7.7 L/min against the
    reference's +15.9 L/min (wrong sign).
    """
    prep = _open_loop(load_bench(), (0.3, 0.0), 0.3, inputs={"a_leak_int": 1e-4})
    # the leak eigenvalue beta G (1/V1 + 1/V2), G = C_d A sqrt(2/rho) / sqrt(dp_tr), sets it
    rates = explicit_rates(prep.bench, prep.sched)
    assert "leakage.internal_area_mm2" in max(rates, key=rates.get)
    assert prep.n_sub == required_substeps(prep.bench, prep.sched) > 1
    res = run_prepared(prep)
    ref = run_reference(prep)
    q, q_ref = res["q_leak_int"] / L_MIN, ref["q_leak_int"] / L_MIN
    assert q_ref[-1] > 10.0  # the reference's leak flows from chamber 1 to 2
    assert np.max(np.abs(q[100:] - q_ref[100:])) < 0.05  # L/min, after the start transient
    assert np.max(np.abs(res["x"] - ref["x"])) < 1e-5  # m
    assert np.max(np.abs(res["p1"] - ref["p1"])) < 0.5 * BAR


def test_leak_rate_estimate_is_the_two_chamber_eigenvalue():
    """Linearised (5.9) between chambers 1 and 2: lambda = -beta G (1/V1 + 1/V2)."""
    b = load_bench()
    p = plant_params(b)
    sched = build_schedule(b, np.arange(3) * 1e-3, {"a_leak_int": 1e-4})
    g = p[ix.CD_ORIF] * 1e-4 / np.sqrt(p[ix.DP_TR])
    lam = max(p[ix.BETA_F] * g * (1 / (p[ix.V01] + p[ix.A1] * x) + 1 / (p[ix.V02] - p[ix.A2] * x))
              for x in (-0.2, 0.0, 0.2))
    r = explicit_rates(b, sched)
    key = next(k for k in r if "orifices" in k)
    # the reported rate adds the valve edges and reliefs of the same chamber (a bound)
    assert lam <= r[key] <= lam * 1.2


@pytest.mark.parametrize("override, field", [
    # the load cylinder's stroke equals the travel: at x = -0.2 m chamber 4 is only its dead
    # volume; 1 cm3 behind a fully open valve edge: beta kq / (sqrt(dp_tr) V) ~ 9e5 1/s
    ({"load_cylinder": {"dead_volume_piston_l": 1e-3, "dead_volume_rod_l": 1e-3}},
     "load_cylinder.dead_volume_"),
    # (a 5000 mm2 internal leak was the second case; leak areas are limited to 100 mm2 by
    # the bench model since issue 8, and the sub-step count handles 100 mm2:
    # test_big_internal_leak_raises_substeps_and_matches_radau)
])
def test_substep_cap_refuses_and_names_the_field(override, field):
    stiff = bench_with(load_bench(), **override)
    with pytest.raises(HftcError) as ei:
        _open_loop(stiff, (0.0, 0.0), 0.01)
    msg = str(ei.value)
    assert field in msg and f"limit {MAX_AUTO_SUBSTEPS}" in msg
    assert isinstance(ei.value, ConfigError)  # exit code 2 in the CLI
    # an explicit plant_substeps at or above the need is the user's accepted run time
    need = int(msg.split("needs ")[1].split()[0])
    assert need > MAX_AUTO_SUBSTEPS
    assert required_substeps(stiff, at_least=need) == need


# --- b. cavitation conserves oil ------------------------------------------------------------


def _oil_balance(res, sched):
    """Per chamber: integral of the net inflow (valves, leaks, reliefs) minus the change of
    the oil it holds, (V_i - void_i) + int V_i / beta_i dp_i: continuity (5.4)-(5.7)."""
    b = res.bench
    p = plant_params(b)
    s = np.column_stack([res[n] for n in ix.STATE_NAMES])
    n = len(s)
    q = np.zeros(4)
    flow, vol, comp = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    for k in range(n):
        chamber_flows(s[k], sched[k], p, q)
        flow[k] = q
        vol[k] = chamber_volumes(s[k, ix.X_POS], p)
        for j in range(4):
            comp[k, j] = vol[k, j] / chamber_bulk_modulus(s[k, ix.P1 + j], sched[k, ix.S_EPS], p)
    dt = res["t"][1] - res["t"][0]
    zero = np.zeros((1, 4))
    inflow = np.concatenate([zero, np.cumsum(0.5 * (flow[1:] + flow[:-1]) * dt, axis=0)])
    dp = np.diff(s[:, ix.P1:ix.P4 + 1], axis=0)
    compressed = np.concatenate([zero, np.cumsum(0.5 * (comp[1:] + comp[:-1]) * dp, axis=0)])
    oil = vol - s[:, ix.VOID1:ix.VOID4 + 1]
    return inflow - (oil - oil[0]) - compressed, s[:, ix.VOID1:ix.VOID4 + 1]


def test_cavitation_with_the_load_valve_shut_conserves_oil():
    """Load valve shut, the test cylinder drives the rod out (1 s) and back (1 s): chamber 4
    grows with no inflow and cavitates, chamber 3 is pushed through its relief and then
    cavitates on the way back. The oil balance must hold; before the fix the 1 Pa clamp
    created the missing volume (about 90 cm3 in the issue's case)."""
    traj = tr.constant(duration=2.5)
    t = traj.t
    u = np.zeros((len(t), 2))
    u[:, 0] = np.where(t < 1.0, 0.5, np.where(t < 2.0, -0.5, 0.0))
    res = hf.simulate(trajectory=traj, controller="open_loop", valve_profile=u, noise=False)
    bal, void = _oil_balance(res, build_schedule(res.bench, t, None))
    assert void[:, 3].max() > 20e-6  # a real void opened (m3)
    assert void[:, 2].max() > 20e-6
    p = plant_params(res.bench)
    at_void = void > 0
    assert np.allclose(np.column_stack([res[c] for c in ("p1", "p2", "p3", "p4")])[at_void],
                       p[ix.P_CAV])  # a cavitating chamber sits at the cavitation pressure
    # 0.1 cm3 against voids of 30-50 cm3 (integration error of the 1 kHz flow record)
    assert np.max(np.abs(bal)) < 0.1e-6
    # the voids refill on the way back before any pressure builds: the rod returns
    assert abs(res["x"][-1]) < 0.01


def test_no_cavitation_no_change():
    """Nominal closed loop (baseline controller, sine): no chamber comes near the
    cavitation pressure, so the void states stay 0 and the run is identical to one with the
    old clamp level (1 Pa absolute) and no relief valves: the model only changed where
    cavitation or relief acts."""
    b = load_bench()
    old = bench_with(b, fluid={"cavitation_pressure_bar": 1e-5},
                     test_cylinder={"relief_full_flow_l_min": 0.0},
                     load_cylinder={"relief_full_flow_l_min": 0.0})
    r_new = hf.simulate(b, trajectory="sine", duration=4.0, seed=3)
    r_old = hf.simulate(old, trajectory="sine", duration=4.0, seed=3)
    for c in ("void1", "void2", "void3", "void4"):
        assert np.all(r_new[c] == 0.0)
    assert np.max(np.abs(r_new["x"] - r_old["x"])) < 1e-12
    assert np.max(np.abs(r_new["p1"] - r_old["p1"])) < 1e-3


# --- d. relief valves ---------------------------------------------------------------------------


@pytest.mark.parametrize("ps_bar", [180.0, 400.0])
def test_locked_load_cylinder_stays_below_the_valve_rating(ps_bar):
    """Load valve shut, test valve fully open for 1 s (the issue's locked case). Without
    relief p3 reaches 525 / 858 bar (180 / 400 bar supply: the test piston's force on the
    small load piston); with the port reliefs it stays below the D633's 350 bar."""
    b = load_bench()
    none = bench_with(b, test_cylinder={"relief_full_flow_l_min": 0.0},
                      load_cylinder={"relief_full_flow_l_min": 0.0})
    inputs = {"ps": ps_bar * BAR}
    r0 = run_prepared(_open_loop(none, (1.0, 0.0), 1.0, inputs=inputs))
    r = run_prepared(_open_loop(b, (1.0, 0.0), 1.0, inputs=inputs))
    assert r0["p3"].max() > 500 * BAR  # the defect this guards against
    rating = b.load_valve.max_pressure_bar * BAR
    for c in ("p1", "p2", "p3", "p4"):
        assert r[c].max() < rating
    crack, k = relief_characteristic(b.load_cylinder)
    assert r["p3"].max() > crack  # it is the relief that holds it


def test_relief_flow_follows_its_characteristic():
    """At 180 bar the rod pushes through the locked load cylinder at a steady speed: the
    relief passes what the piston displaces less what the shut valve leaks out (C.2.1),
    Q = A3 v + K_v (p_s + p_t - 2 p3), so p3 - p_t = p_crack + Q / K (the override line)."""
    b = load_bench()
    r = run_prepared(_open_loop(b, (1.0, 0.0), 0.9))
    p = plant_params(b)
    crack, k = relief_characteristic(b.load_cylinder)
    i = len(r["t"]) - 1
    assert r["v"][i] > 0.1  # steady push, far from the end stop
    q = p[ix.A3] * r["v"][i] + p[ix.KLEAK_L] * (r["ps"][i] + r["pt"][i] - 2 * r["p3"][i])
    expected = r["pt"][i] + crack + q / k
    assert r["p3"][i] == pytest.approx(expected, rel=2e-3)


def test_relief_setting_above_the_valve_rating_is_refused():
    with pytest.raises(ConfigError, match="max_pressure_bar"):
        bench_with(load_bench(), load_cylinder={"relief_cracking_bar": 340.0,
                                                "relief_full_flow_bar": 380.0})


# --- e. pump loss ---------------------------------------------------------------------------------


@pytest.mark.parametrize("load_mode", ["force_controller", "ideal"])
def test_pump_loss_runs_and_the_rod_coasts_to_rest(load_mode):
    """Scenario pump_loss: supply 180 bar -> tank pressure at 5 s, IARC on the sine.

    With every valve port at tank pressure there is no power source: the rod never moves
    faster than when the pump stopped, does not follow the reference any more and creeps at
    most at the speed the tank pressure on the rod areas can drive against the viscous
    friction, F_pt / B (Newton (5.1) with (5.3))."""
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario("pump_loss").model_copy(update={"load_mode": load_mode})
    res = hf.simulate(controller="iarc", scenario=sc, iarc=iarc_options(CampaignOptions()))
    assert res.meta["status"] == "ok"
    assert np.all(np.isfinite(res.data))
    t, x, v = res["t"], res["x"], res["v"]
    p = plant_params(res.bench)
    assert res["ps"][-1] == pytest.approx(res["pt"][-1])  # the pump is gone
    before = (t > 4.0) & (t < 5.0)
    after = t > 7.0  # 2 s after the loss: 5 time constants M / B of the ideal 6.5 t load
    assert np.max(np.abs(v[before])) > 0.05  # it was moving when the pump stopped
    ke_at_loss = np.max(v[before & (t > 4.9)] ** 2)
    assert np.all(v[t > 5.05] ** 2 <= ke_at_loss)  # no motion gain (same mass before/after)
    f_pt = res["pt"][-1] * (p[ix.A1] - p[ix.A2] - p[ix.A3] + p[ix.A4])
    assert np.max(np.abs(v[after])) < abs(f_pt) / p[ix.B_VISC]
    assert np.ptp(x[after]) < 0.1 * np.ptp(res["x_ref"][after])  # it no longer tracks


def test_supply_below_tank_is_still_refused():
    with pytest.raises(ConfigError, match="tank pressure"):
        _open_loop(load_bench(), (0.0, 0.0), 0.01, inputs={"ps": 0.5 * BAR})


# --- f. valve replay ------------------------------------------------------------------------------


@pytest.mark.parametrize("applied", [True, False])
def test_valve_csv_step_reaches_the_valve_on_time(tmp_path, applied):
    """Step at t0 = 29 ms: a u_t column (valve input, as the recorded u_t) is applied at t0;
    a u_t_cmd column (controller output) at t0 + the control delay (ch. 10: one sample)."""
    cols = "u_t,u_l" if applied else "u_t_cmd,u_l_cmd"
    f = tmp_path / "valves.csv"
    f.write_text(f"t,{cols}\n0,0,0\n0.029,0.5,0.2\n0.05,0.5,0.2\n")
    traj = tr.constant(duration=0.05)
    res = hf.simulate(trajectory=traj, controller="open_loop", valve_profile=f, noise=False)
    delay = load_bench().sensors.control_delay_samples
    k0 = 29 + (0 if applied else delay)
    assert np.all(res["u_t"][:k0] == 0.0) and np.all(res["u_t"][k0:] == 0.5)
    assert np.all(res["u_l"][:k0] == 0.0) and np.all(res["u_l"][k0:] == 0.2)
    assert np.all(res["xv_t"][:k0 + 1] == 0.0) and res["xv_t"][k0 + 1] > 0.0


def test_replaying_a_recorded_run_reproduces_it(tmp_path):
    """Closed loop (baseline, no noise) -> save t, u_t, u_l -> open-loop replay: the plant
    sees the same valve inputs, so the rod moves identically."""
    rec = hf.simulate(trajectory="sine", duration=2.0, noise=False)
    f = tmp_path / "recorded.csv"
    rows = np.column_stack([rec["t"], rec["u_t"], rec["u_l"]])
    np.savetxt(f, rows, delimiter=",", header="t,u_t,u_l", comments="", fmt="%.17g")
    rep = hf.simulate(trajectory=tr.constant(duration=2.0), controller="open_loop",
                      valve_profile=f, noise=False)
    assert np.array_equal(rep["u_t"], rec["u_t"])
    assert np.max(np.abs(rep["x"] - rec["x"])) < 1e-12


def test_valve_csv_with_both_kinds_is_refused(tmp_path):
    f = tmp_path / "v.csv"
    f.write_text("t,u_t,u_t_cmd\n0,0,0\n")
    with pytest.raises(ConfigError, match="not both"):
        hf.simulate(trajectory=tr.constant(duration=0.01), controller="open_loop",
                    valve_profile=f, noise=False)
