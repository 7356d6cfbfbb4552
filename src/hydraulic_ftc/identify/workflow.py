"""Recordings -> identified bench file, and recordings -> model verification report."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.identify import fit as ft
from hydraulic_ftc.identify.friction import FrictionResult, identify_friction
from hydraulic_ftc.identify.recording import REPLAY_SIGNALS, Recording
from hydraulic_ftc.identify.replay import COMPARED, check_window, mechanical_replay, replay

#: the default simulation-error fit: what valve steps and holds excite on this bench.
#: bulk_modulus_bar is in it (issue 23): dead volumes and beta enter as V/beta, and a dead
#: volume fitted with beta held absorbs beta's error (:data:`fit.HELD_BIAS` refuses it);
#: the experiments' strokes at different positions separate them
DEFAULT_FIT = ("flow_gain_test", "flow_gain_test_neg", "flow_gain_load", "dead_volume_test",
               "dead_volume_load", "leak_internal_mm2", "bulk_modulus_bar")


# --- verification (thesis 11.1) -------------------------------------------------------------

def nrmse(sim: np.ndarray, meas: np.ndarray) -> float:
    """RMS(sim - meas) / (max(meas) - min(meas)): the range-normalised RMS error."""
    rng = float(np.ptp(meas))
    return float(np.sqrt(np.mean((sim - meas) ** 2)) / rng) if rng > 0 else float("nan")


@dataclass
class Verification:
    rec: Recording
    model: dict[str, np.ndarray]
    mechanical: dict[str, np.ndarray]
    metrics: dict = field(default_factory=dict)


def verify(bench: Bench, rec: Recording, window_s: float | None = None) -> Verification:
    """Replay the recording through the model and the mechanical equation; NRMSE per signal."""
    rec.require(REPLAY_SIGNALS, "hftc verify")
    check_window(window_s)
    model = replay(bench, rec, window_s)
    mech = mechanical_replay(bench, rec, window_s)
    from hydraulic_ftc.identify.replay import resample

    r = resample(rec, 1.0 / bench.sensors.sample_rate_hz)
    if not r.has("v"):
        from hydraulic_ftc.identify.replay import _smooth

        r.signals["v"] = _smooth(r["x"], 1, r.dt)
    m = {"model": {}, "mechanical_equation": {}}
    for k in COMPARED:
        m["model"][k] = {"nrmse": nrmse(model[k], r[k]),
                         "rms_si": float(np.sqrt(np.mean((model[k] - r[k]) ** 2)))}
    for k in ("x", "v"):
        m["mechanical_equation"][k] = {"nrmse": nrmse(mech[k], r[k]),
                                       "rms_si": float(np.sqrt(np.mean((mech[k] - r[k]) ** 2)))}
    m["window_s"] = window_s
    m["duration_s"] = float(r.t[-1])
    m["source"] = rec.source
    m["bench"] = bench.name
    return Verification(r, model, mech, m)


def write_verification(v: Verification, outdir: str | Path, folder=None) -> dict[str, Path]:
    """verify.json, verify.md and the figures of thesis figs. 11.1-11.3 (reconstructed).

    Through :class:`hydraulic_ftc.outputs.OutputFolder` (command ``verify``): ``outdir``
    must be new, empty or a previous verification; only its own files are replaced.
    ``folder``: one already acquired (the CLI checks and locks it before the replay).
    """
    from hydraulic_ftc.identify import plots
    from hydraulic_ftc.outputs import OutputFolder

    own = folder is None
    fo = folder or OutputFolder(outdir, "verify", option="outdir").acquire()
    try:
        tmp = fo.staging
        _write(tmp / "verify.json", json.dumps(v.metrics, indent=2))
        _write(tmp / "verify.md", _verify_md(v.metrics))
        figs = plots.verification_figures(v, tmp)  # {"fig_11_1": path, ...}
        written = fo.commit()
        return {"verify.json": written["verify.json"], "verify.md": written["verify.md"],
                **{k: written[Path(f).name] for k, f in figs.items()}}
    finally:
        if own:
            fo.release()


def _verify_md(m: dict) -> str:
    unit = {"x": ("mm", 1e3), "v": ("mm/s", 1e3), "p1": ("bar", 1e-5), "p2": ("bar", 1e-5),
            "p3": ("bar", 1e-5), "p4": ("bar", 1e-5)}
    lines = [f"# Model verification: {m['source']}", "",
             f"Bench `{m['bench']}`, {m['duration_s']:.2f} s, replay windows: "
             f"{'whole recording' if not m['window_s'] else str(m['window_s']) + ' s'}.", "",
             "| signal | NRMSE full model [%] | RMS full model | NRMSE mech. eq. [%] | "
             "RMS mech. eq. |", "|---|---:|---:|---:|---:|"]
    for k, (u, f) in unit.items():
        a = m["model"].get(k)
        b = m["mechanical_equation"].get(k)
        mech = f"{100 * b['nrmse']:.2f} | {f * b['rms_si']:.3g} {u} |" if b else "– | – |"
        lines.append(f"| {k} | {100 * a['nrmse']:.2f} | {f * a['rms_si']:.3g} {u} | {mech}")
    lines += ["", "NRMSE = RMS(model - measured) / (max - min of measured).",
              "Mech. eq.: Newton's law (5.1)-(5.3) driven by the measured pressures (11.1)."]
    return "\n".join(lines) + "\n"


# --- identification -------------------------------------------------------------------------

@dataclass
class Identification:
    base: Bench
    bench: Bench
    friction: FrictionResult | None
    fit: ft.FitResult | None
    notes: list[str]

    def as_dict(self) -> dict:
        return {"base_bench": self.base.name, "bench": self.bench.name,
                "friction": self.friction.as_dict() if self.friction else None,
                "fit": self.fit.as_dict() if self.fit else None, "notes": self.notes,
                "written": written_values(self)}


def identify(recs: list[Recording], base: Bench | None = None,
             names: list[str] | tuple[str, ...] = DEFAULT_FIT, window_s: float = 1.0,
             decimate: int = 2, max_nfev: int = 200, name: str | None = None,
             max_misfit: float = ft.MAX_MISFIT) -> Identification:
    """Friction by regression on constant-velocity runs (C.1), then the simulation-error
    fit of ``names`` on the recordings that can be replayed, friction held at its
    regressed values. Returns the identified bench (base + determined values)."""
    base = base or load_bench()
    if not recs:
        raise ConfigError("identify: give at least one recording")
    ft.check_options(window_s, max_nfev, max_misfit, decimate)
    notes = []
    fr = identify_friction([r for r in recs if r.has("x", "p1", "p2", "p3", "p4")], base)
    work = base
    if fr.determined:
        work = ft.bench_for(base, fr.combined())
        notes.append("friction from constant-velocity runs (C.1): direction means written")
    else:
        why = "; ".join(f"{d.direction}: {d.note}" for d in (fr.positive, fr.negative)
                        if not d.determined)
        notes.append(f"friction not determined ({why}); bench values kept")
    names = [n for n in names if not (fr.determined and n in ("viscous_friction_ns_m",
                                                                "coulomb_friction_n"))]
    replayable = [r for r in recs if r.has(*REPLAY_SIGNALS)]
    result = None
    if names and replayable:
        result = ft.fit(work, replayable, list(names), window_s=window_s, decimate=decimate,
                        max_nfev=max_nfev, max_misfit=max_misfit)
        if result.misfit:
            notes.append(result.message)
        for n, ok, why in zip(result.names, result.determined, result.reasons,
                              strict=True):
            if not ok and not result.misfit:
                notes.append(f"{n}: not determined ({why}); bench value kept")
        held = [n for n in result.names if n in ft.HELD_BIAS
                and not any(h in result.names for h in ft.HELD_BIAS[n])]
        if held and not result.misfit:
            notes.append("bulk_modulus_bar held: the other estimates are conditional on it "
                         "(a beta error also moves them, e.g. the internal leak by about 1 "
                         "sigma, bench/identify_coverage.py)")
        for c in result.capacitance:
            if not c["determined"] and not result.misfit:
                notes.append(f"capacitance V0/beta of chamber {c['chamber']}: "
                             f"{c['estimate']:.4g} {c['unit']}, not determined ({c['reason']})")
        for a, b, r in result.correlated_pairs():
            notes.append(f"{a} and {b} are correlated (rho = {r:+.2f}): the data determine "
                         "mainly their combination")
    elif names:
        notes.append("no recording has all replay signals "
                     f"({', '.join(REPLAY_SIGNALS)}); simulation-error fit skipped")
    vals = result.values() if result else {}
    neg = vals.pop("flow_gain_test_neg", None)
    if neg is not None:  # the bench holds one k_q: the mean of both directions
        pos = vals.get("flow_gain_test", 1.0)
        vals["flow_gain_test"] = pos * 0.5 * (1.0 + neg)
        notes.append(f"test valve flow gain: positive {pos:.4f}, negative {pos * neg:.4f} "
                     "x rated; the bench file holds their mean")
    bench = ft.bench_for(work, vals)
    d = bench.model_dump()
    d["name"] = name or f"{base.name} (identified)"
    bench = Bench.model_validate(d)
    return Identification(base, bench, fr, result, notes)


def written_values(idn: Identification) -> dict:
    """Fields that differ between the base and the identified bench (engineering units)."""
    a, b = idn.base.model_dump(), idn.bench.model_dump()
    out = {}
    for sec, vals in b.items():
        if isinstance(vals, dict):
            for k, v in vals.items():
                if a[sec].get(k) != v:
                    out[f"{sec}.{k}"] = {"base": a[sec].get(k), "identified": v}
    return out


#: the reports written beside the identified bench file (suffixes of its stem)
IDENTIFY_COMPANIONS = (".identification.json", ".identification.md")


def identify_output(out: str | Path, inputs=()):
    """The :class:`~hydraulic_ftc.outputs.OutputFile` of ``hftc identify --out``: a bench
    TOML and its two reports; none of them may replace a file the command did not write
    or one of ``inputs`` (the recordings, the base bench, the channel map)."""
    from hydraulic_ftc.outputs import OutputFile

    return OutputFile(out, "identify", companions=IDENTIFY_COMPANIONS, inputs=inputs,
                      suffix=".toml")


def write_identification(idn: Identification, out: str | Path, sources: list[str],
                         folder=None) -> dict:
    """Write the bench TOML (validated by loading it back) and its report next to it.

    Through :func:`identify_output` (``folder``: one already acquired, as the CLI does
    before the fit): written into a temporary folder beside the file, then moved in.
    """
    import tomli_w

    own = folder is None
    fo = folder or identify_output(out).acquire()
    try:
        stem = fo.real.stem
        header = ("# Bench identified by `hftc identify` from:\n"
                  + "".join(f"#   {s}\n" for s in sources)
                  + f"# base bench: {idn.base.name}; report: {stem}.identification.md\n")
        data = _drop_none(idn.bench.model_dump(mode="json"))  # TOML has no null
        text = header + tomli_w.dumps(data)
        tmpd = fo.staging
        tb = _write(tmpd / fo.real.name, text)
        load_bench(tb)  # must load as any bench file
        doc = idn.as_dict()
        doc["sources"] = sources
        _write(tmpd / f"{stem}.identification.json", json.dumps(doc, indent=2))
        _write(tmpd / f"{stem}.identification.md", identification_md(idn, sources))
        return fo.commit()
    finally:
        if own:
            fo.release()


def identification_md(idn: Identification, sources: list[str]) -> str:
    L = ["# Identified bench", "", "Recordings: " + ", ".join(f"`{s}`" for s in sources), ""]
    fr = idn.friction
    if fr is not None:
        L += ["## Friction from constant-velocity runs (app. C.1.1)", "",
              f"{len(fr.segments)} runs. Calibration sensitivity: +-0.75 bar on the pressures "
              f"moves F_c by +-{fr.calibration_sensitivity_n:.0f} N (table C.1.1 layout).", "",
              "| | positive | negative |", "|---|---:|---:|"]

        def cell(d, a, ci):
            v = getattr(d, a)
            c = getattr(d, ci)
            if v is None:
                return "not determined"
            return f"{v:.0f}" + (f" +- {c:.2g}" if c is not None else
                                 " (no interval: not determined)")

        p, n = fr.positive, fr.negative
        L.append(f"| runs | {p.n_runs} | {n.n_runs} |")
        L.append(f"| F_c,min [N] (-0.75 bar) | "
                 f"{'' if p.coulomb_min_n is None else f'{p.coulomb_min_n:.0f}'} | "
                 f"{'' if n.coulomb_min_n is None else f'{n.coulomb_min_n:.0f}'} |")
        L.append(f"| F_c [N] (95 % CI) | {cell(p, 'coulomb_n', 'coulomb_ci95_n')} | "
                 f"{cell(n, 'coulomb_n', 'coulomb_ci95_n')} |")
        L.append(f"| F_c,max [N] (+0.75 bar) | "
                 f"{'' if p.coulomb_max_n is None else f'{p.coulomb_max_n:.0f}'} | "
                 f"{'' if n.coulomb_max_n is None else f'{n.coulomb_max_n:.0f}'} |")
        L.append(f"| B [Ns/m] (95 % CI) | {cell(p, 'viscous_ns_m', 'viscous_ci95_ns_m')} | "
                 f"{cell(n, 'viscous_ns_m', 'viscous_ci95_ns_m')} |")
        for d in (p, n):
            s = d.stribeck
            if s:
                L.append(f"| Stribeck ({d.direction}) | "
                         + ("determined: F_s = {:.0f} N, v_s = {:.1f} mm/s".format(
                             s["stribeck_force_n"], s["stribeck_velocity_mm_s"])
                            if s.get("determined") else s.get("reason", "not determined"))
                         + " | |")
        L.append("")
    f = idn.fit
    if f is not None:
        L += ["## Simulation-error fit (scipy least_squares)", "",
              f"{f.n_residuals} residuals ({', '.join(f.signals)}, each / its sensor sigma), "
              f"{f.nfev} evaluations, RMS scaled residual {f.rms_scaled_residual:.3f} "
              f"(1 = sensor noise only), cost {f.cost_start:.4g} -> {f.cost:.4g}.", "",
              f"Intervals: {f.covariance_method}; {f.n_windows} windows. \"if independent\": "
              "the interval if the residuals were independent (for comparison).", "",
              "| parameter | unit | start | estimate | 95 % CI | if independent | determined |",
              "|---|---|---:|---:|---:|---:|---|"]
        for r in f.table():
            L.append(f"| {r['name']} | {r['unit']} | {r['start']:.4g} | {r['estimate']:.4g} | "
                     f"{_ci(r['ci95'])} | {_ci(r['ci95_if_independent'])} | "
                     f"{'yes' if r['determined'] else 'NO: ' + str(r['reason'])} |")
        if f.capacitance:
            L += ["", "Chamber hydraulic capacitance V0/beta_F at mid-stroke (dead volume and "
                  "beta enter the pressure dynamics only as V/beta; this is what the data "
                  "determine):", "",
                  "| chamber | volume V0 [L] | V0/beta_F [cm3/bar] | 95 % CI | beta_F | "
                  "determined |", "|---|---:|---:|---:|---|---|"]
            for c in f.capacitance:
                L.append(f"| {c['chamber']} | {c['volume_l']:.4g} | {c['estimate']:.4g} | "
                         f"{_ci(c['ci95'])} | {c['beta']} | "
                         f"{'yes' if c['determined'] else 'NO: ' + str(c['reason'])} |")
        L += ["", "Correlation of the estimates:", "",
              "| | " + " | ".join(f.names) + " |", "|---|" + "---:|" * len(f.names)]
        for i, n in enumerate(f.names):
            L.append(f"| {n} | " + " | ".join(
                "–" if not np.isfinite(c) else f"{c:+.2f}" for c in f.correlation[i]) + " |")
        L.append("")
    L += ["## Written to the bench file", ""]
    w = written_values(idn)
    L += [f"- `{k}`: {v['base']} -> {v['identified']}" for k, v in w.items()] or ["- nothing"]
    L += ["", "## Notes", ""] + [f"- {n}" for n in idn.notes]
    return "\n".join(L) + "\n"


# --- small file helpers ---------------------------------------------------------------------

def _ci(c) -> str:
    """A 95 % half-width for a table: never "+-0" (2 significant digits), "none" if absent."""
    return "none" if c is None or not np.isfinite(c) else f"+-{c:.2g}"


def _drop_none(d):
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path

