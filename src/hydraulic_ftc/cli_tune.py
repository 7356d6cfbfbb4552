"""``hftc tune gains | robust | estimator | sensitivity``: GA tuning of the IARC (ch. 8, app. D).

Thin: parse, build the problem (:mod:`hydraulic_ftc.tuning.problems`), pick the evaluator
backend (local processes, serial, or a Dask scheduler), call
:func:`hydraulic_ftc.tuning.report.tune` / :func:`hydraulic_ftc.tuning.sensitivity.sensitivity`,
print, exit code (2 on an :class:`~hydraulic_ftc.errors.HftcError`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hydraulic_ftc.cli_common import fail
from hydraulic_ftc.errors import HftcError

GENERATIONS = typer.Option(help="generations (the initial population counts as 1)")
POPULATION = typer.Option(help="population size (default: Matlab's, as the thesis: 50 for "
                               "<= 5 variables, else 200)")
SEED = typer.Option(help="GA seed (same seed, same search, serial or parallel)")
WORKERS = typer.Option(help="local worker processes (default: all cores; 1 = serial)")
SCHEDULER = typer.Option(help="Dask scheduler address, e.g. tcp://host:8786 (instead of "
                              "local processes)")
RESUME = typer.Option(help="continue from this checkpoint (its problem and seed are used; "
                           "--generations is the new total)")
DURATION = typer.Option(help="shorten each run to this many seconds (quick try)")
COST = typer.Option(help="gain cost: acceleration (8.2) | velocity (D.2) | position "
                         "(RMS errors on the optimisation trajectory)")
OUT_HELP = ("output folder: new, empty or a previous tune result (its checkpoint.pkl is "
            "updated every generation)")
NOISE = typer.Option(help="sensor noise in the tuning runs (ch. 8 tunes without)")
OVERWRITE = typer.Option(help="start afresh in an --out that holds the checkpoint of an "
                              "earlier run (without --resume of it): it is replaced")


def _progress(console: Console, total: int):
    def cb(rec: dict) -> None:
        console.print(f"gen {rec['generation']:>3}/{total}: best {rec['best_cost']:.5g}  "
                      f"mean {rec['mean_cost']:.5g}  {rec['evaluations']} evals "
                      f"({rec['ok']} ok)  {rec['evaluations_per_s']:.2f} evals/s  "
                      f"{rec['wall_s']:.1f} s")
    return cb


def _run(problem, generations, population, seed, workers, scheduler, out, resume,
         overwrite=False) -> None:
    from hydraulic_ftc.interrupts import handle_signals

    try:
        with handle_signals():
            _run_tune(problem, generations, population, seed, workers, scheduler, out, resume,
                      overwrite)
    except KeyboardInterrupt as e:
        from hydraulic_ftc.interrupts import Interrupted

        ck = Path(out) / "checkpoint.pkl"
        msg = (f"interrupted; the worker processes were stopped; {out} holds an incomplete "
               f"result (its checkpoint only); continue with --resume {ck}"
               if ck.exists() else "interrupted; the worker processes were stopped")
        fail(msg, e.exit_code if isinstance(e, Interrupted) else 130)


def _check_checkpoint(folder, resume, overwrite: bool) -> None:
    """A new run never replaces the checkpoint of an earlier one without --resume of that
    checkpoint or --overwrite (issue 20: a 20-generation checkpoint was silently replaced)."""
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.tuning.report import CHECKPOINT_NAME

    ck = folder.real / CHECKPOINT_NAME
    if not ck.exists() or overwrite:
        return
    if resume is not None and ck.resolve() == Path(resume).resolve():
        return
    try:
        import json

        with ck.open("rb") as fh:  # the header line after the magic line
            fh.readline()
            done = json.loads(fh.readline(4096)).get("generations")
    except (OSError, ValueError, IndexError, AttributeError):
        done = None
    what = f"the checkpoint of an earlier run ({done} generations)" if done is not None \
        else "the checkpoint of an earlier run"
    raise ConfigError(f"--out: {folder.path} holds {what}; continue it with --resume "
                      f"{folder.path / CHECKPOINT_NAME}, or give --overwrite to start afresh "
                      "(it is replaced); nothing was changed")


def _run_tune(problem, generations, population, seed, workers, scheduler, out, resume,
              overwrite=False) -> None:
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.outputs import OutputFolder, input_files
    from hydraulic_ftc.tuning.ga import GaOptions, load_checkpoint, make_evaluator
    from hydraulic_ftc.tuning.report import tune

    console = Console()
    err = Console(stderr=True)
    folder = None
    ev = None
    try:
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        if seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {seed}")
        opts = GaOptions(generations=generations, population=population, seed=seed)
        opts.validate()
        if resume is not None:
            state = load_checkpoint(resume)  # verified before it is unpickled
            problem = state["problem"]
            done = len(state["history"])
            if generations < done:
                raise ConfigError(f"--generations {generations} is fewer than the {done} "
                                  f"generations {resume} has done; give the new total "
                                  f"(>= {done})")
            err.print(f"resuming {escape(str(resume))}: {done} generations done; the "
                      "checkpoint's problem, population and seed are used")
        problem.validate()
        # checked and locked before the GA; never over a preset file the problem reads
        folder = OutputFolder(out, "tune", inputs=input_files(*(
            getattr(problem, a, None) for a in ("gains", "base_gains", "ranges", "estimator",
                                                "base_estimator")))).acquire()
        _check_checkpoint(folder, resume, overwrite)
        ev = make_evaluator(workers, scheduler)
    except HftcError as e:
        if folder is not None:
            folder.release()
        fail(str(e))
        return
    try:
        with ev:
            with err.status(f"starting {ev.n_workers} {ev.name} worker(s) "
                            "(a fresh kernel cache compiles once)"):
                ev.warm()
            result, files = tune(problem, opts, ev, out, resume=resume,
                                 progress=_progress(err, generations), folder=folder)
    except HftcError as e:
        fail(str(e))
        return
    finally:
        folder.release()
    t = Table(title=escape(f"best {problem.kind} ({problem.cost_name} = {result.best_cost:.5g} "
                           f"{problem.cost_unit})"))
    t.add_column("variable")
    t.add_column("normalised", justify="right")
    t.add_column("SI", justify="right")
    for v, x in zip(problem.variables(), result.best_x, strict=True):
        t.add_row(escape(v.name), f"{x:.4g}", f"{v.si(x):.4g}")
    console.print(t)
    console.print(f"{result.evaluations} evaluations in {result.wall_s:.1f} s "
                  f"({result.evaluator}, {result.n_workers} worker(s))")
    for p in files.values():
        console.print(f"  wrote {escape(str(p))}")


def register(app: typer.Typer) -> None:
    """Add the ``tune`` sub-app (gains, estimator, sensitivity) to ``app``."""
    tune_app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode=None,
                           help="GA tuning of the IARC gains and estimator (thesis ch. 8, "
                                "app. D), sensitivity analysis (D.2.1).")
    app.add_typer(tune_app, name="tune")

    @tune_app.command("gains")
    def gains(
        generations: Annotated[int, GENERATIONS] = 10,
        population: Annotated[int | None, POPULATION] = None,
        seed: Annotated[int, SEED] = 0,
        workers: Annotated[int | None, WORKERS] = None,
        scheduler: Annotated[str | None, SCHEDULER] = None,
        out: Annotated[str, typer.Option(help=OUT_HELP)] = "results/tune_gains",
        resume: Annotated[Path | None, RESUME] = None,
        overwrite: Annotated[bool, OVERWRITE] = False,
        duration: Annotated[float | None, DURATION] = None,
        ranges: Annotated[str, typer.Option(
            help="parameter ranges (table 8.1 row): table_8_1_range1 | table_8_1_range2 | "
                 "table_9_1 | TOML")] = "table_9_1",
        eps_fixed: Annotated[bool, typer.Option(
            "--eps-fixed/--eps-free",
            help="fix eps2, eps3 (thesis: table 8.1 row of --ranges, or --eps2/--eps3) or "
                 "tune them too (default)")] = False,
        eps2: Annotated[float | None, typer.Option(help="fixed eps2 [N m/s]")] = None,
        eps3: Annotated[float | None, typer.Option(help="fixed eps3 [N m2/s]")] = None,
        bounds: Annotated[str, typer.Option(
            help="decision bounds: table_8_2 | table_d_2 | wide")] = "table_8_2",
        estimator: Annotated[str, typer.Option(
            help="estimator preset in the loop")] = "cutoff_4hz",
        noise: Annotated[bool, NOISE] = False,
        cost: Annotated[str, COST] = "acceleration",
    ) -> None:
        """Tune k1, k2, k3, k_scale (and eps2, eps3) on RMS acceleration error (8.2)."""
        from hydraulic_ftc.tuning.problems import GainProblem

        problem = GainProblem(ranges=ranges, bounds=bounds, free_eps=not eps_fixed,
                              eps2=eps2, eps3=eps3, estimator=estimator, noise=noise,
                              duration=duration, cost=cost)
        _run(problem, generations, population, seed, workers, scheduler, out, resume,
             overwrite)

    @tune_app.command("robust")
    def robust(
        generations: Annotated[int, GENERATIONS] = 10,
        population: Annotated[int | None, POPULATION] = None,
        seed: Annotated[int, SEED] = 0,
        workers: Annotated[int | None, WORKERS] = None,
        scheduler: Annotated[str | None, SCHEDULER] = None,
        out: Annotated[str, typer.Option(help=OUT_HELP)] = "results/tune_robust",
        resume: Annotated[Path | None, RESUME] = None,
        overwrite: Annotated[bool, OVERWRITE] = False,
        duration: Annotated[float | None, DURATION] = None,
        ranges: Annotated[str, typer.Option(
            help="parameter ranges (table 8.1 row) or TOML")] = "table_9_1",
        bounds: Annotated[str, typer.Option(
            help="decision bounds: wide | table_8_2 | table_d_2")] = "wide",
        estimator: Annotated[str, typer.Option(
            help="estimator preset in the loop")] = "cutoff_4hz",
        quantile: Annotated[float | None, typer.Option(
            help="cost = this quantile of the per-condition RMS errors (default: the "
                 "maximum)")] = None,
        initial: Annotated[str, typer.Option(
            help="comma-separated gain presets put into the initial population")] = (
            "tuned,ga"),
        acceleration_estimate: Annotated[str, typer.Option(
            help="law form the gains are tuned for: model (7.44) | none "
                 "(docs/iarc.md)")] = "model",
        light_loads: Annotated[bool, typer.Option(
            "--light-loads/--no-light-loads",
            help="add real inertias of 25 kg, 1.5 t and 3 t (ideal load) to the conditions "
                 "(tuning.problems.LIGHT_LOAD_CONDITIONS; docs/robustness.md)")] = False,
    ) -> None:
        """Robust gains: worst-case RMS position error over both load modes and plant
        mismatch corners (flow gain +-15 %, volumes +-30 %, beta +-30 %, +1 ms delay),
        noise seeds the campaign does not use (docs/tuning.md)."""
        from hydraulic_ftc.tuning.problems import RobustGainProblem, robust_conditions

        init = tuple(s.strip() for s in initial.split(",") if s.strip())
        if acceleration_estimate not in ("model", "none"):
            fail(f"--acceleration-estimate: {acceleration_estimate!r}; valid: model, none")
        problem = RobustGainProblem(ranges=ranges, bounds=bounds, estimator=estimator,
                                    duration=duration, quantile=quantile, initial=init,
                                    acceleration_estimate=acceleration_estimate,
                                    conditions=robust_conditions(light_loads))
        _run(problem, generations, population, seed, workers, scheduler, out, resume,
             overwrite)

    @tune_app.command("estimator")
    def estimator(
        generations: Annotated[int, GENERATIONS] = 10,
        population: Annotated[int | None, POPULATION] = None,
        seed: Annotated[int, SEED] = 0,
        workers: Annotated[int | None, WORKERS] = None,
        scheduler: Annotated[str | None, SCHEDULER] = None,
        out: Annotated[str, typer.Option(help=OUT_HELP)] = "results/tune_estimator",
        resume: Annotated[Path | None, RESUME] = None,
        overwrite: Annotated[bool, OVERWRITE] = False,
        duration: Annotated[float | None, DURATION] = None,
        gains: Annotated[str, typer.Option(help="IARC gains preset or TOML")] = "tuned",
        ranges: Annotated[str, typer.Option(help="parameter ranges preset or TOML")] = (
            "table_9_1"),
        base: Annotated[str, typer.Option(
            help="estimator preset giving the settings not tuned (cut-off, gates)")] = (
            "cutoff_4hz"),
        noise: Annotated[bool, NOISE] = False,
    ) -> None:
        """Tune the 26 estimator settings of table D.13 on the weighted error (8.7)."""
        from hydraulic_ftc.tuning.problems import EstimatorProblem

        problem = EstimatorProblem(gains=gains, ranges=ranges, base_estimator=base,
                                   noise=noise, duration=duration)
        _run(problem, generations, population, seed, workers, scheduler, out, resume,
             overwrite)

    @tune_app.command("sensitivity")
    def sensitivity(
        gains: Annotated[str, typer.Option(help="IARC gains preset or TOML")] = "tuned",
        ranges: Annotated[str, typer.Option(help="parameter ranges preset or TOML")] = (
            "table_9_1"),
        delta: Annotated[float, typer.Option(help="relative change")] = 0.05,
        estimator: Annotated[str, typer.Option(
            help="estimator preset in the loop")] = "cutoff_4hz",
        workers: Annotated[int | None, WORKERS] = None,
        scheduler: Annotated[str | None, SCHEDULER] = None,
        duration: Annotated[float | None, DURATION] = None,
        noise: Annotated[bool, NOISE] = False,
        cost: Annotated[str, COST] = "acceleration",
        out: Annotated[str, typer.Option(
            help="output folder: new, empty or a previous sensitivity result")] = (
            "results/tune_sensitivity"),
    ) -> None:
        """Cost (8.2) change for +-delta on each parameter range and eps2, eps3 (D.2.1)."""
        from hydraulic_ftc.config.iarc import load_gains
        from hydraulic_ftc.errors import ConfigError
        from hydraulic_ftc.interrupts import Interrupted, handle_signals
        from hydraulic_ftc.outputs import OutputFolder
        from hydraulic_ftc.tuning.ga import make_evaluator
        from hydraulic_ftc.tuning.problems import GainProblem
        from hydraulic_ftc.tuning.sensitivity import sensitivity as run_sens
        from hydraulic_ftc.tuning.sensitivity import write_sensitivity

        console = Console()
        err = Console(stderr=True)
        folder = None
        try:
            with handle_signals():
                try:
                    if workers is not None and workers < 1:
                        raise ConfigError(f"--workers must be >= 1, got {workers}")
                    g = load_gains(gains)
                    problem = GainProblem(ranges=ranges, estimator=estimator, noise=noise,
                                          duration=duration, cost=cost)
                    problem.validate()
                    folder = OutputFolder(out, "tune sensitivity").acquire()
                    ev = make_evaluator(workers, scheduler)
                    with ev:
                        with err.status("evaluating 19 runs"):
                            doc = run_sens(problem, g, delta, ev)
                    files = write_sensitivity(doc, out, folder=folder)
                finally:
                    if folder is not None:
                        folder.release()
        except HftcError as e:
            fail(str(e))
            return
        except KeyboardInterrupt as e:
            fail("interrupted; the worker processes were stopped, nothing was written",
                 e.exit_code if isinstance(e, Interrupted) else 130)
        t = Table(title=escape(f"cost change [%] (base {doc['base']['cost']:.5g} "
                               f"{doc['cost']['unit']})"))
        t.add_column("parameter")
        t.add_column(f"+{100 * delta:g} %", justify="right")
        t.add_column(f"-{100 * delta:g} %", justify="right")
        for r in doc["ranges"] + doc["eps"]:
            t.add_row(escape(r["label"]), f"{r['plus_change_pct']:+.2f}",
                      f"{r['minus_change_pct']:+.2f}")
        console.print(t)
        for p in files.values():
            console.print(f"  wrote {escape(str(p))}")
