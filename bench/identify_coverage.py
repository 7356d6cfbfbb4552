"""Are the identification's 95 % intervals honest? (issue 23, "honest intervals")

The three documented experiments (``hftc experiment friction|leakage|step``: the library
calls behind them, with the default options) are simulated, sensor noise on, as
docs/identify.md shows, on a PERTURBED bench (TRUTH below: flow gains, dead volumes,
internal leak, beta_F and Coulomb friction off the default by known amounts), for N noise
seeds. Each seed's three recordings are read back from the simulator's Parquet files and
identified twice:

* ``beta_held``: the simulation-error fit of the flow gains, dead volumes and internal
  leak with beta_F held at its base value (the fit set before issue 23);
* ``beta_fitted``: the same plus ``bulk_modulus_bar`` (the default fit since issue 23).

For every parameter (and for the chamber capacitances V0/beta_F and the friction
regression) it counts how often the reported 95 % interval covers the truth, how often it
was reported "determined", and the ratio of the spread of the estimates over the seeds to
the median reported sigma (1 = honest). "independent" is the formula s^2 (J^T J)^-1 of
independent residuals (the intervals before issue 23), "reported" the window jackknife
the fit reports now (fit._sandwich); both from the same fits.

    PYTHONPATH=src python bench/identify_coverage.py [N_SEEDS] [WORKERS] [FIRST_SEED]

FIRST_SEED > 1 adds seeds FIRST_SEED.. to those already in the raw file (same code only).
``identify_coverage.py closed-loop [N]``: the same count on one closed-loop recording (the
default controller tracking the sine), under ``identify_coverage_closed_loop``.

Writes ``identify_coverage`` into bench/results.json (raw per-seed values in
bench/identify_coverage_raw.json). About 35 s of CPU per seed.
"""

from __future__ import annotations

import datetime as dt
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

#: the perturbed bench (fit names; factors relative to the default bench)
TRUTH = {"flow_gain_test": 0.90, "flow_gain_test_neg": 1.0, "flow_gain_load": 0.93,
         "dead_volume_test": 1.30, "dead_volume_load": 1.20, "leak_internal_mm2": 0.2,
         "bulk_modulus_bar": 6000.0, "coulomb_friction_n": 260.0}
HELD = ["flow_gain_test", "flow_gain_test_neg", "flow_gain_load", "dead_volume_test",
        "dead_volume_load", "leak_internal_mm2"]
FITS = {"beta_held": HELD, "beta_fitted": HELD + ["bulk_modulus_bar"]}


def truth_bench():
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.identify.fit import bench_for

    t = {k: v for k, v in TRUTH.items() if k != "flow_gain_test_neg"}
    return bench_for(load_bench(), t)


def true_capacitances() -> dict[str, float]:
    from hydraulic_ftc.config.derived import chamber_volumes_at_zero
    from hydraulic_ftc.identify.fit import _CHAMBERS

    tb = truth_bench()
    v0 = chamber_volumes_at_zero(tb)
    return {label: v0[j] / tb.fluid.bulk_modulus_bar * 1e6
            for label, _, j, _, _ in _CHAMBERS}


def one_seed(seed: int) -> dict:
    import hydraulic_ftc as hf
    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.identify import experiment as ex
    from hydraulic_ftc.identify.recording import read_recording
    from hydraulic_ftc.identify.workflow import identify

    base = load_bench()
    truth = truth_bench()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        runs = {"friction": hf.simulate(truth, trajectory=ex.friction_experiment(base),
                                        seed=10 * seed + 1),
                "leakage": hf.simulate(truth, trajectory=ex.leakage_experiment(base),
                                       seed=10 * seed + 2)}
        t, u = ex.step_experiment(base)
        z = np.zeros(len(t))
        runs["step"] = hf.simulate(truth, trajectory=tr.Trajectory("step", t, z, z, z, z),
                                   controller="open_loop", valve_profile=u,
                                   seed=10 * seed + 3)
        recs = []
        for k, r in runs.items():
            r.save(d / k, plot=False)
            recs.append(read_recording(d / k / "timeseries.parquet"))
        out = {"seed": seed}
        for label, names in FITS.items():
            idn = identify(recs, base, names=names)
            f = idn.fit
            ps = [{k: v for k, v in p.items() if k != "description"} for p in f.table()]
            out[label] = {"parameters": ps, "capacitance": f.capacitance,
                          "rms": f.rms_scaled_residual, "n_windows": f.n_windows}
        fr = idn.friction
        out["friction"] = {k: {"coulomb_n": getattr(fr, k).coulomb_n,
                               "coulomb_ci95_n": getattr(fr, k).coulomb_ci95_n}
                           for k in ("positive", "negative")}
    return out


def one_seed_closed_loop(seed: int) -> dict:
    """One closed-loop recording only: the default controller tracking the default sine for
    CLOSED_LOOP_S, on the perturbed bench with the default friction (a sine has no
    constant-velocity runs, so friction is held: it must be right for this test of the
    intervals), identified with the default fit."""
    import hydraulic_ftc as hf
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.identify.fit import bench_for
    from hydraulic_ftc.identify.recording import read_recording
    from hydraulic_ftc.identify.workflow import identify

    base = load_bench()
    truth = bench_for(base, {k: v for k, v in TRUTH.items()
                             if k not in ("flow_gain_test_neg", "coulomb_friction_n")})
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        hf.simulate(truth, trajectory="sine", duration=CLOSED_LOOP_S,
                    seed=10 * seed + 4).save(d / "sine", plot=False)
        idn = identify([read_recording(d / "sine" / "timeseries.parquet")], base,
                       names=FITS["beta_fitted"])
        f = idn.fit
        ps = [{k: v for k, v in p.items() if k != "description"} for p in f.table()]
        return {"seed": seed, "closed_loop": {"parameters": ps, "capacitance": f.capacitance,
                                              "rms": f.rms_scaled_residual,
                                              "n_windows": f.n_windows}}


CLOSED_LOOP_S = 20.0


def _row(est, ci, truth, det=None) -> dict:
    est, ci = np.asarray(est, float), np.asarray(ci, float)
    ok = np.isfinite(ci)
    cover = int(np.sum(np.abs(est - truth)[ok] <= ci[ok]))
    sd = np.std(est, ddof=1) if len(est) > 1 else np.nan
    sig = np.median(ci[ok]) / 1.96 if ok.any() else np.nan
    r = {"n": len(est), "covered": cover, "coverage": cover / len(est),
         "mean_error": float(np.mean(est) - truth), "spread_sd": float(sd),
         "spread_over_sigma": float(sd / sig) if sig and np.isfinite(sig) else None}
    if det is not None:
        r["determined"] = int(np.sum(det))
        d = np.asarray(det, bool) & ok
        r["covered_when_determined"] = int(np.sum(np.abs(est - truth)[d] <= ci[d]))
    return r


def summarise(raw: list[dict], fits: dict | None = None, friction: bool = True) -> dict:
    caps = true_capacitances()
    out = {}
    fits = fits or FITS
    for label in fits:
        rows = {}
        for name in fits[label]:
            ps = [next(p for p in s[label]["parameters"] if p["name"] == name) for s in raw]
            est = [p["estimate"] for p in ps]
            det = [p["determined"] for p in ps]
            rows[name] = {
                "truth": TRUTH[name],
                "reported": _row(est, [p["ci95"] if p["ci95"] is not None else np.nan
                                       for p in ps], TRUTH[name], det),
                "independent": _row(est, [p["ci95_if_independent"] or np.nan for p in ps],
                                    TRUTH[name]),
                "reasons": sorted({p["reason"] for p in ps if p["reason"]})}
        for ch, c in caps.items():
            cs = [next(x for x in s[label]["capacitance"] if x["chamber"] == ch) for s in raw]
            rows[f"capacitance {ch} [cm3/bar]"] = {
                "truth": c,
                "reported": _row([x["estimate"] for x in cs],
                                 [x["ci95"] if x["ci95"] is not None else np.nan
                                  for x in cs], c, [x["determined"] for x in cs])}
        out[label] = rows
    if not friction:
        return out
    fr = {}
    for k in ("positive", "negative"):
        est = [s["friction"][k]["coulomb_n"] for s in raw]
        ci = [s["friction"][k]["coulomb_ci95_n"] or np.nan for s in raw]
        fr[f"coulomb_friction_n {k}"] = {"truth": TRUTH["coulomb_friction_n"],
                                         "reported": _row(est, ci,
                                                          TRUTH["coulomb_friction_n"])}
    out["friction_regression"] = fr
    return out


def print_table(summary: dict) -> None:
    for label, rows in summary.items():
        print(f"\n{label}:\n| parameter | truth | covered (independent) | covered (reported) "
              "| determined | spread/sigma (independent -> reported) |\n|---|---:|---:|---:|"
              "---:|---:|")
        for name, r in rows.items():
            rep, ind = r["reported"], r.get("independent")

            def f(x):
                return "–" if x is None else f"{x:.2f}"
            print(f"| {name} | {r['truth']:.4g} | "
                  f"{'' if ind is None else str(ind['covered']) + '/' + str(ind['n'])} | "
                  f"{rep['covered']}/{rep['n']} | {rep.get('determined', '')} | "
                  f"{f(ind['spread_over_sigma']) if ind else ''} -> "
                  f"{f(rep['spread_over_sigma'])} |")


def main_closed_loop(n: int) -> None:
    raw = [one_seed_closed_loop(s) for s in range(1, n + 1)]
    (HERE / "identify_coverage_closed_loop_raw.json").write_text(
        json.dumps(raw, separators=(",", ":")) + "\n")
    # the truth of this case has the default friction; the capacitances do not depend on it
    summary = summarise(raw, {"closed_loop": FITS["beta_fitted"]}, friction=False)
    print_table(summary)
    from bench_simulator import machine, merge_results

    merge_results("identify_coverage_closed_loop", {
        "date": dt.date.today().isoformat(), "machine": machine(),
        "what": f"as identify_coverage, one closed-loop recording only: the default "
                f"controller on the default sine, {CLOSED_LOOP_S:g} s, perturbed bench with "
                "the default friction (held: no constant-velocity runs), default fit",
        "n_seeds": n, "results": summary})


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "closed-loop":
        main_closed_loop(int(sys.argv[2]) if len(sys.argv) > 2 else 20)
        return
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    first = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    seeds = list(range(first, first + n))
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            raw = list(pool.map(one_seed, seeds))
    else:
        raw = [one_seed(s) for s in seeds]
    raw_file = HERE / "identify_coverage_raw.json"
    if first > 1 and raw_file.exists():  # more seeds for the same code: merged by seed
        old = {r["seed"]: r for r in json.loads(raw_file.read_text())}
        old.update({r["seed"]: r for r in raw})
        raw = [old[k] for k in sorted(old)]
        n = len(raw)
    raw_file.write_text(json.dumps(raw, separators=(",", ":")) + "\n")
    summary = summarise(raw)
    print_table(summary)
    from bench_simulator import machine, merge_results

    merge_results("identify_coverage", {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "what": "95 % interval coverage of hftc identify over noise seeds: the three "
                "documented experiments (friction, leakage, step; default options) "
                "simulated with sensor noise on a perturbed bench, read back from "
                "Parquet, identified with beta_F held and with beta_F fitted",
        "n_seeds": n, "truth": TRUTH, "fits": FITS,
        "covariance": {"independent": "s^2 (J^T J)^-1, residuals taken as independent "
                                      "(before issue 23)",
                       "reported": "cluster-robust over the 1 s replay windows: "
                                   "linearised delete-one-window jackknife (CR3), t "
                                   "quantile with the parameter's effective number of "
                                   "windows - 1 dof",
                       "measured_before": "the plain cluster sandwich (CR1, t with "
                                          "windows - 1 dof), 20 seeds, beta fitted: test "
                                          "flow gain 17/20, spread/sigma 1.52"},
        "spread_over_sigma": "std of the estimates over the seeds / median reported "
                             "sigma (1 = honest)",
        "results": summary,
    })


if __name__ == "__main__":
    main()
