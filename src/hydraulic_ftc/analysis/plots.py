"""Figures of a single run (matplotlib, Agg backend, written to PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hydraulic_ftc.config.units import PER_BAR  # noqa: E402

PLOT_BUCKETS = 2000  # a 1100-pixel-wide figure: two points per pixel column are enough


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = PLOT_BUCKETS
             ) -> tuple[np.ndarray, np.ndarray]:
    """Min-max decimation for plotting: in each of ``buckets`` equal runs of samples, the
    smallest and the largest sample, in time order. Every extreme of the signal stays on
    the plot (a stride would drop spikes); at most ``2 * buckets`` points are drawn."""
    t, y = np.asarray(t), np.asarray(y)
    n = len(y)
    if n <= 2 * buckets:
        return t, y
    k = -(-n // buckets)
    nb = -(-n // k)
    pad = nb * k - n
    yy = np.concatenate([y, np.full(pad, y[-1])]).reshape(nb, k) if pad else y.reshape(nb, k)
    base = np.arange(nb) * k
    lo = base + np.argmin(yy, axis=1)
    hi = base + np.argmax(yy, axis=1)
    idx = np.minimum(np.sort(np.column_stack([lo, hi]), axis=1).ravel(), n - 1)
    return t[idx], y[idx]


def plot_run(data: dict, path: str | Path, title: str = "") -> Path:
    """Position and reference, error, pressures, valve commands against time (each line
    min-max decimated to at most 4000 points, :func:`envelope`)."""
    t = data["t"]

    def line(a, y, *args, **kw):
        a.plot(*envelope(t, y), *args, **kw)

    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True, constrained_layout=True)
    line(ax[0], 1e3 * data["x_ref"], "k--", lw=1, label="reference")
    line(ax[0], 1e3 * data["x"], lw=1, label="position")
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="best")
    line(ax[1], 1e3 * (data["x_ref"] - data["x"]), lw=1, label="true")
    line(ax[1], 1e3 * (data["x_ref"] - data["x_meas"]), lw=0.5, alpha=0.6, label="measured")
    ax[1].set_ylabel("position error [mm]")
    ax[1].legend(loc="best")
    labels = (("p1", "p1 test A"), ("p2", "p2 test B"), ("p3", "p3 load A"), ("p4", "p4 load B"))
    for c, lab in labels:
        line(ax[2], PER_BAR * data[c], lw=1, label=lab)
    line(ax[2], PER_BAR * data["ps"], "k:", lw=1, label="supply")
    ax[2].set_ylabel("pressure [bar]")
    ax[2].legend(loc="best", ncol=5, fontsize=8)
    line(ax[3], data["u_t"], lw=1, label="test valve")
    line(ax[3], data["u_l"], lw=1, label="load valve")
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
