"""Monte Carlo robustness study: plant parameter distributions x faults x noise seeds.

A *study* (TOML, ``data/studies``) states per-parameter distributions of the plant relative
to the controller's bench (the :class:`~hydraulic_ftc.config.scenario.Mismatch` factors:
plant = factor x controller bench), the fault scenarios and the number of noise seeds.
Every run is one draw on one scenario with one seed, simulated with the IARC (the
controller always keeps the nominal bench). Runs are independent tasks, evaluated on Dask
(:func:`run_study`); each result is appended to ``results.jsonl`` as it arrives, so an
interrupted study resumes and skips the runs already done (a run's id and its parameters
are functions of the study, the draw index and the seed only, never of the order).

Failures (stated thresholds in the study's ``[failure]`` section):

* ``aborted``: the simulation stopped (supervisor latch, non-finite state);
* ``limit_cycle``: :func:`detect_limit_cycle`, a sustained oscillation of the tracking
  error *and* the test valve command in the last seconds;
* ``saturation``: the test valve command at its limit for more than a stated share.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from hydraulic_ftc.config.bench import STRICT
from hydraulic_ftc.config.loader import DATA_DIR, is_path, load_model
from hydraulic_ftc.config.presets import DEFAULT_ESTIMATOR, DEFAULT_INPUT_FILTER_HZ
from hydraulic_ftc.config.scenario import MISMATCH_FIELDS, Mismatch
from hydraulic_ftc.errors import ConfigError

STUDY_DIR = DATA_DIR / "studies"
RESULTS_NAME = "results.jsonl"
STUDY_NAME = "study.json"
PARAMETERS = tuple(f"{k}_factor" for k in MISMATCH_FIELDS) + ("extra_delay_samples",)
NOMINAL_DRAW = -1  # every study also runs the nominal plant (all factors 1) per scenario


class Distribution(BaseModel):
    """One parameter's distribution (relative factor; ``integers`` for the delay).

    ``uniform``: low..high; ``normal``: mean, std; ``lognormal``: median, sigma (of the
    natural log); ``integers``: uniform over low..high inclusive. ``normal`` and
    ``lognormal`` draws are clipped to [low, high] if given (stated in the report).
    """

    model_config = STRICT

    distribution: Literal["uniform", "normal", "lognormal", "integers"]
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = Field(default=None, ge=0)
    median: float | None = Field(default=None, gt=0)
    sigma: float | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _complete(self) -> Distribution:
        need = {"uniform": ("low", "high"), "integers": ("low", "high"),
                "normal": ("mean", "std"), "lognormal": ("median", "sigma")}[self.distribution]
        missing = [n for n in need if getattr(self, n) is None]
        if missing:
            raise ValueError(f"distribution {self.distribution!r} needs {', '.join(missing)}")
        if self.low is not None and self.high is not None and self.high < self.low:
            raise ValueError(f"high ({self.high}) must not be below low ({self.low})")
        if self.distribution == "integers" and (self.low != int(self.low)
                                                or self.high != int(self.high)):
            raise ValueError("integers: low and high must be whole numbers")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        d = self.distribution
        if d == "uniform":
            v = rng.uniform(self.low, self.high)
        elif d == "integers":
            v = float(rng.integers(int(self.low), int(self.high) + 1))
        elif d == "normal":
            v = rng.normal(self.mean, self.std)
        else:
            v = self.median * math.exp(rng.normal(0.0, self.sigma))
        if self.low is not None:
            v = max(v, self.low)
        if self.high is not None:
            v = min(v, self.high)
        return float(v)

    def describe(self) -> str:
        d = self.distribution
        clip = ""
        if d in ("normal", "lognormal") and (self.low is not None or self.high is not None):
            clip = f", clipped to [{self.low}, {self.high}]"
        if d in ("uniform", "integers"):
            return f"{d} [{self.low:g}, {self.high:g}]"
        if d == "normal":
            return f"normal(mean {self.mean:g}, std {self.std:g}){clip}"
        return f"lognormal(median {self.median:g}, sigma {self.sigma:g}){clip}"


class FailureCriteria(BaseModel):
    """Thresholds of the failure detectors (see :func:`detect_limit_cycle`)."""

    model_config = STRICT

    window_s: float = Field(default=3.0, gt=0, description="last seconds examined [s]")
    segments: int = Field(default=3, ge=1, le=20, description="sub-windows that must all "
                          "oscillate (sustained)")
    highpass_hz: float = Field(default=2.0, gt=0, description="oscillation band lower edge "
                               "(above the reference content) [Hz]")
    error_rms_mm: float = Field(default=0.1, gt=0, description="high-passed error RMS above "
                                "which a segment oscillates [mm]")
    valve_rms: float = Field(default=0.05, gt=0, description="high-passed test valve command "
                             "RMS above which a segment oscillates [-]")
    saturation_level: float = Field(default=0.99, gt=0, le=1, description="|u_t| counted as "
                                    "saturated [-]")
    saturation_share_max: float = Field(default=0.05, ge=0, le=1, description="saturated "
                                        "share of the run above which it fails [-]")


class Study(BaseModel):
    model_config = STRICT

    name: str
    description: str = ""
    sampling: Literal["random", "one_at_a_time"] = "random"
    runs: int = Field(default=60, ge=1, le=100_000,
                      description="parameter draws (random sampling)")
    delta: float = Field(default=0.05, gt=0, lt=1,
                         description="one_at_a_time: each factor at 1 +- delta")
    rng_seed: int = Field(default=0, ge=0, le=2**63 - 1)
    scenarios: list[str] = Field(min_length=1)
    seeds: int = Field(default=1, ge=1, le=1000, description="noise seeds per draw")
    trajectory: str | None = None  # None: each scenario's own
    duration_s: float | None = Field(default=None, gt=0)  # None: each scenario's own
    load_mode: Literal["force_controller", "ideal"] | None = None
    gains: str = "robust"  # the campaign default (issue 10 item 2)
    estimator: str = DEFAULT_ESTIMATOR
    ranges: str = "table_9_1"
    input_filter_hz: float = Field(default=DEFAULT_INPUT_FILTER_HZ, gt=0, le=500,
                                   description="the IARC's x / v input low-pass [Hz]")
    parameters: dict[str, Distribution] = Field(default_factory=dict)
    failure: FailureCriteria = FailureCriteria()

    @model_validator(mode="after")
    def _known(self) -> Study:
        bad = [p for p in self.parameters if p not in PARAMETERS]
        if bad:
            raise ValueError(f"parameters: unknown {bad}; valid: {', '.join(PARAMETERS)}")
        d = self.parameters.get("extra_delay_samples")
        if d is not None and d.distribution != "integers":
            raise ValueError("parameters.extra_delay_samples: use distribution = 'integers'")
        if self.sampling == "one_at_a_time" and "extra_delay_samples" in self.parameters:
            raise ValueError("one_at_a_time varies factors by 1 +- delta; "
                             "extra_delay_samples cannot be varied that way")
        from hydraulic_ftc.config.scenario import list_scenarios
        from hydraulic_ftc.trajectories import TRAJECTORY_NAMES

        unknown = [s for s in self.scenarios if not is_path(s) and s not in list_scenarios()]
        if unknown:
            raise ValueError(f"scenarios: unknown {unknown}; shipped: {list_scenarios()}")
        if self.trajectory is not None and self.trajectory not in TRAJECTORY_NAMES:
            raise ValueError(f"trajectory: {self.trajectory!r} not in {TRAJECTORY_NAMES}")
        return self

    def key(self) -> str:
        """Hash of everything that defines a run's result (``runs`` excluded: a study can
        be extended with more draws and keeps the runs done)."""
        doc = self.model_dump(exclude={"runs", "description"})
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def check_faults_within(study: Study) -> None:
    """Refuse a study whose common duration ends before a scenario's faults start
    (``robustness --duration 3`` on the leakage scenario would run its nominal plant only).
    """
    if study.duration_s is None:
        return
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.sim.simulate import events_after_end

    late = [w for name in study.scenarios
            for w in events_after_end(load_scenario(name), float(study.duration_s))]
    if late:
        more = f" (and {len(late) - 1} more)" if len(late) > 1 else ""
        raise ConfigError(f"--duration {study.duration_s:g}: {late[0]}{more}; lengthen "
                          "--duration or leave it out (each scenario's own length)")


def study_path(name_or_path: str | Path) -> Path:
    if is_path(name_or_path):
        return Path(name_or_path)
    return STUDY_DIR / f"{name_or_path}.toml"


def list_studies() -> list[str]:
    return sorted(f.stem for f in STUDY_DIR.glob("*.toml"))


def load_study(name_or_path: str | Path) -> Study:
    path = study_path(name_or_path)
    if not path.is_file():
        raise ConfigError(f"study {str(name_or_path)!r} not found; shipped studies: "
                          f"{', '.join(list_studies())}")
    return load_model(Study, path)


# ------------------------------------------------------------------------------------------
# the runs
# ------------------------------------------------------------------------------------------


def draws(study: Study) -> list[tuple[int, dict[str, float]]]:
    """(draw index, parameter values) of every draw; the nominal plant first (index -1).

    Random: draw i uses its own generator seeded with (rng_seed, i), so its values do not
    depend on how many draws the study has. One at a time: each parameter at 1 + delta and
    1 - delta, the others at 1 (the layout of app. D.2.1 / fig. D.4).
    """
    out: list[tuple[int, dict[str, float]]] = [(NOMINAL_DRAW, {})]
    if study.sampling == "one_at_a_time":
        i = 0
        for p in study.parameters:
            for sign in (+1, -1):
                out.append((i, {p: 1.0 + sign * study.delta}))
                i += 1
        return out
    names = sorted(study.parameters)
    for i in range(study.runs):
        rng = np.random.default_rng([study.rng_seed, i])
        out.append((i, {n: study.parameters[n].draw(rng) for n in names}))
    return out


def noise_seed(study: Study, seed_index: int) -> int:
    """Noise seed of a run (>= 1; 0 would mean the scenario's own seed)."""
    return 1 + int(np.random.default_rng([study.rng_seed, 7919, seed_index]).integers(2**31))


def tasks(study: Study) -> list[dict]:
    out = []
    for i, values in draws(study):
        for sc in study.scenarios:
            for j in range(study.seeds):
                out.append({"run_id": f"{i}:{sc}:{j}", "draw": i, "scenario": sc,
                            "seed_index": j, "noise_seed": noise_seed(study, j),
                            "parameters": values})
    return out


def _highpass(x: np.ndarray, fc: float, dt: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, fc, btype="highpass", fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, x)


def detect_limit_cycle(t: np.ndarray, e: np.ndarray, u: np.ndarray,
                       crit: FailureCriteria) -> dict:
    """A sustained oscillation of the tracking error and the valve in the last seconds.

    The last ``window_s`` of the error e [m] and the test valve command u [-] are high-passed
    (2nd-order Butterworth at ``highpass_hz``, zero phase: scipy ``sosfiltfilt``), which
    removes the tracking at the reference's frequencies; the window is cut into
    ``segments``. A limit cycle is flagged when in *every* segment the high-passed error
    RMS exceeds ``error_rms_mm`` and the high-passed command RMS exceeds ``valve_rms``
    (a decaying transient fails in the later segments). ``frequency_hz``: the peak of the
    error's periodogram in the window.
    """
    from scipy.signal import periodogram

    dt = float(t[1] - t[0])
    n = int(round(crit.window_s / dt))
    if len(t) < max(n, 16):
        return {"limit_cycle": False, "frequency_hz": None, "note": "run shorter than window"}
    eh = _highpass(np.asarray(e[-n:], float), crit.highpass_hz, dt)
    uh = _highpass(np.asarray(u[-n:], float), crit.highpass_hz, dt)
    segs = np.array_split(np.arange(n), crit.segments)
    e_rms = [1e3 * float(np.sqrt(np.mean(eh[s] ** 2))) for s in segs]
    u_rms = [float(np.sqrt(np.mean(uh[s] ** 2))) for s in segs]
    flagged = all(a > crit.error_rms_mm for a in e_rms) and all(b > crit.valve_rms
                                                               for b in u_rms)
    f, pxx = periodogram(eh, fs=1.0 / dt)
    freq = float(f[int(np.argmax(pxx[1:])) + 1]) if len(f) > 1 else None
    return {"limit_cycle": bool(flagged), "frequency_hz": freq,
            "error_hp_rms_mm": min(e_rms), "valve_hp_rms": min(u_rms)}


def run_one(study_doc: dict, task: dict) -> dict:
    """Worker: one run. Returns the row appended to results.jsonl (no series)."""
    from hydraulic_ftc.analysis.metrics import rms
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.control.settings import iarc_options
    from hydraulic_ftc.errors import HftcError
    from hydraulic_ftc.sim.simulate import prepare, run_prepared

    study = Study.model_validate(study_doc)
    t0 = time.perf_counter()
    row = {k: task[k] for k in ("run_id", "draw", "scenario", "seed_index", "noise_seed")}
    values = {p: 1.0 for p in PARAMETERS}
    values["extra_delay_samples"] = 0.0
    values.update(task["parameters"])
    row.update({p: float(values[p]) for p in PARAMETERS})
    mm = {p: (int(round(v)) if p == "extra_delay_samples" else v) for p, v in values.items()}
    try:
        sc = load_scenario(task["scenario"])
        upd = {"mismatch": Mismatch(**mm)}
        if study.load_mode is not None:
            upd["load_mode"] = study.load_mode
        sc = sc.model_copy(update=upd)
        opt = iarc_options(gains=study.gains, ranges=study.ranges, estimator=study.estimator,
                           input_filter_hz=study.input_filter_hz)
        prep = prepare(None, study.trajectory, study.duration_s, "iarc", True,
                       task["noise_seed"], scenario=sc, iarc=opt)
        res = run_prepared(prep, allow_abort=True)
    except HftcError as e:
        row.update(status="error", failure="error", message=str(e),
                   wall_s=time.perf_counter() - t0)
        return row
    status = res.meta["status"]
    e = res["x_ref"] - res["x"]
    u = res["u_t"]
    crit = study.failure
    sat = float(np.mean(np.abs(u) >= crit.saturation_level)) if len(u) else 0.0
    lc = detect_limit_cycle(res["t"], e, u, crit) if status == "ok" else {
        "limit_cycle": False, "frequency_hz": None}
    failure = ("aborted" if status != "ok" else "limit_cycle" if lc["limit_cycle"]
               else "saturation" if sat > crit.saturation_share_max else "")
    row.update(
        status=status,
        failure=failure,
        message=json.dumps(res.meta.get("supervisor")) if status != "ok" else "",
        rms_mm=1e3 * rms(e),
        max_mm=1e3 * float(np.max(np.abs(e))),
        saturation_share=sat,
        limit_cycle_hz=lc.get("frequency_hz") if lc["limit_cycle"] else None,
        error_hp_rms_mm=lc.get("error_hp_rms_mm"),
        duration_s=float(res.meta["duration_s"]),
        trajectory=res.meta["trajectory"],
        wall_s=time.perf_counter() - t0,
    )
    return row


# ------------------------------------------------------------------------------------------
# checkpoint: results.jsonl
# ------------------------------------------------------------------------------------------


def read_results(path: Path) -> list[dict]:
    """Rows of a results.jsonl; a truncated last line (a run killed mid-write) is dropped."""
    if not path.is_file():
        return []
    rows = []
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            if not line.endswith("\n"):
                break  # partial write of the last line
            try:
                rows.append(json.loads(line))
            except ValueError:
                break
    return rows


def _clean_jsonl(path: Path, rows: list[dict]) -> None:
    """Rewrite the file with exactly ``rows`` (drops a torn last line), atomically."""
    tmp = path.with_name(f".tmp-{path.name}")
    with tmp.open("w", encoding="utf-8") as fh:
        for r in rows:
            fh.write(json.dumps(r, allow_nan=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class _Appender:
    def __init__(self, path: Path):
        self.fh = path.open("a", encoding="utf-8")

    def write(self, row: dict) -> None:
        self.fh.write(json.dumps(_finite(row), allow_nan=False) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def _finite(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in row.items()}


def prepare_folder(study: Study, folder) -> tuple[Path, list[dict]]:
    """Register the checkpoint in an acquired OutputFolder; return (path, rows done).

    A folder holding results of a *different* study (its key) is refused.
    """
    path = Path(folder.path) / RESULTS_NAME
    meta = Path(folder.path) / STUDY_NAME
    rows: list[dict] = []
    if path.exists():
        old = None
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
        if old is None or old.get("key") != study.key():
            raise ConfigError(
                f"--out: {folder.path} holds results of another study (or no {STUDY_NAME}); "
                "choose another folder to start a new study")
        rows = read_results(path)
    folder.register([RESULTS_NAME, STUDY_NAME])
    meta.write_text(json.dumps({"key": study.key(), "study": study.model_dump()}, indent=2),
                    encoding="utf-8")
    _clean_jsonl(path, rows)
    return path, rows


def run_study(study: Study, results_path: Path, done_rows: list[dict], workers: int = 1,
              scheduler: str | None = None, progress=None, runner=None) -> list[dict]:
    """Run every task of ``study`` not in ``done_rows``; append each result as it arrives.

    ``workers``: local Dask workers (a ``distributed.LocalCluster``, one thread each);
    ``scheduler``: the address of an existing Dask scheduler instead; ``workers == 0``:
    in this process (no Dask; tests). ``progress(done, total, row)`` after every run.
    Returns all rows (done before and now), in task order.
    """
    todo_all = tasks(study)
    done = {r["run_id"]: r for r in done_rows}
    todo = [t for t in todo_all if t["run_id"] not in done]
    total = len(todo_all)
    app = _Appender(results_path)
    doc = study.model_dump()
    try:
        if progress:
            progress(len(done), total, None)
        if workers == 0 and scheduler is None:
            for t in todo:
                row = (runner or run_one)(doc, t)
                app.write(row)
                done[row["run_id"]] = row
                if progress:
                    progress(len(done), total, row)
        else:
            _run_dask(doc, todo, workers, scheduler, app, done, total, progress)
    finally:
        app.close()
    order = {t["run_id"]: k for k, t in enumerate(todo_all)}
    return sorted((r for r in done.values() if r["run_id"] in order),
                  key=lambda r: order[r["run_id"]])


def _run_dask(doc, todo, workers, scheduler, app, done, total, progress) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="10s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as e:
                raise ConfigError(f"--scheduler: cannot reach the Dask scheduler at "
                                  f"{scheduler!r}: {e}") from None
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=40)
            client = Client(cluster, set_as_default=False)
        try:
            futs = [client.submit(run_one, doc, t, pure=False, key=f"hftc-run-{t['run_id']}")
                    for t in todo]
            for fut in as_completed(futs, loop=client.loop):
                row = fut.result()
                app.write(row)
                done[row["run_id"]] = row
                if progress:
                    progress(len(done), total, row)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def summarise(study: Study, rows: list[dict]) -> dict:
    """Per scenario: nominal, percentiles, failures, worst cases."""
    out = {}
    for sc in study.scenarios:
        rs = [r for r in rows if r["scenario"] == sc]
        nom = [r for r in rs if r["draw"] == NOMINAL_DRAW and r["status"] == "ok"]
        mc = [r for r in rs if r["draw"] != NOMINAL_DRAW]
        ok = [r for r in mc if r["status"] == "ok"]
        rms_v = np.array([r["rms_mm"] for r in ok]) if ok else np.array([])
        max_v = np.array([r["max_mm"] for r in ok]) if ok else np.array([])
        nom_rms = float(np.mean([r["rms_mm"] for r in nom])) if nom else None
        fails = [r for r in mc if r.get("failure")]
        worst = sorted(ok, key=lambda r: -r["rms_mm"])[:5]

        def pct(a, q):
            return float(np.percentile(a, q)) if len(a) else None
        out[sc] = {
            "runs": len(mc),
            "nominal_rms_mm": nom_rms,
            "nominal_max_mm": float(np.mean([r["max_mm"] for r in nom])) if nom else None,
            "rms_mm": {"median": pct(rms_v, 50), "p95": pct(rms_v, 95),
                       "max": pct(rms_v, 100)},
            "max_mm": {"median": pct(max_v, 50), "p95": pct(max_v, 95),
                       "max": pct(max_v, 100)},
            "p95_over_nominal": (pct(rms_v, 95) / nom_rms if nom_rms and len(rms_v)
                                 else None),
            "failures": {k: sum(1 for r in fails if r["failure"] == k)
                         for k in ("aborted", "error", "limit_cycle", "saturation")},
            "failed_runs": [r["run_id"] for r in fails],
            "worst": worst,
        }
    return out


def write_report(study: Study, rows: list[dict], folder, wall_s: float | None,
                 workers_desc: str) -> dict[str, Path]:
    """report.md / report.html, figures/*.png and results.parquet (atomically)."""
    import matplotlib

    from hydraulic_ftc.analysis.html import markdown_page

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow as pa
    import pyarrow.parquet as pq

    summ = summarise(study, rows)
    tmp = folder.staging
    figs = tmp / "figures"
    figs.mkdir()
    cols = sorted({k for r in rows for k in r})
    pq.write_table(pa.Table.from_pylist([{k: r.get(k) for k in cols} for r in rows]),
                   tmp / "results.parquet")
    fig_names = {}
    for sc in study.scenarios:
        sel = [r for r in rows if r["scenario"] == sc and r["draw"] != NOMINAL_DRAW
               and r["status"] == "ok"]
        if not sel:
            continue
        ok = {k: np.array([r[k] for r in sel], dtype=float)
              for k in ("rms_mm", "max_mm", *study.parameters)}
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        nom = summ[sc]["nominal_rms_mm"]
        for a, col, label in ((ax[0], "rms_mm", "RMS error [mm]"),
                              (ax[1], "max_mm", "max |error| [mm]")):
            a.hist(ok[col], bins=max(5, min(40, len(sel) // 3)), color="#4a7ab7")
            ref = nom if col == "rms_mm" else summ[sc]["nominal_max_mm"]
            if ref is not None:
                a.axvline(ref, color="k", ls="--", label="nominal plant")
                a.legend()
            a.set_xlabel(label)
            a.set_ylabel("runs")
        fig.suptitle(f"{sc}: {len(sel)} runs")
        fig.tight_layout()
        name = f"{sc}_distribution.png"
        fig.savefig(figs / name, dpi=90)
        plt.close(fig)
        fig_names[sc] = name
        varied = [p for p in study.parameters]
        if varied:
            k = len(varied)
            fig, axs = plt.subplots(1, k, figsize=(2.6 * k, 2.8), squeeze=False)
            for a, p in zip(axs[0], varied, strict=True):
                a.scatter(ok[p], ok["rms_mm"], s=8)
                a.set_xlabel(p.replace("_factor", ""), fontsize=7)
                a.tick_params(labelsize=7)
            axs[0][0].set_ylabel("RMS [mm]")
            fig.tight_layout()
            name = f"{sc}_parameters.png"
            fig.savefig(figs / name, dpi=80)
            plt.close(fig)
            fig_names[sc + "/p"] = name
    md = _markdown(study, rows, summ, fig_names, wall_s, workers_desc)
    (tmp / "report.md").write_text(md, encoding="utf-8")
    (tmp / "summary.json").write_text(json.dumps(_jsonable(
        {"study": study.model_dump(), "wall_s": wall_s, "workers": workers_desc,
         "summary": summ}), indent=2, allow_nan=False), encoding="utf-8")
    (tmp / "report.html").write_text(markdown_page("robustness", md, numeric_tables=False),
                                     encoding="utf-8")
    folder.commit(keep=(RESULTS_NAME, STUDY_NAME))
    out = Path(folder.path)
    return {n: out / n for n in ("report.md", "report.html", "results.parquet",
                                 "summary.json", RESULTS_NAME)}


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return v.item()
    return v


def _f(v, nd=3):
    return "—" if v is None else f"{v:.{nd}f}"


def _markdown(study, rows, summ, figs, wall_s, workers_desc) -> str:
    n_runs = len(rows)
    L = [f"# Robustness study `{study.name}`", ""]
    if study.description:
        L += [study.description, ""]
    L.append(f"{n_runs} simulations ({workers_desc}"
             + (f", {wall_s:.0f} s wall this session" if wall_s is not None else "")
             + "). Every number below was measured in these runs.")
    L.append("")
    L.append("## Set-up")
    L.append("")
    L.append(f"- sampling `{study.sampling}`"
             + (f", {study.runs} draws" if study.sampling == "random"
                else f", each factor at 1 ± {study.delta:g}")
             + f" (+ the nominal plant) x {len(study.scenarios)} scenario(s) x "
             f"{study.seeds} noise seed(s); RNG seed {study.rng_seed}")
    L.append(f"- IARC gains `{study.gains}`, ranges `{study.ranges}`, estimator "
             f"`{study.estimator}`; the controller keeps the nominal (shipped) bench; the plant "
             "= factor x that bench (scenario `mismatch`); trajectory "
             f"{study.trajectory or 'the scenario’s'}, "
             f"{study.duration_s or 'the scenario’s'} s, load mode "
             f"{study.load_mode or 'the scenario’s'}")
    L.append("- error = reference minus the true rod position over the whole run")
    L.append("")
    L.append("| parameter (plant / controller) | distribution |")
    L.append("|---|---|")
    for p, d in study.parameters.items():
        how = d.describe() if study.sampling == "random" else f"1 ± {study.delta:g}"
        L.append(f"| {p} | {how} |")
    L.append("")
    c = study.failure
    L.append(f"Failures: `aborted` (the simulation stopped); `limit_cycle` (in each of "
             f"{c.segments} parts of the last {c.window_s:g} s the error high-passed at "
             f"{c.highpass_hz:g} Hz has RMS > {c.error_rms_mm:g} mm and the test valve command "
             f"high-passed RMS > {c.valve_rms:g}); `saturation` (|u_t| ≥ "
             f"{c.saturation_level:g} for more than {100 * c.saturation_share_max:g} % of the "
             "run).")
    L.append("")
    L.append("## Per fault")
    L.append("")
    L.append("| scenario | runs | nominal RMS | median RMS | p95 RMS | worst RMS | p95 / nominal "
             "| nominal max | p95 max | worst max | aborted | limit cycle | saturation |")
    L.append("|---" * 13 + "|")
    for sc, s in summ.items():
        fl = s["failures"]
        L.append(f"| {sc} | {s['runs']} | {_f(s['nominal_rms_mm'])} | "
                 f"{_f(s['rms_mm']['median'])} | {_f(s['rms_mm']['p95'])} | "
                 f"{_f(s['rms_mm']['max'])} | {_f(s['p95_over_nominal'], 2)} | "
                 f"{_f(s['nominal_max_mm'])} | {_f(s['max_mm']['p95'])} | "
                 f"{_f(s['max_mm']['max'])} | {fl['aborted'] + fl['error']} | "
                 f"{fl['limit_cycle']} | {fl['saturation']} |")
    L.append("")
    L.append("Errors in mm.")
    L.append("")
    for sc, s in summ.items():
        L.append(f"### {sc}")
        L.append("")
        if sc in figs:
            L.append(f"![{sc}](figures/{figs[sc]})")
        if sc + "/p" in figs:
            L.append(f"![{sc} parameters](figures/{figs[sc + '/p']})")
        L.append("")
        if s["worst"]:
            L.append("Worst runs (RMS):")
            L.append("")
            varied = list(study.parameters)
            L.append("| run | RMS [mm] | max [mm] | sat. share | failure | "
                     + " | ".join(varied) + " |")
            L.append("|---" * (5 + len(varied)) + "|")
            for r in s["worst"]:
                L.append(f"| {r['run_id']} | {_f(r['rms_mm'])} | {_f(r['max_mm'])} | "
                         f"{100 * r['saturation_share']:.1f} % | {r['failure'] or '-'} | "
                         + " | ".join(f"{r[p]:.3f}" for p in varied) + " |")
            L.append("")
        bad = [r for r in rows if r["scenario"] == sc and r.get("failure")]
        if bad:
            L.append("Failed runs:")
            L.append("")
            for r in bad[:30]:
                extra = (f", {r['limit_cycle_hz']:.1f} Hz" if r.get("limit_cycle_hz") else "")
                L.append(f"- {r['run_id']}: {r['failure']}{extra} "
                         f"{r.get('message', '')[:200]}")
            L.append("")
    return "\n".join(L) + "\n"
