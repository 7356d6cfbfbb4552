"""Figures of the model verification, reconstructed from the text of thesis 11.1.

The thesis's figures are missing; their captions and text say what they show:

* fig. 11.1 "Cylinder 1 dynamic comparison": measured and modelled pressures p1, p2 and
  flows of the test cylinder (the valve input on top, to see when the valve opens);
* fig. 11.2 "Cylinder 2 dynamic comparison": the same for the load cylinder, p3, p4; its
  flows were not measured, the simulated ones are shown "to show their dynamics";
* fig. 11.3 "Position comparison": measured position, the full model fed the measured
  valve inputs, and the mechanical equation fed the measured pressures.

Flows are plotted when the recording has them (``q1``, ``q2``); otherwise the model's only.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hydraulic_ftc.config.units import PER_L_MIN as L_MIN  # noqa: E402  (m3/s -> L/min)


def _cylinder(v, pa: str, pb: str, qa: str, qb: str, u: str, title: str, path: Path) -> Path:
    r, m = v.rec, v.model
    t = r.t
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    ax[0].plot(t, r[u], "k", lw=1)
    ax[0].set_ylabel(f"{u} [-]")
    for name, c in ((pa, "C0"), (pb, "C1")):
        ax[1].plot(t, 1e-5 * r[name], color=c, lw=0.8, alpha=0.6, label=f"{name} measured")
        ax[1].plot(t, 1e-5 * m[name], color=c, lw=1.2, ls="--", label=f"{name} model")
    ax[1].set_ylabel("pressure [bar]")
    ax[1].legend(ncol=2, fontsize=8)
    for name, c in ((qa, "C0"), (qb, "C1")):
        if r.has(name):
            ax[2].plot(t, L_MIN * r[name], color=c, lw=0.8, alpha=0.6, label=f"{name} measured")
        ax[2].plot(t, L_MIN * m[name], color=c, lw=1.2, ls="--", label=f"{name} model")
    ax[2].set_ylabel("valve flow [L/min]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(ncol=2, fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def verification_figures(v, outdir: Path) -> dict[str, Path]:
    outdir = Path(outdir)
    out = {
        "fig_11_1": _cylinder(v, "p1", "p2", "q1", "q2", "u_t",
                              "Cylinder 1 (test): measured vs model (cf. thesis fig. 11.1)",
                              outdir / "fig_11_1_cylinder1.png"),
        "fig_11_2": _cylinder(v, "p3", "p4", "q3", "q4", "u_l",
                              "Cylinder 2 (load): measured vs model (cf. thesis fig. 11.2)",
                              outdir / "fig_11_2_cylinder2.png"),
    }
    r = v.rec
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    ax[0].plot(r.t, 1e3 * r["x"], "k", lw=1, label="measured")
    ax[0].plot(r.t, 1e3 * v.model["x"], "C0--", lw=1.2, label="model, measured valve inputs")
    ax[0].plot(r.t, 1e3 * v.mechanical["x"], "C3:", lw=1.5,
               label="mechanical eq., measured pressures")
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(fontsize=8)
    ax[1].plot(r.t, 1e3 * (v.model["x"] - r["x"]), "C0", lw=1, label="model - measured")
    ax[1].plot(r.t, 1e3 * (v.mechanical["x"] - r["x"]), "C3", lw=1,
               label="mechanical eq. - measured")
    ax[1].set_ylabel("position error [mm]")
    ax[1].set_xlabel("time [s]")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle("Position: measured vs model (cf. thesis fig. 11.3)")
    p = outdir / "fig_11_3_position.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out["fig_11_3"] = p
    return out
