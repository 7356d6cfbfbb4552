"""``hftc verify``, ``hftc identify``, ``hftc experiment``: recordings -> calibrated bench.

Thin: parse, load, call :mod:`hydraulic_ftc.identify`, print, exit code (2 on an
:class:`~hydraulic_ftc.errors.HftcError`). Registered from ``cli.py`` with ``register(app)``.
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

console = Console()
err = Console(stderr=True)


def _floats(text: str, what: str) -> list[float]:
    from hydraulic_ftc.errors import ConfigError

    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{what}: give comma-separated numbers, got {text!r}") from None


BenchOpt = Annotated[Path | None, typer.Option(help="bench TOML (default: AAU bench)")]
MapOpt = Annotated[
    Path | None, typer.Option(help="channel map TOML for a foreign TDMS / CSV recording")
]
TruncOpt = Annotated[bool, typer.Option(
    "--allow-truncated", help="read a TDMS recording cut mid-write up to its last complete "
                              "segment (default: refused)")]


def register(app: typer.Typer) -> None:
    """Add ``verify``, ``identify`` and ``experiment`` to ``app``."""

    @app.command("verify")
    def verify_cmd(
        recording: Annotated[Path, typer.Argument(help="recording: .parquet, .tdms or .csv")],
        bench: BenchOpt = None,
        channel_map: MapOpt = None,
        window: Annotated[
            float | None,
            typer.Option(help="restart the replay from the measured state every WINDOW s "
                              "(default: one replay of the whole recording)"),
        ] = None,
        out: Annotated[Path, typer.Option(help="output folder")] = Path("results/verify"),
        allow_truncated: TruncOpt = False,
    ) -> None:
        """Replay the recorded valve commands and supply/tank pressures through the model
        (thesis 11.1); NRMSE per signal, figures 11.1-11.3, the mechanical-equation mode."""
        from hydraulic_ftc.config import load_bench
        from hydraulic_ftc.identify.recording import read_recording
        from hydraulic_ftc.identify.workflow import verify, write_verification
        from hydraulic_ftc.outputs import OutputFolder

        folder = None
        try:  # --out checked and locked before any work (never over one of the inputs)
            folder = OutputFolder(out, "verify",
                                  inputs=(recording, bench, channel_map)).acquire()
            b = load_bench(bench)
            rec = read_recording(recording, channel_map, allow_truncated)
            with console.status("replaying (first run compiles the kernel) ..."):
                v = verify(b, rec, window)
                files = write_verification(v, out, folder=folder)
        except HftcError as e:
            fail(e)
            return
        finally:
            if folder is not None:
                folder.release()
        t = Table(title=f"verification: {escape(str(recording))}")
        t.add_column("signal")
        t.add_column("NRMSE model [%]", justify="right")
        t.add_column("NRMSE mech. eq. [%]", justify="right")
        for k, r in v.metrics["model"].items():
            mech = v.metrics["mechanical_equation"].get(k)
            t.add_row(k, f"{100 * r['nrmse']:.2f}",
                      "–" if mech is None else f"{100 * mech['nrmse']:.2f}")
        console.print(t)
        for _, p in sorted(files.items()):
            console.print(f"  wrote {escape(str(p))}")

    @app.command("identify")
    def identify_cmd(
        recordings: Annotated[list[Path], typer.Argument(help="one or more recordings")],
        out: Annotated[Path, typer.Option(help="identified bench TOML to write")] = Path(
            "results/identified_bench.toml"),
        bench: BenchOpt = None,
        channel_map: MapOpt = None,
        fit: Annotated[
            str | None,
            typer.Option(help="comma-separated parameters of the simulation-error fit "
                              "(default: flow gains, dead volumes, internal leak, "
                              "bulk modulus; "
                              "'none' = friction regression only)"),
        ] = None,
        window: Annotated[
            float, typer.Option(help="replay window [s]; 0: the whole recording at once")
        ] = 1.0,
        max_evaluations: Annotated[int, typer.Option(help="least-squares budget")] = 200,
        max_misfit: Annotated[
            float, typer.Option(help="largest RMS of the noise-scaled residuals at which "
                                     "estimates are taken (1 = sensor noise only)")
        ] = 1.5,
        allow_truncated: TruncOpt = False,
    ) -> None:
        """Estimate bench parameters from recordings (app. C friction regression + a
        simulation-error least-squares fit); write a bench file and its report."""
        from hydraulic_ftc.config import load_bench
        from hydraulic_ftc.identify.fit import PARAMETERS
        from hydraulic_ftc.identify.recording import read_recording
        from hydraulic_ftc.identify.workflow import (
            DEFAULT_FIT,
            identify,
            identify_output,
            write_identification,
        )

        folder = None
        try:  # --out checked and locked before any work (never over one of the inputs)
            folder = identify_output(out, inputs=(*recordings, bench, channel_map)).acquire()
            b = load_bench(bench)
            names = list(DEFAULT_FIT)
            if fit is not None:
                names = [] if fit.strip() == "none" else [
                    n.strip() for n in fit.split(",") if n.strip()]
                bad = [n for n in names if n not in PARAMETERS]
                if bad:
                    from hydraulic_ftc.errors import ConfigError

                    raise ConfigError(f"--fit: unknown parameter(s) {', '.join(bad)}; "
                                      f"known: {', '.join(PARAMETERS)}")
            recs = [read_recording(r, channel_map, allow_truncated) for r in recordings]
            with console.status("identifying (first run compiles the kernel) ..."):
                idn = identify(recs, b, names, window_s=window, max_nfev=max_evaluations,
                               max_misfit=max_misfit)
                files = write_identification(idn, out, [str(r) for r in recordings],
                                            folder=folder)
        except HftcError as e:
            fail(e)
            return
        finally:
            if folder is not None:
                folder.release()
        t = Table(title="identified parameters")
        for c in ("parameter", "estimate", "95 % CI", "determined"):
            t.add_column(c, justify="right" if c != "parameter" else "left")
        fr = idn.friction
        def ci(c):  # never "+-0": 2 significant digits, "none" without an interval
            return "none" if c is None or c != c or c == float("inf") else f"+-{c:.2g}"

        for d in (fr.positive, fr.negative) if fr else ():
            if d.coulomb_n is not None:
                yes = "yes" if d.determined else "NO"
                t.add_row(f"F_c {d.direction} [N]", f"{d.coulomb_n:.0f}",
                          ci(d.coulomb_ci95_n), yes)
                t.add_row(f"B {d.direction} [Ns/m]", f"{d.viscous_ns_m:.0f}",
                          ci(d.viscous_ci95_ns_m), yes)
            else:
                t.add_row(f"friction {d.direction}", "–", "–", "NO")
        if idn.fit is not None:
            for r in idn.fit.table():
                t.add_row(f"{r['name']} [{r['unit']}]", f"{r['estimate']:.4g}",
                          ci(r["ci95"]), "yes" if r["determined"] else "NO")
            for c in idn.fit.capacitance:
                t.add_row(f"V0/beta chamber {c['chamber']} [{c['unit']}]",
                          f"{c['estimate']:.4g}", ci(c["ci95"]),
                          "yes" if c["determined"] else "NO")
        console.print(t)
        for n in idn.notes:
            console.print(f"  - {escape(n)}")
        for _, p in sorted(files.items()):
            console.print(f"  wrote {escape(str(p))}")

    @app.command("experiment")
    def experiment_cmd(
        kind: Annotated[str, typer.Argument(help="friction | leakage | step")],
        out: Annotated[Path, typer.Option(help="CSV file to write")] = Path(
            "results/experiment.csv"),
        bench: BenchOpt = None,
        speeds: Annotated[str, typer.Option(help="friction: run speeds [mm/s]")] = (
            "50,80,110,140,180"),
        positions: Annotated[str, typer.Option(help="leakage: hold positions [mm]")] = (
            "-100,-50,0,50,100"),
        hold: Annotated[float, typer.Option(help="leakage: hold time [s]")] = 2.0,
        amplitudes: Annotated[str, typer.Option(help="step: valve openings [-]")] = (
            "0.05,0.1,0.2,0.3"),
    ) -> None:
        """Write an excitation experiment (app. C) as CSV: friction and leakage as position
        references (t, x, v, a, j; closed loop), step as valve commands (t, u_t, u_l)."""
        from hydraulic_ftc.config import load_bench
        from hydraulic_ftc.errors import ConfigError
        from hydraulic_ftc.identify import experiment as ex
        from hydraulic_ftc.outputs import OutputFile

        folder = None
        try:
            if kind not in ex.EXPERIMENTS:
                raise ConfigError(f"unknown experiment {kind!r}; known: "
                                  f"{', '.join(ex.EXPERIMENTS)}")
            # a CSV of this command only, never over the bench file it reads
            folder = OutputFile(out, "experiment", inputs=(bench,), suffix=".csv").acquire()
            b = load_bench(bench)
            csv_path = folder.staging / folder.real.name
            if kind == "friction":
                traj = ex.friction_experiment(b, _floats(speeds, "--speeds"))
                ex.write_reference_csv(traj, csv_path)
                how = f"hftc simulate --trajectory {out}"
                dur = traj.duration
            elif kind == "leakage":
                traj = ex.leakage_experiment(b, _floats(positions, "--positions"), hold)
                ex.write_reference_csv(traj, csv_path)
                how = f"hftc simulate --trajectory {out}"
                dur = traj.duration
            else:
                tt, u = ex.step_experiment(b, _floats(amplitudes, "--amplitudes"))
                ex.write_valve_csv(tt, u, csv_path)
                dur = float(tt[-1])
                how = (f"hftc simulate --controller open_loop --valves {out} "
                       f"--trajectory constant --duration {dur:g}")
            folder.commit()
        except HftcError as e:
            fail(e)
            return
        finally:
            if folder is not None:
                folder.release()
        console.print(f"wrote {escape(str(out))} ({dur:.1f} s); run it with:\n  {escape(how)}")
