"""How sensitive the campaign is to the load cylinder's dead volume (issue 10, item 5).

The test side's 1.534 L per chamber is calibrated to omega_n = 640 rad/s (5.22); the load
side has no such calibration (docs/model.md). This runs the campaign cases
nominal, leakage x sine, pulse (20 s each, the campaign's IARC settings and noise) with the
load-cylinder dead volume of both chambers set to each value, prints the RMS table and
stores it under ``load_dead_volume_sensitivity`` in bench/results.json.

    PYTHONPATH=src python bench/load_dead_volume_sensitivity.py [litres ...]

Every run uses SUBSTEPS plant sub-steps per sample: near the force loop's stability limit
(<= 0.6 L) the automatic single sub-step, stable there, is not accurate (nominal sine at
0.5 L: 0.24 mm with 1 sub-step, 0.38 / 0.46 / 0.50 mm with 2 / 4 / 8); from 0.8 L up the
results do not depend on it.
"""

from __future__ import annotations

import datetime as dt
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import hydraulic_ftc as hf
from hydraulic_ftc.analysis.campaign import CampaignOptions, case_metrics, iarc_options
from hydraulic_ftc.config import bench_with, load_bench
from hydraulic_ftc.config.scenario import load_scenario

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

CASES = [(s, t) for s in ("nominal", "leakage") for t in ("sine", "pulse")]
DURATION_S = 20.0
SUBSTEPS = 8


def run(args):
    litres, scenario, trajectory = args
    bench = bench_with(load_bench(), load_cylinder={"dead_volume_piston_l": litres,
                                                    "dead_volume_rod_l": litres})
    sc = load_scenario(scenario)
    try:
        res = hf.simulate(bench, trajectory=trajectory, duration=DURATION_S, controller="iarc",
                          scenario=sc, iarc=iarc_options(CampaignOptions()), substeps=SUBSTEPS)
    except hf.SimulationError as e:
        return litres, scenario, trajectory, None, str(e)
    m = case_metrics(res, sc)
    return litres, scenario, trajectory, m["rms_position_error_mm"], m["max_position_error_mm"]


def main(values):
    jobs = [(v, s, t) for v in values for s, t in CASES]
    with ProcessPoolExecutor(max_workers=2) as ex:
        out = list(ex.map(run, jobs))
    table = {(v, s, t): (rms, mx) for v, s, t, rms, mx in out}
    head = " | ".join(f"{s} {t}" for s, t in CASES)
    print(f"| load dead volume [L] | {head} |")
    print("|---" * (len(CASES) + 1) + "|")
    for v in values:
        cells = []
        for s, t in CASES:
            rms, mx = table[(v, s, t)]
            cells.append("failed" if rms is None else f"{rms:.3f} ({mx:.2f})")
        print(f"| {v:g} | " + " | ".join(cells) + " |")
    print(f"\ncells: RMS (max) true position error [mm], 20 s runs, {SUBSTEPS} sub-steps")
    from bench_simulator import machine, merge_results

    merge_results("load_dead_volume_sensitivity", {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "what": "campaign settings (IARC ga gains, cutoff_4hz estimator, thesis force "
                "controller, noise), 20 s runs; load-cylinder dead volume of both chambers",
        "plant_substeps": SUBSTEPS,
        "cases": [f"{s} {t}" for s, t in CASES],
        "rows": [{"load_dead_volume_l": v,
                  "rms_position_error_mm": [table[(v, s, t)][0] for s, t in CASES],
                  "max_position_error_mm": [table[(v, s, t)][1] if table[(v, s, t)][0]
                                            is not None else None for s, t in CASES]}
                 for v in values],
    })


if __name__ == "__main__":
    vals = [float(a) for a in sys.argv[1:]] or [0.25, 0.5, 1.0, 1.534]
    main(vals)
