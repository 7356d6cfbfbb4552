"""The campaign: metrics on synthetic data, and a small end-to-end run with its report."""

from __future__ import annotations

import json

import numpy as np

from hydraulic_ftc.analysis.campaign import (
    CampaignOptions,
    fault_events,
    moving_mean,
    reconvergence,
    run_campaign,
    write_report,
)
from hydraulic_ftc.config.scenario import load_scenario


def test_reconvergence_time_of_a_first_order_estimate():
    """An estimate approaching a step with time constant tau reaches 5 % of the change
    after tau ln 20 (the definition used for the report)."""
    dt = 1e-3
    t = np.arange(0, 20, dt)
    truth = np.where(t < 5.0, 100.0, 200.0)
    tau = 0.8
    est = np.where(t < 5.0, 100.0, 200.0 - 100.0 * np.exp(-(t - 5.0) / tau))
    out = reconvergence(t, est, truth, [(5.0, 5.0)], initial=False)
    assert len(out) == 1
    assert out[0]["change"] == 100.0
    assert abs(out[0]["time_s"] - tau * np.log(20)) < 2 * dt


def test_reconvergence_reports_none_when_the_estimate_never_arrives():
    t = np.arange(0, 10, 1e-3)
    truth = np.where(t < 2.0, 0.0, 1.0)
    est = np.where(t < 2.0, 0.0, 0.5)  # stuck half way
    out = reconvergence(t, est, truth, [(2.0, 2.0)], initial=False)
    assert out[0]["time_s"] is None


def test_fault_events_of_a_step_and_a_ramp():
    sc = load_scenario("leakage")
    t = np.arange(0, 50, 1e-3)
    ev = fault_events(t, sc, 5)  # theta6: internal + external leak of chamber 1
    starts = [round(a, 1) for a, _ in ev]
    assert 5.0 in starts and 27.0 in starts and 40.0 in starts
    ev_mass = fault_events(t, load_scenario("mass_step"), 0)
    assert [round(a, 3) for a, _ in ev_mass] == [15.0, 35.0]


def test_moving_mean():
    x = np.arange(10.0)
    assert np.allclose(moving_mean(x, 3)[1:-1], x[1:-1])


def test_small_campaign_writes_report_and_json(tmp_path):
    opt = CampaignOptions(gains="tuned", scenarios=("nominal", "mass_step"),
                          trajectories=("sine",), optimisation_nominal=False,
                          duration_s=20.0, workers=2)
    results = run_campaign(opt)
    assert [r["scenario"] for r in results] == ["nominal", "mass_step"]
    out = tmp_path / "camp"
    files = write_report(results, opt, out, wall_s=1.0)
    doc = json.loads(files["json"].read_text())
    cases = {c["scenario"]: c for c in doc["cases"]}
    nom = cases["nominal"]
    assert 0 < nom["rms_position_error_mm"] < 2.0
    assert "reconvergence_s" in cases["mass_step"] and "mass" in cases["mass_step"][
        "reconvergence_s"]
    md = files["report"].read_text()
    assert "Table 11.2 analogue" in md and "0.70" in md  # the thesis's sine nominal
    assert (out / "figures" / "mass_step_sine_estimates.png").stat().st_size > 20_000
    assert files["html"].read_text().startswith("<!doctype html>")
