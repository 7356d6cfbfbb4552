"""Verify -> identify -> retune on a perturbed bench, end to end; prints the recovered-versus-
true table (docs/identify.md) and the tracking of controllers built from each bench.

    PYTHONPATH=src python examples/identify_demo.py [OUTDIR]

Uses only the public commands' library calls: the recordings are made by the simulator
from a bench whose parameters differ from the default (flow gain -12 %, hose/dead volumes
+40 %, Coulomb friction +30 %, internal leakage needle opened to 0.3 mm2), sensor noise on.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import hydraulic_ftc as hf
from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.identify import experiment as ex
from hydraulic_ftc.identify.fit import bench_for
from hydraulic_ftc.identify.recording import read_recording
from hydraulic_ftc.identify.workflow import identify, verify, write_identification

TRUTH = {"flow_gain_test": 0.88, "flow_gain_load": 0.88, "dead_volume_test": 1.4,
         "dead_volume_load": 1.4, "coulomb_friction_n": 260.0, "leak_internal_mm2": 0.3}
TOL = {"test valve rated flow [L/min]": 0.02, "load valve rated flow [L/min]": 0.02,
       "test dead volume, piston side [L]": 0.05, "load dead volume, rod side [L]": 0.05,
       "Coulomb friction F_c [N]": 0.15, "viscous friction B [Ns/m]": 0.03,
       "internal leak area [mm2]": 0.10}


def values(b):
    return {"test valve rated flow [L/min]": b.test_valve.rated_flow_l_min,
            "load valve rated flow [L/min]": b.load_valve.rated_flow_l_min,
            "test dead volume, piston side [L]": b.test_cylinder.dead_volume_piston_l,
            "load dead volume, rod side [L]": b.load_cylinder.dead_volume_rod_l,
            "Coulomb friction F_c [N]": b.mechanics.coulomb_friction_n,
            "viscous friction B [Ns/m]": b.mechanics.viscous_friction_ns_m,
            "internal leak area [mm2]": b.leakage.internal_area_mm2}


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    base = load_bench()
    truth = bench_for(base, TRUTH)
    recs = []
    fr = hf.simulate(truth, trajectory=ex.friction_experiment(base), seed=1)
    fr.save(out / "rec_friction", plot=False)
    lk = hf.simulate(truth, trajectory=ex.leakage_experiment(base), seed=2)
    lk.save(out / "rec_leakage", plot=False)
    t, u = ex.step_experiment(base)
    z = np.zeros(len(t))
    st = hf.simulate(truth, trajectory=tr.Trajectory("step", t, z, z, z, z),
                     controller="open_loop", valve_profile=u, seed=3)
    st.save(out / "rec_step", plot=False)
    paths = [out / f"rec_{k}" / "timeseries.parquet" for k in ("friction", "leakage", "step")]
    recs = [read_recording(p) for p in paths]
    v0 = verify(base, recs[2])
    idn = identify(recs, base)
    write_identification(idn, out / "identified.toml", [str(p) for p in paths])
    ident = load_bench(out / "identified.toml")
    v1 = verify(ident, recs[2])
    tv, iv, bv = values(truth), values(ident), values(base)
    print("| quantity | default | true | identified | error | tolerance |")
    print("|---|---:|---:|---:|---:|---:|")
    for k in tv:
        err = iv[k] / tv[k] - 1
        print(f"| {k} | {bv[k]:.4g} | {tv[k]:.4g} | {iv[k]:.4g} | {100 * err:+.1f} % | "
              f"+-{100 * TOL[k]:.0f} % |")
    print("\nverification of the step recording, NRMSE [%] (default bench -> identified):")
    for k in ("x", "p1", "p2", "p3", "p4"):
        print(f"  {k}: {100 * v0.metrics['model'][k]['nrmse']:.2f} -> "
              f"{100 * v1.metrics['model'][k]['nrmse']:.2f}")
    print("\nRMS position error [mm] on the perturbed bench, controller built from:")
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options

    iarc = iarc_options(CampaignOptions())
    for traj in ("sine", "pulse"):
        row = []
        for cb in (base, ident):
            r = hf.simulate(truth, trajectory=traj, duration=20, seed=7, controller_bench=cb)
            row.append(r.summary()["rms_position_error_mm"])
        for cb in (base, ident, bench_for(base, {"flow_gain_test": 0.88})):
            r = hf.simulate(truth, trajectory=traj, duration=20, seed=7, controller="iarc",
                            scenario="nominal", iarc=iarc, controller_bench=cb)
            row.append(r.summary()["rms_position_error_mm"])
        print(f"  {traj}: baseline default {row[0]:.3f} / identified {row[1]:.3f};  IARC "
              f"default {row[2]:.3f} / identified {row[3]:.3f} / identified k_q only "
              f"{row[4]:.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results/identify_demo"))
