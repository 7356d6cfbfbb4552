"""Linear-analysis report: figures 5.6, 5.7, A.1-A.3, B.2-B.6, E.3 and a summary.

``write_linear_report(bench, outdir)`` writes PNG figures, ``linear_summary.md`` and
``linear_summary.json``. Everything is written to a temporary folder next to ``outdir`` and
moved in at the end, so a failure leaves no half-written report.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hydraulic_ftc.analysis import linear as lin  # noqa: E402
from hydraulic_ftc.config import Bench, bench_with, natural_frequency  # noqa: E402
from hydraulic_ftc.design import force as fc  # noqa: E402

# 5.1.2 / fig. 5.5: the valve's natural frequency ranges over ~22.5-60 Hz with the opening
VALVE_BAND_HZ = (22.5, 60.0)
# (A.7): the thesis's operating point, for comparison
THESIS_OP = {"p1_bar": 54.2, "p2_bar": 71.7, "v_mm_s": 30.0, "x_mm": 25.0, "xv_t": 0.1618}
THESIS_CLAIMS = {  # 5.1.3 and app. B
    "natural_frequency_test_25mm_rad_s": 640.0,
    "bode_peak_rad_s": 630.0,
    "force_loop_bandwidth_hz": 78.0,
    "force_loop_rise_time_ms": 4.0,
    "force_loop_settling_time_ms": 36.0,
    "force_loop_overshoot_pct": "20-27",
}
EMULATED_MASSES = (6000.0, 9000.0)  # kg, 5.1.3 / fig. 5.7
X_OP = 0.025  # m, (A.7)
V_OP = 0.03  # m/s, (A.7)


def _clean(obj):
    """JSON-safe copy: numpy scalars to float, non-finite to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def _valve_lines(ax, bench: Bench, horizontal: bool = True):
    wv = bench.test_valve.natural_frequency_rad_s
    lo, hi = (2 * np.pi * f for f in VALVE_BAND_HZ)
    if horizontal:
        ax.axhspan(lo, hi, color="0.85", alpha=0.6, label="valve, 22.5-60 Hz (5.1.2)")
        ax.axhline(wv, color="k", ls="--", lw=1, label=f"valve at 10 % opening, {wv:.0f} rad/s")
    else:
        ax.axvspan(lo, hi, color="0.85", alpha=0.6, label="valve, 22.5-60 Hz (5.1.2)")
        ax.axvline(wv, color="k", ls="--", lw=1, label=f"valve {wv:.0f} rad/s")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------


def fig_natural_frequency(bench, path, curves, eig_pts):
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    x = 1e3 * curves["x"]
    ax.plot(x, curves["test"], label="test cylinder (5.22)")
    ax.plot(x, curves["coupled"], label="test + load cylinder (5.23)")
    ax.plot(1e3 * eig_pts["x"], eig_pts["test"], "o", mfc="none", color="C0",
            label="|λ| of the linearised test model")
    ax.plot(1e3 * eig_pts["x"], eig_pts["coupled"], "s", mfc="none", color="C1",
            label="|λ| of the linearised coupled model")
    _valve_lines(ax, bench)
    ax.set_xlabel("rod position x [mm] (0 = mid-stroke)")
    ax.set_ylabel("natural frequency [rad/s]")
    ax.set_title(f"Natural frequency vs position, M = {bench.mechanics.moving_mass_kg:g} kg "
                 "(figs 5.6, A.1)")
    ax.set_ylim(0, None)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower center")
    return _save(fig, path)


def fig_natural_frequency_mass(bench, path, curves):
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    x = 1e3 * curves["x"]
    for i, m in enumerate(EMULATED_MASSES):
        ax.plot(x, curves[f"test_{m:g}"], color=f"C{i}", label=f"test cylinder, {m:g} kg")
        ax.plot(x, curves[f"coupled_{m:g}"], color=f"C{i}", ls="-.",
                label=f"test + load, {m:g} kg")
    _valve_lines(ax, bench)
    ax.set_yscale("log")
    ax.set_xlabel("rod position x [mm]")
    ax.set_ylabel("natural frequency [rad/s]")
    ax.set_title("Natural frequency with the emulated mass (fig. 5.7), (5.22)-(5.23)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def fig_bode_valve_force(bench, path, curves, omega, w_hyd):
    """Fig. A.3: valve opening -> pressure force; ``curves`` maps label -> (mag, phase)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    for i, (lab, (mag, ph)) in enumerate(curves.items()):
        ax[0].semilogx(omega, 20 * np.log10(mag), color=f"C{i}", label=lab)
        ax[1].semilogx(omega, ph, color=f"C{i}")
    for a in ax:
        _valve_lines(a, bench, horizontal=False)
        a.axvline(w_hyd, color="C3", lw=1, label=f"hydraulic mode |λ| = {w_hyd:.0f} rad/s")
        a.grid(True, which="both", alpha=0.3)
    ax[0].set_ylabel("|F_test / x_v| [dB re 1 N]")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [rad/s]")
    ax[0].legend(fontsize=7, loc="lower left")
    ax[0].set_title("Test valve opening to pressure force at x = 25 mm, v = 30 mm/s (fig. A.3)")
    return _save(fig, path)


def fig_linear_vs_nonlinear(path, cmp):
    t = 1e3 * cmp["t"]
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True, constrained_layout=True)
    for a, key, scale, unit in ((ax[0], "f_test", 1.0, "ΔF_test [N]"),
                                (ax[1], "v", 1e3, "Δv [mm/s]"),
                                (ax[2], "x", 1e3, "Δx [mm]")):
        a.plot(t, scale * cmp[f"{key}_nl"], lw=2, label="nonlinear (solve_ivp of rig.derivative)")
        a.plot(t, scale * cmp[f"{key}_lin"], "--", lw=1.5, label="linear (A.8)-(A.12)")
        a.set_ylabel(unit)
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[2].set_xlabel("time [ms]")
    ax[0].set_title(f"Valve step Δx_v = {cmp['du']:g} at the operating point (fig. A.2)")
    return _save(fig, path)


def fig_load_plants(path, plants, omega, k_slow):
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for i, p in enumerate(plants):
        mag, ph = lin.frequency_response(p.sys, omega, "u_l", "f_load")
        lab = f"Lin{i + 1}: x = {1e3 * p.x:+.0f} mm" + (" (slowest)" if i == k_slow else "")
        ax[0].semilogx(omega, 20 * np.log10(mag), lw=2 if i == k_slow else 1, label=lab)
        ax[1].semilogx(omega, ph, lw=2 if i == k_slow else 1)
    ax[0].set_ylabel("|F_load / x_v,ref,l| [dB re 1 N]")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [rad/s]")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[0].set_title("Load valve to load force, 7 points along the stroke, v = 30 mm/s (fig. B.2)")
    return _save(fig, path)


def fig_open_loop(path, ctrls, plants, omega):
    import control

    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    for j, (name, c) in enumerate(ctrls.items()):
        for i, p in enumerate(plants):
            r = control.frequency_response(fc.open_loop(c, p), omega)
            ax[0].semilogx(omega, 20 * np.log10(np.abs(np.squeeze(r.complex))),
                           color=f"C{j}", lw=0.8, label=name if i == 0 else None)
            ax[1].semilogx(omega, np.degrees(np.unwrap(np.angle(np.squeeze(r.complex)))),
                           color=f"C{j}", lw=0.8)
        rc = control.frequency_response(c.tf(), omega)
        ax[2].semilogx(omega, 20 * np.log10(np.abs(np.squeeze(rc.complex))), color=f"C{j}",
                       label=f"C(s) {name}")
    ax[0].axhline(0, color="k", lw=0.8)
    ax[1].axhline(-180, color="k", lw=0.8)
    ax[0].set_ylabel("|L| [dB]")
    ax[1].set_ylabel("phase of L [deg]")
    ax[2].set_ylabel("|C| [dB re 1/N]")
    ax[2].set_xlabel("frequency [rad/s]")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    ax[0].set_title("Open loop with the force controller, 7 points, continuous (figs B.3, B.5)")
    return _save(fig, path)


def fig_closed_loop(path, ctrls, plants, omega, sampling):
    import control

    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    wd = omega[omega < np.pi / sampling.dt]
    for j, (name, (c, samp)) in enumerate(ctrls.items()):
        for i, p in enumerate(plants):
            t_c = control.feedback(fc.open_loop(c, p), 1)
            r = control.frequency_response(t_c, omega)
            ax.semilogx(omega, 20 * np.log10(np.abs(np.squeeze(r.complex))), color=f"C{j}",
                        lw=0.8, label=f"{name}, continuous" if i == 0 else None)
            t_d = control.feedback(fc.open_loop(c, p, samp), 1)
            r = control.frequency_response(t_d, wd)
            ax.semilogx(wd, 20 * np.log10(np.abs(np.squeeze(r.complex))), color=f"C{j}",
                        ls="--", lw=0.8, label=f"{name}, sampled (as simulated)" if i == 0
                        else None)
    ax.axhline(-3, color="k", lw=0.8, ls=":")
    ax.axvline(2 * np.pi * fc.REQ_BANDWIDTH_HZ, color="C3", lw=1, label="50 Hz requirement")
    ax.set_ylim(-40, 15)
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("|F_load / F_ref| [dB]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Closed force loop, 7 points (fig. B.4)")
    return _save(fig, path)


def fig_step(path, ctrls, plants, sampling, t_end=0.15):
    import control

    fig, ax = plt.subplots(1, len(ctrls), figsize=(12, 4.5), sharey=True,
                           constrained_layout=True)
    ax = np.atleast_1d(ax)
    tc = np.linspace(0, t_end, 3001)
    td = np.arange(0, t_end + 1e-12, sampling.dt)
    for a, (name, (c, samp)) in zip(ax, ctrls.items(), strict=True):
        for i, p in enumerate(plants):
            r = control.step_response(control.feedback(fc.open_loop(c, p), 1), T=tc)
            a.plot(1e3 * r.time, np.squeeze(r.outputs), color=f"C{i}", lw=0.8,
                   label=f"x = {1e3 * p.x:+.0f} mm")
            r = control.step_response(control.feedback(fc.open_loop(c, p, samp), 1), T=td)
            a.step(1e3 * r.time, np.squeeze(r.outputs), where="post", color=f"C{i}", ls="--",
                   lw=0.8)
        a.axhline(1.3, color="C3", lw=0.8, ls=":", label="30 % overshoot")
        a.set_title(f"{name}: solid continuous, dashed sampled", fontsize=9)
        a.set_xlabel("time [ms]")
        a.grid(True, alpha=0.3)
    ax[0].set_ylabel("F_load / F_ref step [-]")
    ax[0].legend(fontsize=7)
    fig.suptitle("Closed-loop unit force steps at the 7 points (fig. B.6)")
    return _save(fig, path)


def fig_discrete_step(path, ctrls, plant, sampling, t_end=0.15):
    """E.3 analogue: continuous controller vs its discretisation on the continuous plant."""
    import control

    fig, ax = plt.subplots(1, len(ctrls), figsize=(12, 4.5), sharey=True,
                           constrained_layout=True)
    ax = np.atleast_1d(ax)
    tc = np.linspace(0, t_end, 3001)
    td = np.arange(0, t_end + 1e-12, sampling.dt)
    for a, (name, (c, samp)) in zip(ax, ctrls.items(), strict=True):
        r = control.step_response(control.feedback(fc.open_loop(c, plant), 1), T=tc)
        a.plot(1e3 * r.time, np.squeeze(r.outputs), "k", lw=1.5, label="continuous")
        ideal = fc.Sampling(dt=samp.dt, delay_samples=0, sensor_tau=0.0, method=samp.method)
        r = control.step_response(control.feedback(fc.open_loop(c, plant, ideal), 1), T=td)
        a.step(1e3 * r.time, np.squeeze(r.outputs), where="post", color="C0",
               label=f"discrete, {samp.method}, 1 kHz")
        r = control.step_response(control.feedback(fc.open_loop(c, plant, samp), 1), T=td)
        a.step(1e3 * r.time, np.squeeze(r.outputs), where="post", color="C1",
               label=f"+ {samp.delay_samples} sample delay + sensor lag")
        a.set_title(name, fontsize=9)
        a.set_xlabel("time [ms]")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_ylabel("F_load / F_ref step [-]")
    fig.suptitle(f"Continuous vs discrete force controller at x = {1e3 * plant.x:+.0f} mm "
                 "(fig. E.3)")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------


def analyse(bench: Bench) -> tuple[dict, dict]:
    """All numbers of the report (no files). Returns (summary, data for the figures)."""
    data: dict = {}
    s: dict = {"bench": bench.name,
               "bench_viscous_friction_ns_m": bench.mechanics.viscous_friction_ns_m}
    # --- app. A: operating point and linear model at 25 mm, 30 mm/s
    sys_t = lin.linearise(bench, X_OP, V_OP, "test")
    sys_c = lin.linearise(bench, X_OP, V_OP, "coupled")
    s["operating_point"] = {"test": sys_t.op.summary(), "coupled": sys_c.op.summary(),
                            "thesis_A7": THESIS_OP}
    s["linear_model_test"] = {"states": list(sys_t.state_labels),
                              "A": sys_t.A.tolist(), "B": sys_t.B.tolist(),
                              "C": sys_t.C.tolist(),
                              "eigenvalues": [[float(e.real), float(e.imag)]
                                              for e in np.linalg.eigvals(sys_t.A)]}
    # --- natural frequencies (5.22)-(5.23)
    curves = lin.natural_frequency_curves(bench, masses=EMULATED_MASSES)
    xe = lin.positions(bench, 9)
    eig = {"x": xe,
           "test": [lin.hydraulic_natural_frequency(lin.linearise(bench, x, V_OP, "test"))
                    for x in xe],
           "coupled": [lin.hydraulic_natural_frequency(lin.linearise(bench, x, V_OP, "coupled"))
                       for x in xe]}
    nf = {
        "test_5_22_rad_s": natural_frequency(bench, X_OP),
        "coupled_5_23_rad_s": natural_frequency(bench, X_OP, include_load=True),
        "test_linear_model_rad_s": lin.hydraulic_natural_frequency(sys_t),
        "coupled_linear_model_rad_s": lin.hydraulic_natural_frequency(sys_c),
        "valve_rad_s": bench.test_valve.natural_frequency_rad_s,
        "min_over_travel": {"test_rad_s": float(np.min(curves["test"])),
                            "test_at_mm": float(1e3 * curves["x"][np.argmin(curves["test"])]),
                            "coupled_rad_s": float(np.min(curves["coupled"])),
                            "coupled_at_mm": float(
                                1e3 * curves["x"][np.argmin(curves["coupled"])])},
    }
    for m in EMULATED_MASSES:
        nf[f"test_{m:g}kg_rad_s"] = natural_frequency(bench, X_OP, mass=m)
        nf[f"coupled_{m:g}kg_rad_s"] = natural_frequency(bench, X_OP, mass=m, include_load=True)
        nf[f"coupled_{m:g}kg_range_rad_s"] = [float(np.min(curves[f"coupled_{m:g}"])),
                                             float(np.max(curves[f"coupled_{m:g}"]))]
    omega = np.logspace(1, 4, 1500)
    w_hyd, z_hyd = lin.hydraulic_mode(sys_t)
    nf["test_linear_model_damping"] = z_hyd
    b_c1 = 7670.0  # Ns/m, C.1 (measured, one direction): a lightly damped comparison
    sys_b = lin.linearise(
        bench_with(bench, mechanics={"viscous_friction_ns_m": b_c1}), X_OP, V_OP, "test")
    bode = {
        "x_v,ref → F (valve + cylinder)": lin.frequency_response(sys_t, omega, "u_t", "f_test"),
        "spool x_v → F (cylinder only)": lin.frequency_response(
            lin.spool_to_outputs(sys_t), omega, "xv", "f_test"),
        f"spool x_v → F, B = {b_c1:g} Ns/m (C.1)": lin.frequency_response(
            lin.spool_to_outputs(sys_b), omega, "xv", "f_test"),
    }
    nf["bode_peak_rad_s"] = {k: lin.peak_frequency(m, omega) for k, (m, _) in bode.items()}
    nf["test_linear_model_damping_B7670"] = lin.hydraulic_mode(sys_b)[1]
    s["natural_frequencies"] = nf
    # --- fig. A.2: linear vs nonlinear
    cmp = lin.step_comparison(bench, X_OP, V_OP, du=0.01, duration=0.05)
    errs = {}
    for k in ("f_test", "v"):
        span = float(np.max(np.abs(cmp[f"{k}_nl"])))
        errs[f"{k}_max_rel_diff"] = float(np.max(np.abs(cmp[f"{k}_nl"] - cmp[f"{k}_lin"])) / span)
    s["linear_vs_nonlinear"] = {"du": cmp["du"], "duration_s": 0.05, **errs}
    # --- app. B: load plants, controllers
    plants = fc.load_plants(bench, 7, V_OP)
    k_slow = fc.slowest_index(plants, "natural_frequency")
    samp = fc.bench_sampling(bench, "tustin")
    samp_thesis = fc.bench_sampling(bench, "zoh")  # (E.2) is the ZOH discretisation
    sig = fc.force_noise_sigma(bench)
    redesign = fc.design(plants, samp, fc.DesignSpec(sigma_force=sig), name="redesign")
    aggressive = fc.design(plants, samp, fc.DesignSpec(sigma_force=sig, ms_max=2.5),
                           name="redesign Ms<=2.5")
    ctrls = {"thesis (E.1)": (fc.THESIS, samp_thesis), "redesign": (redesign, samp),
             "redesign Ms<=2.5": (aggressive, samp)}
    s["load_plants"] = [{"point": i + 1, "x_mm": 1e3 * p.x,
                         "natural_frequency_rad_s": p.natural_frequency,
                         "gain_at_valve_freq_N": float(abs(p.sys(1j * 377.0)))}
                        for i, p in enumerate(plants)]
    s["slowest_point"] = {"by_natural_frequency": k_slow + 1,
                          "by_gain": fc.slowest_index(plants, "gain") + 1}
    s["sampling"] = {"dt_s": samp.dt, "delay_samples": samp.delay_samples,
                     "sensor_tau_s": samp.sensor_tau, "force_noise_sigma_N": sig}
    s["controllers"] = {}
    for name, (c, sm) in ctrls.items():
        b, a = fc.discretise(c, samp.dt, sm.method)
        s["controllers"][name] = {
            "params": c.as_dict(),
            "c2d_method": sm.method,
            "b": b.tolist(), "a": a.tolist(),
            "difference_equation": fc.difference_equation(b, a),
            "continuous": fc.evaluate(c, plants, None),
            "sampled": fc.evaluate(c, plants, sm),
        }
    s["velocity_feedforward_gain_1_per_m_s"] = fc.velocity_feedforward_gain(bench, V_OP)
    s["e2_check"] = fc.e2_check()
    ok = {m: r for m, r in s["e2_check"].items() if "max_abs_mismatch" in r}
    s["e2_best_method"] = min(ok, key=lambda m: ok[m]["max_abs_mismatch"]) if ok else None
    s["thesis_claims"] = THESIS_CLAIMS
    data.update(sys_t=sys_t, bode=bode, w_hyd=w_hyd, curves=curves, eig=eig, omega=omega,
                cmp=cmp, plants=plants, k_slow=k_slow, ctrls=ctrls, samp=samp)
    return s, data


def _fmt(v, nd=1):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{nd}f}"


def _markdown(s: dict) -> str:
    nf = s["natural_frequencies"]
    op_t, op_c, th = (s["operating_point"][k] for k in ("test", "coupled", "thesis_A7"))
    lines = [f"# Linear analysis — {s['bench']}", "",
             "Generated by `hftc linear` (hydraulic_ftc.analysis.linear_report). Method and "
             "choices: docs/linear.md.", "",
             "## Operating point (A.3)-(A.5), x = 25 mm, v = 30 mm/s", "",
             "| quantity | test model | coupled bench | thesis (A.7) |", "|---|---|---|---|"]
    lines += [
        f"| p1 [bar] | {op_t['p1_bar']:.1f} | {op_c['p1_bar']:.1f} | {th['p1_bar']} |",
        f"| p2 [bar] | {op_t['p2_bar']:.1f} | {op_c['p2_bar']:.1f} | {th['p2_bar']} |",
        f"| x_v test [-] | {op_t['xv_t']:.4f} | {op_c['xv_t']:.4f} | {th['xv_t']} |",
        f"| p3 / p4 [bar] | — | {op_c['p3_bar']:.1f} / {op_c['p4_bar']:.1f} | — |",
        f"| x_v load [-] | — | {op_c['xv_l']:.4f} | — |",
        f"| F_test [N] | {op_t['f_test_n']:.0f} | {op_c['f_test_n']:.0f} | — |",
        "", "## Natural frequencies (5.22)-(5.23)", "",
        "| quantity | rad/s | Hz |", "|---|---|---|"]
    rows = [("test cylinder at 25 mm, (5.22)", nf["test_5_22_rad_s"]),
            ("test cylinder at 25 mm, linear model |λ|", nf["test_linear_model_rad_s"]),
            ("coupled bench at 25 mm, (5.23)", nf["coupled_5_23_rad_s"]),
            ("coupled bench at 25 mm, linear model |λ|", nf["coupled_linear_model_rad_s"]),
            ("valve (10 % opening)", nf["valve_rad_s"])]
    rows += [(f"Bode peak, {k} (fig. A.3)", v) for k, v in nf["bode_peak_rad_s"].items()]
    for m in EMULATED_MASSES:
        rows += [(f"test cylinder at 25 mm, {m:g} kg", nf[f"test_{m:g}kg_rad_s"]),
                 (f"coupled bench at 25 mm, {m:g} kg", nf[f"coupled_{m:g}kg_rad_s"])]
    for lab, v in rows:
        lines.append(f"| {lab} | {_fmt(v)} | {_fmt(v / (2 * np.pi) if v else None)} |")
    mn = nf["min_over_travel"]
    lines += ["", f"Minimum over the travel: test {mn['test_rad_s']:.0f} rad/s at "
              f"{mn['test_at_mm']:+.0f} mm, coupled {mn['coupled_rad_s']:.0f} rad/s at "
              f"{mn['coupled_at_mm']:+.0f} mm. Damping ratio of the test model's hydraulic "
              f"mode: {nf['test_linear_model_damping']:.2f} with B = "
              f"{s['bench_viscous_friction_ns_m']:g} Ns/m, "
              f"{nf['test_linear_model_damping_B7670']:.2f} with B = 7670 Ns/m. Thesis: "
              "≈ 640 rad/s at 25 mm, 630 rad/s in fig. A.3.", ""]
    lv = s["linear_vs_nonlinear"]
    lines += ["## Linear vs nonlinear (fig. A.2)", "",
              f"Valve step {lv['du']:g} at the operating point, {1e3 * lv['duration_s']:.0f} ms: "
              f"max |difference| / max |response| = {100 * lv['f_test_max_rel_diff']:.2f} % "
              f"(force), {100 * lv['v_max_rel_diff']:.2f} % (velocity).", ""]
    lines += ["## Load-cylinder plants (fig. B.2)", "",
              "| point | x [mm] | natural frequency [rad/s] | |G(j377)| [N] |",
              "|---|---|---|---|"]
    for p in s["load_plants"]:
        lines.append(f"| Lin{p['point']} | {p['x_mm']:+.0f} | {p['natural_frequency_rad_s']:.0f}"
                     f" | {p['gain_at_valve_freq_N']:.0f} |")
    sp = s["slowest_point"]
    lines += ["", f"Slowest point: Lin{sp['by_natural_frequency']} by natural frequency "
              f"(design point), Lin{sp['by_gain']} by loop gain.", ""]
    sm = s["sampling"]
    lines += ["## Force controller (app. B, E.2)", "",
              f"Sampled loop = controller discretised at {1 / sm['dt_s']:.0f} Hz, ZOH plant, "
              f"{sm['delay_samples']} sample command delay, pressure-sensor lag "
              f"τ = {1e3 * sm['sensor_tau_s']:.2f} ms (as the simulator runs it). "
              "Requirements: bandwidth > 50 Hz, overshoot < 30 %.", ""]
    for name, c in s["controllers"].items():
        p = c["params"]
        lines += [f"### {name}", "",
                  f"C(s) = ({p['kd_s_N']:.4g} s² + {p['kp_1_N']:.4g} s + {p['ki_1_Ns']:.4g}) / "
                  f"(s ({p['tau_s']:.4g} s + 1)²)  [valve opening / N]; discretised with "
                  f"`{c['c2d_method']}`:", "", f"    {c['difference_equation']}", "",
                  "| loop | point | x [mm] | BW [Hz] | overshoot [%] | rise [ms] | "
                  "settling [ms] | GM [dB] | PM [deg] | Ms |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for kind in ("continuous", "sampled"):
            ev = c[kind]
            for i, r in enumerate(ev["points"]):
                lines.append(
                    f"| {kind} | Lin{i + 1} | {r['x_mm']:+.0f} | {_fmt(r['bandwidth_hz'])} | "
                    f"{_fmt(r['overshoot_pct'])} | {_fmt(1e3 * r['rise_time_s'])} | "
                    f"{_fmt(1e3 * r['settling_time_s'], 0)} | {_fmt(r['gain_margin_db'])} | "
                    f"{_fmt(r['phase_margin_deg'])} | {_fmt(r['ms'], 2)} |")
        lines += ["", f"Meets the requirements: continuous "
                  f"{'yes' if c['continuous']['meets_requirements'] else 'no'}, sampled "
                  f"{'yes' if c['sampled']['meets_requirements'] else 'no'}.", ""]
    lines += [f"Velocity feed-forward gain: {s['velocity_feedforward_gain_1_per_m_s']:.4f} "
              "valve opening per m/s.", "",
              "## Which discretisation is (E.2)?", "",
              "| method | max abs coefficient mismatch | max rel mismatch | equal at 4 digits |",
              "|---|---|---|---|"]
    for m, r in s["e2_check"].items():
        if "error" in r:
            lines.append(f"| {m} | — | — | fails: {r['error']} |")
        else:
            lines.append(f"| {m} | {r['max_abs_mismatch']:.3g} | {r['max_rel_mismatch']:.3g} | "
                         f"{'yes' if r['matches_published_digits'] else 'no'} |")
    return "\n".join(lines) + "\n"


def write_linear_report(bench: Bench, outdir: str | Path, folder=None) -> dict:
    """Write the linear-analysis figures and summary of ``bench`` to ``outdir``.

    Returns ``{"summary": <dict as in linear_summary.json>, "files": {name: Path}}``.
    Through :class:`hydraulic_ftc.outputs.OutputFolder` (command ``linear``): ``outdir``
    must be new, empty or a previous ``linear`` result; the report is built in a temporary
    sibling folder and moved in once complete; other files in ``outdir`` are kept.
    ``folder``: an OutputFolder already acquired (the CLI checks it before the analysis).
    """
    from hydraulic_ftc.outputs import OutputFolder

    own = folder is None
    fo = folder or OutputFolder(outdir, "linear", option="outdir").acquire()
    try:
        s, d = analyse(bench)
        tmp = fo.staging
        files = {}
        files["natural_frequency"] = fig_natural_frequency(
            bench, tmp / "natural_frequency.png", d["curves"], d["eig"])
        files["natural_frequency_mass"] = fig_natural_frequency_mass(
            bench, tmp / "natural_frequency_mass.png", d["curves"])
        files["bode_valve_force"] = fig_bode_valve_force(
            bench, tmp / "bode_valve_force.png", d["bode"], d["omega"], d["w_hyd"])
        files["linear_vs_nonlinear"] = fig_linear_vs_nonlinear(
            tmp / "linear_vs_nonlinear.png", d["cmp"])
        files["load_plants_bode"] = fig_load_plants(
            tmp / "load_plants_bode.png", d["plants"], d["omega"], d["k_slow"])
        two = {k: d["ctrls"][k] for k in ("thesis (E.1)", "redesign")}
        files["force_open_loop_bode"] = fig_open_loop(
            tmp / "force_open_loop_bode.png", {k: v[0] for k, v in two.items()}, d["plants"],
            d["omega"])
        files["force_closed_loop_bode"] = fig_closed_loop(
            tmp / "force_closed_loop_bode.png", two, d["plants"], d["omega"], d["samp"])
        files["force_step"] = fig_step(tmp / "force_step.png", d["ctrls"], d["plants"],
                                       d["samp"])
        files["force_discrete_step"] = fig_discrete_step(
            tmp / "force_discrete_step.png", two, d["plants"][d["k_slow"]], d["samp"])
        (tmp / "linear_summary.json").write_text(json.dumps(_clean(s), indent=2))
        (tmp / "linear_summary.md").write_text(_markdown(s))
        names = [p.name for p in files.values()] + ["linear_summary.json", "linear_summary.md"]
        fo.commit()
        outdir = fo.path
    finally:
        if own:
            fo.release()
    out = {n.rsplit(".", 1)[0] if n.endswith(".png") else n: outdir / n for n in names}
    return {"summary": _clean(s), "files": out}
