"""``hftc rig serve``: runtime + operator panel in the browser (thesis app. E.1.1).

Thin: parse, call :func:`hydraulic_ftc.panel.serve.serve`, exit code 2 on an
:class:`~hydraulic_ftc.errors.HftcError`. Registered into the ``rig`` command group (it
replaces a plain ``serve`` there: the panel's server carries the same command API).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hydraulic_ftc.cli_common import fail
from hydraulic_ftc.config.defaults import DEFAULT_ESTIMATOR
from hydraulic_ftc.errors import HftcError


def serve(
    host: Annotated[str, typer.Option(help="interface of the web server (other than "
                                           "localhost: needs --token)")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="web server port (0: a free one)")] = 8765,
    token: Annotated[str | None, typer.Option(
        help="the secret every client must present (default: $HFTC_RIG_TOKEN, else a new "
             "one for each session, printed in the panel's address; off localhost one "
             "must be given)")] = None,
    backend: Annotated[str, typer.Option(help="virtual (starts the virtual bench) | udp "
                                              "(a bench already listening)")] = "virtual",
    bench: Annotated[Path | None, typer.Option(help="the controller's bench TOML "
                                                    "(default AAU)")] = None,
    plant_bench: Annotated[Path | None, typer.Option(
        help="virtual bench: the plant's own bench TOML (default: --bench)")] = None,
    settings: Annotated[Path | None, typer.Option(help="runtime settings TOML")] = None,
    record_root: Annotated[Path, typer.Option(
        "--record-root", "--record", help="one recording folder per session in here "
                                          "(YYYYmmdd-HHMMSS)")] = Path("results/rig_serve"),
    scenario: Annotated[str, typer.Option(help="initial scenario")] = "nominal",
    trajectory: Annotated[str | None, typer.Option(help="initial trajectory (name or "
                                                        "CSV)")] = None,
    duration: Annotated[float | None, typer.Option(help="trajectory length [s]")] = None,
    gains: Annotated[str, typer.Option(help="IARC gains preset or TOML")] = "robust",
    estimator: Annotated[str, typer.Option(help="estimator preset or TOML")] = DEFAULT_ESTIMATOR,
    ranges: Annotated[str, typer.Option(help="parameter-range preset or TOML")] = "table_9_1",
    noise: Annotated[bool, typer.Option(help="virtual bench sensor noise")] = True,
    seed: Annotated[int | None, typer.Option(help="virtual bench noise seed (default: the "
                                                  "scenario's)")] = None,
    bench_host: Annotated[str | None, typer.Option(help="bench address (udp backend)")] = None,
    bench_port: Annotated[int | None, typer.Option(help="bench UDP port (virtual: a free "
                                                        "one)")] = None,
    listen_port: Annotated[int | None, typer.Option(help="runtime UDP port")] = None,
    record_idle: Annotated[bool, typer.Option(
        help="record the idle mode too (default: only armed / running / stopping and 10 s "
             "after a latch; an idle hour then writes almost nothing)")] = False,
    max_record_mb: Annotated[float | None, typer.Option(
        help="the session's recording.tdms + .parquet at most [MB], then it latches "
             "(\"recording limit\"); default: the settings' recording.max_mb (4000)")] = None,
) -> None:
    """Runtime + operator panel: open the printed address in a browser; Ctrl-C stops.

    Starts the virtual bench (a child process, stopped on exit) unless --backend udp, the
    1 kHz runtime, and one web server with the command API and the panel under /panel/.
    """
    from rich.console import Console

    from hydraulic_ftc.panel.serve import ServeOptions
    from hydraulic_ftc.panel.serve import serve as run_serve

    con = Console(stderr=True)
    opt = ServeOptions(host=host, port=port, token=token, backend=backend, bench=bench,
                       plant_bench=plant_bench, settings=settings, record_root=record_root,
                       scenario=scenario, trajectory=trajectory, duration_s=duration,
                       gains=gains, estimator=estimator, ranges=ranges, noise=noise,
                       seed=seed, bench_host=bench_host, bench_port=bench_port,
                       listen_port=listen_port, record_idle=record_idle,
                       max_record_mb=max_record_mb)
    try:
        # soft_wrap: the printed address (with its token) stays on one line, whole
        run_serve(opt, out=lambda s: con.print(s, markup=False, highlight=False,
                                               soft_wrap=True))
    except HftcError as e:
        fail(e)


def register(app: typer.Typer) -> None:
    """Add ``serve`` to the ``rig`` group (created here if the rig CLI is not registered)."""
    group = next((g.typer_instance for g in app.registered_groups if g.name == "rig"), None)
    if group is None:
        group = typer.Typer(no_args_is_help=True, add_completion=False,
                            help="Real-time runtime against a (virtual) bench (thesis app. E).")
        app.add_typer(group, name="rig")
    group.registered_commands[:] = [c for c in group.registered_commands
                                    if (c.name or getattr(c.callback, "__name__", "")) != "serve"]
    group.command("serve")(serve)
