"""Figures of a single run (matplotlib, Agg backend, written to PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_run(data: dict, path: str | Path, title: str = "") -> Path:
    """Position and reference, error, pressures, valve commands against time."""
    t = data["t"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True, constrained_layout=True)
    ax[0].plot(t, 1e3 * data["x_ref"], "k--", lw=1, label="reference")
    ax[0].plot(t, 1e3 * data["x"], lw=1, label="position")
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="best")
    ax[1].plot(t, 1e3 * (data["x_ref"] - data["x"]), lw=1, label="true")
    ax[1].plot(t, 1e3 * (data["x_ref"] - data["x_meas"]), lw=0.5, alpha=0.6, label="measured")
    ax[1].set_ylabel("position error [mm]")
    ax[1].legend(loc="best")
    labels = (("p1", "p1 test A"), ("p2", "p2 test B"), ("p3", "p3 load A"), ("p4", "p4 load B"))
    for c, lab in labels:
        ax[2].plot(t, 1e-5 * data[c], lw=1, label=lab)
    ax[2].plot(t, 1e-5 * data["ps"], "k:", lw=1, label="supply")
    ax[2].set_ylabel("pressure [bar]")
    ax[2].legend(loc="best", ncol=5, fontsize=8)
    ax[3].plot(t, data["u_t"], lw=1, label="test valve")
    ax[3].plot(t, data["u_l"], lw=1, label="load valve")
    ax[3].set_ylabel("valve command [-]")
    ax[3].set_xlabel("time [s]")
    ax[3].legend(loc="best")
    for a in ax:
        a.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
