"""Benchmark of the GA tuning (issue 5): evaluation speed, a thesis-size estimator run, and
whether GA-tuned settings improve the nominal campaign.

Run: ``.venv/bin/python bench/bench_tuning.py [--estimator-generations 10] [--quick]``.
Writes the ``tuning`` entry of ``bench/results.json`` (other entries are kept) and the GA
outputs (presets, summaries, convergence plots) into ``bench/tuning/ga_*``.

Measured:

1. evaluations per second of the gain problem (25 s optimisation trajectory, the default
   GainProblem), serial (this process) and with 2 local worker processes;
2. the wall time of a 10-generation estimator GA of the thesis's size (26 variables,
   population 200 = Matlab's default, which the thesis used; 8.3 took 4 days) on 2 workers;
3. GA runs of the gains (10 generations, population 200, eps2/eps3 free): with the thesis's
   cost (8.2) without noise, and with the RMS position error with noise (what the campaign
   measures); each result, the estimator result and the shipped ``tuned`` preset are then
   run on the nominal campaign cases (pulse, sine; noise on) and their RMS compared;
4. the sensitivity of the cost (8.2) to +-5 % on each range and eps2/eps3 (D.2.1) for the
   ``tuned`` preset and the thesis's table 9.2 gains (``bench/tuning/sensitivity_*``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results.json"
OUT = HERE / "tuning"
sys.path.insert(0, str(HERE))


def _eval_rate(problem, evaluator, n: int, seed: int = 0) -> dict:
    from hydraulic_ftc.tuning.ga import evaluate_many

    vs = problem.variables()
    rng = np.random.default_rng(seed)
    lo = np.array([v.low for v in vs])
    hi = np.array([v.high for v in vs])
    xs = [lo + rng.random(len(vs)) * (hi - lo) for _ in range(n)]
    t0 = time.perf_counter()
    res = evaluate_many(problem, xs, evaluator)
    wall = time.perf_counter() - t0
    return {"evaluations": n, "wall_s": round(wall, 3),
            "evaluations_per_s": round(n / wall, 2),
            "ok": sum(r["status"] == "ok" for r in res),
            "mean_eval_wall_s_in_worker": round(float(np.mean([r["wall_s"] for r in res])), 4)}


def _progress(tag):
    def cb(rec):
        print(f"  [{tag}] gen {rec['generation']}: best {rec['best_cost']:.5g} mean "
              f"{rec['mean_cost']:.5g} ({rec['evaluations_per_s']:.2f} evals/s, "
              f"{rec['wall_s']:.1f} s)", flush=True)
    return cb


def _campaign_rms(gains: str, estimator: str) -> dict:
    from hydraulic_ftc.analysis.campaign import CampaignOptions, run_campaign

    opt = CampaignOptions(gains=gains, estimator=estimator, scenarios=("nominal",),
                          trajectories=("pulse", "sine"), optimisation_nominal=False,
                          workers=2)
    out = {}
    for r in run_campaign(opt):
        out[r["trajectory"]] = ("failed: " + r["error"]) if "error" in r else round(
            r["metrics"]["rms_position_error_mm"], 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator-generations", type=int, default=10)
    ap.add_argument("--estimator-population", type=int, default=None)
    ap.add_argument("--gain-generations", type=int, default=10)
    ap.add_argument("--gain-population", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="tiny runs (checks the script)")
    args = ap.parse_args()
    if args.quick:
        args.estimator_generations, args.estimator_population = 2, 6
        args.gain_generations, args.gain_population = 2, 6

    from bench_simulator import machine, merge_results

    from hydraulic_ftc.tuning.ga import GaOptions, LocalEvaluator, SerialEvaluator
    from hydraulic_ftc.tuning.problems import EstimatorProblem, GainProblem, warm_kernel
    from hydraulic_ftc.tuning.report import tune

    t_all = time.perf_counter()
    warm_kernel()
    gp = GainProblem()
    gp.validate()
    n_ser, n_par = (4, 8) if args.quick else (40, 120)
    print("gain problem: serial evaluations ...", flush=True)
    serial = _eval_rate(gp, SerialEvaluator(), n_ser)
    print(f"  {serial}", flush=True)
    results: dict = {}
    with LocalEvaluator(2) as ev:
        t0 = time.perf_counter()
        ev.warm()
        warm_s = time.perf_counter() - t0
        print("gain problem: 2 workers ...", flush=True)
        par = _eval_rate(gp, ev, n_par, seed=1)
        par["pool_start_and_warm_s"] = round(warm_s, 2)
        print(f"  {par}", flush=True)

        # 2. thesis-size estimator run
        ep = EstimatorProblem()
        eo = GaOptions(generations=args.estimator_generations,
                       population=args.estimator_population, seed=0)
        print("estimator GA ...", flush=True)
        t0 = time.perf_counter()
        est_res, est_files = tune(ep, eo, ev, OUT / "ga_estimator", progress=_progress("est"))
        est_wall = time.perf_counter() - t0
        est_doc = json.loads(est_files["summary.json"].read_text())

        # 3. gain runs
        runs = {
            "acceleration_cost_no_noise": GainProblem(),
            "position_cost_with_noise": GainProblem(cost="position", noise=True),
        }
        gain_out = {}
        for tag, prob in runs.items():
            print(f"gain GA {tag} ...", flush=True)
            go = GaOptions(generations=args.gain_generations,
                           population=args.gain_population, seed=0)
            t0 = time.perf_counter()
            res, files = tune(prob, go, ev, OUT / f"ga_gains_{tag}", progress=_progress(tag))
            doc = json.loads(files["summary.json"].read_text())
            gain_out[tag] = {
                "problem": doc["problem"],
                "population": len(res.population_x),
                "generations": len(res.history),
                "evaluations": res.evaluations,
                "wall_s": round(time.perf_counter() - t0, 1),
                "best_cost": res.best_cost,
                "best_metrics": {k: v for k, v in res.best_metrics.items() if k != "wall_s"},
                "best_gains_si": {r["name"]: r["best_si"] for r in doc["variables"]},
                "comparisons_same_cost": {k: {kk: vv for kk, vv in v.items() if kk != "wall_s"}
                                          for k, v in doc["comparisons"].items()
                                          if not k.startswith("_")},
                "preset": str(files["gains.toml"].relative_to(HERE.parent)),
            }
        # 4. sensitivity of the gain cost (D.2.1) for the tuned preset and the thesis's gains
        from hydraulic_ftc.config.iarc import load_gains
        from hydraulic_ftc.tuning.sensitivity import sensitivity, write_sensitivity

        sens = {}
        for gname in ("tuned", "table_9_2"):
            print(f"sensitivity ({gname}) ...", flush=True)
            sd = sensitivity(GainProblem(), load_gains(gname), 0.05, ev)
            write_sensitivity(sd, OUT / f"sensitivity_{gname}")
            sens[gname] = {"base_cost": sd["base"]["cost"], **{
                r["label"]: [round(r["plus_change_pct"], 2), round(r["minus_change_pct"], 2)]
                for r in sd["ranges"] + sd["eps"]}}
    print("nominal campaign cases ...", flush=True)
    camp = {"preset tuned + cutoff_4hz": _campaign_rms("tuned", "cutoff_4hz")}
    for tag, g in gain_out.items():
        camp[f"GA gains ({tag}) + cutoff_4hz"] = _campaign_rms(str(HERE.parent / g["preset"]),
                                                               "cutoff_4hz")
    camp["preset tuned + GA estimator"] = _campaign_rms(
        "tuned", str(est_files["estimator.toml"]))
    print(json.dumps(camp, indent=1), flush=True)

    results = {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "quick": args.quick,
        "gain_problem_evaluations": {
            "problem": "GainProblem(): 25 s optimisation trajectory, nominal, no noise, "
                       "cost (8.2), random points in the table 8.2 bounds + eps",
            "serial": serial,
            "local_2_workers": par,
        },
        "estimator_ga": {
            "problem": "EstimatorProblem(): 26 variables (table D.13), all_parameters 50 s, "
                       "gains tuned, no noise, cost (8.7)",
            "population": len(est_res.population_x),
            "generations": len(est_res.history),
            "evaluations": est_res.evaluations,
            "workers": 2,
            "wall_s": round(est_wall, 1),
            "ga_wall_s": round(est_res.wall_s, 1),
            "evaluations_per_s": round(est_res.evaluations / est_res.wall_s, 2),
            "target_wall_s_for_10_generations": 600,
            "extrapolated_10_generation_wall_s": round(
                est_res.wall_s * 10 / max(1, len(est_res.history)), 1),
            "best_cost": est_res.best_cost,
            "best_terms": est_res.best_metrics.get("weighted_rms_terms"),
            "comparisons_same_cost": {k: v.get("cost") for k, v in
                                      est_doc["comparisons"].items()
                                      if not k.startswith("_")},
            "history_best": [h["best_cost"] for h in est_res.history],
            "preset": str(est_files["estimator.toml"].relative_to(HERE.parent)),
        },
        "gain_ga": gain_out,
        "sensitivity_pct_plus_minus_5": sens,
        "nominal_campaign_rms_position_error_mm": camp,
        "total_wall_s": round(time.perf_counter() - t_all, 1),
    }
    for ck in OUT.glob("ga_*/checkpoint.pkl"):  # bench outputs keep no pickles
        ck.unlink()
    merge_results("tuning", results)


if __name__ == "__main__":
    main()
