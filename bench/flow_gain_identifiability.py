"""Is the test valve's flow gain identifiable from what the estimator sees? (docs/robustness.md)

Offline, by batch least squares on one closed-loop record per case: the plant's test-valve
flow gain kappa x the controller's (0.85 / 1.0 / 1.15), the campaign default controller built
from the nominal bench, sine, 20 s, emulated load, noise seed 11, scenarios nominal and
leakage. Per chamber, the continuity equation (7.2) / (7.3) with the plant's flow kappa Q:

    y2 = theta5 s x3f + theta6 A1/V1 + theta8 (Q1 A1/V1)      theta8 = 1 - kappa

on the measured signals through the estimator's 4 Hz 3rd-order Butterworth state-variable
filter (scipy.signal.butter; the derivative channel s H(s) by scipy.signal.bilinear), samples
after 3 s. Prints beta, the leak and kappa_hat per chamber. A prototype of the measurement,
not of the on-line estimator (which is not built).

    PYTHONPATH=src python bench/flow_gain_identifiability.py
"""
import sys, numpy as np, scipy.signal as sg, hydraulic_ftc as hf
from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
from hydraulic_ftc.config import plant_params
from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.config.scenario import load_scenario, apply_mismatch
from hydraulic_ftc.control import iarc_estimator as est
from hydraulic_ftc.control.iarc import law_params, IP_A1, IP_A2, IP_V01, IP_V02, IP_KQ, IP_DP_TR
from hydraulic_ftc.physics.rig import valve_flows
b0 = hf.load_bench()
lp = law_params(iarc_settings(), plant_params(b0))
for f in (0.85, 1.0, 1.15):
  for scen in ("nominal", "leakage"):
    plant = apply_mismatch(b0, {"test_valve_flow_gain_factor": f})
    sc = load_scenario(scen).model_copy(update={"seed": 11, "load_mode": "force_controller"})
    r = hf.simulate(trajectory="sine", duration=20, controller="iarc", scenario=sc,
                    iarc=iarc_options(CampaignOptions()), noise=True, bench=plant, controller_bench=b0)
    x, v, p1, p2, ps, pt = (r[k] for k in ("x_meas", "v_meas", "p1_meas", "p2_meas", "ps_meas", "pt_meas"))
    u = np.concatenate([[0.0], r["u_t"][:-1]])
    a1, a2 = lp[IP_A1], lp[IP_A2]
    v1 = lp[IP_V01] + a1 * x; v2 = lp[IP_V02] - a2 * x
    q1 = np.empty_like(x); q2 = np.empty_like(x)
    for k in range(len(x)):
        q1[k], q2[k] = valve_flows(u[k], p1[k], p2[k], ps[k], pt[k], lp[IP_KQ], lp[IP_DP_TR])
    b, a = sg.butter(3, 4.0, fs=1000.0)
    F = lambda s: sg.lfilter(b, a, s)
    w = 2 * np.pi * 4.0
    # derivative of the filtered signal: filter with s*H(s) discretised
    bd, ad = sg.bilinear(np.polymul([1, 0], [w ** 3]), np.poly(w * np.exp(1j * np.pi * np.array([2 / 3, 1, 4 / 3]))).real, fs=1000.0)
    D = lambda s: sg.lfilter(bd, ad, s)
    m = r["t"] > 3.0
    for ch, (A, V, q, p, sgn) in enumerate(((a1, v1, q1, p1, 1), (a2, v2, q2, p2, -1))):
        y = F(-sgn * A * A / V * v + q * A / V)
        X = np.column_stack([D(p * A), sgn * F(A / V), F(q * A / V)])
        th, *_ = np.linalg.lstsq(X[m] / np.std(X[m], 0), y[m], rcond=None)
        th = th / np.std(X[m], 0)
        print(f"kq {f} {scen} chamber {ch+1}: beta {1/th[0]/1e5:.0f} bar, leak {th[1]*6e4:.2f} L/min, kappa_hat {1-th[2]:.3f}")
