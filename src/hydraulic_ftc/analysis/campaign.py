"""The simulation campaign of ch. 11.3 / table 11.2, run in parallel, with its report.

Every case is one scenario on one trajectory with the IARC, sensor noise, the 15 Hz input
filters of ch. 11.2 and the load-cylinder force controller (or the ideal load). Workers
return metrics and a decimated copy of the signals the report plots, never the full series.
"""

from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydraulic_ftc.config import fault_catalogue
from hydraulic_ftc.config.iarc import THETA_NAMES, THETA_UNITS
from hydraulic_ftc.config.presets import (
    DEFAULT_ESTIMATOR,
    DEFAULT_GAINS,
    DEFAULT_INPUT_FILTER_HZ,
    DEFAULT_RANGES,
)

# table 11.2 of the thesis: RMS and max position error [mm]
THESIS_TABLE_11_2 = {
    "rms": {
        "pulse": {"nominal": 0.73, "mass": 0.79, "viscous": 1.49, "coulomb": 2.04,
                  "air": 0.73, "leakage": 3.58},
        "sine": {"nominal": 0.70, "mass": 0.82, "viscous": 0.77, "coulomb": 3.84,
                 "air": 0.70, "leakage": 1.36},
    },
    "max": {
        "pulse": {"nominal": 1.90, "mass": 2.29, "viscous": 3.31, "coulomb": 9.45,
                  "air": 1.90, "leakage": 12.83},
        "sine": {"nominal": 1.96, "mass": 2.01, "viscous": 1.96, "coulomb": 17.38,
                 "air": 1.96, "leakage": 3.19},
    },
}
# which scenario stands for which column of table 11.2
TABLE_COLUMNS = (
    ("nominal", "nominal", "Nominal"),
    ("mass", "mass_step", "M_eq"),
    ("viscous", "viscous_ramp", "B"),
    ("coulomb", "coulomb_steps", "F_c"),
    ("air", "air_ratio", "beta^-1"),
    ("leakage", "leakage", "Leakage"),
)
EXTRA_SCENARIOS = ("mass_ramp", "viscous_step", "no_mass_emulation", "supply_drop")
TRAJECTORIES = ("pulse", "sine")
# parameter (0-based) -> scenario signals whose changes are its fault events, from the fault
# catalogue's "moves θ"; θ4 (D1n) left out: its truth here is 0 (true_parameters)
EVENT_SIGNALS = fault_catalogue.signals_by_theta(exclude=(4,))
DECIMATE = 20  # 1 kHz -> 50 Hz for the plotted signals
TRUTH_SMOOTH_S = 1.0  # flow/bulk truths vary with every stroke; compared as 1 s means
CONVERGE_BAND = 0.05  # "to within 5 % of the change"
CONVERGE_HOLD_S = 2.0


@dataclass
class CampaignOptions:
    gains: str = "robust"  # issue 10: robust GA, both load modes (docs/tuning.md)
    estimator: str | None = DEFAULT_ESTIMATOR  # None: the table 8.3 preset
    ranges: str = "table_9_1"
    load_mode: str | None = None  # None: the scenario's own (force controller)
    force_controller: str = "thesis"  # control.force.PRESETS
    input_filter_hz: float = DEFAULT_INPUT_FILTER_HZ
    pressure_filter_hz: float | None = None
    noise: bool = True
    workers: int | None = None
    scenarios: tuple[str, ...] = field(
        default_factory=lambda: tuple(s for _, s, _ in TABLE_COLUMNS) + EXTRA_SCENARIOS)
    trajectories: tuple[str, ...] = TRAJECTORIES
    optimisation_nominal: bool = True
    duration_s: float | None = None  # None: each scenario's own
    plant_bench: str | None = None  # bench TOML of the plant; the controller: the AAU bench


def cases(opt: CampaignOptions) -> list[tuple[str, str]]:
    out = [(s, t) for s in opt.scenarios for t in opt.trajectories]
    if opt.optimisation_nominal and "nominal" in opt.scenarios:
        out.append(("nominal", "optimisation"))
    return out


def iarc_options(opt: CampaignOptions):
    """IARC options of the campaign's preset names (resolved by control.settings / config)."""
    from hydraulic_ftc.control.settings import iarc_options as _from_names

    return _from_names(gains=opt.gains, ranges=opt.ranges, estimator=opt.estimator,
                       force_controller=opt.force_controller,
                       input_filter_hz=opt.input_filter_hz,
                       pressure_filter_hz=opt.pressure_filter_hz)


# ------------------------------------------------------------------------------------------
# controller comparison (issue 10 item 4): what adaptation buys
# ------------------------------------------------------------------------------------------

# (key, label, description); every controller runs on the same plant, faults, trajectories
# and noise. The load is the ideal one (the emulated mass and friction act on the plant),
# because the baseline has no load-emulating force controller: only then do all four see
# the same plant.
COMPARE_CONTROLLERS = (
    ("pid_ff", "PID + FF", "baseline: velocity feed-forward + PI position feedback through "
     "the valve-flow inversion; gains by the rule of pid_gains (linear model, 6 dB gain "
     "margin)"),
    ("arc_fixed", "ARC (fixed)", "the IARC law with the estimator held at theta_hat(0) "
     "(est_on = 0): adaptive-robust without adaptation"),
    ("iarc_thesis", "IARC thesis", "IARC, table 9.2 gains + table 9.1 ranges, table 8.3 "
     "estimator"),
    ("iarc_default", "IARC default", f"IARC, the campaign default (gains {DEFAULT_GAINS}, "
     f"ranges {DEFAULT_RANGES}, estimator {DEFAULT_ESTIMATOR})"),
)
COMPARE_SCENARIOS = tuple(s for _, s, _ in TABLE_COLUMNS)
PID_GAIN_MARGIN = 2.0  # 6 dB
PID_INTEGRAL_DECADE = 10.0  # PI zero a decade below the P crossover
PID_OPERATING_POINT = (0.025, 0.03)  # (A.7): 25 mm, 30 mm/s
PID_LOAD_MASS_KG = 6500.0  # the nominal emulated mass, designed for


def pid_gains(bench=None) -> tuple:
    """(BaselineGains, design record) by a stated rule, not tuned on the test cases.

    The test-cylinder model linearised at (A.7) (25 mm, 30 mm/s; analysis.linear, with the
    nominal 6.5 t load added to the moving mass) gives G(s) = x/u_t. The baseline's valve
    inversion turns a velocity demand w into u = A1 w / K_qu with K_qu = kq sqrt(ps - p1)
    (the flow gain at the operating point), so the P loop is L(s) = k_p A1 G(s) / K_qu.
    Rule: k_p = GM_1 / 2 (6 dB gain margin; GM_1 is the gain margin at k_p = 1, set by the
    lightly damped oil-column mode), k_i = k_p^2 / 10 (PI zero a decade below the
    crossover ~ k_p), k_d = 0 (the velocity is the filtered derivative of the position: a D
    term adds phase lag at the resonance, not damping), integral clamp i_max with
    k_i i_max = 10 % of the cylinder's no-load speed kq sqrt(ps) / A1.
    """
    import control

    from hydraulic_ftc.analysis.linear import linearise
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.loader import bench_with
    from hydraulic_ftc.control.baseline import BaselineGains
    from hydraulic_ftc.physics import indices as ix

    b = bench if bench is not None else load_bench()
    bm = bench_with(b, mechanics={"moving_mass_kg": b.mechanics.moving_mass_kg
                                  + PID_LOAD_MASS_KG})
    sys = linearise(bm, *PID_OPERATING_POINT, model="test")
    op, p = sys.op, sys.op.p
    g = sys[sys.output_labels.index("x"), 0]
    k_qu = p[ix.KQ_T] * math.sqrt(op.sched[ix.S_PS] - op.s[ix.P1])
    gm1, _, w180, _ = control.margin(control.ss2tf(g) * (p[ix.A1] / k_qu))
    kp = gm1 / PID_GAIN_MARGIN
    ki = kp * kp / PID_INTEGRAL_DECADE
    v_max = p[ix.KQ_T] * math.sqrt(op.sched[ix.S_PS]) / p[ix.A1]
    i_max = 0.1 * v_max / ki
    loop = control.ss2tf(g) * (p[ix.A1] / k_qu) * control.tf([kp, ki], [1, 0])
    gm, pm, _, wc = control.margin(loop)
    rec = {"rule": "kp = GM(kp=1)/2, ki = kp^2/10, kd = 0, ki*i_max = 0.1 v_max",
           "operating_point_mm_mm_s": [1e3 * PID_OPERATING_POINT[0],
                                       1e3 * PID_OPERATING_POINT[1]],
           "design_mass_kg": bm.mechanics.moving_mass_kg,
           "gain_margin_at_kp1": float(gm1), "phase_crossover_rad_s": float(w180),
           "kp_1_s": kp, "ki_1_s2": ki, "i_max_m_s": i_max,
           "pi_gain_margin_db": float(20 * math.log10(gm)), "pi_phase_margin_deg": float(pm),
           "pi_crossover_rad_s": float(wc)}
    return BaselineGains(kp=kp, ki=ki, i_max=i_max, kd=0.0), rec


def compare_iarc_options(key: str, opt: CampaignOptions, raw_reference: bool = False):
    """IarcOptions of a comparison controller (None for the baseline)."""
    import dataclasses

    from hydraulic_ftc.config.presets import iarc_settings
    from hydraulic_ftc.control.settings import iarc_options as _from_names

    if key == "pid_ff":
        return None
    if key == "iarc_thesis":
        o = _from_names(gains="table_9_2", ranges="table_9_1", estimator=None,
                        force_controller=opt.force_controller,
                        input_filter_hz=opt.input_filter_hz)
        # the thesis's law and estimator: the valve's own leakage left out (docs/iarc.md)
        o = dataclasses.replace(o, settings=o.settings.model_copy(
            update={"valve_leakage_model": False}))
        gains, ranges = "table_9_2", "table_9_1"
    else:
        o = iarc_options(opt)
        gains, ranges = opt.gains, opt.ranges
    if raw_reference:
        st = iarc_settings(gains=gains, ranges=ranges, input_filter_hz=opt.input_filter_hz,
                           pressure_filter_hz=opt.pressure_filter_hz, filter_reference=False,
                           valve_leakage_model=o.settings.valve_leakage_model)
        o = dataclasses.replace(o, settings=st)
    if key == "arc_fixed":
        o = dataclasses.replace(o, estimate=False)
    return o


COMPARE_LOAD_MODES = ("ideal", "force_controller")


def compare_cases(opt: CampaignOptions) -> list[tuple[str, str, str, bool, str]]:
    """(scenario, trajectory, controller, raw reference, load mode) of the comparison.

    Ideal load: all four controllers. Force-controller load (the campaign's mode): the three
    IARC variants only (the baseline cannot emulate the load).
    """
    out = []
    for mode in COMPARE_LOAD_MODES:
        for sc in opt.scenarios:
            for t in opt.trajectories:
                for key, _, _ in COMPARE_CONTROLLERS:
                    if key == "pid_ff" and mode != "ideal":
                        continue
                    for raw in ((False,) if key == "pid_ff" else (False, True)):
                        out.append((sc, t, key, raw, mode))
    return out


def run_compare_case(args) -> dict:
    """Worker: one comparison case; metrics only."""
    scenario_name, trajectory, key, raw, mode, opt, pid = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.metrics import rms
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario(scenario_name).model_copy(update={"load_mode": mode})
    base = {"scenario": scenario_name, "trajectory": trajectory, "controller": key,
            "raw_reference": raw, "load_mode": mode}
    t0 = time.perf_counter()
    try:
        if key == "pid_ff":
            # the baseline has no scenario input: the same plant inputs, emulation on the plant
            from hydraulic_ftc.sim.simulate import prepare, run_prepared

            prep = prepare(None, trajectory, opt.duration_s, "baseline", opt.noise, 0,
                           scenario=sc, gains=pid)
            res = run_prepared(prep)
        else:
            res = hf.simulate(trajectory=trajectory, duration=opt.duration_s, controller="iarc",
                              scenario=sc, iarc=compare_iarc_options(key, opt, raw),
                              noise=opt.noise)
    except hf.SimulationError as e:
        return {**base, "error": str(e)}
    e = res["x_ref"] - res["x"]
    return {**base, "rms_position_error_mm": 1e3 * rms(e),
            "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
            "max_abs_valve_command_test": float(np.max(np.abs(res["u_t"]))),
            "saturated_share": float(np.mean(np.abs(res["u_t"]) >= 0.99)),
            "wall_s": time.perf_counter() - t0}


def run_compare(opt: CampaignOptions, progress=None) -> tuple[list[dict], dict]:
    """Every comparison case in parallel; returns (rows, PID design record)."""
    pid, rec = pid_gains()
    todo = [(*c, opt, pid) for c in compare_cases(opt)]
    rows = _map_cases(run_compare_case, todo, opt.workers, progress)
    order = {c[:5]: i for i, c in enumerate(todo)}
    rows.sort(key=lambda r: order[(r["scenario"], r["trajectory"], r["controller"],
                                   r["raw_reference"], r["load_mode"])])
    return rows, rec


def _map_cases(fn, todo, workers, progress) -> list[dict]:
    workers = min(workers or os.cpu_count() or 1, max(len(todo), 1))
    results = []
    if workers == 1:
        for c in todo:
            results.append(fn(c))
            if progress:
                progress(len(results), len(todo), results[-1])
        return results
    from hydraulic_ftc.interrupts import terminate_pool, worker_signals

    ex = ProcessPoolExecutor(max_workers=workers, initializer=worker_signals)
    try:
        futs = [ex.submit(fn, c) for c in todo]
        for f in as_completed(futs):
            results.append(f.result())
            if progress:
                progress(len(results), len(todo), results[-1])
    except BaseException:
        terminate_pool(ex)
        raise
    ex.shutdown(wait=True)
    return results


def compare_markdown(rows: list[dict], opt: CampaignOptions, pid_rec: dict,
                     wall_s: float) -> str:
    by = {(r["scenario"], r["trajectory"], r["controller"], r["raw_reference"],
           r["load_mode"]): r for r in rows}
    L = ["# Controller comparison: what adaptation buys (issue 10 item 4)", ""]
    L.append(f"{len(rows)} runs in {wall_s:.0f} s wall, measured in these runs. Every "
             "controller sees the same faults, trajectories and sensor noise (the scenario's "
             "seed). First table: the **ideal load** (the emulated 6.5 t mass and friction act "
             "on the plant as a real inertia); the baseline has no load-emulating force "
             "controller, so only there do all four face the same plant. Second table: the "
             "campaign's **force-controller** load emulation (IARC variants only). Error = "
             "reference minus the true rod position over the whole run (the campaign's "
             "`true`).")
    L.append("")
    L.append("- `filtered ref` = the project's way: the reference passes the IARC's 15 Hz "
             "input filter too (its delay is then no tracking error of the filtered loop); "
             "`raw ref` = the thesis's way: the raw reference into the law. The baseline "
             "always uses the raw reference (it has no input filter).")
    for key, label, desc in COMPARE_CONTROLLERS:
        L.append(f"- **{label}** (`{key}`): {desc}")
    L.append(f"- PID rule: {pid_rec['rule']}; at {pid_rec['operating_point_mm_mm_s']} "
             f"(mm, mm/s), mass {pid_rec['design_mass_kg']:.0f} kg: GM(kp = 1) = "
             f"{pid_rec['gain_margin_at_kp1']:.2f} (phase crossover "
             f"{pid_rec['phase_crossover_rad_s']:.1f} rad/s) -> kp = {pid_rec['kp_1_s']:.3g} "
             f"1/s, ki = {pid_rec['ki_1_s2']:.3g} 1/s2; PI loop: GM "
             f"{pid_rec['pi_gain_margin_db']:.1f} dB, PM {pid_rec['pi_phase_margin_deg']:.0f} "
             f"deg at {pid_rec['pi_crossover_rad_s']:.2f} rad/s")
    L.append("")
    for mode in COMPARE_LOAD_MODES:
        cols = [("pid_ff", False, "PID + FF")] if mode == "ideal" else []
        for key, label, _ in COMPARE_CONTROLLERS[1:]:
            cols += [(key, False, f"{label} filtered ref"), (key, True, f"{label} raw ref")]
        for traj in opt.trajectories:
            L.append(f"## {mode} load, {traj}: RMS / max position error [mm]")
            L.append("")
            L.append("| fault | " + " | ".join(c[2] for c in cols) + " |")
            L.append("|---" * (1 + len(cols)) + "|")
            for sc in opt.scenarios:
                cells = []
                for key, raw, _ in cols:
                    r = by.get((sc, traj, key, raw, mode))
                    if r is None:
                        cells.append("—")
                    elif "error" in r:
                        cells.append("failed")
                    else:
                        cells.append(f"{r['rms_position_error_mm']:.2f} / "
                                     f"{r['max_position_error_mm']:.2f}")
                L.append(f"| {sc} | " + " | ".join(cells) + " |")
            L.append("")
    L += failed_runs_md(rows, lambda r: f"{r['controller']}"
                        f"{' raw' if r['raw_reference'] else ''}")
    return "\n".join(L) + "\n"


def failed_runs_md(rows: list[dict], what) -> list[str]:
    """Markdown lines listing the rows that failed (``"error"`` in the row); ``what(row)``
    names the variant (controller, sensor set)."""
    fails = [r for r in rows if "error" in r]
    if not fails:
        return []
    L = ["## Failed runs", ""]
    for r in fails:
        L.append(f"- {r['scenario']} / {r['trajectory']} / {what(r)} ({r['load_mode']}): "
                 f"{r['error']}")
    return L + [""]


def options_json(opt: CampaignOptions) -> dict:
    """The campaign options as JSON-ready values (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in opt.__dict__.items()}


def write_compare(rows, opt, pid_rec, out, wall_s, folder=None) -> dict[str, Path]:
    from hydraulic_ftc.analysis.html import markdown_page
    from hydraulic_ftc.outputs import write_files

    md = compare_markdown(rows, opt, pid_rec, wall_s)
    html = markdown_page("comparison", md)
    doc = {"options": options_json(opt), "pid_design": pid_rec, "wall_s": wall_s,
           "cases": rows}
    return write_files(out, "campaign", {
        "compare.md": md, "compare.html": html,
        "compare.json": json.dumps(doc, indent=2, allow_nan=False)}, folder=folder)


def _preset(name: str) -> str:
    """Estimator preset name -> path (kept for callers; see config.presets)."""
    from hydraulic_ftc.config.presets import estimator_preset_path

    return estimator_preset_path(name)


# ------------------------------------------------------------------------------------------
# truths and metrics (pure functions of a result)
# ------------------------------------------------------------------------------------------


def moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (edges: shorter windows)."""
    if n <= 1:
        return x.copy()
    c = np.cumsum(np.concatenate([[0.0], x]))
    idx = np.arange(len(x))
    lo = np.clip(idx - n // 2, 0, len(x))
    hi = np.clip(idx + n // 2 + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def true_parameters(res, scenario) -> np.ndarray:
    """theta_1..7 of the plant over time (SI), as the estimator defines them (7.1)-(7.3).

    theta1-3: the bench's own mass and friction plus the emulated ones (what the load
    cylinder is asked to add); theta4: 0; theta5: mean 1/beta_eff of chambers 1 and 2
    at their pressures (5.12)-(5.15); theta6 = Q_LeakInt + Q_LeakExt1 - valve leakage into
    chamber 1; theta7 = Q_LeakInt - Q_LeakExt2 + valve leakage into chamber 2.
    """
    from hydraulic_ftc.config import plant_params
    from hydraulic_ftc.physics import indices as ix
    from hydraulic_ftc.physics.rig import chamber_bulk_modulus_array

    b = res.bench
    p = plant_params(b)
    t = res["t"]
    sig = scenario.sampled(t)
    th = np.zeros((len(t), 7))
    th[:, 0] = p[ix.MASS] + sig["emulated_mass_kg"]
    th[:, 1] = p[ix.B_VISC] + sig["emulated_viscous_ns_m"]
    th[:, 2] = p[ix.F_COUL] + sig["emulated_coulomb_n"]
    eps = sig["air_ratio"]
    th[:, 4] = 0.5 * (1.0 / chamber_bulk_modulus_array(res["p1"], eps, p)
                      + 1.0 / chamber_bulk_modulus_array(res["p2"], eps, p))
    k = p[ix.KLEAK_T]
    qv1 = k * (res["ps"] + res["pt"] - 2 * res["p1"])
    qv2 = k * (res["ps"] + res["pt"] - 2 * res["p2"])
    th[:, 5] = res["q_leak_int"] + res["q_leak_ext1"] - qv1
    th[:, 6] = res["q_leak_int"] - res["q_leak_ext2"] + qv2
    return th


def fault_events(t: np.ndarray, scenario, i: int) -> list[tuple[float, float]]:
    """(start, end) times of the changes of the signals behind parameter i."""
    names = EVENT_SIGNALS.get(i, ())
    sig = scenario.sampled(t)
    changing = np.zeros(len(t), dtype=bool)
    for n in names:
        d = np.abs(np.diff(sig[n], prepend=sig[n][0]))
        changing |= d > 1e-12 * (1 + np.max(np.abs(sig[n])))
    events = []
    k = 0
    while k < len(t):
        if changing[k]:
            j = k
            while j + 1 < len(t) and changing[j + 1]:
                j += 1
            events.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return events


def reconvergence(t, est, truth, events, initial: bool) -> list[dict]:
    """Time after each event until the estimate stays within 5 % of the change.

    The estimate must stay inside the band for 2 s (or up to the next event / the end).
    ``initial`` adds the convergence from theta_hat(0) at t = 0.
    """
    out = []
    evs = ([(0.0, 0.0)] if initial else []) + list(events)
    dt = t[1] - t[0]
    for n, (t0, t1) in enumerate(evs):
        k1 = int(round(t1 / dt))
        nxt = int(round(evs[n + 1][0] / dt)) if n + 1 < len(evs) else len(t)
        before = est[0] if (initial and n == 0) else truth[max(int(round(t0 / dt)) - 1, 0)]
        after = truth[min(nxt - 1, len(t) - 1)]
        change = after - before
        rec = {"start_s": t0, "end_s": t1, "change": float(change), "time_s": None}
        if abs(change) < 1e-30:
            out.append(rec)
            continue
        band = CONVERGE_BAND * abs(change)
        inside = np.abs(est[k1:nxt] - truth[k1:nxt]) <= band
        hold = int(round(CONVERGE_HOLD_S / dt))
        # first index from which the estimate stays inside for `hold` samples (or to nxt)
        bad = np.flatnonzero(~inside)
        found = None
        cand = 0
        for b in bad:
            if b - cand >= hold:
                break
            cand = b + 1
        if cand < len(inside) and (len(inside) - cand >= min(hold, len(inside))
                                   or cand == len(inside) - 1):
            seg = inside[cand:cand + hold]
            if len(seg) and seg.all():
                found = cand
        if found is not None:
            rec["time_s"] = float(t[k1 + found] - t1)
        out.append(rec)
    return out


def case_metrics(res, scenario) -> dict:
    """Position errors [mm] (true, measured, controller-filtered), estimates, re-convergence."""
    from hydraulic_ftc.analysis.metrics import rms

    e = res["x_ref"] - res["x"]
    em = res["x_ref"] - res["x_meas"]
    ef = res["x_ref_filt"] - res["x_filt"]
    t = res["t"]
    truth = true_parameters(res, scenario)
    n_s = int(round(TRUTH_SMOOTH_S / (t[1] - t[0])))
    est = np.column_stack([res[f"theta{i + 1}_hat"] for i in range(7)])
    conv = {}
    for i in EVENT_SIGNALS:
        tr_i = truth[:, i] if i < 3 else moving_mean(truth[:, i], n_s)
        conv[THETA_NAMES[i]] = reconvergence(t, est[:, i], tr_i,
                                             fault_events(t, scenario, i),
                                             initial=scenario.name == "nominal")
    return {
        "rms_position_error_mm": 1e3 * rms(e),
        "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
        "rms_measured_position_error_mm": 1e3 * rms(em),
        "rms_filtered_position_error_mm": 1e3 * rms(ef),
        "max_filtered_position_error_mm": 1e3 * float(np.max(np.abs(ef))),
        "max_abs_valve_command_test": float(np.max(np.abs(res["u_t"]))),
        "estimator_active_fraction": float(np.mean(res["estimator_active"])),
        "final_estimates": {THETA_NAMES[i]: float(est[-1, i]) for i in range(7)},
        "final_flow_gain_factor": float(res["flow_gain_hat"][-1]),  # kappa_hat (1: not estimated)
        "final_truth": {THETA_NAMES[i]: float(moving_mean(truth[:, i], n_s)[-1])
                        for i in range(7)},
        "reconvergence": conv,
    }


def _decimated(res, scenario) -> dict:
    truth = true_parameters(res, scenario)
    n_s = int(round(TRUTH_SMOOTH_S / (res["t"][1] - res["t"][0])))
    sl = slice(None, None, DECIMATE)
    out = {c: res[c][sl].copy() for c in ("t", "x_ref", "x", "x_meas", "x_filt", "x_ref_filt",
                                          "u_t", "u_l", "f_ref_load", "estimator_active")}
    for i in range(7):
        out[f"theta{i + 1}_hat"] = res[f"theta{i + 1}_hat"][sl].copy()
        out[f"theta{i + 1}_true"] = truth[sl, i].copy()
        out[f"theta{i + 1}_true_mean"] = moving_mean(truth[:, i], n_s)[sl]
    out["flow_gain_hat"] = res["flow_gain_hat"][sl].copy()  # 1 unless estimated
    from hydraulic_ftc.config import plant_params
    from hydraulic_ftc.physics import indices as ix

    p = plant_params(res.bench)
    out["f_load"] = (res["p3"] * p[ix.A3] - res["p4"] * p[ix.A4])[sl]
    return out


def run_case(args) -> dict:
    """Worker: one scenario on one trajectory. Returns metrics and decimated signals."""
    scenario_name, trajectory, opt = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario(scenario_name)
    if opt.load_mode is not None:
        sc = sc.model_copy(update={"load_mode": opt.load_mode})
    t0 = time.perf_counter()
    try:
        plant = {} if opt.plant_bench is None else {
            "bench": opt.plant_bench, "controller_bench": hf.load_bench()}
        res = hf.simulate(trajectory=trajectory, duration=opt.duration_s, controller="iarc",
                          scenario=sc, iarc=iarc_options(opt), noise=opt.noise, **plant)
    except hf.SimulationError as e:
        return {"scenario": scenario_name, "trajectory": trajectory, "error": str(e)}
    wall = time.perf_counter() - t0
    return {
        "scenario": scenario_name,
        "trajectory": trajectory,
        "description": sc.description,
        "thesis_reference": sc.thesis_reference,
        "load_mode": sc.load_mode,
        "wall_s": wall,
        "metrics": case_metrics(res, sc),
        "series": _decimated(res, sc),
        "iarc": res.meta.get("iarc", {}),
        "warnings": res.meta.get("warnings", []),
    }


def run_campaign(opt: CampaignOptions, progress=None) -> list[dict]:
    """All cases in parallel (local processes); ``progress(done, total, case)`` per case."""
    todo = cases(opt)
    if opt.workers is not None and (not isinstance(opt.workers, int) or opt.workers < 1):
        from hydraulic_ftc.errors import ConfigError

        raise ConfigError(f"workers must be an integer >= 1, got {opt.workers}")
    workers = min(opt.workers or os.cpu_count() or 1, max(len(todo), 1))
    results = []
    if workers == 1:
        for c in todo:
            results.append(run_case((*c, opt)))
            if progress:
                progress(len(results), len(todo), results[-1])
    else:
        from hydraulic_ftc.interrupts import terminate_pool, worker_signals

        ex = ProcessPoolExecutor(max_workers=workers, initializer=worker_signals)
        try:
            futs = [ex.submit(run_case, (*c, opt)) for c in todo]
            for f in as_completed(futs):
                results.append(f.result())
                if progress:
                    progress(len(results), len(todo), results[-1])
        except BaseException:  # an interrupt or a failed case: stop the workers now
            terminate_pool(ex)
            raise
        ex.shutdown(wait=True)
    order = {c: i for i, c in enumerate(todo)}
    results.sort(key=lambda r: order[(r["scenario"], r["trajectory"])])
    return results


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def _fmt(v, nd=2):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def write_report(results: list[dict], opt: CampaignOptions, outdir: str | Path,
                 wall_s: float, folder=None) -> dict[str, Path]:
    """campaign.json, report.md, report.html and figures/ into ``outdir`` (atomically).

    Through :class:`hydraulic_ftc.outputs.OutputFolder`: ``outdir`` must be new, empty or a
    previous campaign result; only the campaign's own files are replaced, nothing else in
    the folder is touched. ``folder``: an OutputFolder already acquired (the CLI checks and
    locks it before the runs).
    """
    from hydraulic_ftc.analysis import campaign_plots as cplots
    from hydraulic_ftc.analysis.html import markdown_page
    from hydraulic_ftc.outputs import OutputFolder
    from hydraulic_ftc.sim.result import _settings_json

    own = folder is None
    fo = folder or OutputFolder(outdir, "campaign", option="outdir").acquire()
    try:
        tmp = fo.staging
        figs = tmp / "figures"
        figs.mkdir()
        by = {(r["scenario"], r["trajectory"]): r for r in results}
        ok = [r for r in results if "error" not in r]
        fig_files = {}
        for r in ok:
            key = f"{r['scenario']}_{r['trajectory']}"
            nom = by.get(("nominal", r["trajectory"]))
            fig_files[key] = {
                "estimates": cplots.plot_estimates(r, figs / f"{key}_estimates.png"),
                "error": cplots.plot_error(r, nom if nom and "error" not in nom else None,
                                           figs / f"{key}_error.png"),
            }
        summary_fig = cplots.plot_table(ok, THESIS_TABLE_11_2, TABLE_COLUMNS,
                                        figs / "table_11_2.png")
        doc = _campaign_json(results, opt, wall_s)
        (tmp / "campaign.json").write_text(json.dumps(_settings_json(doc), indent=2,
                                                      allow_nan=False), encoding="utf-8")
        md = _markdown(results, opt, doc, fig_files, summary_fig, wall_s)
        (tmp / "report.md").write_text(md, encoding="utf-8")
        (tmp / "report.html").write_text(markdown_page("campaign", md), encoding="utf-8")
        fo.commit()
        outdir = fo.path
        return {"report": outdir / "report.md", "html": outdir / "report.html",
                "json": outdir / "campaign.json"}
    finally:
        if own:
            fo.release()


def _campaign_json(results, opt, wall_s) -> dict:
    cases_out = []
    for r in results:
        if "error" in r:
            cases_out.append({k: r[k] for k in ("scenario", "trajectory", "error")})
            continue
        m = r["metrics"]
        cases_out.append({
            "scenario": r["scenario"],
            "trajectory": r["trajectory"],
            "load_mode": r["load_mode"],
            "rms_position_error_mm": m["rms_position_error_mm"],
            "max_position_error_mm": m["max_position_error_mm"],
            "rms_filtered_position_error_mm": m["rms_filtered_position_error_mm"],
            "rms_measured_position_error_mm": m["rms_measured_position_error_mm"],
            "reconvergence_s": {
                p: [e["time_s"] for e in ev] for p, ev in m["reconvergence"].items() if ev
            },
            "reconvergence_events": m["reconvergence"],
            "final_estimates": m["final_estimates"],
            "final_truth": m["final_truth"],
            "estimator_active_fraction": m["estimator_active_fraction"],
            "wall_s": r["wall_s"],
        })
    first = next((r for r in results if "error" not in r), {})
    return {
        "options": options_json(opt),
        "iarc": first.get("iarc", {}),
        "wall_s": wall_s,
        "thesis_table_11_2": THESIS_TABLE_11_2,
        "cases": cases_out,
    }


def _faults_markdown(opt) -> list[str]:
    """"Faults injected": each scenario's fault classes, labelled as the catalogue does."""
    from hydraulic_ftc.config.scenario import load_scenario

    L = ["## Faults injected", "",
         "Per scenario, the fault classes it sets (config/fault_catalogue.py; `hftc faults`), "
         "from their smallest to their largest value over the scenario, and the estimates "
         "they move.", ""]
    for name in opt.scenarios:
        parts = []
        for f, lo, hi in load_scenario(name).injected():
            val = f"{lo:g}" if lo == hi else f"{lo:g} to {hi:g}"
            unit = "" if f.unit == "-" else f" {f.unit}"
            moves = ", ".join(f"θ{i}" for i in f.thetas) or "no θ"
            parts.append(f"{f.label} {val}{unit} ({moves})")
        L.append(f"- `{name}`: " + ("; ".join(parts) if parts else "none"))
    L.append("")
    return L


def _markdown(results, opt, doc, fig_files, summary_fig, wall_s) -> str:
    by = {(r["scenario"], r["trajectory"]): r for r in results}
    iarc = doc["iarc"]
    L = ["# IARC fault campaign (thesis ch. 11.3, table 11.2)", ""]
    L.append(f"{len(results)} runs in {wall_s:.1f} s wall. Every number below was measured "
             "in these runs.")
    L.append("")
    L.append("## Set-up")
    L.append("")
    g = iarc.get("gains", {})
    L.append(f"- gains `{opt.gains}`: k1 = {g.get('k1_1_s')} 1/s, k2 = {g.get('k2_ns_m')} Ns/m, "
             f"k3 = {g.get('k3_m2_sn')} m2/(s N), k_scale = {g.get('k_scale_1_m')} 1/m, "
             f"eps2 = {g.get('eps2')}, eps3 = {g.get('eps3')}; ranges `{opt.ranges}`; "
             f"h2 = {_fmt(iarc.get('h2_N'), 0)} N, h3 = {iarc.get('h3_m2_s', 0):.3g} m2/s "
             "computed from the ranges (7.24), (7.55)")
    L.append(f"- estimator preset `{opt.estimator or 'table_8_3'}`; sensor noise "
             f"{'on' if opt.noise else 'off'}; IARC input filters {iarc.get('input_filter_hz')} Hz "
             f"(x, v) / {iarc.get('pressure_filter_hz')} Hz (pressures), reference through the "
             f"same filter: {iarc.get('filter_reference')}")
    lm = {r.get("load_mode") for r in results if "error" not in r}
    L.append(f"- load: {', '.join(sorted(lm))} (force controller = PI-lead (E.1), "
             f"discretised {iarc.get('force_c2d')}, velocity feed-forward "
             f"{_fmt(iarc.get('load_feedforward_gain'), 3)} 1/(m/s))")
    L.append("")
    L += _faults_markdown(opt)
    L.append("## Table 11.2 analogue: position error [mm]")
    L.append("")
    L.append("`true` = reference minus the true rod position; `seen` = filtered reference minus "
             "the filtered position the controller works on (ch. 12 reported that kind); "
             "`thesis` = table 11.2.")
    L.append("")
    for kind, title in (("rms", "RMS"), ("max", "max |e|")):
        L.append(f"**{title}**")
        L.append("")
        L.append("| trajectory | " + " | ".join(
            f"{c} true | {c} seen | {c} thesis" for _, _, c in TABLE_COLUMNS) + " |")
        L.append("|---" * (1 + 3 * len(TABLE_COLUMNS)) + "|")
        for traj in opt.trajectories:
            cells = []
            for key, sc, _ in TABLE_COLUMNS:
                r = by.get((sc, traj))
                if r is None or "error" in r:
                    cells += ["failed" if r else "—", "—",
                              _fmt(THESIS_TABLE_11_2[kind][traj][key])]
                    continue
                m = r["metrics"]
                if kind == "rms":
                    cells += [_fmt(m["rms_position_error_mm"]),
                              _fmt(m["rms_filtered_position_error_mm"])]
                else:
                    cells += [_fmt(m["max_position_error_mm"]),
                              _fmt(m["max_filtered_position_error_mm"])]
                cells.append(_fmt(THESIS_TABLE_11_2[kind][traj][key]))
            L.append(f"| {traj} | " + " | ".join(cells) + " |")
        L.append("")
    L.append(f"![table 11.2]({summary_fig.relative_to(summary_fig.parent.parent)})")
    L.append("")
    L.append("### Against the thesis")
    L.append("")
    for traj in opt.trajectories:
        for key, sc, col in TABLE_COLUMNS:
            r = by.get((sc, traj))
            th = THESIS_TABLE_11_2["rms"][traj][key]
            if r is None or "error" in r:
                if r is not None:
                    L.append(f"- {col}, {traj}: the run failed: {r['error']}")
                continue
            ours = r["metrics"]["rms_position_error_mm"]
            verdict = "better than" if ours < th else "worse than"
            L.append(f"- {col}, {traj}: RMS {ours:.2f} mm, {verdict} the thesis's {th:.2f} mm "
                     f"({100 * (ours - th) / th:+.0f} %).")
    L.append("")
    L.append("## All runs")
    L.append("")
    L.append("| scenario | trajectory | RMS true | max true | RMS seen | RMS measured | "
             "max valve | estimator active | wall [s] |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        if "error" in r:
            L.append(f"| {r['scenario']} | {r['trajectory']} | failed: {r['error']} |||||||")
            continue
        m = r["metrics"]
        L.append(f"| {r['scenario']} | {r['trajectory']} | {_fmt(m['rms_position_error_mm'])} | "
                 f"{_fmt(m['max_position_error_mm'])} | "
                 f"{_fmt(m['rms_filtered_position_error_mm'])} | "
                 f"{_fmt(m['rms_measured_position_error_mm'])} | "
                 f"{_fmt(m['max_abs_valve_command_test'])} | "
                 f"{100 * m['estimator_active_fraction']:.0f} % | {r['wall_s']:.2f} |")
    L.append("")
    L.append("## Re-convergence of the estimates")
    L.append("")
    L.append("Time from the end of each change of a parameter until its estimate stays within "
             f"{100 * CONVERGE_BAND:.0f} % of the change for {CONVERGE_HOLD_S:.0f} s (or up to "
             "the next change). Flow and bulk-modulus truths are 1 s means (they vary with "
             "every stroke). `no` = not reached before the next change or the end.")
    L.append("")
    L.append("| scenario | trajectory | parameter | change at [s] | change | "
             "re-converged after [s] |")
    L.append("|---|---|---|---|---|---|")
    for r in results:
        if "error" in r:
            continue
        for pname, evs in r["metrics"]["reconvergence"].items():
            for ev in evs:
                unit = THETA_UNITS[THETA_NAMES.index(pname)]
                tt = "no" if ev["time_s"] is None else f"{ev['time_s']:.2f}"
                span = (f"{ev['start_s']:.1f}" if ev["start_s"] == ev["end_s"]
                        else f"{ev['start_s']:.1f}-{ev['end_s']:.1f}")
                L.append(f"| {r['scenario']} | {r['trajectory']} | {pname} | {span} | "
                         f"{ev['change']:.3g} {unit} | {tt} |")
    L.append("")
    L.append("## Figures")
    L.append("")
    for r in results:
        if "error" in r:
            continue
        key = f"{r['scenario']}_{r['trajectory']}"
        f = fig_files.get(key)
        if not f:
            continue
        L.append(f"### {r['scenario']} / {r['trajectory']}")
        L.append("")
        if r.get("description"):
            L.append(f"{r['description']} ({r.get('thesis_reference', '')})")
            L.append("")
        L.append(f"![estimates]({f['estimates'].relative_to(f['estimates'].parent.parent)})")
        L.append(f"![error]({f['error'].relative_to(f['error'].parent.parent)})")
        L.append("")
    L.append("## What limits the results")
    L.append("")
    L.append(LIMITS_TEXT)
    return "\n".join(L) + "\n"


LIMITS_TEXT = """\
- The estimator identifies theta6/theta7 as constants, but a leak through an orifice changes
  with the chamber pressures and so with every change of direction; like the thesis (ch. 11.3,
  13.1) it can follow only the mean leakage. A pressure-dependent leakage regressor (the
  thesis's own future-work item) is not built yet.
- Coulomb friction is hard to tell apart from mass and viscous friction with short
  accelerations (pulse) and from D1n; the estimates of theta2-theta4 trade off against each
  other after a Coulomb step, which is what the thesis saw too (fig. 11.10).
- In force-controller mode the load cylinder emulates the extra mass from the *reference*
  acceleration (B.2) through a PI-lead loop with finite bandwidth; its force error is a real
  disturbance (D1 tilde) to the IARC. The ideal-load mode removes it
  (`hftc campaign --load-mode ideal`), which separates force-controller effects from IARC
  effects (ch. 12.7).
- The IARC input filters delay the measurements; the reference passes through the same filter
  so the delay is not a tracking error of the filtered loop, but the `true` error still shows
  the noise the filters let through.
"""
