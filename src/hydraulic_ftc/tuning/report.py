"""Outputs of a tuning run: preset TOML, convergence plot, summary (Markdown + JSON).

:func:`tune` is what ``hftc tune gains|estimator`` calls: run the GA (checkpointing into
``out/checkpoint.pkl``), evaluate the thesis's and the shipped presets with the same cost,
and write every result file into a temporary folder first, then move the files into
``out`` so that no output is ever half-written.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

# thesis's cost values f_min(acc) of table 8.2 (unit not printed; by analogy with table D.2,
# whose 13.32 is "13.9 mm/s", presumably mm/s^2)
THESIS_TABLE_8_2_COST = {"table_8_1_range1": 39.27, "table_8_1_range2": 40.01,
                         "table_9_1": 40.16}
CHECKPOINT_NAME = "checkpoint.pkl"


# ------------------------------------------------------------------------------------------
# preset writers
# ------------------------------------------------------------------------------------------


def gains_toml(gains, header: str = "") -> str:
    """TOML text of a Gains preset (loadable by ``config.iarc.load_gains``)."""
    import tomli_w

    d = {k: v for k, v in gains.model_dump().items() if v is not None}
    return _comment(header) + tomli_w.dumps(d)


def estimator_toml(settings, header: str = "") -> str:
    """TOML text of an estimator preset (loadable by ``config.estimator.load_estimator``)."""
    import tomli_w

    # None (flow_velocity_gate_mm_s: "as estimator 1") has no TOML form: left out = default
    return _comment(header) + tomli_w.dumps(settings.model_dump(exclude_none=True))


def _comment(text: str) -> str:
    return "".join(f"# {line}\n".replace("#  \n", "#\n") for line in text.splitlines())


def write_atomically(out: str | Path, files: dict[str, Any], command: str = "tune",
                     keep: tuple[str, ...] = (), folder=None) -> dict[str, Path]:
    """Write ``files`` (name -> str | bytes | callable(path)) into ``out`` atomically.

    Through :class:`hydraulic_ftc.outputs.OutputFolder`: ``out`` must be new, empty or a
    previous result of ``command``; everything is written into a temporary folder next to
    ``out`` first and moved in when complete; the command's own earlier files are replaced,
    ``keep`` (a checkpoint written during the run) stays, nothing else is touched.
    """
    from hydraulic_ftc.outputs import write_files

    return write_files(out, command, files, keep=keep, folder=folder)


# ------------------------------------------------------------------------------------------


def plot_convergence(history: list[dict], path: Path, title: str, cost_label: str) -> Path:
    """Best and mean population cost per generation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [h["generation"] for h in history]
    best = [h["best_cost"] for h in history]
    mean = [h["mean_cost"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(g, best, "o-", label="best of population")
    ax.plot(g, mean, "s--", label="mean of population", alpha=0.7)
    if all(v > 0 for v in best + mean):
        ax.set_yscale("log")
    ax.set_xlabel("generation")
    ax.set_ylabel(cost_label)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------
# summaries
# ------------------------------------------------------------------------------------------


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (str, int, bool)) or v is None:
        return v
    return str(v)


def _g(v, nd=4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{nd}g}"


def summary_doc(result, comparisons: dict[str, dict], reference_x: dict[str, Any]) -> dict:
    """The JSON summary: problem, GA settings, history, best, comparisons."""
    problem = result.problem
    vs = problem.variables()
    rows = []
    for i, v in enumerate(vs):
        row = {"name": v.name, "low": v.low, "high": v.high, "scale": v.scale,
               "unit": v.unit, "bounds_source": v.source,
               "best_normalised": float(result.best_x[i]),
               "best_si": v.si(result.best_x[i])}
        for key, x in reference_x.items():
            row[f"{key}_normalised"] = None if x is None else float(x[i])
            row[f"{key}_si"] = None if x is None else v.si(x[i])
        rows.append(row)
    last = result.history[-1] if result.history else {}
    return _jsonable({
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "problem": problem.describe(),
        "cost": {"name": problem.cost_name, "unit": problem.cost_unit},
        "ga": {**result.options.__dict__, "population_used": len(result.population_x),
               "library": "pymoo GA (SBX, PM, tournament, (mu+lambda) survival)"},
        "evaluator": result.evaluator,
        "workers": result.n_workers,
        "evaluations": result.evaluations,
        "wall_s": result.wall_s,
        "evaluations_per_s_last_generation": last.get("evaluations_per_s"),
        "best": {"cost": result.best_cost, "x_normalised": result.best_x,
                 "metrics": result.best_metrics},
        "variables": rows,
        "comparisons": comparisons,
        "history": result.history,
    })


def _cut(duration) -> str:
    return "" if duration is None else f" cut to {duration} s"


def summary_markdown(doc: dict) -> str:
    p = doc["problem"]
    kind = p["kind"]
    L = [f"# GA tuning: {kind}", ""]
    L.append(f"{doc['date']}. Cost: {doc['cost']['name']} [{doc['cost']['unit']}]; "
             f"{doc['evaluations']} evaluations in {doc['wall_s']:.1f} s "
             f"({doc['evaluator']}, {doc['workers']} worker(s)); pymoo GA, population "
             f"{doc['ga']['population_used']}, {len(doc['history'])} generations, seed "
             f"{doc['ga']['seed']}.")
    L.append("")
    if kind == "gains":
        eps = ("**eps2 and eps3 were decision variables** (beyond the thesis, which fixes "
               "them per range, table 8.1: on this model the thesis's 200 / 8 make the loop "
               "oscillate, docs/iarc.md)" if p.get("free_eps") else
               "eps2 and eps3 were fixed (table 8.1 row of the ranges, or as given)")
        L.append(f"- cost `{p['cost']}`; ranges `{p['ranges']}`, decision bounds "
                 f"`{p['bounds']}`; {eps}")
        L.append(f"- loop: nominal plant with the initial estimation error of table 8.1, "
                 f"trajectory `{p['trajectory']}`"
                 f"{_cut(p['duration'])}, load force "
                 f"controller, estimator `{p['estimator']}`, sensor noise "
                 f"{'on' if p['noise'] else 'off (as ch. 8)'}; runs with |u| > "
                 f"{p['u_abort']} are stopped and penalised (D.2)")
        L.append("- acceleration = np.gradient of the recorded true rod velocity (1 kHz)")
    elif kind == "estimator":
        L.append(f"- scenario `{p['scenario']}` (ch. 8.3 all-parameter run), gains "
                 f"`{p['gains']}`, ranges `{p['ranges']}`, fixed settings from "
                 f"`{p['base_estimator']}`, sensor noise {'on' if p['noise'] else 'off'}; "
                 "weights (8.8); theta5-7 truths as 1 s means")
    L.append("")
    L.append("## Costs on this model")
    L.append("")
    b = doc["best"]
    rows = [("GA best", b["metrics"])] + [(n, c) for n, c in doc["comparisons"].items()
                                          if not n.startswith("_")]
    if kind == "estimator":
        from hydraulic_ftc.config.iarc import THETA_NAMES

        L.append("| settings | cost | status | RMS position error [mm] | " + " | ".join(
            f"{n} term" for n in THETA_NAMES) + " |")
        L.append("|---" * 11 + "|")
        for name, c in rows:
            terms = c.get("weighted_rms_terms") or [None] * 7
            L.append(f"| {name} | {_g(c.get('cost'))} | {c.get('status', '')} | "
                     f"{_g(c.get('rms_position_error_mm'))} | "
                     + " | ".join(_g(t, 3) for t in terms) + " |")
    else:
        L.append("| settings | cost | status | RMS position error [mm] | RMS velocity error "
                 "[mm/s] | RMS acceleration error [m/s^2] |")
        L.append("|---|---|---|---|---|---|")
        for name, c in rows:
            L.append(f"| {name} | {_g(c.get('cost'))} | {c.get('status', '')} | "
                     f"{_g(c.get('rms_position_error_mm'))} | "
                     f"{_g(c.get('rms_velocity_error_mm_s'))} | "
                     f"{_g(c.get('rms_acceleration_error_m_s2'))} |")
    note = doc["comparisons"].get("_note")
    if note:
        L.append("")
        L.append(note)
    L.append("")
    L.append("## Best solution against the thesis")
    L.append("")
    keys = [k[:-len("_normalised")] for k in doc["variables"][0] if k.endswith("_normalised")
            and k != "best_normalised"] if doc["variables"] else []
    head = "| variable | bounds (normalised) | scale | GA best (norm.) | GA best (SI) | " + \
        " | ".join(f"{k} (norm.) | {k} (SI)" for k in keys) + " |"
    L.append(head)
    L.append("|---" * (5 + 2 * len(keys)) + "|")
    for r in doc["variables"]:
        cells = [r["name"], f"[{_g(r['low'])}, {_g(r['high'])}]", _g(r["scale"]),
                 _g(r["best_normalised"]), _g(r["best_si"])]
        for k in keys:
            cells += [_g(r.get(f"{k}_normalised")), _g(r.get(f"{k}_si"))]
        L.append("| " + " | ".join(cells) + " |")
    L.append("")
    L.append("## Convergence")
    L.append("")
    L.append("![convergence](convergence.png)")
    L.append("")
    L.append("| generation | evaluations | best | mean | evaluations/s |")
    L.append("|---|---|---|---|---|")
    for h in doc["history"]:
        L.append(f"| {h['generation']} | {h['evaluations']} | {_g(h['best_cost'])} | "
                 f"{_g(h['mean_cost'])} | {_g(h['evaluations_per_s'], 3)} |")
    return "\n".join(L) + "\n"


# ------------------------------------------------------------------------------------------
# the whole run
# ------------------------------------------------------------------------------------------


def comparisons_for(problem) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reference settings to evaluate with the same cost, and their decision vectors."""
    from hydraulic_ftc.config.iarc import load_gains

    refs: dict[str, Any] = {}
    if problem.kind == "gains":
        thesis = problem.thesis_gains()
        if thesis is not None:
            refs[f"thesis {thesis.name}"] = thesis
        refs["preset tuned"] = load_gains("tuned")
    elif problem.kind == "estimator":
        from hydraulic_ftc.config.estimator import load_estimator

        b = problem.base()
        refs[f"thesis table 8.3 (cut-off {b.cutoff_hz:g} Hz as {problem.base_estimator})"] = \
            problem.thesis_settings()
        t83 = load_estimator()
        if t83 != problem.thesis_settings():
            refs["preset table_8_3 (as tabled)"] = t83
        if b not in refs.values():
            refs[f"preset {problem.base_estimator}"] = b
    xs = {k: problem.x_from(s) for k, s in refs.items()}
    return refs, xs


def tune(problem, options, evaluator, out: str | Path, resume: str | Path | None = None,
         progress=None, compare: bool = True, folder=None) -> tuple[Any, dict[str, Path]]:
    """Run the GA and write preset, convergence plot and summary into ``out``.

    ``out`` goes through :class:`hydraulic_ftc.outputs.OutputFolder` (command ``tune``):
    checked and locked before the first generation (``folder``: one already acquired).
    """
    from hydraulic_ftc.outputs import OutputFolder

    own = folder is None
    folder = folder or OutputFolder(out, "tune", option="out").acquire()
    try:
        return _tune(problem, options, evaluator, folder, resume, progress, compare)
    finally:
        if own:
            folder.release()


def _tune(problem, options, evaluator, folder, resume, progress, compare):
    from hydraulic_ftc.tuning.ga import run_ga

    out = folder.path
    # a new run starts: the previous result's files go now (they would not match the new
    # checkpoint), the manifest says "incomplete" until the results are committed
    folder.register([CHECKPOINT_NAME], fresh=True)
    result = run_ga(problem, options, evaluator, checkpoint=out / CHECKPOINT_NAME,
                    resume=resume, progress=progress)
    problem = result.problem
    comps: dict[str, dict] = {}
    xs: dict[str, Any] = {}
    if compare and problem.kind in ("gains", "estimator"):
        refs, xs = comparisons_for(problem)
        names = list(refs)
        res = evaluator.map([(problem, refs[n]) for n in names])
        comps = dict(zip(names, res, strict=True))
        if problem.kind == "gains" and problem.cost == "acceleration":
            th = THESIS_TABLE_8_2_COST.get(problem.ranges_name())
            if th is not None:
                comps["_note"] = (f"The thesis's own cost for these ranges (table 8.2) is "
                                  f"{th} (presumably mm/s^2, i.e. {th / 1000:.4f} m/s^2), "
                                  "on its Simulink model.")
    doc = summary_doc(result, comps, xs)
    kind = problem.kind
    title = f"GA tuning of the {kind} ({len(result.history)} generations)"
    files: dict[str, Any] = {
        "summary.json": json.dumps(doc, indent=2),
        "summary.md": summary_markdown(doc),
        "convergence.png": lambda p: plot_convergence(
            result.history, p, title, f"{problem.cost_name} [{problem.cost_unit}]"),
    }
    header = (f"{kind} preset tuned by hydraulic_ftc.tuning (pymoo GA, seed "
              f"{result.options.seed}, population {len(result.population_x)}, "
              f"{len(result.history)} generations)\ncost {problem.cost_name} = "
              f"{result.best_cost:.6g} {problem.cost_unit}; see summary.md")
    if kind == "gains":
        g = result.best_settings().model_copy(update={"name": "ga_tuned"})
        files["gains.toml"] = gains_toml(g, header)
    elif kind == "estimator":
        files["estimator.toml"] = estimator_toml(result.best_settings(), header)
    written = write_atomically(out, files, keep=(CHECKPOINT_NAME,), folder=folder)
    written["checkpoint"] = out / CHECKPOINT_NAME
    return result, written
