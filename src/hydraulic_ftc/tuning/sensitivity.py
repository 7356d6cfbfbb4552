"""Sensitivity of the gain cost to the parameter ranges and eps2/eps3 (thesis D.2.1).

App. D.2.1 changes "the magnitude of each uncertain parameter range by +-5 %" (fig. D.4)
and eps2, eps3 by +-5 % (fig. D.5) and compares the cost f_min. Here both ends of a range
are multiplied by 1 +- 5 % (the range's width, and so its share of h2 (7.24) / h3 (7.55),
changes by +-5 %; bounds at 0 stay there). The bulk-modulus range is given as beta in bar
but the uncertain parameter is theta5 = 1/beta, so its ends are divided by 1 +- 5 %. The
cost is the gain problem's (RMS acceleration error (8.2)), evaluated with the same
function and evaluator backends as the GA.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

RANGE_FIELDS = ("mass_kg", "viscous_ns_m", "coulomb_n", "d1n_n", "bulk_modulus_bar",
                "d21n_l_min", "d22n_l_min")
RANGE_LABELS = ("M_eq", "B", "F_c", "D_1n", "beta^-1", "D_21n", "D_22n")


def scaled_bounds(bounds, field: str, factor: float):
    """``bounds`` with the range of ``field`` scaled by ``factor`` (theta's range)."""
    lo, hi = getattr(bounds, field)
    f = 1.0 / factor if field == "bulk_modulus_bar" else factor
    return bounds.model_copy(update={"name": f"{bounds.name}[{field} x{factor:g}]",
                                     field: (lo * f, hi * f)})


def sensitivity(problem, gains, delta: float = 0.05, evaluator=None) -> dict:
    """Cost change when each range and eps2, eps3 is varied by +-``delta`` (fig. D.4, D.5).

    Parameters
    ----------
    problem : GainProblem
        Its ``ranges`` is the base range set; its other settings (trajectory, estimator,
        noise, duration) define the cost.
    gains : Gains
        The controller whose sensitivity is measured (eps2, eps3 taken from it).
    """
    from hydraulic_ftc.config.iarc import Bounds, load_bounds
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.tuning.ga import SerialEvaluator

    if not 0 < delta < 1:
        raise ConfigError(f"delta must be in (0, 1), got {delta}")
    base_b = problem.ranges if isinstance(problem.ranges, Bounds) else load_bounds(
        problem.ranges)
    base_p = dataclasses.replace(problem, ranges=base_b)
    base_p.validate()
    tasks = [("base", None, 0, base_p, gains)]
    for f in RANGE_FIELDS:
        for sign in (+1, -1):
            p = dataclasses.replace(base_p, ranges=scaled_bounds(base_b, f, 1 + sign * delta))
            tasks.append(("ranges", f, sign, p, gains))
    for e in ("eps2", "eps3"):
        for sign in (+1, -1):
            g = gains.model_copy(update={e: getattr(gains, e) * (1 + sign * delta)})
            tasks.append(("eps", e, sign, base_p, g))
    ev = evaluator or SerialEvaluator()
    res = ev.map([(p, g) for _, _, _, p, g in tasks])
    base = res[0]
    c0 = base["cost"]
    rows: dict[tuple[str, str], dict] = {}
    for (group, name, sign, _, _), r in zip(tasks[1:], res[1:], strict=True):
        row = rows.setdefault((group, name), {"group": group, "parameter": name})
        key = "plus" if sign > 0 else "minus"
        row[f"{key}_cost"] = r["cost"]
        row[f"{key}_status"] = r["status"]
        row[f"{key}_change_pct"] = 100.0 * (r["cost"] - c0) / c0 if c0 else float("nan")
    labels = dict(zip(RANGE_FIELDS, RANGE_LABELS, strict=True))
    for (_group, name), row in rows.items():
        row["label"] = labels.get(name, name)
    return {
        "delta": delta,
        "problem": base_p.describe(),
        "gains": json.loads(gains.model_dump_json()),
        "cost": {"name": problem.cost_name, "unit": problem.cost_unit},
        "base": base,
        "ranges": [r for (g, _), r in rows.items() if g == "ranges"],
        "eps": [r for (g, _), r in rows.items() if g == "eps"],
    }


def plot_sensitivity(doc: dict, path: Path) -> Path:
    """Bar chart of the relative cost change [%] (left: ranges, fig. D.4; right: eps, D.5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [7, 2]})
    d = 100 * doc["delta"]
    for ax, rows, title in ((axes[0], doc["ranges"], "parameter ranges (fig. D.4)"),
                            (axes[1], doc["eps"], "eps2, eps3 (fig. D.5)")):
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["plus_change_pct"] for r in rows], 0.4, label=f"+{d:g} %")
        ax.bar(x + 0.2, [r["minus_change_pct"] for r in rows], 0.4, label=f"-{d:g} %")
        ax.set_xticks(x, [r["label"] for r in rows])
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(title)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel(f"change of {doc['cost']['name']} [%]")
    axes[0].legend()
    base = doc["base"]["cost"]
    fig.suptitle(f"Sensitivity of the cost (base {base:.4g} {doc['cost']['unit']}, "
                 f"gains {doc['gains'].get('name')}, ranges {doc['problem']['ranges']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def sensitivity_markdown(doc: dict) -> str:
    L = ["# Sensitivity of the gain cost (thesis app. D.2.1, figs. D.4-D.5)", ""]
    L.append(f"Base cost {doc['base']['cost']:.5g} {doc['cost']['unit']} "
             f"({doc['cost']['name']}), gains `{doc['gains'].get('name')}`, ranges "
             f"`{doc['problem']['ranges']}`; each range (both ends) and eps2, eps3 varied by "
             f"+-{100 * doc['delta']:g} %.")
    L.append("")
    L.append("| parameter | +δ cost | +δ change [%] | -δ cost | -δ change [%] |")
    L.append("|---|---|---|---|---|")
    for r in doc["ranges"] + doc["eps"]:
        L.append(f"| {r['label']} | {r['plus_cost']:.5g} | {r['plus_change_pct']:+.2f} | "
                 f"{r['minus_cost']:.5g} | {r['minus_change_pct']:+.2f} |")
    L.append("")
    L.append("![sensitivity](sensitivity.png)")
    return "\n".join(L) + "\n"


def write_sensitivity(doc: dict, out: str | Path, folder=None) -> dict[str, Path]:
    """sensitivity.json/.md/.png into ``out`` (an OutputFolder of command
    ``tune sensitivity``: new, empty or a previous sensitivity result)."""
    from hydraulic_ftc.tuning.report import _jsonable, write_atomically

    return write_atomically(out, command="tune sensitivity", folder=folder, files={
        "sensitivity.json": json.dumps(_jsonable(doc), indent=2),
        "sensitivity.md": sensitivity_markdown(doc),
        "sensitivity.png": lambda p: plot_sensitivity(doc, p),
    })
