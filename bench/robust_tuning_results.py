"""Issue 10 items 2 and 6: judge the robust default gains on what they were not tuned on.

Runs the full campaign (all scenarios x pulse / sine, the campaign's own noise seeds, faults,
re-estimation) with the gains preset ``robust`` in both load modes (the scenarios' own
emulated load and ``ideal``: a real 6.5 t inertia), writes the reports into
``bench/tuning/campaign_robust_<mode>/`` and the table with the issue's targets into the
``robust_tuning`` entry of bench/results.json. Also evaluates ``robust``, ``tuned`` and
``ga`` (and ``robust_model``, the previous default) on the tuning conditions
(tuning/problems.ROBUST_CONDITIONS) and reads the GA's summary
(bench/tuning/ga_gains_robust_none/summary.json, the run that produced ``robust``).

    PYTHONPATH=src python bench/robust_tuning_results.py [--workers 2]
"""

from __future__ import annotations

import datetime as dt
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

GAINS = "robust"
MODES = ("force_controller", "ideal")
NOMINAL_TARGET_MM = 0.15
FAULT_RATIO_TARGET = 1.5
RECONV_TARGET_S = 5.0


def run_mode(mode: str, workers: int | None) -> dict:
    from hydraulic_ftc.analysis.campaign import CampaignOptions, run_campaign, write_report

    opt = CampaignOptions(gains=GAINS, load_mode=None if mode == "force_controller" else mode,
                          workers=workers)
    t0 = time.perf_counter()
    results = run_campaign(opt)
    wall = time.perf_counter() - t0
    out = HERE / "tuning" / f"campaign_robust_{mode}"
    write_report(results, opt, out, wall)
    doc = json.loads((out / "campaign.json").read_text())
    return {"wall_s": wall, "report": str(out.relative_to(HERE.parent) / "report.md"),
            "cases": doc["cases"]}


def table(cases: list[dict]) -> dict:
    nom = {c["trajectory"]: c["rms_position_error_mm"] for c in cases
           if c["scenario"] == "nominal" and "error" not in c}
    rows = []
    for c in cases:
        if "error" in c:
            rows.append({"scenario": c["scenario"], "trajectory": c["trajectory"],
                         "error": c["error"]})
            continue
        r = {"scenario": c["scenario"], "trajectory": c["trajectory"],
             "rms_mm": round(c["rms_position_error_mm"], 4),
             "max_mm": round(c["max_position_error_mm"], 4)}
        n = nom.get(c["trajectory"])
        if n and c["scenario"] != "nominal" and c["trajectory"] in ("pulse", "sine"):
            r["ratio_to_nominal"] = round(c["rms_position_error_mm"] / n, 3)
            r["within_1_5x"] = r["ratio_to_nominal"] <= FAULT_RATIO_TARGET
        if c["scenario"] == "mass_step":
            r["mass_reconvergence_s"] = c["reconvergence_s"].get("mass")
        rows.append(r)
    return {"nominal_rms_mm": nom,
            "nominal_within_target": {k: v <= NOMINAL_TARGET_MM for k, v in nom.items()},
            "rows": rows}


def conditions() -> dict:
    from hydraulic_ftc.config.iarc import load_gains
    from hydraulic_ftc.tuning.problems import RobustGainProblem

    p = RobustGainProblem()
    p.validate()
    out = {}
    for g in (GAINS, "robust_model", "tuned", "ga"):
        per = p.evaluate_conditions(load_gains(g))
        out[g] = {r["condition"]: (round(r["rms_position_error_mm"], 4)
                                   if r["status"] == "ok" else r["status"]) for r in per}
    return out


LIGHT_MASSES_KG = (0.0, 250.0, 500.0, 1000.0, 1500.0, 2000.0, 3000.0, 4000.0, 6500.0)
LIGHT_SEEDS = (31, 41)  # the mass schedule was chosen on 31 (sine); 41 and the pulse judge it


def _light_run(args) -> float:
    """RMS [mm] after 10 s of a 30 s run: a real inertia of ``mass`` kg on the bench's own
    moving mass (no_mass_emulation with the emulated mass set; ideal load)."""
    import numpy as np

    import hydraulic_ftc as hf
    from hydraulic_ftc.config.iarc import load_gains
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.control.settings import iarc_options

    mass, trajectory, seed, scheduled = args
    sc = load_scenario("no_mass_emulation").model_copy(update={"load_mode": "ideal",
                                                               "seed": seed})
    sig = sc.signals.model_copy(update={"emulated_mass_kg": sc.signals.emulated_mass_kg
                                        .model_copy(update={"value": mass})})
    sc = sc.model_copy(update={"signals": sig})
    g = load_gains(GAINS)
    if not scheduled:
        g = g.model_copy(update={"mass_schedule": None})
    r = hf.simulate(trajectory=trajectory, duration=30.0, controller="iarc", scenario=sc,
                    iarc=iarc_options(gains=g))
    late = r["t"] > 10.0
    e = (r["x_ref"] - r["x"])[late]
    return round(1e3 * float(np.sqrt(np.mean(e ** 2))), 4)


def light_inertia(workers: int | None) -> dict:
    """The default gains with and without their mass schedule (Gains.mass_schedule) on a
    real inertia of 0-6.5 t (docs/robustness.md "Gains scheduled on the mass estimate")."""
    from concurrent.futures import ProcessPoolExecutor

    jobs = [(m, tr, s, sch) for sch in (False, True) for tr in ("sine", "pulse")
            for s in LIGHT_SEEDS for m in LIGHT_MASSES_KG]
    with ProcessPoolExecutor(workers or 2) as ex:
        rms = list(ex.map(_light_run, jobs))
    out: dict = {"what": "RMS position error [mm] after 10 s of 30 s, real inertia on the "
                         "bench's moving mass, ideal load; keys: gains / trajectory / seed "
                         "/ added mass [kg]",
                 "chosen_on": "seed 31, sine"}
    for (m, tr, s, sch), v in zip(jobs, rms, strict=True):
        key = GAINS if sch else f"{GAINS} without mass_schedule"
        out.setdefault(key, {}).setdefault(tr, {}).setdefault(str(s), {})[str(int(m))] = v
    return out


def main() -> None:
    from bench_simulator import machine, merge_results

    from hydraulic_ftc.config.presets import DEFAULT_ESTIMATOR

    workers = int(sys.argv[sys.argv.index("--workers") + 1]) if "--workers" in sys.argv \
        else None
    entry = {"date": dt.date.today().isoformat(), "machine": machine(), "gains": GAINS,
             "estimator": DEFAULT_ESTIMATOR,
             "targets": {"nominal_rms_mm": NOMINAL_TARGET_MM,
                         "fault_rms_over_nominal": FAULT_RATIO_TARGET,
                         "mass_reconvergence_s": RECONV_TARGET_S},
             "command": "PYTHONPATH=src python bench/robust_tuning_results.py"}
    ga = HERE / "tuning" / "ga_gains_robust_none" / "summary.json"
    if ga.exists():
        s = json.loads(ga.read_text())
        entry["ga"] = {"evaluations": s.get("evaluations"), "wall_s": s.get("wall_s"),
                       "generations": len(s.get("history", [])),
                       "population": s.get("ga", {}).get("population_used"),
                       "best_cost_mm": 1e3 * s["best"]["cost"],
                       "cost": s.get("cost"), "folder": "bench/tuning/ga_gains_robust_none"}
    entry["tuning_conditions_rms_mm"] = conditions()
    entry["light_inertia"] = light_inertia(workers)
    for mode in MODES:
        r = run_mode(mode, workers)
        entry[mode] = {"wall_s": round(r["wall_s"], 1), "report": r["report"],
                       **table(r["cases"])}
    merge_results("robust_tuning", entry)
    print(json.dumps({m: entry[m]["rows"] for m in MODES}, indent=1))


if __name__ == "__main__":
    main()
