"""The campaign by sensor set (issue 13): with / without a velocity sensor.

Each sensor set changes the bench's ``[sensors]`` section (plant and controller alike) and
the IARC's observer preset:

* ``velocity_sensor``: position + velocity + pressures (the campaign's default);
* ``estimator``: position + pressures, the velocity from the state observer (Kalman filter on
  the mechanical model, :mod:`hydraulic_ftc.control.state_observer`);
* ``thesis_e21``: position + pressures, the velocity from the thesis's E.2.1 filtered
  differentiator (15 / 5 Hz) in place of the sensor (``velocity_from_position = true``);
* ``thesis_rig``: position + pressures through the ch. 12.1 rig pipeline (1 Hz law filters,
  derivative of the filtered position; 15 Hz estimator filter, 5 Hz velocity filter).

Errors are always against the true rod position (``x_ref - x``); the ``seen`` error (the
filtered reference minus the filtered position, what ch. 12 reported) is kept alongside.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hydraulic_ftc.analysis.campaign import CampaignOptions, _map_cases, failed_runs_md

SENSOR_SETS = {
    "velocity_sensor": ("with velocity sensor", {}, "kalman"),
    "estimator": ("no velocity sensor: model-based estimate", {"velocity_sensor": False},
                  "kalman"),
    "thesis_e21": ("no velocity sensor: E.2.1 differentiator (15/5 Hz)",
                   {"velocity_from_position": True}, "kalman"),
    "thesis_rig": ("no velocity sensor: ch. 12.1 rig pipeline", {"velocity_sensor": False},
                   "thesis_rig"),
}
DEFAULT_SETS = tuple(SENSOR_SETS)
LOAD_MODES = ("force_controller", "ideal")
# the scenarios of the sensor-set table: table 11.2's faults, the extra ones, the failure
SCENARIOS = ("nominal", "mass_step", "viscous_ramp", "coulomb_steps", "air_ratio", "leakage",
             "mass_ramp", "viscous_step", "no_mass_emulation", "supply_drop",
             "velocity_sensor_failure")


def check_sets(names) -> tuple[str, ...]:
    from hydraulic_ftc.errors import ConfigError

    names = tuple(n.strip() for n in names if n.strip())
    bad = [n for n in names if n not in SENSOR_SETS]
    if bad or not names:
        raise ConfigError(f"--sensor-sets: unknown {bad or names}; valid: "
                          f"{', '.join(SENSOR_SETS)}")
    return names


def set_bench(name: str, bench=None):
    """The bench (default: the shipped AAU bench) with sensor set ``name``'s sensors."""
    from hydraulic_ftc.config import load_bench

    b = bench if bench is not None and not isinstance(bench, (str, Path)) else load_bench(bench)
    upd = SENSOR_SETS[name][1]
    return b.model_copy(update={"sensors": b.sensors.model_copy(update=upd)}) if upd else b


def sensor_set_cases(opt: CampaignOptions, sets, modes) -> list[tuple]:
    return [(sc, t, s, m) for m in modes for sc in opt.scenarios for t in opt.trajectories
            for s in sets]


def run_sensor_set_case(args) -> dict:
    """Worker: one scenario / trajectory / sensor set / load mode; metrics only."""
    scenario_name, trajectory, set_name, mode, opt = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.campaign import iarc_options
    from hydraulic_ftc.analysis.metrics import rms
    from hydraulic_ftc.config.observer import load_observer
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario(scenario_name).model_copy(update={"load_mode": mode})
    base = {"scenario": scenario_name, "trajectory": trajectory, "sensor_set": set_name,
            "load_mode": mode}
    iopt = replace(iarc_options(opt), observer=load_observer(SENSOR_SETS[set_name][2]))
    if opt.plant_bench is None:
        plant = {"bench": set_bench(set_name)}
    else:
        plant = {"bench": set_bench(set_name, opt.plant_bench),
                 "controller_bench": set_bench(set_name)}
    t0 = time.perf_counter()
    try:
        res = hf.simulate(trajectory=trajectory, duration=opt.duration_s, controller="iarc",
                          scenario=sc, iarc=iopt, noise=opt.noise, **plant)
    except hf.SimulationError as e:
        return {**base, "error": str(e)}
    e = res["x_ref"] - res["x"]
    ef = res["x_ref_filt"] - res["x_filt"]
    out = {**base, "rms_position_error_mm": 1e3 * rms(e),
           "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
           "rms_seen_error_mm": 1e3 * rms(ef),
           "rms_velocity_estimate_error_mm_s": 1e3 * rms(res["v_hat"] - res["v"]),
           "max_abs_valve_command_test": float(np.max(np.abs(res["u_t"]))),
           "velocity_from_estimate_share": float(np.mean(res["velocity_from_estimate"])),
           "wall_s": time.perf_counter() - t0}
    failed = res["velocity_sensor_failed"] > 0.5
    if sc.sensor_faults is not None and np.any(failed):
        out["velocity_failure_detected_after_s"] = float(
            res["t"][np.argmax(failed)] - sc.sensor_faults.velocity_fails_at_s)
    return out


def run_sensor_sets(opt: CampaignOptions, sets=DEFAULT_SETS, modes=LOAD_MODES,
                    progress=None) -> list[dict]:
    todo = [(*c, opt) for c in sensor_set_cases(opt, sets, modes)]
    rows = _map_cases(run_sensor_set_case, todo, opt.workers, progress)
    order = {c[:4]: i for i, c in enumerate(todo)}
    rows.sort(key=lambda r: order[(r["scenario"], r["trajectory"], r["sensor_set"],
                                   r["load_mode"])])
    return rows


def _cell(r, ref=None) -> str:
    if r is None:
        return "—"
    if "error" in r:
        return "failed"
    s = f"{r['rms_position_error_mm']:.3f}"
    if ref is not None and "error" not in ref and ref["rms_position_error_mm"] > 0:
        s += f" ({r['rms_position_error_mm'] / ref['rms_position_error_mm']:.2f}x)"
    return s


def sensor_sets_markdown(rows: list[dict], opt: CampaignOptions, sets, modes,
                         wall_s: float) -> str:
    by = {(r["scenario"], r["trajectory"], r["sensor_set"], r["load_mode"]): r for r in rows}
    L = ["# Campaign by sensor set: with and without a velocity sensor (issue 13)", ""]
    L.append(f"{len(rows)} runs in {wall_s:.0f} s wall; every number was measured in these "
             "runs. Cells: RMS of the reference minus the **true** rod position [mm] over the "
             "whole run, and in brackets the ratio to the same case with the velocity sensor. "
             f"Gains `{opt.gains}`, estimator `{opt.estimator}`, ranges `{opt.ranges}`, "
             f"sensor noise {'on' if opt.noise else 'off'}, each scenario's seed.")
    L.append("")
    for s in sets:
        L.append(f"- `{s}`: {SENSOR_SETS[s][0]}")
    L.append("")
    ref_set = "velocity_sensor" if "velocity_sensor" in sets else None
    for mode in modes:
        for traj in opt.trajectories:
            L.append(f"## {mode} load, {traj}")
            L.append("")
            L.append("| scenario | " + " | ".join(f"`{s}`" for s in sets) + " |")
            L.append("|---" * (1 + len(sets)) + "|")
            for sc in opt.scenarios:
                ref = by.get((sc, traj, ref_set, mode)) if ref_set else None
                cells = [_cell(by.get((sc, traj, s, mode)), None if s == ref_set else ref)
                         for s in sets]
                L.append(f"| {sc} | " + " | ".join(cells) + " |")
            L.append("")
    det = [r for r in rows if "velocity_failure_detected_after_s" in r]
    if det:
        L.append("## Velocity-sensor failure: detection")
        L.append("")
        L.append("| trajectory | load | sensor set | detected after [ms] | RMS true [mm] |")
        L.append("|---|---|---|---|---|")
        for r in det:
            L.append(f"| {r['trajectory']} | {r['load_mode']} | {r['sensor_set']} | "
                     f"{1e3 * r['velocity_failure_detected_after_s']:.0f} | "
                     f"{r['rms_position_error_mm']:.3f} |")
        L.append("")
    L.append("## Velocity estimate and what the controller saw")
    L.append("")
    L.append("RMS of the observer's v_hat minus the true velocity [mm/s] (the observer runs in "
             "every set; it feeds the law only where the set has no velocity sensor), and the "
             "`seen` error (filtered reference minus filtered position, ch. 12's measure) "
             "[mm], nominal runs.")
    L.append("")
    L.append("| load | trajectory | sensor set | v_hat error [mm/s] | RMS seen [mm] | "
             "RMS true [mm] |")
    L.append("|---|---|---|---|---|---|")
    for r in rows:
        if r["scenario"] != "nominal" or "error" in r:
            continue
        L.append(f"| {r['load_mode']} | {r['trajectory']} | {r['sensor_set']} | "
                 f"{r['rms_velocity_estimate_error_mm_s']:.2f} | {r['rms_seen_error_mm']:.3f} "
                 f"| {r['rms_position_error_mm']:.3f} |")
    L.append("")
    L += failed_runs_md(rows, lambda r: r["sensor_set"])
    return "\n".join(L) + "\n"


def write_sensor_sets(rows, opt, sets, modes, out, wall_s, folder=None) -> dict[str, Path]:
    from hydraulic_ftc.analysis.campaign import options_json
    from hydraulic_ftc.analysis.html import markdown_page
    from hydraulic_ftc.outputs import write_files

    md = sensor_sets_markdown(rows, opt, sets, modes, wall_s)
    html = markdown_page("sensor sets", md)
    doc = {"options": options_json(opt),
           "sensor_sets": {s: SENSOR_SETS[s][0] for s in sets}, "load_modes": list(modes),
           "wall_s": wall_s, "cases": rows}
    return write_files(out, "campaign", {
        "sensor_sets.md": md, "sensor_sets.html": html,
        "sensor_sets.json": json.dumps(doc, indent=2, allow_nan=False)}, folder=folder)
