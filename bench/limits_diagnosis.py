"""What limits the two issue-10 figures still missed (docs/robustness.md "What is left").

1. **Flow-gain mismatch** (Monte Carlo p95 / nominal): the plant's test-valve flow gain 0.85,
   1.0 or 1.15 x the controller's, every other parameter nominal; the controller built from
   the nominal bench (what the campaign and ``hftc robustness`` do) without and with the
   flow-gain estimate (the default estimator ``robust`` with / without its ``[flow_gain]``),
   against the controller built from the plant's own bench without the estimate (an
   *oracle*: what a perfect flow-gain estimate would give). Cases nominal and leakage,
   sine, 10 s (the study's length), emulated load, noise seeds 11-13 (not the campaign's or
   the tuning's seeds).
2. **Mass re-convergence** (<= 5 s after the mass step): ``mass_step`` sine, seeds 2-5,
   emulated load, with all sensor noise, with one noise source switched off in the
   plant's bench (velocity, test-cylinder pressures, position; the controller's bench
   unchanged) and with no noise at all; the pulse with all noise and with none. The
   re-convergence times are the campaign's own metric
   (analysis.campaign.reconvergence: within 5 % of the change and staying there 2 s); the
   spread of theta1_hat over 20-35 s (the heavy mass) is its standard deviation around the
   truth.

    PYTHONPATH=src python bench/limits_diagnosis.py

Stores the ``limits_diagnosis`` entry of bench/results.json.
"""

from __future__ import annotations

import datetime as dt
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

FLOW_FACTORS = (0.85, 1.0, 1.15)
FLOW_SEEDS = (11, 12, 13)
FLOW_SCENARIOS = ("nominal", "leakage")
MASS_SEEDS = (2, 3, 4, 5)
NOISE_OFF = {"all noise": None,
             "no velocity noise": ("sensors", "velocity_sigma_mm_s"),
             "no test-pressure noise": ("sensors", "test_pressure_sigma_bar"),
             "no position noise": ("sensors", "position_sigma_mm"),
             "no noise at all": "all"}


FLOW_VARIANTS = ("no_estimate", "estimate", "oracle")


def _flow(args):
    scen, f, variant, seed = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.config.presets import estimator_preset
    from hydraulic_ftc.config.scenario import apply_mismatch, load_scenario
    from hydraulic_ftc.control.settings import iarc_options

    b0 = hf.load_bench()
    plant = apply_mismatch(b0, {"test_valve_flow_gain_factor": f})
    est = estimator_preset("robust")
    if variant != "estimate":
        est = est.model_copy(update={"flow_gain": None})
    sc = load_scenario(scen).model_copy(update={"seed": seed, "load_mode": "force_controller"})
    res = hf.simulate(trajectory="sine", duration=10.0, controller="iarc", scenario=sc,
                      iarc=iarc_options(estimator=est), noise=True, bench=plant,
                      controller_bench=plant if variant == "oracle" else b0)
    e = res["x_ref"] - res["x"]
    return args, 1e3 * float(np.sqrt(np.mean(e ** 2)))


def _mass(args):
    label, seed, traj = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.campaign import CampaignOptions, case_metrics, iarc_options
    from hydraulic_ftc.config import bench_with
    from hydraulic_ftc.config.scenario import load_scenario

    b0 = hf.load_bench()
    off = NOISE_OFF[label]
    plant = b0 if off in (None, "all") else bench_with(b0, **{off[0]: {off[1]: 0.0}})
    sc = load_scenario("mass_step").model_copy(update={"seed": seed,
                                                       "load_mode": "force_controller"})
    res = hf.simulate(trajectory=traj, duration=None, controller="iarc", scenario=sc,
                      iarc=iarc_options(CampaignOptions()), noise=off != "all", bench=plant,
                      controller_bench=b0)
    m = case_metrics(res, sc)
    t = res["t"]
    w = (t > 20.0) & (t < 35.0)
    truth = float(m["final_truth"]["mass"]) + 2000.0  # the heavy phase: +2000 kg (scenario)
    th = res["theta1_hat"][w]
    return args, [e["time_s"] for e in m["reconvergence"]["mass"]], \
        float(th.mean() - truth), float(th.std())


def main() -> None:
    from bench_simulator import machine, merge_results

    t0 = time.time()
    flow_jobs = [(s, f, v, seed) for s in FLOW_SCENARIOS for f in FLOW_FACTORS
                 for v in FLOW_VARIANTS for seed in FLOW_SEEDS]
    mass_jobs = [(lab, seed, "sine") for lab in NOISE_OFF for seed in MASS_SEEDS] + [
        (lab, seed, "pulse") for lab in ("all noise", "no noise at all") for seed in MASS_SEEDS]
    with ProcessPoolExecutor(max_workers=2) as ex:
        flow = list(ex.map(_flow, flow_jobs))
        mass = list(ex.map(_mass, mass_jobs))
    ft = {}
    for (s, f, v, _seed), r in flow:
        ft.setdefault(s, {}).setdefault(f"{f:g}", {}).setdefault(v, []).append(r)
    flow_out = {s: {f: {k: float(np.mean(v)) for k, v in d.items()} for f, d in fs.items()}
                for s, fs in ft.items()}
    print("| case | plant flow gain | nominal bench, no estimate | nominal bench, estimate | "
          "plant's bench (oracle) |")
    print("|---|---|---|---|---|")
    for s, fs in flow_out.items():
        for f, d in fs.items():
            print(f"| {s} sine | {f} | {d['no_estimate']:.3f} mm | {d['estimate']:.3f} mm | "
                  f"{d['oracle']:.3f} mm |")
    mass_out = {}
    for (lab, seed, traj), times, bias, std in mass:
        e = mass_out.setdefault(f"{traj}, {lab}",
                                {"reconvergence_s": {}, "bias_kg": [], "std_kg": []})
        e["reconvergence_s"][str(seed)] = times
        e["bias_kg"].append(bias)
        e["std_kg"].append(std)
    print("\n| trajectory, noise | re-convergence up / down [s], seeds 2-5 "
          "| theta1 bias [kg] | std [kg] |")
    print("|---|---|---|---|")
    for lab, e in mass_out.items():
        times = "; ".join("/".join("-" if x is None else f"{x:.1f}" for x in v)
                          for v in e["reconvergence_s"].values())
        flat = [x for v in e["reconvergence_s"].values() for x in v]
        e["worst_s"] = None if any(x is None for x in flat) else max(flat)
        e["within_5_s"] = sum(x is not None and x <= 5.0 for x in flat)
        e["cases"] = len(flat)
        print(f"| {lab} | {times} | {np.mean(e['bias_kg']):+.0f} | {np.mean(e['std_kg']):.0f} |")
    merge_results("limits_diagnosis", {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "wall_s": time.time() - t0,
        "how": __doc__.split("\n\n    PYTHONPATH")[0],
        "flow_gain_rms_mm": flow_out,
        "mass_reconvergence_by_noise": mass_out,
    })


if __name__ == "__main__":
    main()
