"""Robust gain tuning (issue 10 item 2): conditions, controller model != plant, seeds, GA start.

The per-condition cost is checked against an independent path: ``hf.simulate`` of the same
scenario with its ``mismatch`` section (the simulator builds the controller from the
controller's bench and the plant with the factors applied, tests/test_mismatch.py).
"""

from __future__ import annotations

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.tuning.problems import (
    ROBUST_CONDITIONS,
    RobustCondition,
    RobustGainProblem,
)

FAST = (("test_valve_flow_gain_factor", 1.15), ("test_dead_volumes_factor", 1.3),
        ("bulk_modulus_factor", 0.7), ("extra_delay_samples", 1))


def test_default_conditions_avoid_the_campaign_seeds_and_cover_both_load_modes():
    seeds = [c.seed for c in ROBUST_CONDITIONS]
    assert not set(seeds) & set(range(13))  # the scenario files use seeds 1-12
    assert len(set(seeds)) == len(seeds)
    assert {c.load_mode for c in ROBUST_CONDITIONS} == {"force_controller", "ideal"}


def test_a_campaign_seed_is_refused():
    p = RobustGainProblem(conditions=(RobustCondition("x", "ideal", 2),), duration=1.0)
    with pytest.raises(ConfigError, match="campaign"):
        p.validate()


def test_condition_cost_equals_simulate_with_the_mismatch_scenario():
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config.iarc import load_gains
    from hydraulic_ftc.config.scenario import Mismatch, load_scenario
    from hydraulic_ftc.control.setup import IarcOptions, iarc_settings

    conds = (RobustCondition("ideal fast", "ideal", 104, FAST),
             RobustCondition("emulated nominal", "force_controller", 101))
    p = RobustGainProblem(conditions=conds, duration=2.0)
    p.validate()
    g = load_gains("tuned")
    per = p.evaluate_conditions(g)
    out = p.evaluate(g)
    assert out["cost"] == pytest.approx(max(r["cost"] for r in per), rel=0, abs=0)
    # independent: simulate() with the scenario's mismatch section and the condition's seed
    sc = load_scenario("nominal").model_copy(update={
        "load_mode": "ideal", "seed": 104, "mismatch": Mismatch(**dict(FAST))})
    base = iarc_options(CampaignOptions())
    opt = IarcOptions(**{**base.__dict__, "settings": iarc_settings(gains=g,
                                                                    ranges="table_9_1"),
                         "estimator": p.iarc_options(g).estimator})
    from hydraulic_ftc.tuning.problems import truncated_trajectory

    traj = truncated_trajectory("optimisation", 2.0, 25.0, 1e-3)
    res = hf.simulate(trajectory=traj, controller="iarc", scenario=sc, iarc=opt, noise=True,
                      seed=104)
    assert res.meta["controller_bench_is_plant"] is False
    e = res["x_ref"] - res["x"]
    assert per[0]["cost"] == pytest.approx(float(np.sqrt(np.mean(e * e))), rel=1e-12)
    # and the mismatch matters: the same gains on the nominal plant differ
    res0 = hf.simulate(trajectory=traj, controller="iarc",
                       scenario=sc.model_copy(update={"mismatch": None}), iarc=opt,
                       noise=True, seed=104)
    e0 = res0["x_ref"] - res0["x"]
    assert abs(float(np.sqrt(np.mean(e0 * e0))) - per[0]["cost"]) > 1e-7


def test_light_load_conditions_put_a_real_small_inertia_on_the_plant():
    """LIGHT_LOAD_CONDITIONS (not in the default set): the plant's rod mass is the bench's
    own plus the condition's emulated mass, in ideal mode a real inertia (analysis.campaign.
    true_parameters, theta1 truth = MASS + emulated mass)."""
    from hydraulic_ftc.analysis.campaign import true_parameters
    from hydraulic_ftc.config import load_bench, plant_params
    from hydraulic_ftc.physics import indices as ix
    from hydraulic_ftc.tuning.problems import LIGHT_LOAD_CONDITIONS, _robust_context

    assert not set(LIGHT_LOAD_CONDITIONS) & set(ROBUST_CONDITIONS)
    assert not {c.seed for c in LIGHT_LOAD_CONDITIONS} & set(range(13))
    bench_mass = plant_params(load_bench())[ix.MASS]
    for c in LIGHT_LOAD_CONDITIONS:
        ctx = _robust_context("nominal", "optimisation", 1.0, True, c, 1.5)
        assert ctx.scenario.load_mode == "ideal"
        r = hf.simulate(trajectory="constant", duration=0.2, controller="iarc",
                        scenario=ctx.scenario, noise=False)
        truth = true_parameters(r, ctx.scenario)[:, 0]
        assert np.all(truth == pytest.approx(bench_mass + c.emulated_mass_kg))
    from hydraulic_ftc.tuning.problems import robust_conditions

    # `hftc tune robust --light-loads` appends them; the default set stays the 8 conditions
    assert robust_conditions() == ROBUST_CONDITIONS
    assert robust_conditions(True) == ROBUST_CONDITIONS + LIGHT_LOAD_CONDITIONS
    for v in (float("nan"), -500.0):  # not finite; below the scenario signal's range
        bad = RobustCondition("bad", "ideal", 120, emulated_mass_kg=v)
        with pytest.raises(ConfigError, match="emulated_mass_kg"):
            RobustGainProblem(conditions=(bad,), duration=1.0).validate()


def test_initial_population_holds_the_presets():
    from hydraulic_ftc.config.iarc import load_gains
    from hydraulic_ftc.tuning.ga import GaOptions, _algorithm

    p = RobustGainProblem(duration=1.0)
    alg = _algorithm(p, GaOptions(population=6, seed=3))
    X = alg.ask().get("X")
    assert X.shape == (6, 6)
    for i, name in enumerate(("tuned", "ga")):
        np.testing.assert_allclose(X[i], p.x_from(load_gains(name)), rtol=1e-12)
    lo = np.array([v.low for v in p.variables()])
    hi = np.array([v.high for v in p.variables()])
    assert np.all(X >= lo) and np.all(X <= hi)


def test_cli_bad_quantile_exits_2_and_writes_nothing(tmp_path):
    from typer.testing import CliRunner

    from hydraulic_ftc.cli import app

    out = tmp_path / "r"
    res = CliRunner().invoke(app, ["tune", "robust", "--quantile", "2", "--out", str(out),
                                   "--workers", "1"])
    assert res.exit_code == 2
    assert "quantile" in res.output
    assert not out.exists()


def test_the_problem_tunes_gains_for_its_law_form():
    # the form is part of the gain set it produces (config.iarc.Gains.acceleration_estimate,
    # docs/iarc.md "Acceleration estimate"); the shipped robust gains came from this problem
    p = RobustGainProblem(bounds="wide2", acceleration_estimate="none",
                          initial=("robust", "tuned"))
    x = p.initial_x()
    g = p.settings_from(x[0])
    assert g.acceleration_estimate == "none"
    assert p.iarc_options(g).settings.acceleration_estimate == "none"
    # the default problem keeps the thesis's form (7.44)
    q = RobustGainProblem()
    assert q.iarc_options(q.settings_from(q.initial_x()[0])).settings.acceleration_estimate \
        == "model"


def test_cli_bad_law_form_exits_2_and_writes_nothing(tmp_path):
    from typer.testing import CliRunner

    from hydraulic_ftc.cli import app

    out = tmp_path / "r"
    res = CliRunner().invoke(app, ["tune", "robust", "--acceleration-estimate", "modle",
                                   "--out", str(out), "--workers", "1"])
    assert res.exit_code == 2
    assert "acceleration-estimate" in res.output
    assert not out.exists()
