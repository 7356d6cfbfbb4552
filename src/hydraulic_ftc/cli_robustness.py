"""``hftc robustness``: Monte Carlo over plant parameter distributions x faults x seeds on Dask.

Thin: parse, load the study (:mod:`hydraulic_ftc.analysis.robustness`), lock the output folder,
resume from its results.jsonl, run on a LocalCluster (or ``--scheduler``), write the report.
"""

from __future__ import annotations

import time
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from hydraulic_ftc.cli_common import fail
from hydraulic_ftc.errors import HftcError


def register(app: typer.Typer) -> None:
    @app.command()
    def robustness(
        study: Annotated[str, typer.Option(
            help="study name (data/studies: default, sensitivity_d4) or TOML path")] = "default",
        runs: Annotated[int | None, typer.Option(
            help="parameter draws (random sampling; default: the study's); each draw runs on "
                 "every scenario and noise seed of the study")] = None,
        duration: Annotated[float | None, typer.Option(
            help="length of every run [s] (default: the study's)")] = None,
        scenarios: Annotated[str | None, typer.Option(
            help="comma-separated fault scenarios (default: the study's)")] = None,
        seeds: Annotated[int | None, typer.Option(help="noise seeds per draw")] = None,
        workers: Annotated[int | None, typer.Option(
            help="local Dask workers (LocalCluster, one process each; default 2); 0 = in "
                 "this process, no Dask")] = None,
        scheduler: Annotated[str | None, typer.Option(
            help="address of an existing Dask scheduler (tcp://host:8786) instead of a "
                 "LocalCluster")] = None,
        out: Annotated[str, typer.Option(
            help="output folder: new, empty or a previous robustness result of the same "
                 "study (its finished runs are kept and skipped: resume)")] = (
            "results/robustness"),
    ) -> None:
        """Monte Carlo robustness of the IARC against model error and faults (issue 10)."""
        from hydraulic_ftc.interrupts import handle_signals

        try:
            with handle_signals():
                _robustness(study, runs, duration, scenarios, seeds, workers, scheduler, out)
        except KeyboardInterrupt as e:
            from hydraulic_ftc.interrupts import Interrupted

            Console(stderr=True).print(
                "[bold red]interrupted[/]; the finished runs are in "
                f"{escape(out)}/results.jsonl: run the same command again to resume")
            raise typer.Exit(e.exit_code if isinstance(e, Interrupted) else 130) from None


def _robustness(study_name, runs, duration, scenarios, seeds, workers, scheduler, out) -> None:
    import math

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from hydraulic_ftc.analysis import robustness as rb
    from hydraulic_ftc.config.loader import validate_dict
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.outputs import OutputFolder

    console, err = Console(), Console(stderr=True)
    folder = None
    try:
        if scheduler is not None and workers is not None:
            raise ConfigError("--workers applies to the local cluster; with --scheduler the "
                              "cluster's own workers run the study (leave --workers out)")
        workers = 2 if workers is None else workers
        if workers < 0:
            raise ConfigError(f"--workers must be >= 0, got {workers}")
        st = rb.load_study(study_name)
        upd = {}
        if runs is not None:
            if st.sampling != "random":
                raise ConfigError(f"--runs: study {st.name!r} samples one at a time; its "
                                  "runs follow from its parameters")
            upd["runs"] = runs
        if duration is not None:
            if not (math.isfinite(duration) and duration > 0):
                raise ConfigError(f"--duration must be a positive number of seconds, "
                                  f"got {duration}")
            upd["duration_s"] = float(duration)
        if scenarios is not None:
            upd["scenarios"] = [s.strip() for s in scenarios.split(",") if s.strip()]
        if seeds is not None:
            upd["seeds"] = seeds
        if upd:
            st = validate_dict(rb.Study, {**st.model_dump(), **upd},
                               source="study (with command-line options)")
        rb.check_faults_within(st)
        folder = OutputFolder(out, "robustness").acquire()
        path, done = rb.prepare_folder(st, folder)
    except HftcError as e:
        if folder is not None:
            folder.release()
        fail(str(e))
        return
    try:
        total = len(rb.tasks(st))
        if done:
            err.print(f"resuming: {len(done)} of {total} runs already in {escape(str(path))}")
        desc = (f"scheduler {scheduler}" if scheduler else
                "in-process" if workers == 0 else f"LocalCluster, {workers} worker(s)")
        t0 = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=err,
                      transient=True) as progress:
            task = progress.add_task("starting (workers compile once)", total=total)

            def tick(n, tot, row):
                d = "runs" if row is None else escape(
                    f"{row['scenario']} draw {row['draw']}" +
                    (f" {row['failure']}" if row.get("failure") else ""))
                progress.update(task, completed=n, description=d)

            rows = rb.run_study(st, path, done, workers=workers, scheduler=scheduler,
                                progress=tick)
        wall = time.perf_counter() - t0
        files = rb.write_report(st, rows, folder, wall, desc)
    except HftcError as e:
        fail(str(e))
        return
    finally:
        folder.release()
    summ = rb.summarise(st, rows)
    from hydraulic_ftc.cli_common import TextTable as _Table

    t = _Table(title=escape(f"study {st.name}: {len(rows)} runs, {wall:.0f} s ({desc})"))
    for c in ("scenario", "nominal RMS [mm]", "p95 RMS [mm]", "worst RMS [mm]",
              "p95/nominal", "failures"):
        t.add_column(c, justify="right")
    for sc, s in summ.items():
        t.add_row(sc, rb._f(s["nominal_rms_mm"]), rb._f(s["rms_mm"]["p95"]),
                  rb._f(s["rms_mm"]["max"]), rb._f(s["p95_over_nominal"], 2),
                  str(sum(s["failures"].values())))
    console.print(t)
    for p in files.values():
        console.print(f"  wrote {escape(str(p))}")
