"""Command-line program ``hftc``: parse, load, call the library, print, exit code."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from hydraulic_ftc.errors import HftcError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="hydraulic_ftc: simulate and control the AAU hydraulic test bench.",
)
console = Console()
err_console = Console(stderr=True)


# options shared by `simulate` and `campaign`
GainsOpt = Annotated[str, typer.Option(help="IARC gains preset name or TOML")]
EstimatorOpt = Annotated[str | None, typer.Option(help="estimator preset name or TOML")]
RangesOpt = Annotated[str, typer.Option(help="parameter-range preset or TOML")]


def _fail(msg: str, code: int = 2) -> None:
    err_console.print(f"[bold red]error:[/] {msg}")
    raise typer.Exit(code)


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
    gains: GainsOpt = "ga",
    estimator: EstimatorOpt = "cutoff_4hz",
    ranges: RangesOpt = "table_9_1",
    load_mode: Annotated[
        str | None, typer.Option(help="force_controller | ideal (default: the scenario's)")
    ] = None,
    bench: Annotated[Path | None, typer.Option(help="bench TOML (default: AAU bench)")] = None,
    valves: Annotated[
        Path | None, typer.Option(help="open loop: CSV with t [s], u_t, u_l in [-1, 1]")
    ] = None,
    supply: Annotated[
        Path | None, typer.Option(help="CSV with t [s], ps_bar: supply pressure over time")
    ] = None,
    noise: Annotated[bool, typer.Option(help="sensor noise on/off")] = True,
    seed: Annotated[int, typer.Option(help="noise seed")] = 0,
    out: Annotated[Path, typer.Option(help="output folder")] = Path("results/run"),
    plot: Annotated[bool, typer.Option(help="write figure.png")] = True,
) -> None:
    """Simulate the bench; write timeseries.parquet, summary.json and figure.png to OUT."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.sim.simulate import prepare, run_prepared

    try:
        b = load_bench(bench)
        dt = 1.0 / b.sensors.sample_rate_hz
        traj: str | tr.Trajectory | None = trajectory
        if trajectory is not None and trajectory.lower().endswith(".csv"):
            if duration is not None:
                _fail("--duration cannot be combined with a CSV trajectory")
            traj = tr.from_csv(trajectory, dt=dt)
        inputs = None
        if supply is not None:
            inputs = {"ps": _read_supply_csv(supply)}
        sc = None
        iarc = None
        if scenario is not None or controller == "iarc":
            from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
            from hydraulic_ftc.config.scenario import load_scenario

            controller = "iarc"
            sc = load_scenario(scenario or "nominal")
            if load_mode is not None:
                if load_mode not in ("force_controller", "ideal"):
                    _fail("--load-mode must be force_controller or ideal")
                sc = sc.model_copy(update={"load_mode": load_mode})
            iarc = iarc_options(CampaignOptions(gains=gains, estimator=estimator,
                                                ranges=ranges))
        with Progress(
            SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
            console=err_console, transient=True,
        ) as progress:
            task = progress.add_task("preparing (first run compiles the kernel)", total=None)
            prep = prepare(b, traj, duration, controller, noise, seed, inputs,
                           valve_profile=valves, scenario=sc, iarc=iarc)
            progress.update(task, description=f"simulating {prep.traj.duration:.1f} s")
            t0 = time.perf_counter()
            res = run_prepared(prep)
            wall = time.perf_counter() - t0
            progress.update(task, description="writing results")
            res.meta["wall_time_s"] = wall
            files = res.save(out, plot=plot)
    except HftcError as e:
        _fail(str(e))
        return
    s = res.summary()
    table = Table(title=f"{res.meta['trajectory']} / {res.meta['controller']} "
                        f"({res.meta['duration_s']:.1f} s, {wall:.2f} s wall)")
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
    for _, path in sorted(files.items()):
        console.print(f"  wrote {path}")


def _read_supply_csv(path: Path):
    import csv
    import math

    import numpy as np

    from hydraulic_ftc.errors import ConfigError

    if not path.is_file():
        raise ConfigError(f"{path}: supply file not found")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "t" not in rows[0] or "ps_bar" not in rows[0]:
        raise ConfigError(f"{path}: needs columns 't' and 'ps_bar'")
    t, ps = [], []
    for i, r in enumerate(rows, start=2):
        try:
            tv, pv = float(r["t"]), float(r["ps_bar"])
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: row {i}: 't' and 'ps_bar' must be numbers") from None
        if not (math.isfinite(tv) and math.isfinite(pv)):
            raise ConfigError(f"{path}: row {i}: NaN or infinity in 't' or 'ps_bar'")
        t.append(tv)
        ps.append(pv * 1e5)
    return (np.array(t), np.array(ps))


@app.command()
def campaign(
    out: Annotated[Path, typer.Option(help="output folder")] = Path("results/campaign"),
    gains: GainsOpt = "ga",
    estimator: EstimatorOpt = "cutoff_4hz",
    ranges: RangesOpt = "table_9_1",
    load_mode: Annotated[
        str | None, typer.Option(help="force_controller | ideal (default: the scenarios')")
    ] = None,
    scenarios: Annotated[
        str | None, typer.Option(help="comma-separated scenario names (default: all)")
    ] = None,
    trajectories: Annotated[str, typer.Option(help="comma-separated")] = "pulse,sine",
    workers: Annotated[int | None, typer.Option(help="processes (default: all cores)")] = None,
    force_controller: Annotated[
        str, typer.Option(help="load force controller: thesis | aau_redesign | aau_redesign_ms25")
    ] = "thesis",
    duration: Annotated[float | None, typer.Option(help="override every run's length [s]")] = None,
    noise: Annotated[bool, typer.Option(help="sensor noise on/off")] = True,
) -> None:
    """Run nominal and every fault scenario with the IARC; write the table 11.2 report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from hydraulic_ftc.analysis.campaign import (
        TABLE_COLUMNS,
        CampaignOptions,
        run_campaign,
        write_report,
    )
    from hydraulic_ftc.config.scenario import list_scenarios
    from hydraulic_ftc.errors import ConfigError

    try:
        opt = CampaignOptions(gains=gains, estimator=estimator, ranges=ranges,
                              load_mode=load_mode, workers=workers, noise=noise,
                              force_controller=force_controller,
                              trajectories=tuple(t.strip() for t in trajectories.split(",")),
                              duration_s=duration)
        if scenarios:
            names = tuple(s.strip() for s in scenarios.split(","))
            unknown = [n for n in names if n not in list_scenarios()]
            if unknown:
                raise ConfigError(f"unknown scenarios {unknown}; known: {list_scenarios()}")
            opt.scenarios = names
        if load_mode not in (None, "force_controller", "ideal"):
            raise ConfigError("--load-mode must be force_controller or ideal")
        # validate presets in this process before starting workers
        from hydraulic_ftc.analysis.campaign import cases, iarc_options

        iarc_options(opt)
        todo = cases(opt)
        t0 = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      console=err_console, transient=True) as progress:
            task = progress.add_task("campaign (first run compiles)", total=len(todo))

            def tick(done, total, r):
                progress.update(task, completed=done,
                                description=f"{r['scenario']} / {r['trajectory']}")

            results = run_campaign(opt, progress=tick)
        wall = time.perf_counter() - t0
        files = write_report(results, opt, out, wall)
    except HftcError as e:
        _fail(str(e))
        return
    by = {(r["scenario"], r["trajectory"]): r for r in results}
    table = Table(title=f"RMS / max position error [mm] ({len(results)} runs, {wall:.0f} s)")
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
    failed = [r for r in results if "error" in r]
    for r in failed:
        err_console.print(f"[yellow]run failed:[/] {r['scenario']} / {r['trajectory']}: "
                          f"{r['error']}")
    for path in files.values():
        console.print(f"  wrote {path}")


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
        _fail(str(e))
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
        "max_force_test_kN_extend_retract": [round(1e-3 * a * b.supply.supply_pressure_bar * 1e5, 2)
                                             for a in (a1, a2)],
        "max_force_load_kN": [round(1e-3 * a * b.supply.supply_pressure_bar * 1e5, 2)
                              for a in (a3, a4)],
    }
    console.print_json(json.dumps(info))


def _register_subcommands() -> None:
    from hydraulic_ftc.cli_linear import register

    register(app)
    from hydraulic_ftc.cli_tune import register as register_tune

    register_tune(app)
    from hydraulic_ftc.cli_rig import register as register_rig

    register_rig(app)
    from hydraulic_ftc.cli_panel import register as register_panel  # after the rig group

    register_panel(app)


_register_subcommands()


def main() -> None:  # pragma: no cover
    app()
