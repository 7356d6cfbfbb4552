"""Tuning (thesis ch. 8.2-8.3, app. D): problems, pymoo GA, evaluator backends, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import hydraulic_ftc as hf
from hydraulic_ftc.cli import app
from hydraulic_ftc.config.estimator import load_estimator
from hydraulic_ftc.config.iarc import load_bounds, load_gains
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.tuning import problems as pr
from hydraulic_ftc.tuning.ga import (
    DaskEvaluator,
    GaOptions,
    LocalEvaluator,
    SerialEvaluator,
    evaluate_many,
    make_evaluator,
    run_ga,
)
from hydraulic_ftc.tuning.sensitivity import scaled_bounds

runner = CliRunner()
SHORT = 3.0  # [s] of the optimisation trajectory in the real-problem tests


# ------------------------------------------------------------------------------------------
# decision variables and cost functions
# ------------------------------------------------------------------------------------------


def test_gain_variables_are_table_8_2():
    # table 8.2: k1 [1, 250] x 0.05, k2 [1, 200] x 1, k3 [1, 1550] x 1e-10, k_scale [1, 300]
    vs = {v.name: v for v in pr.GainProblem(free_eps=False).variables()}
    assert list(vs) == ["k1", "k2", "k3", "k_scale"]
    assert (vs["k1"].low, vs["k1"].high, vs["k1"].scale) == (1.0, 250.0, 0.05)
    assert (vs["k3"].high, vs["k3"].scale) == (1550.0, 1e-10)
    assert vs["k_scale"].high == 300.0
    # app. D.2's table differs: k3 up to 1500, k_scale up to 500
    d2 = {v.name: v for v in pr.GAIN_BOUNDS["table_d_2"]}
    assert (d2["k3"].high, d2["k_scale"].high) == (1500.0, 500.0)
    free = [v.name for v in pr.GainProblem().variables()]
    assert free[-2:] == ["eps2", "eps3"]


def test_fixed_eps_come_from_table_8_1_row():
    # table 8.1: eps3 = 1 / 3 / 8 for ranges 1 / 2 / 3, eps2 = 200
    for ranges, eps3 in (("table_8_1_range1", 1.0), ("table_8_1_range2", 3.0),
                         ("table_9_1", 8.0)):
        p = pr.GainProblem(ranges=ranges, free_eps=False)
        assert p.fixed_eps() == (200.0, eps3)
        g = p.settings_from([76.5, 129.0, 35.0, 197.0])
        assert (g.eps2, g.eps3) == (200.0, eps3)
        assert g.k1_1_s == pytest.approx(3.825)
    with pytest.raises(ConfigError, match="eps2"):
        pr.GainProblem(ranges="table_12_2", free_eps=False).fixed_eps()


def test_estimator_variables_map_table_8_3():
    # table 8.3 (= D.14) optimum in table D.13's normalised units
    p = pr.EstimatorProblem(base_estimator="table_8_3")
    assert len(p.variables()) == 26
    x = p.x_from(load_estimator())
    expect = [4250, 2690, 2890, 2140, 48.4, 3140, 3060, 279, 240, 320, 197, 164, 198, 159,
              0.148, 0.010, 0.023, 0.979, 0.639, 0.621, 1190, 1290, 1030, 9.32, 6.86, 14.3]
    np.testing.assert_allclose(x, expect, rtol=1e-9)
    s = p.settings_from(x)
    assert s == load_estimator()
    # Gamma3;1,1(0) and theta_dot_M;5 are shared by estimators 2 and 3 (table D.13 note)
    s2 = p.settings_from(np.where(np.arange(26) == 4, 100.0, x))
    assert s2.estimator3.gamma0[0] == s2.estimator2.gamma0[0] == pytest.approx(100e-12)


def test_cost_functions():
    t = np.linspace(0.0, 1.0, 1001)
    v = np.sin(t)
    assert pr.rms_acceleration_error(t, v, np.cos(t)) < 1e-4  # (8.2)-(8.3), O(dt) ends
    assert pr.rms_acceleration_error(t, v, np.cos(t) + 0.5) == pytest.approx(0.5, rel=1e-4)
    truth = np.zeros((len(t), 7))
    est = np.zeros((len(t), 7))
    est[:, 0] = 500.0  # 500 kg error x 1/5000 (8.8)
    est[:, 3] = 1e6  # D1n is not weighted
    cost, terms = pr.weighted_parameter_error(t, est, truth)
    assert cost == pytest.approx(0.1)
    assert terms[3] == 0.0
    assert pr.penalty_cost(10.0, "aborted", 0.25) == pytest.approx(17.5)
    assert pr.penalty_cost(10.0, "non-finite", 0.9) == 30.0


def test_gain_evaluation_is_the_simulator_run():
    """The evaluation fast path (prepared once, controller arrays rebuilt) = hf.simulate."""
    p = pr.GainProblem(duration=SHORT)
    g = load_gains("tuned")
    r = p.evaluate(g)
    assert r["status"] == "ok" and set(r) >= {"cost", "rms_position_error_mm"}
    assert not any(isinstance(v, np.ndarray) for v in r.values())  # metrics only
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options

    traj = pr.truncated_trajectory("optimisation", SHORT, 25.0, 1e-3)
    res = hf.simulate(controller="iarc", scenario="nominal", trajectory=traj, noise=False,
                      iarc=iarc_options(CampaignOptions(gains="tuned",
                                                        estimator=p.estimator)))
    assert r["cost"] == pr.rms_acceleration_error(res["t"], res["v"], res["a_ref"])
    assert p.evaluate(p.x_from(g))["cost"] == r["cost"]


def test_unstable_run_is_stopped_and_penalised():
    # very high gains and tiny eps: the unlimited valve command passes 1.5 (D.2)
    p = pr.GainProblem(duration=SHORT, bounds="wide")
    r = p.evaluate([250.0, 2000.0, 1000.0, 2000.0, 50.0, 1.0])
    assert r["status"] in ("aborted", "non-finite")
    assert r["fraction_done"] < 1.0
    assert r["cost"] >= p.penalty


# ------------------------------------------------------------------------------------------
# the GA
# ------------------------------------------------------------------------------------------


def test_ga_finds_known_optimum():
    p = pr.AnalyticProblem(function="sphere", optimum=(0.3, -1.2, 2.0))
    res = run_ga(p, GaOptions(generations=40, population=30, seed=3))
    np.testing.assert_allclose(res.best_x, p.optimum, atol=0.03)
    assert res.best_cost < 1e-3
    assert [h["generation"] for h in res.history] == list(range(1, 41))
    assert res.history[-1]["best_cost"] <= res.history[0]["best_cost"]
    # a multimodal one: the global minimum of a shifted Rastrigin
    p2 = pr.AnalyticProblem(function="rastrigin", optimum=(0.5, -0.7))
    res2 = run_ga(p2, GaOptions(generations=60, population=60, seed=1))
    np.testing.assert_allclose(res2.best_x, p2.optimum, atol=0.05)


def test_same_seed_same_result_serial_and_parallel():
    p = pr.AnalyticProblem(function="rastrigin", optimum=(0.5, -0.7, 1.1))
    opt = GaOptions(generations=6, population=12, seed=7)
    a = run_ga(p, opt, SerialEvaluator())
    with LocalEvaluator(2) as ev:
        b = run_ga(p, opt, ev)
    np.testing.assert_array_equal(a.population_x, b.population_x)
    np.testing.assert_array_equal(a.population_f, b.population_f)
    np.testing.assert_array_equal(a.best_x, b.best_x)
    c = run_ga(p, GaOptions(generations=6, population=12, seed=8))
    assert not np.array_equal(a.population_x, c.population_x)


def test_resume_continues_the_same_search(tmp_path):
    p = pr.AnalyticProblem(function="rastrigin", optimum=(0.5, -0.7, 1.1))
    opt = GaOptions(generations=8, population=10, seed=5)
    full = run_ga(p, opt)
    ck = tmp_path / "checkpoint.pkl"

    def interrupt(rec):
        if rec["generation"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_ga(p, opt, checkpoint=ck, progress=interrupt)
    resumed = run_ga(None, GaOptions(generations=8), resume=ck, checkpoint=ck)
    assert len(resumed.history) == 8
    np.testing.assert_array_equal(full.population_x, resumed.population_x)
    np.testing.assert_array_equal(full.population_f, resumed.population_f)
    assert full.best_cost == resumed.best_cost
    assert [h["best_cost"] for h in full.history] == [h["best_cost"] for h in resumed.history]


def test_bad_options():
    with pytest.raises(ConfigError, match="generations"):
        run_ga(pr.AnalyticProblem(), GaOptions(generations=0))
    with pytest.raises(ConfigError, match="workers"):
        make_evaluator(workers=0)
    with pytest.raises(ConfigError, match="checkpoint"):
        run_ga(None, GaOptions(), resume="/nonexistent/checkpoint.pkl")


# ------------------------------------------------------------------------------------------
# Dask
# ------------------------------------------------------------------------------------------


def test_dask_local_cluster_gives_the_same_costs():
    from distributed import Client, LocalCluster

    gp = pr.GainProblem(duration=SHORT)
    xs = [gp.x_from(load_gains("tuned")), np.array([120.0, 80.0, 400.0, 150.0, 1500.0, 40.0])]
    serial = evaluate_many(gp, xs, SerialEvaluator())
    with LocalEvaluator(2) as ev:
        local = evaluate_many(gp, xs, ev)
    ap = pr.AnalyticProblem()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        # by address, as --scheduler does
        with DaskEvaluator(cluster.scheduler_address) as dev:
            dev.warm()
            assert dev.n_workers == 2
            dask_res = evaluate_many(gp, xs, dev)
            # a GA through the cluster takes the same path as the serial one
            opt = GaOptions(generations=3, population=8, seed=2)
            g_dask = run_ga(ap, opt, dev)
        with Client(cluster) as client:
            assert DaskEvaluator(client).map([(ap, [0.0, 0.0, 0.0])])[0]["cost"] == \
                pytest.approx(0.09 + 1.44 + 4.0)
    for a, b, c in zip(serial, local, dask_res, strict=True):
        assert a["cost"] == b["cost"] == c["cost"]
    g_ser = run_ga(ap, GaOptions(generations=3, population=8, seed=2))
    np.testing.assert_array_equal(g_ser.population_x, g_dask.population_x)


def test_unreachable_scheduler_is_a_config_error():
    with pytest.raises(ConfigError, match="Dask scheduler"):
        DaskEvaluator("tcp://127.0.0.1:9", timeout_s=1.0)


# ------------------------------------------------------------------------------------------
# sensitivity and CLI
# ------------------------------------------------------------------------------------------


def test_scaled_bounds_change_theta_range_width():
    b = load_bounds("table_9_1")
    up = scaled_bounds(b, "d21n_l_min", 1.05)
    assert up.d21n_l_min == pytest.approx((-9.45, 1.05))
    lo, hi = b.si()
    lo2, hi2 = scaled_bounds(b, "bulk_modulus_bar", 1.05).si()
    # theta5 = 1/beta: its range grows by 5 %
    assert hi2[4] - lo2[4] == pytest.approx(1.05 * (hi[4] - lo[4]))


def test_cli_tune_gains_resume_and_presets(tmp_path):
    out = tmp_path / "g"
    args = ["tune", "gains", "--generations", "2", "--population", "4", "--duration",
            str(SHORT), "--workers", "1", "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    for f in ("gains.toml", "summary.md", "summary.json", "convergence.png", "checkpoint.pkl"):
        assert (out / f).is_file(), f
    doc = json.loads((out / "summary.json").read_text())
    assert len(doc["history"]) == 2 and doc["problem"]["free_eps"] is True
    assert "thesis table_9_2" in doc["comparisons"] and "preset tuned" in doc["comparisons"]
    g = load_gains(out / "gains.toml")
    assert g.k1_1_s == pytest.approx(doc["variables"][0]["best_si"])
    # resume the same search for one more generation
    r = runner.invoke(app, ["tune", "gains", "--generations", "3", "--workers", "1",
                            "--resume", str(out / "checkpoint.pkl"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert len(json.loads((out / "summary.json").read_text())["history"]) == 3
    # hftc simulate accepts the written preset
    sim = tmp_path / "sim"
    r = runner.invoke(app, ["simulate", "--controller", "iarc", "--gains", str(out / "gains.toml"),
                            "--trajectory", "optimisation", "--duration", "25", "--no-noise",
                            "--no-plot", "--out", str(sim)])
    assert r.exit_code == 0, r.output
    run = json.loads((sim / "summary.json").read_text())["run"]
    assert run["iarc"]["gains"]["name"] == "ga_tuned"


def test_cli_tune_estimator_and_sensitivity(tmp_path):
    out = tmp_path / "e"
    r = runner.invoke(app, ["tune", "estimator", "--generations", "1", "--population", "3",
                            "--duration", str(SHORT), "--workers", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    est = load_estimator(out / "estimator.toml")
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options

    assert iarc_options(CampaignOptions(estimator=str(out / "estimator.toml"))).estimator == est
    sens = tmp_path / "s"
    r = runner.invoke(app, ["tune", "sensitivity", "--duration", str(SHORT), "--workers", "1",
                            "--out", str(sens)])
    assert r.exit_code == 0, r.output
    doc = json.loads((sens / "sensitivity.json").read_text())
    assert len(doc["ranges"]) == 7 and len(doc["eps"]) == 2
    assert (sens / "sensitivity.png").stat().st_size > 1000


@pytest.mark.parametrize("args, msg", [
    (["tune", "gains", "--generations", "0"], "generations"),
    (["tune", "gains", "--ranges", "no_such_ranges"], "no_such_ranges"),
    (["tune", "gains", "--bounds", "nope"], "bounds"),
    (["tune", "estimator", "--gains", "no_such_gains"], "no_such_gains"),
    (["tune", "gains", "--eps-fixed", "--ranges", "table_12_2"], "eps2"),
    (["tune", "gains", "--resume", "/nonexistent/ck.pkl"], "checkpoint"),
    (["tune", "gains", "--cost", "jerk"], "cost"),
])
def test_cli_bad_input_exit_2_and_nothing_written(tmp_path, args, msg):
    out = tmp_path / "o"
    r = runner.invoke(app, args + ["--workers", "1", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert msg in r.output
    assert not out.exists()


def test_cli_unreachable_scheduler_exit_2(tmp_path):
    out = tmp_path / "o"
    r = runner.invoke(app, ["tune", "gains", "--scheduler", "tcp://127.0.0.1:9", "--out",
                            str(out)])
    assert r.exit_code == 2, r.output
    assert "Dask scheduler" in r.output
    assert not out.exists()
