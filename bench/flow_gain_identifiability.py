"""Is the test valve's flow gain identifiable from what the estimator sees? (docs/robustness.md)

Offline, by batch least squares on one closed-loop record per case: the plant's test-valve
flow gain kappa x the controller's (0.85 / 1.0 / 1.15), the campaign default controller built
from the nominal bench, sine, 20 s, emulated load, noise seed 11, scenarios nominal and
leakage. Per chamber, the continuity equation (7.2) / (7.3) with the plant's flow kappa Q:

    y2 = theta5 s x3f + theta6 A1/V1 + theta8 (Q1 A1/V1)      theta8 = 1 - kappa

on the estimator's own channels (control.iarc_estimator._signals: the measured signals, the
valve flows at the measured pressures with the previous command) through its state-variable
filter bank (estimation.filters.butter_svf at the default estimator's cut-off,
svf_bank_step), samples after 3 s. Prints beta, the leak and kappa_hat per chamber. An
offline check of identifiability; the on-line estimate is config.estimator.FlowGainEstimate.

    PYTHONPATH=src python bench/flow_gain_identifiability.py

Stores the ``flow_gain_identifiability`` entry of bench/results.json.
"""
from __future__ import annotations

import datetime as dt
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

FACTORS = (0.85, 1.0, 1.15)
SCENARIOS = ("nominal", "leakage")
SKIP_S = 3.0


def fit(kappa: float, scenario: str) -> list[dict]:
    """Batch LS of (theta5, leak, theta8) per chamber on one closed-loop record."""
    import hydraulic_ftc as hf
    from hydraulic_ftc.config import plant_params
    from hydraulic_ftc.config.presets import estimator_preset, iarc_settings
    from hydraulic_ftc.config.scenario import apply_mismatch, load_scenario
    from hydraulic_ftc.control import iarc_estimator as est
    from hydraulic_ftc.control.iarc import law_params
    from hydraulic_ftc.control.settings import iarc_options
    from hydraulic_ftc.estimation.filters import butter_svf, svf_bank_step
    from hydraulic_ftc.physics import indices as ix

    b0 = hf.load_bench()
    lp = law_params(iarc_settings(), plant_params(b0))
    plant = apply_mismatch(b0, {"test_valve_flow_gain_factor": kappa})
    sc = load_scenario(scenario).model_copy(update={"seed": 11, "load_mode": "force_controller"})
    r = hf.simulate(trajectory="sine", duration=20.0, controller="iarc", scenario=sc,
                    iarc=iarc_options(), noise=True, bench=plant, controller_bench=b0)
    n = len(r["t"])
    ad, bd = butter_svf(estimator_preset("robust").cutoff_hz, r["t"][1] - r["t"][0], est.ORDER)
    z = np.zeros((est.N_CH, est.ORDER))
    raw = np.zeros(est.N_CH)
    y = np.zeros(ix.N_MEAS)
    f0 = np.zeros((n, est.N_CH))  # filtered channels
    f1 = np.zeros((n, est.N_CH))  # their filtered derivatives
    cols = {ix.Y_POS: "x_meas", ix.Y_VEL: "v_meas", ix.Y_P1: "p1_meas", ix.Y_P2: "p2_meas",
            ix.Y_PS: "ps_meas", ix.Y_PT: "pt_meas"}
    u_prev = 0.0
    for k in range(n):
        for i, c in cols.items():
            y[i] = r[c][k]
        est._signals(y, u_prev, lp, raw)
        if k == 0:
            z[:, 0] = raw
        svf_bank_step(ad, bd, z, raw)
        f0[k] = z[:, 0]
        f1[k] = z[:, 1]
        u_prev = r["u_t"][k]
    m = r["t"] > SKIP_S
    out = []
    for ch, (cy, cx, ca, cq, sgn) in enumerate(((est.C_Y2, est.C_X3, est.C_A1V1, est.C_Q1, 1.0),
                                                (est.C_Y3, est.C_X4, est.C_A2V2, est.C_Q2, -1.0))):
        x = np.column_stack([f1[:, cx], sgn * f0[:, ca], f0[:, cq]])[m]
        sd = np.std(x, 0)
        th = np.linalg.lstsq(x / sd, f0[m, cy], rcond=None)[0] / sd
        out.append({"chamber": ch + 1, "beta_bar": float(1e-5 / th[0]),
                    "leak_l_min": float(th[1] * 6e4), "kappa_hat": float(1.0 - th[2])})
    return out


def main() -> None:
    from bench_simulator import machine, merge_results

    res = {}
    for f in FACTORS:
        for s in SCENARIOS:
            rows = fit(f, s)
            res[f"{s} {f:g}"] = rows
            print(f"kappa {f:g} {s}: " + "; ".join(
                f"chamber {r['chamber']}: beta {r['beta_bar']:.0f} bar, leak "
                f"{r['leak_l_min']:.2f} L/min, kappa_hat {r['kappa_hat']:.3f}" for r in rows))
    merge_results("flow_gain_identifiability", {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(), "how": __doc__.split("\n\n    PYTHONPATH")[0], "fits": res})


if __name__ == "__main__":
    main()
