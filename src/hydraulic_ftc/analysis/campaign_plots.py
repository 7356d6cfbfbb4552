"""Figures of the campaign report (figs. 8.5, 8.6, 11.5-11.13 analogues)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydraulic_ftc.config.units import PER_BAR, PER_L_MIN  # noqa: E402

# display scale and unit per parameter
_DISPLAY = (
    ("theta1: M_eq", 1.0, "kg"),
    ("theta2: B", 1.0, "Ns/m"),
    ("theta3: F_c", 1.0, "N"),
    ("theta4: D1n", 1.0, "N"),
    ("theta5 -> beta", None, "bar"),
    ("theta6: D21n", PER_L_MIN, "L/min"),
    ("theta7: D22n", PER_L_MIN, "L/min"),
)


def plot_estimates(r: dict, path: Path) -> Path:
    """True and estimated value of every parameter over time."""
    s = r["series"]
    t = s["t"]
    fig, axes = plt.subplots(4, 2, figsize=(12, 11), sharex=True, constrained_layout=True)
    axes = axes.ravel()
    for i, (label, scale, unit) in enumerate(_DISPLAY):
        ax = axes[i]
        est = s[f"theta{i + 1}_hat"]
        tru = s[f"theta{i + 1}_true"]
        mean = s[f"theta{i + 1}_true_mean"]
        if scale is None:  # show the bulk modulus 1/theta5 in bar
            est, tru, mean = (PER_BAR / est, PER_BAR / np.maximum(tru, 1e-30),
                              PER_BAR / mean)
        else:
            est, tru, mean = est * scale, tru * scale, mean * scale
        if i >= 4:
            ax.plot(t, tru, color="0.75", lw=0.6, label="true (instantaneous)")
            ax.plot(t, mean, "k--", lw=1, label="true (1 s mean)")
        else:
            ax.plot(t, tru, "k--", lw=1, label="true")
        ax.plot(t, est, lw=1.2, label="estimate")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="best", fontsize=8)
        if i >= 4:
            ax.legend(loc="best", fontsize=7)
    ax = axes[7]
    ax.fill_between(t, 0, s["estimator_active"], step="mid", alpha=0.3, label="updating")
    ax.plot(t, 1e3 * s["x_ref"] / max(1e-9, np.max(np.abs(s["x_ref"]))) / 1e3, lw=0.8,
            label="reference (scaled)")
    ax.set_ylabel("estimator gate")
    ax.legend(loc="best", fontsize=8)
    kap = s.get("flow_gain_hat")
    if kap is not None and np.any(kap != 1.0):  # the flow-gain estimate (FlowGainEstimate)
        tw = ax.twinx()
        tw.plot(t, kap, color="C3", lw=1.0, label="flow-gain factor estimate")
        tw.set_ylabel("flow-gain factor [-]", color="C3")
        tw.legend(loc="lower right", fontsize=8)
    for ax in axes[6:]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{r['scenario']} / {r['trajectory']}: estimated parameters")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_error(r: dict, nominal: dict | None, path: Path) -> Path:
    """Position error of the run against the nominal run on the same trajectory."""
    s = r["series"]
    fig, ax = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, constrained_layout=True)
    ax[0].plot(s["t"], 1e3 * s["x_ref"], "k--", lw=1, label="reference")
    ax[0].plot(s["t"], 1e3 * s["x"], lw=1, label="position")
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="best", fontsize=8)
    if nominal is not None and nominal is not r:
        n = nominal["series"]
        ax[1].plot(n["t"], 1e3 * (n["x_ref"] - n["x"]), color="0.6", lw=0.8, label="nominal")
    ax[1].plot(s["t"], 1e3 * (s["x_ref"] - s["x"]), lw=0.9, label=r["scenario"])
    ax[1].set_ylabel("error, true [mm]")
    ax[1].legend(loc="best", fontsize=8)
    ax[2].plot(s["t"], s["f_ref_load"], "k--", lw=0.8, label="load force reference (B.2)")
    ax[2].plot(s["t"], s["f_load"], lw=0.8, label="load force")
    ax[2].set_ylabel("load force [N]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="best", fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"{r['scenario']} / {r['trajectory']}: position error against nominal")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_table(results: list[dict], thesis: dict, columns, path: Path) -> Path:
    """Bar chart of RMS errors, ours (true and seen) beside the thesis's table 11.2."""
    by = {(r["scenario"], r["trajectory"]): r for r in results}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True, sharey=True)
    for ax, traj in zip(axes, ("pulse", "sine"), strict=True):
        labels = [c for _, _, c in columns]
        x = np.arange(len(labels))
        ours = [by[(sc, traj)]["metrics"]["rms_position_error_mm"] if (sc, traj) in by
                else np.nan for _, sc, _ in columns]
        seen = [by[(sc, traj)]["metrics"]["rms_filtered_position_error_mm"]
                if (sc, traj) in by else np.nan for _, sc, _ in columns]
        th = [thesis["rms"][traj][k] for k, _, _ in columns]
        ax.bar(x - 0.27, ours, 0.27, label="ours, true position")
        ax.bar(x, seen, 0.27, label="ours, filtered (seen)")
        ax.bar(x + 0.27, th, 0.27, label="thesis table 11.2")
        ax.set_xticks(x, labels)
        ax.set_title(traj)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel("RMS position error [mm]")
    axes[0].legend(fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
