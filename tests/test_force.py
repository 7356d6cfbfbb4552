"""Load-cylinder force controller (app. B, E.1, E.2): preset, c2d, recursion, margins, design.

Sources: (E.1) the continuous controller, (E.2) its published 1 kHz discretisation, (E.7) the
difference equation, (B.2) the reference force, (A.4)-(A.5) for the feed-forward; python-control
(``margin``, ``bandwidth``) and closed-form textbook results as independent references for the
loop figures of merit.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from scipy import signal

from hydraulic_ftc.analysis.linear import operating_point
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.design import force as fc
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix


@pytest.fixture(scope="module")
def bench():
    return load_bench()


@pytest.fixture(scope="module")
def plants(bench):
    return fc.load_plants(bench, 7, 0.03)


def test_thesis_preset_is_E1():
    # (E.1): (2.195e-7 s^2 + 6.551e-5 s + 0.004889) / (2.25e-8 s^3 + 0.0003 s^2 + s)
    assert fc.THESIS.num == pytest.approx(fc.E1_NUM, rel=1e-12)
    assert fc.THESIS.den == pytest.approx(fc.E1_DEN, rel=1e-12)


def test_E2_is_the_zoh_discretisation_of_E1():
    # (E.2) at 1 kHz; E.2's text names Tustin, but the coefficients are the zero-order hold
    b, a = fc.discretise(fc.THESIS, 1e-3, "zoh")
    assert fc._round_sig(b, 4) == pytest.approx(fc.E2_NUM, rel=1e-12, abs=1e-15)
    assert fc._round_sig(a, 4) == pytest.approx(fc.E2_DEN, rel=1e-12)
    chk = fc.e2_check()
    assert chk["zoh"]["matches_published_digits"]
    assert chk["zoh"]["max_abs_mismatch"] < 5e-4  # -1.003 printed for -1.002545
    ok = {m: r for m, r in chk.items() if "max_abs_mismatch" in r}
    assert min(ok, key=lambda m: ok[m]["max_abs_mismatch"]) == "zoh"
    for m in ("tustin", "foh", "impulse", "backward_diff", "euler"):
        assert not chk[m]["matches_published_digits"]
        assert chk[m]["max_rel_mismatch"] > 1.0
    # matched pole-zero cannot match the DC gain of an integrator: reported, not raised
    assert "error" in chk["matched"]


def test_difference_equation_reproduces_E7():
    # (E.7): Output(k) = 8.072e-5 E(k-1) - 8.779e-5 E(k-2) + 1.195e-5 E(k-3)
    #                   + 1.003 Output(k-1) - 0.002547 Output(k-2) + 1.62e-6 Output(k-3)
    text = fc.difference_equation(*fc.discretise(fc.THESIS, 1e-3, "zoh"))
    assert text == ("Output(k) = 8.072e-05·E(k-1) - 8.779e-05·E(k-2) + 1.195e-05·E(k-3)"
                    " + 1.003·Output(k-1) - 0.002547·Output(k-2) + 1.62e-06·Output(k-3)")


def test_force_step_runs_the_E7_recursion():
    # the compiled runtime step equals the difference equation (E.7) written out, and lfilter
    b, a = fc.discretise(fc.THESIS, 1e-3, "zoh")
    rng = np.random.default_rng(1)
    e = 50.0 * rng.standard_normal(400)  # [N], small enough not to clip
    z = fc.make_state(b)
    u = np.array([fc.force_step(b, a, z, ek, 0.0, 0.0) for ek in e])
    y = np.zeros(len(e))
    for k in range(len(e)):
        y[k] = sum(b[i] * e[k - i] for i in range(len(b)) if k - i >= 0) - sum(
            a[i] * y[k - i] for i in range(1, len(a)) if k - i >= 0)
    assert np.max(np.abs(u)) < 1.0
    assert u == pytest.approx(y, rel=1e-9, abs=1e-15)
    assert u == pytest.approx(signal.lfilter(b, a, e), rel=1e-9, abs=1e-15)
    # feed-forward adds k_ff v_ref; the command is clipped to the valve range
    z = fc.make_state(b)
    assert fc.force_step(b, a, z, 0.0, 0.03, -1.0) == pytest.approx(-0.03)
    assert fc.force_step(b, a, fc.make_state(b), 0.0, 5.0, 1.0) == 1.0


def test_published_E7_coefficients_put_the_integrator_outside_the_unit_circle():
    # consequence of printing 1.003 for 1.002545: the (E.2) denominator has a root > 1
    assert np.max(np.abs(np.roots(fc.E2_DEN))) == pytest.approx(1.000456, abs=2e-6)
    _, a = fc.discretise(fc.THESIS, 1e-3, "zoh")
    assert np.max(np.abs(np.roots(a))) == pytest.approx(1.0, abs=1e-9)


def test_margins_and_bandwidth_of_a_textbook_loop_against_python_control():
    # L(s) = 2 / (s (s + 1)(s + 2)): Routh gives the critical gain 6 at w = sqrt(2), so
    # GM = 6 / 2 = 3 (9.54 dB) at sqrt(2) rad/s; PM and bandwidth from python-control itself
    plant = control.tf([2.0], [1.0, 3.0, 2.0])
    integ = control.tf([1.0], [1.0, 0.0])
    r = fc.loop_metrics(integ, plant, t_end=40.0)
    gm, pm, wcg, wcp = control.margin(integ * plant)
    assert r["gain_margin_db"] == pytest.approx(20 * math.log10(3.0), abs=1e-3)
    assert r["phase_crossover_rad_s"] == pytest.approx(math.sqrt(2.0), rel=1e-4)
    assert r["gain_margin_db"] == pytest.approx(20 * math.log10(gm), abs=1e-3)
    assert r["phase_margin_deg"] == pytest.approx(pm, abs=1e-2)
    assert r["gain_crossover_rad_s"] == pytest.approx(wcp, rel=1e-3)
    t = control.feedback(integ * plant, 1)
    assert r["bandwidth_rad_s"] == pytest.approx(control.bandwidth(t), rel=1e-9)
    si = control.step_info(t, T=np.linspace(0.0, 40.0, 30001))
    assert r["overshoot_pct"] == pytest.approx(si["Overshoot"], rel=1e-9)
    assert r["overshoot_pct"] > 0


def test_discrete_bandwidth_of_a_first_order_lag():
    # T(z) = (1 - a) / (z - a): |T(e^{jw dt})| = g = 10^(-3/20) (python-control's -3 dB) at
    # cos(w dt) = (1 + a^2 - (1 - a)^2 / g^2) / (2 a)
    dt, a = 1e-3, 0.8
    g = 10 ** (-3 / 20)
    t = control.tf([1 - a], [1, -a], dt)
    w = math.acos((1 + a * a - (1 - a) ** 2 / g**2) / (2 * a)) / dt
    assert fc.closed_loop_bandwidth(t) == pytest.approx(w, rel=1e-3)


def test_reference_force_emulates_mass_and_friction():
    # (B.2): F_load = M_emu a + B_emu v + F_c,emu tanh(v / k_c)
    f = fc.reference_force(0.25, 0.15, 6000.0, 30000.0, 1500.0, 1e-3)
    assert f == pytest.approx(6000 * 0.25 + 30000 * 0.15 + 1500 * math.tanh(150.0))
    assert f == pytest.approx(7500.0, rel=1e-9)  # app. B: the 7750 N worst case less 250 N
    assert fc.reference_force(0.0, -0.03, 0.0, 0.0, 200.0, 1e-3) == pytest.approx(-200.0)


def test_velocity_feedforward_is_the_load_valve_opening_per_velocity(bench):
    # app. B: passive feed-forward from the DC gain; (A.4)-(A.5) for chambers 3/4:
    # +v retracts the load cylinder, chamber 3 drains: A3 v = -kq xv sqrt(p3 - pt) (xv < 0)
    k = fc.velocity_feedforward_gain(bench, 0.03)
    assert k < 0
    op = operating_point(bench, 0.0, 0.03, "coupled")
    p, s = op.p, op.s
    xv_turb = -p[ix.A3] * 0.03 / (p[ix.KQ_L] * math.sqrt(s[ix.P3] - op.sched[ix.S_PT]))
    assert op.u[1] == pytest.approx(xv_turb, rel=0.1)  # valve leakage shifts it a little
    op_m = operating_point(bench, 0.0, -0.03, "coupled")
    lo, hi = sorted((op.u[1] / 0.03, op_m.u[1] / -0.03))
    assert lo <= k <= hi


def test_thesis_controller_on_our_bench_and_the_redesign(bench, plants):
    # app. B requirements: BW > 50 Hz, overshoot < 30 %. On our bench (E.1) is slow in the
    # continuous loop and oscillatory as implemented (ZOH, delay, sensor lag)
    samp = fc.bench_sampling(bench, "tustin")
    th_c = fc.evaluate(fc.THESIS, plants, None)
    th_d = fc.evaluate(fc.THESIS, plants, fc.bench_sampling(bench, "zoh"))
    assert th_c["all_stable"] and th_d["all_stable"]
    assert not th_c["meets_requirements"] and not th_d["meets_requirements"]
    assert th_c["worst"]["bandwidth_hz"] < 20.0
    new = fc.design(plants, samp, fc.DesignSpec(sigma_force=fc.force_noise_sigma(bench)))
    ev = fc.evaluate(new, plants, samp)
    assert ev["all_stable"]
    w = ev["worst"]
    assert w["overshoot_pct"] < fc.REQ_OVERSHOOT_PCT
    assert w["bandwidth_hz"] > 2.0 * th_d["worst"]["bandwidth_hz"]
    assert w["gain_margin_db"] > 6.0 - 0.5  # Ms <= 2 (on the design grid)
    assert w["phase_margin_deg"] > 40.0


def test_load_plants_span_the_stroke(plants):
    # fig. B.2: 7 equally spaced points; the slowest by natural frequency is near the centre
    x = np.array([p.x for p in plants])
    assert len(x) == 7 and np.allclose(np.diff(x), np.diff(x)[0])
    assert x[0] < -0.19 and x[-1] > 0.19
    k = fc.slowest_index(plants)
    assert abs(x[k]) < 0.1
    assert all(p.sys.ninputs == 1 and p.sys.noutputs == 1 for p in plants)


def test_invalid_controller_values_raise():
    with pytest.raises(ConfigError, match="kp"):
        fc.PILead(kp=-1.0, ki=0.0, kd=0.0, tau=1e-4)
    with pytest.raises(ConfigError, match="tau"):
        fc.PILead(kp=1.0, ki=0.0, kd=0.0, tau=0.0)
    with pytest.raises(ConfigError, match="dt"):
        fc.discretise(fc.THESIS, 0.0)


def test_stored_aau_redesigns_still_hold_on_the_current_bench(bench, plants):
    # the presets are design artefacts (like E.1): re-check them on the current model
    samp = fc.bench_sampling(bench, "tustin")
    ev = fc.evaluate(fc.AAU_REDESIGN, plants, samp)
    assert ev["all_stable"]
    assert ev["worst"]["overshoot_pct"] < fc.REQ_OVERSHOOT_PCT
    assert ev["worst"]["gain_margin_db"] > 6.0 - 0.5
    assert ev["worst"]["bandwidth_hz"] > 40.0
    ev = fc.evaluate(fc.AAU_REDESIGN_MS25, plants, samp)
    assert ev["meets_requirements"]  # app. B: > 50 Hz, < 30 % at every point


def test_runtime_arrays_for_the_compiled_loop(bench):
    rt = fc.runtime(bench, "thesis")
    assert rt.method == "zoh" and rt.dt == pytest.approx(1e-3)
    assert fc._round_sig(rt.a, 4) == pytest.approx(fc.E2_DEN, rel=1e-12)  # (E.2)
    assert rt.k_ff == pytest.approx(fc.velocity_feedforward_gain(bench))
    rt = fc.runtime(bench)
    assert rt.a[0] == 1.0 and len(rt.b) == len(rt.a)
    z = fc.make_state(rt.b)
    u = np.array([fc.force_step(rt.b, rt.a, z, 100.0, 0.0, rt.k_ff) for _ in range(300)])
    # a positive force error opens the valve towards chamber 3, and the integral keeps on
    assert np.all(u > 0) and u[-1] > u[50]
    assert u[-1] - u[-2] == pytest.approx(fc.AAU_REDESIGN.ki * 100.0 * rt.dt, rel=1e-3)
    with pytest.raises(ConfigError, match="preset"):
        fc.runtime(bench, "fast")
