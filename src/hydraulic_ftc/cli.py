"""Command-line program ``hftc``: parse, load, call the library, print, exit code."""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from hydraulic_ftc.cli_common import TextTable as _Table
from hydraulic_ftc.cli_common import err_console, fail
from hydraulic_ftc.config.defaults import DEFAULT_ESTIMATOR, DEFAULT_GAINS, DEFAULT_RANGES
from hydraulic_ftc.config.units import BAR
from hydraulic_ftc.errors import HftcError, HftcWarning

# help texts are plain text: units in brackets ("[s]", "[mm]") are not Rich markup
app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    help="hydraulic_ftc: simulate and control the AAU hydraulic test bench.",
)
console = Console()
_show_warning = warnings.showwarning


def _print_warning(message, category, filename, lineno, file=None, line=None):
    """The toolkit's own warnings (a likely unit mix-up, a recording read in part) as one
    line; other warnings as Python prints them."""
    if issubclass(category, HftcWarning):
        err_console.print(f"[bold yellow]warning:[/] {escape(str(message))}")
        return
    _show_warning(message, category, filename, lineno, file, line)


warnings.showwarning = _print_warning

PRESET_RULE = ("a name is a shipped preset; a path needs a suffix or a folder separator "
               "(x.toml, ./x)")
# options shared by `simulate` and `campaign` (None: the default preset, so that an option
# given with the baseline controller can be told apart and refused)
GainsOpt = Annotated[str | None, typer.Option(
    help=f"IARC gains preset or TOML (default robust; {PRESET_RULE})")]
EstimatorOpt = Annotated[str | None, typer.Option(
    help=f"estimator preset or TOML (default {DEFAULT_ESTIMATOR})")]
RangesOpt = Annotated[str | None, typer.Option(
    help="parameter-range preset or TOML (default table_9_1)")]
IARC_DEFAULTS = {"gains": DEFAULT_GAINS, "estimator": DEFAULT_ESTIMATOR,
                 "ranges": DEFAULT_RANGES}
PlantBenchOpt = Annotated[Path | None, typer.Option(
    help="bench TOML of the PLANT; the controller keeps its model from --bench (default: "
         "the plant is the controller's bench)")]


def check_plant_bench(plant_bench, scenarios) -> None:
    """--plant-bench and a scenario's mismatch section both define the plant: refuse."""
    from hydraulic_ftc.errors import ConfigError

    if plant_bench is None:
        return
    for sc in scenarios:
        if sc.mismatch is not None and not sc.mismatch.is_identity():
            raise ConfigError(f"--plant-bench conflicts with scenario {sc.name!r}, whose "
                              "mismatch section derives the plant from the controller's "
                              "bench; use one or the other")


def _interrupted(e, note: str = "") -> None:
    """Exit after SIGINT / SIGTERM (clean-up already done by the context managers)."""
    from hydraulic_ftc.interrupts import Interrupted

    code = e.exit_code if isinstance(e, Interrupted) else 130
    name = e.name if isinstance(e, Interrupted) else "SIGINT"
    err_console.print(f"[bold red]interrupted[/] ({name}); temporary files removed, no "
                      "partial results" + escape(note))
    raise typer.Exit(code)


def _wrote(files) -> None:
    for path in files:
        console.print(f"  wrote {escape(str(path))}")


@app.command()
def simulate(
    trajectory: Annotated[
        str | None,
        typer.Option(help="optimisation | pulse | sine | mixed | constant, or a CSV file "
                          "(default: the scenario's, else optimisation)"),
    ] = None,
    duration: Annotated[float | None, typer.Option(help="length [s] (trajectory default)")] = None,
    controller: Annotated[str, typer.Option(help="baseline | open_loop | iarc")] = "baseline",
    scenario: Annotated[
        str | None, typer.Option(help="fault scenario name or TOML (implies --controller iarc)")
    ] = None,
    gains: GainsOpt = None,
    estimator: EstimatorOpt = None,
    ranges: RangesOpt = None,
    load_mode: Annotated[
        str | None, typer.Option(help="force_controller | ideal (default: the scenario's)")
    ] = None,
    observer: Annotated[str | None, typer.Option(
        help="IARC state-observer preset or TOML: kalman (default) | thesis_rig (ch. 12.1); "
             "used where the bench has no velocity sensor (docs/velocity_estimation.md)")
    ] = None,
    bench: Annotated[Path | None, typer.Option(help="bench TOML (default: AAU bench)")] = None,
    plant_bench: PlantBenchOpt = None,
    valves: Annotated[
        Path | None, typer.Option(help="open loop: CSV with t [s], u_t, u_l in [-1, 1] (valve "
                                    "inputs; or u_t_cmd, u_l_cmd: delayed like commands)")
    ] = None,
    supply: Annotated[
        Path | None, typer.Option(help="CSV with t [s], ps_bar: supply pressure over time")
    ] = None,
    noise: Annotated[bool, typer.Option(help="sensor noise on/off")] = True,
    seed: Annotated[int, typer.Option(help="noise seed (>= 0)")] = 0,
    out: Annotated[str, typer.Option(
        help="output folder: new, empty or a previous simulate result")] = "results/run",
    plot: Annotated[bool, typer.Option(help="write figure.png")] = True,
) -> None:
    """Simulate the bench; write timeseries.parquet, summary.json and figure.png to OUT."""
    from hydraulic_ftc.interrupts import handle_signals

    try:
        with handle_signals():
            _simulate(trajectory, duration, controller, scenario, gains, estimator, ranges,
                      load_mode, bench, valves, supply, noise, seed, out, plot, plant_bench,
                      observer)
    except KeyboardInterrupt as e:
        _interrupted(e)


def _simulate(trajectory, duration, controller, scenario, gains, estimator, ranges,
              load_mode, bench, valves, supply, noise, seed, out, plot,
              plant_bench=None, observer=None) -> None:
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.outputs import OutputFolder, input_files
    from hydraulic_ftc.sim.simulate import prepare, run_prepared

    try:
        if seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {seed}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"--duration must be a positive number of seconds, got {duration}")
        if load_mode not in (None, "force_controller", "ideal"):
            raise ConfigError("--load-mode must be force_controller or ideal")
        iarc_run = scenario is not None or controller == "iarc"
        given = [f"--{k}" for k, v in (("gains", gains), ("estimator", estimator),
                                       ("ranges", ranges), ("observer", observer))
                 if v is not None]
        if not iarc_run and given:
            raise ConfigError(f"{', '.join(given)} set(s) the IARC controller, but this run "
                              f"uses --controller {controller}; add --controller iarc (or a "
                              "--scenario) or leave the option(s) out")
        if not iarc_run and load_mode is not None:
            raise ConfigError("--load-mode applies to the IARC controller (a --scenario or "
                              "--controller iarc) only")
        if plant_bench is not None and controller == "open_loop" and not iarc_run:
            raise ConfigError("--plant-bench: the open-loop run has no controller model; give "
                              "the plant as --bench")
        folder = OutputFolder(out, "simulate", inputs=input_files(  # checked before the run
            trajectory, scenario, gains, estimator, ranges, bench, plant_bench, valves, supply,
        )).acquire()
    except HftcError as e:
        fail(str(e))
        return
    try:
        b = load_bench(bench)
        cb = None
        if plant_bench is not None:  # the plant; the controller keeps --bench
            b, cb = load_bench(plant_bench), b
        dt = 1.0 / b.sensors.sample_rate_hz
        traj: str | tr.Trajectory | None = trajectory
        if trajectory is not None and trajectory.lower().endswith(".csv"):
            if duration is not None:
                raise ConfigError("--duration cannot be combined with a CSV trajectory")
            traj = tr.from_csv(trajectory, dt=dt)
        inputs = None
        if supply is not None:
            inputs = {"ps": _read_supply_csv(supply)}
        sc = None
        iarc = None
        if iarc_run:
            from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
            from hydraulic_ftc.config.scenario import load_scenario

            controller = "iarc"
            sc = load_scenario(scenario or "nominal")
            if supply is not None and sc.signals.supply_pressure_bar is not None:
                raise ConfigError(f"--supply conflicts with scenario {sc.name!r}, which sets "
                                  "signals.supply_pressure_bar; use one or the other")
            if load_mode is not None and load_mode != sc.load_mode:
                err_console.print(f"note: --load-mode {load_mode} overrides scenario "
                                  f"{escape(repr(sc.name))}'s load_mode = {sc.load_mode}")
                sc = sc.model_copy(update={"load_mode": load_mode})
            check_plant_bench(plant_bench, [sc])
            iarc = iarc_options(CampaignOptions(
                gains=gains or IARC_DEFAULTS["gains"],
                estimator=estimator or IARC_DEFAULTS["estimator"],
                ranges=ranges or IARC_DEFAULTS["ranges"]))
            if observer is not None:
                from dataclasses import replace as _replace

                from hydraulic_ftc.config.observer import load_observer

                iarc = _replace(iarc, observer=load_observer(observer))
        with Progress(
            SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
            console=err_console, transient=True,
        ) as progress:
            task = progress.add_task("preparing (first run compiles the kernel)", total=None)
            prep = prepare(b, traj, duration, controller, noise, seed, inputs,
                           valve_profile=valves, scenario=sc, iarc=iarc, controller_bench=cb)
            for w in prep.meta.get("warnings", []):
                err_console.print(f"[yellow]warning:[/] {escape(w)}")
            progress.update(task, description=f"simulating {prep.traj.duration:.1f} s")
            t0 = time.perf_counter()
            res = run_prepared(prep)
            wall = time.perf_counter() - t0
            progress.update(task, description="writing results")
            res.meta["wall_time_s"] = wall
            files = res.save(out, plot=plot, folder=folder)
    except HftcError as e:
        fail(str(e))
        return
    finally:  # also on an interrupt: lock and temporary folder go
        folder.release()
    s = res.summary()
    table = _Table(title=escape(f"{res.meta['trajectory']} / {res.meta['controller']} "
                               f"({res.meta['duration_s']:.1f} s, {wall:.2f} s wall)"))
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("RMS position error [mm]", f"{s['rms_position_error_mm']:.3f}")
    table.add_row("max position error [mm]", f"{s['max_position_error_mm']:.3f}")
    table.add_row("RMS error of measured position [mm]",
                  f"{s['rms_measured_position_error_mm']:.3f}")
    for c in ("p1", "p2", "p3", "p4"):
        table.add_row(f"{c} min / max [bar]", f"{s[f'min_{c}_bar']:.1f} / {s[f'max_{c}_bar']:.1f}")
    table.add_row("max |test valve command|", f"{s['max_abs_valve_command_test']:.3f}")
    console.print(table)
    _wrote(p for _, p in sorted(files.items()))




def _read_supply_csv(path: Path):
    """(t [s], ps [Pa]) from a CSV with columns t, ps_bar (header names stripped, like the
    trajectory CSV; UTF-8; ``#`` lines are comments)."""
    import csv

    import numpy as np

    from hydraulic_ftc.errors import ConfigError

    if not path.is_file():
        raise ConfigError(f"{path}: supply file not found")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = [r for r in csv.reader(fh)
                    if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}); CSV files must be "
                          "UTF-8") from None
    except (OSError, csv.Error) as e:
        raise ConfigError(f"{path}: cannot read the supply CSV: {e}") from None
    header = [h.strip() for h in rows[0]] if rows else []
    if "t" not in header or "ps_bar" not in header:
        raise ConfigError(f"{path}: needs columns 't' and 'ps_bar' (header: {header})")
    it, ip = header.index("t"), header.index("ps_bar")
    t, ps = [], []
    for i, r in enumerate(rows[1:], start=2):
        try:
            tv, pv = float(r[it]), float(r[ip])
        except (IndexError, ValueError):
            raise ConfigError(f"{path}: row {i}: 't' and 'ps_bar' must be numbers") from None
        if not (math.isfinite(tv) and math.isfinite(pv)):
            raise ConfigError(f"{path}: row {i}: NaN or infinity in 't' or 'ps_bar'")
        t.append(tv)
        ps.append(pv * BAR)
    if not t:
        raise ConfigError(f"{path}: no data rows below the header")
    return (np.array(t), np.array(ps))


@app.command()
def campaign(
    out: Annotated[str, typer.Option(
        help="output folder: new, empty or a previous campaign result")] = "results/campaign",
    gains: GainsOpt = None,
    estimator: EstimatorOpt = None,
    ranges: RangesOpt = None,
    load_mode: Annotated[
        str | None, typer.Option(help="force_controller | ideal, for every scenario (default: "
                                      "each scenario's own; the option wins)")
    ] = None,
    scenarios: Annotated[
        str | None, typer.Option(help="comma-separated scenario names (default: all)")
    ] = None,
    trajectories: Annotated[str | None, typer.Option(
        help="comma-separated (default: pulse,sine and the nominal optimisation run); "
             "given, exactly these")] = None,
    workers: Annotated[int | None, typer.Option(help="processes >= 1 (default: all cores)")] = None,
    force_controller: Annotated[
        str, typer.Option(help="load force controller: thesis | aau_redesign | aau_redesign_ms25")
    ] = "thesis",
    duration: Annotated[float | None, typer.Option(help="override every run's length [s]")] = None,
    noise: Annotated[bool, typer.Option(help="sensor noise on/off")] = True,
    plant_bench: PlantBenchOpt = None,
    compare: Annotated[bool, typer.Option(
        help="instead of table 11.2: the controller comparison (PID + FF, ARC without "
             "adaptation, IARC thesis presets, IARC default; filtered and raw reference; "
             "ideal and force-controller load) on the table 11.2 faults; writes compare.md")
    ] = False,
    sensor_sets: Annotated[str | None, typer.Option(
        help="instead of table 11.2: the campaign per sensor set, comma-separated from "
             "velocity_sensor, estimator, thesis_e21, thesis_rig ('all': every set), both "
             "load modes unless --load-mode; writes sensor_sets.md (docs/velocity_estimation.md)")
    ] = None,
) -> None:
    """Run nominal and every fault scenario with the IARC; write the table 11.2 report."""
    from hydraulic_ftc.interrupts import handle_signals

    try:
        with handle_signals():
            _campaign(out, gains, estimator, ranges, load_mode, scenarios, trajectories,
                      workers, force_controller, duration, noise, plant_bench, compare,
                      sensor_sets)
    except KeyboardInterrupt as e:
        _interrupted(e, "; the worker processes were stopped")


def _campaign(out, gains, estimator, ranges, load_mode, scenarios, trajectories, workers,
              force_controller, duration, noise, plant_bench=None, compare=False,
              sensor_sets=None) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from hydraulic_ftc.analysis.campaign import (
        TABLE_COLUMNS,
        TRAJECTORIES,
        CampaignOptions,
        run_campaign,
        write_report,
    )
    from hydraulic_ftc.config.scenario import list_scenarios
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.outputs import OutputFolder, input_files

    try:
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"--duration must be a positive number of seconds, got {duration}")
        if load_mode not in (None, "force_controller", "ideal"):
            raise ConfigError("--load-mode must be force_controller or ideal")
        if trajectories is None:
            trajs, opt_nominal = TRAJECTORIES, True
        else:
            trajs = tuple(t.strip() for t in trajectories.split(",") if t.strip())
            opt_nominal = False
            if not trajs:
                raise ConfigError("--trajectories: give at least one trajectory name")
            from hydraulic_ftc.trajectories import TRAJECTORY_NAMES

            bad = [t for t in trajs if t not in TRAJECTORY_NAMES]
            if bad:
                raise ConfigError(f"--trajectories: unknown {bad}; valid: "
                                  f"{', '.join(TRAJECTORY_NAMES)}")
        opt = CampaignOptions(gains=gains or IARC_DEFAULTS["gains"],
                              estimator=estimator or IARC_DEFAULTS["estimator"],
                              ranges=ranges or IARC_DEFAULTS["ranges"],
                              load_mode=load_mode, workers=workers, noise=noise,
                              force_controller=force_controller, trajectories=trajs,
                              optimisation_nominal=opt_nominal, duration_s=duration,
                              plant_bench=None if plant_bench is None else str(plant_bench))
        if compare:
            from hydraulic_ftc.analysis.campaign import COMPARE_SCENARIOS

            bad = [n for n, v in (("--load-mode", load_mode), ("--plant-bench", plant_bench))
                   if v is not None]
            if bad:
                raise ConfigError(f"{', '.join(bad)} cannot be combined with --compare (it "
                                  "runs both load modes on the shipped bench)")
            opt.scenarios = COMPARE_SCENARIOS
            opt.optimisation_nominal = False
        if sensor_sets is not None:
            from hydraulic_ftc.analysis import sensor_sets as ssm

            if compare:
                raise ConfigError("--sensor-sets cannot be combined with --compare")
            sets = ssm.DEFAULT_SETS if sensor_sets.strip() == "all" else ssm.check_sets(
                sensor_sets.split(","))
            opt.scenarios = ssm.SCENARIOS
            opt.optimisation_nominal = False
        if scenarios:
            names = tuple(s.strip() for s in scenarios.split(","))
            unknown = [n for n in names if n not in list_scenarios()]
            if unknown:
                raise ConfigError(f"unknown scenarios {unknown}; known: {list_scenarios()}")
            opt.scenarios = names
        if plant_bench is not None:
            from hydraulic_ftc.config import load_bench
            from hydraulic_ftc.config.scenario import load_scenario

            load_bench(plant_bench)  # a bad file fails here, not in every worker
            check_plant_bench(plant_bench, [load_scenario(n) for n in opt.scenarios])
        # validate presets in this process before starting workers
        from hydraulic_ftc.analysis.campaign import cases, iarc_options

        iarc_options(opt)
        todo = cases(opt)
        if duration is not None:  # every trajectory must accept the length, before any run
            from hydraulic_ftc import trajectories as trm

            for t in sorted({c[1] for c in todo}):
                try:
                    trm.make(t, duration=duration)
                except HftcError as e:
                    hint = (" (the nominal optimisation run belongs to the default campaign; "
                            "--trajectories chooses exactly the trajectories)"
                            if t == "optimisation" and opt_nominal else "")
                    raise ConfigError(f"--duration {duration:g}: {e}{hint}") from None
        folder = OutputFolder(out, "campaign", inputs=input_files(  # checked before the runs
            gains, estimator, ranges, plant_bench)).acquire()
    except HftcError as e:
        fail(str(e))
        return
    if compare:
        _compare(opt, out, folder)
        return
    if sensor_sets is not None:
        modes = (load_mode,) if load_mode else ssm.LOAD_MODES
        _sensor_sets(opt, sets, modes, out, folder)
        return
    try:
        t0 = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      console=err_console, transient=True) as progress:
            task = progress.add_task("campaign (first run compiles)", total=len(todo))

            def tick(done, total, r):
                progress.update(task, completed=done,
                                description=escape(f"{r['scenario']} / {r['trajectory']}"))

            results = run_campaign(opt, progress=tick)
        wall = time.perf_counter() - t0
        files = write_report(results, opt, out, wall, folder=folder)
    except HftcError as e:
        fail(str(e))
        return
    finally:
        folder.release()
    by = {(r["scenario"], r["trajectory"]): r for r in results}
    table = _Table(title=escape(f"RMS / max position error [mm] ({len(results)} runs, "
                                f"{wall:.0f} s)"))
    table.add_column("fault")
    for t in opt.trajectories:
        table.add_column(f"{t} ours", justify="right")
        table.add_column(f"{t} thesis", justify="right")
    from hydraulic_ftc.analysis.campaign import THESIS_TABLE_11_2

    for key, sc, col in TABLE_COLUMNS:
        row = [col]
        for t in opt.trajectories:
            r = by.get((sc, t))
            if r is None or "error" in r:
                row.append("failed" if r else "-")
            else:
                m = r["metrics"]
                row.append(f"{m['rms_position_error_mm']:.2f} / {m['max_position_error_mm']:.2f}")
            th = THESIS_TABLE_11_2
            row.append(f"{th['rms'].get(t, {}).get(key, float('nan')):.2f} / "
                       f"{th['max'].get(t, {}).get(key, float('nan')):.2f}")
        table.add_row(*row)
    console.print(table)
    for r in results:
        for w in r.get("warnings", []):
            err_console.print(f"[yellow]warning:[/] {escape(w)}")
    failed = [r for r in results if "error" in r]
    for r in failed:
        err_console.print(f"[yellow]run failed:[/] {escape(r['scenario'])} / "
                          f"{escape(r['trajectory'])}: {escape(r['error'])}")
    _wrote(files.values())


def _run_with_progress(label: str, total, run, key: str, write, folder) -> None:
    """Run ``run(progress=tick)`` (``total()`` cases) under one progress bar naming the row's
    scenario / trajectory / ``key``, then ``write(result, wall_s)``; errors exit 2; the
    folder is released."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    try:
        t0 = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      console=err_console, transient=True) as progress:
            task = progress.add_task(f"{label} (first run compiles)", total=total())

            def tick(done, total, r):
                progress.update(task, completed=done, description=escape(
                    f"{r['scenario']} / {r['trajectory']} / {r[key]}"))

            result = run(progress=tick)
        wall = time.perf_counter() - t0
        n, files = write(result, wall)
    except HftcError as e:
        fail(str(e))
        return
    finally:
        folder.release()
    console.print(f"{n} runs in {wall:.0f} s")
    _wrote(files.values())


def _compare(opt, out, folder) -> None:
    from hydraulic_ftc.analysis.campaign import compare_cases, run_compare, write_compare

    def write(result, wall):
        rows, rec = result
        return len(rows), write_compare(rows, opt, rec, out, wall, folder=folder)

    _run_with_progress("comparison", lambda: len(compare_cases(opt)),
                       lambda progress: run_compare(opt, progress=progress), "controller",
                       write, folder)


def _sensor_sets(opt, sets, modes, out, folder) -> None:
    from hydraulic_ftc.analysis import sensor_sets as ssm

    def write(rows, wall):
        return len(rows), ssm.write_sensor_sets(rows, opt, sets, modes, out, wall,
                                                folder=folder)

    _run_with_progress("sensor sets", lambda: len(ssm.sensor_set_cases(opt, sets, modes)),
                       lambda progress: ssm.run_sensor_sets(opt, sets, modes,
                                                            progress=progress),
                       "sensor_set", write, folder)


@app.command("show-bench")
def show_bench(
    bench: Annotated[Path | None, typer.Option(help="bench TOML (default: AAU bench)")] = None,
) -> None:
    """Validate a bench file and print its derived SI quantities."""
    from hydraulic_ftc.config import load_bench, natural_frequency
    from hydraulic_ftc.config.derived import areas, bench_travel, chamber_volumes_at_zero

    try:
        b = load_bench(bench)
    except HftcError as e:
        fail(str(e))
        return
    a1, a2 = areas(b.test_cylinder)
    a3, a4 = areas(b.load_cylinder)
    v = chamber_volumes_at_zero(b)
    lo, hi = bench_travel(b)
    info = {
        "areas_cm2": [round(1e4 * a, 3) for a in (a1, a2, a3, a4)],
        "volumes_at_mid_stroke_l": [round(1e3 * x, 4) for x in v],
        "travel_mm": [1e3 * lo, 1e3 * hi],
        "natural_frequency_test_rad_s_at_25mm": round(natural_frequency(b, 0.025), 1),
        "natural_frequency_coupled_rad_s_at_25mm": round(
            natural_frequency(b, 0.025, include_load=True), 1
        ),
        "max_force_test_kN_extend_retract": [round(1e-3 * a * b.supply.supply_pressure_bar * BAR, 2)
                                             for a in (a1, a2)],
        "max_force_load_kN": [round(1e-3 * a * b.supply.supply_pressure_bar * BAR, 2)
                              for a in (a3, a4)],
    }
    console.print_json(json.dumps(info))


def _register_subcommands() -> None:
    from hydraulic_ftc.cli_linear import register

    register(app)
    from hydraulic_ftc.cli_tune import register as register_tune

    register_tune(app)
    from hydraulic_ftc.cli_robustness import register as register_robustness  # noqa: I001

    register_robustness(app)
    from hydraulic_ftc.cli_identify import register as register_identify  # noqa: I001

    register_identify(app)
    from hydraulic_ftc.cli_rig import register as register_rig

    register_rig(app)
    from hydraulic_ftc.cli_panel import register as register_panel  # after the rig group

    register_panel(app)
    from hydraulic_ftc.cli_faults import register as register_faults  # noqa: I001

    register_faults(app)


_register_subcommands()


def main() -> None:  # pragma: no cover
    app()
