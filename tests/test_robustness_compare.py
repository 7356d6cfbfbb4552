"""Like-for-like comparison (issue 10 item 4): PID + FF baseline, ARC without adaptation, raw
reference, and the comparison mode's cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydraulic_ftc.analysis.campaign import (
    CampaignOptions,
    compare_cases,
    compare_iarc_options,
    pid_gains,
    run_compare_case,
)
from hydraulic_ftc.control import api
from hydraulic_ftc.control import baseline as bl
from hydraulic_ftc.control.baseline import BaselineGains
from hydraulic_ftc.design import controller_settings
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import command_for_flow


def _y(x=0.0, v=0.0, p1=60e5, p2=90e5, p3=60e5, p4=90e5, ps=180e5, pt=1e5):
    y = np.zeros(8)
    y[ix.Y_POS], y[ix.Y_VEL], y[ix.Y_P1], y[ix.Y_P2] = x, v, p1, p2
    y[ix.Y_P3], y[ix.Y_P4], y[ix.Y_PS], y[ix.Y_PT] = p3, p4, ps, pt
    return y


def test_pid_integral_accumulates_clamps_and_feeds_the_flow_inversion():
    g = BaselineGains(kp=3.0, ki=2.0, i_max=2.5e-3, kd=0.5)
    sup = api.SupervisorSettings()
    params = api.build(controller_settings(kind="baseline", baseline=g, supervisor=sup))
    st = api.init(params)
    dt = params.dt
    e, v = 1e-3, 0.01
    r = np.array([e, 0.02, 0.0, 0.0])  # x_ref = 1 mm, v_ref = 20 mm/s; x = 0
    y = _y(v=v)
    cp = params.cp
    for k in range(1, 4):
        api.step(params, st, y, r, dt)
        integ = params.state_layout.view(st.cs, "e_int")[0]
        assert integ == pytest.approx(k * e * dt)  # forward-Euler integral of e
        q1 = cp[bl.BP_A1] * (0.02 + 3.0 * e + 2.0 * integ + 0.5 * (0.02 - v))
        u = command_for_flow(q1, y[ix.Y_P1], y[ix.Y_PS], y[ix.Y_PT], cp[bl.BP_KQ_T],
                             cp[bl.BP_DP_TR], cp[bl.BP_DP_MIN])
        assert st.u_cmd[0] == pytest.approx(u, rel=1e-12)
    for _ in range(5000):  # 5 s of a 1 mm error: the integral stops at i_max
        api.step(params, st, y, r, dt)
    assert params.state_layout.view(st.cs, "e_int")[0] == pytest.approx(2.5e-3)


def test_pid_gains_follow_the_stated_rule_from_the_linear_model():
    from hydraulic_ftc.analysis.linear import hydraulic_mode, linearise
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.loader import bench_with

    g, rec = pid_gains()
    assert g.kp == pytest.approx(rec["gain_margin_at_kp1"] / 2)
    assert g.ki == pytest.approx(g.kp ** 2 / 10) and g.kd == 0.0
    # the P-loop gain margin is set by the oil-column mode: for L = kp / s * w^2 / (s^2 +
    # 2 zeta w s + w^2) it is 2 zeta w / kp (Merritt 1967, sec. 8.5); the linear model's
    # mode (eigenvalues) must give about the same number as the margin python-control finds
    b = load_bench()
    bm = bench_with(b, mechanics={"moving_mass_kg": b.mechanics.moving_mass_kg + 6500.0})
    wn, zeta = hydraulic_mode(linearise(bm, 0.025, 0.03, "test"))
    assert rec["gain_margin_at_kp1"] == pytest.approx(2 * zeta * wn, rel=0.25)
    assert rec["phase_crossover_rad_s"] == pytest.approx(wn, rel=0.1)
    assert 20 * math.log10(2.0) == pytest.approx(rec["pi_gain_margin_db"], abs=0.5)


def test_comparison_variants_differ_only_where_stated():
    opt = CampaignOptions()
    fixed = compare_iarc_options("arc_fixed", opt)
    raw = compare_iarc_options("iarc_default", opt, raw_reference=True)
    thesis = compare_iarc_options("iarc_thesis", opt)
    assert fixed.estimate is False and fixed.settings.filter_reference is True
    assert raw.estimate is True and raw.settings.filter_reference is False
    assert raw.settings.gains == fixed.settings.gains  # the same law, only the reference
    assert thesis.settings.gains.name != fixed.settings.gains.name
    assert compare_iarc_options("pid_ff", opt) is None
    cases = compare_cases(CampaignOptions(scenarios=("nominal",), trajectories=("sine",)))
    assert len(cases) == 13  # ideal: 1 + 3 x 2; force controller: 3 x 2
    assert ("nominal", "sine", "pid_ff", False, "ideal") in cases
    assert not any(c[2] == "pid_ff" and c[4] != "ideal" for c in cases)


def test_fixed_arc_holds_its_estimates_and_raw_reference_changes_the_figure():
    import hydraulic_ftc as hf
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario("nominal")
    opt = CampaignOptions(duration_s=3.0)
    res = hf.simulate(trajectory="sine", duration=3.0, controller="iarc", scenario=sc,
                      iarc=compare_iarc_options("arc_fixed", opt))
    th = res["theta1_hat"]
    assert np.all(th == th[0]) and th[0] == pytest.approx(sc.initial_estimates.mass_kg)
    g, _ = pid_gains()
    a = run_compare_case(("nominal", "sine", "iarc_default", False, "force_controller",
                          opt, g))
    b = run_compare_case(("nominal", "sine", "iarc_default", True, "force_controller",
                          opt, g))
    assert a["rms_position_error_mm"] != b["rms_position_error_mm"]
    p = run_compare_case(("nominal", "sine", "pid_ff", False, "ideal", opt, g))
    assert "error" not in p and p["saturated_share"] == 0.0
