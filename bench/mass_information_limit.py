"""How fast can any estimator find the mass after the campaign's mass step? (issue 10 item 6)

The target: the mass estimate inside 5 % of the 2000 kg change (+-100 kg) and staying there
2 s, <= 5 s after the step (analysis.campaign.reconvergence). Two references for what the
data allow, beside what the default estimator does:

1. **Cramer-Rao bound.** The mass equation (7.74), F = M a + B v + Fc S(v) - D1n + n, with
   F = p1 A1 - p2 A2 and n the test-pressure transducers' noise (the bench file's sensors,
   0.75 bar each at 1 kHz, white; ch. 11 intro), a and v the reference motion. Over a window
   after the step the Fisher information is I = sum phi phi^T / sigma_F^2 with
   phi = [a, v, tanh(v / kc), -1] on the samples the estimator's velocity gate lets through;
   any unbiased estimate from that window has sigma_M >= sqrt(I^-1[0, 0]).
2. **An ideal estimator.** Least squares on every sample since the step: it knows the step
   time (ours must detect it), has the exact regressors (ours has filtered, noisy ones) and
   white noise of the same sigma; N noise draws through the campaign's own metric.
3. **The default estimator**, the same metric on mass_step with noise seeds 12-21 (the
   held-out seeds of docs/tuning.md), both trajectories and load modes.

    PYTHONPATH=src python bench/mass_information_limit.py [--draws 300] [--workers 2]

Stores the ``mass_information_limit`` entry of bench/results.json.
"""
from __future__ import annotations

import datetime as dt
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

TRAJECTORIES = ("pulse", "sine")
WINDOWS_S = (1.0, 2.0, 3.0, 5.0)
HELD_OUT_SEEDS = tuple(range(12, 22))
RESOLUTION = 10  # samples (10 ms) between the ideal estimator's evaluations


def _setting():
    """(steps [(t0, t_next)], kc [m/s], gate [m/s], sigma_F [N], dt [s]) of mass_step."""
    import hydraulic_ftc as hf
    from hydraulic_ftc.config import plant_params
    from hydraulic_ftc.config.presets import DEFAULT_ESTIMATOR, estimator_preset, iarc_settings
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.physics import indices as ix

    bench = hf.load_bench()
    p = plant_params(bench)
    sig_f = float(np.hypot(p[ix.A1], p[ix.A2]) * bench.sensors.test_pressure_sigma_bar * 1e5)
    sc = load_scenario("mass_step")
    times = list(sc.signals.emulated_mass_kg.times)
    steps = list(zip(times, [*times[1:], sc.duration_s], strict=True))
    gate = estimator_preset(DEFAULT_ESTIMATOR).velocity_gate_mm_s * 1e-3
    kc = iarc_settings().coulomb_velocity_mm_s * 1e-3
    return steps, kc, gate, sig_f, sc.duration_s


def _regressors(name, duration, kc, gate):
    from hydraulic_ftc import trajectories as trj

    tr = getattr(trj, name)(duration=duration)
    t = np.arange(len(tr)) * tr.dt
    act = np.abs(tr.v) > gate
    phi = np.stack([tr.a, tr.v, np.tanh(tr.v / kc), -np.ones(len(t))]) * act
    return t, phi


def bound(phi, t, t0, window, sig_f) -> float:
    m = (t >= t0) & (t < t0 + window)
    info = phi[:, m] @ phi[:, m].T / sig_f ** 2
    try:
        return float(np.sqrt(np.linalg.inv(info)[0, 0]))
    except np.linalg.LinAlgError:
        return float("inf")


def ideal(phi, t, t0, t1, sig_f, draws, rng) -> np.ndarray:
    """Re-convergence times [s] (inf: never) of least squares since the step, per draw."""
    from hydraulic_ftc.analysis.campaign import reconvergence

    m = (t >= t0) & (t < t1)
    ph = phi[:, m]
    idx = np.arange(RESOLUTION - 1, m.sum(), RESOLUTION)
    info = np.cumsum(np.einsum("it,jt->tij", ph, ph), axis=0)[idx]
    ok = np.linalg.matrix_rank(info, tol=1e-9 * np.abs(info).max()) == 4
    tt = t0 + idx * (t[1] - t[0])
    grid = np.concatenate([[t0 - RESOLUTION * (t[1] - t[0])], tt])  # one sample before
    out = np.empty(draws)
    for k in range(draws):
        q = np.cumsum((ph * rng.normal(0.0, sig_f, m.sum())).T, axis=0)[idx]
        err = np.full(len(idx), np.inf)
        err[ok] = np.linalg.solve(info[ok], q[ok][..., None])[:, 0, 0]  # theta_hat - theta
        est = np.concatenate([[0.0], 2000.0 + err])  # truth 0 before, 2000 kg after
        truth = np.concatenate([[0.0], np.full(len(idx), 2000.0)])
        rec = reconvergence(grid - grid[0], est, truth, [(t0 - grid[0], t0 - grid[0])],
                            initial=False)[0]
        out[k] = np.inf if rec["time_s"] is None else rec["time_s"]
    return out


def _estimator_case(args):
    traj, seed, mode = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.campaign import CampaignOptions, case_metrics, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario

    sc = load_scenario("mass_step").model_copy(update={"seed": seed, "load_mode": mode})
    res = hf.simulate(trajectory=traj, controller="iarc", scenario=sc,
                      iarc=iarc_options(CampaignOptions()))
    return args, [e["time_s"] for e in case_metrics(res, sc)["reconvergence"]["mass"]]


def main() -> None:
    from concurrent.futures import ProcessPoolExecutor

    from bench_simulator import machine, merge_results

    draws = int(sys.argv[sys.argv.index("--draws") + 1]) if "--draws" in sys.argv else 300
    workers = int(sys.argv[sys.argv.index("--workers") + 1]) if "--workers" in sys.argv \
        else 2
    t_start = time.perf_counter()
    steps, kc, gate, sig_f, duration = _setting()
    rng = np.random.default_rng(0)
    entry: dict = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                   "machine": machine(), "sigma_F_N": round(sig_f, 1), "draws": draws,
                   "band_kg": 100.0, "hold_s": 2.0, "target_s": 5.0,
                   "command": "PYTHONPATH=src python bench/mass_information_limit.py",
                   "how": __doc__}
    for name in TRAJECTORIES:
        t, phi = _regressors(name, duration, kc, gate)
        rows = {}
        for t0, t1 in steps:
            times = ideal(phi, t, t0, t1, sig_f, draws, rng)
            rows[f"step at {t0:g} s"] = {
                "sigma_M_bound_kg": {f"{w:g} s": round(bound(phi, t, t0, w, sig_f), 1)
                                     for w in WINDOWS_S},
                "ideal_share_within_5_s": round(float(np.mean(times <= 5.0)), 3),
                "ideal_median_s": round(float(np.median(times)), 2),
                "ideal_p90_s": round(float(np.quantile(times, 0.9)), 2)}
        entry[name] = rows
    jobs = [(tr, s, m) for tr in TRAJECTORIES for s in HELD_OUT_SEEDS
            for m in ("force_controller", "ideal")]
    with ProcessPoolExecutor(workers) as ex:
        got = list(ex.map(_estimator_case, jobs))
    for name in TRAJECTORIES:
        ts = [x if x is not None else np.inf for (tr, _, _), rc in got if tr == name
              for x in rc]
        ts = np.array(ts)
        entry[name]["default_estimator_held_out_seeds"] = {
            "events": len(ts), "share_within_5_s": round(float(np.mean(ts <= 5.0)), 3),
            "median_s": round(float(np.median(ts)), 2)}
    entry["wall_s"] = round(time.perf_counter() - t_start, 1)
    merge_results("mass_information_limit", entry)
    for name in TRAJECTORIES:
        print(name)
        for k, v in entry[name].items():
            print("  ", k, v)


if __name__ == "__main__":
    main()
