"""``hftc linear``: linear analysis and force-controller report (app. A, B, E.2).

Thin: parse, load, call :func:`hydraulic_ftc.analysis.linear_report.write_linear_report`,
print a summary table, exit code (2 on an :class:`~hydraulic_ftc.errors.HftcError`).
The lead registers it from ``cli.py`` with ``register(app)``.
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


def _f(v, fmt=".1f") -> str:
    return "—" if v is None else format(v, fmt)


def register(app: typer.Typer) -> None:
    """Add the ``linear`` command to ``app``."""

    @app.command("linear")
    def linear(
        bench: Annotated[
            Path | None, typer.Option(help="bench TOML (default: AAU bench)")
        ] = None,
        out: Annotated[str, typer.Option(
            help="output folder: new, empty or a previous linear result")] = "results/linear",
    ) -> None:
        """Linearise the bench, natural frequencies, design/check the load force controller;
        write figures and linear_summary.md/json to OUT."""
        import warnings

        from hydraulic_ftc.analysis.linear_report import write_linear_report
        from hydraulic_ftc.config import load_bench
        from hydraulic_ftc.interrupts import Interrupted, handle_signals
        from hydraulic_ftc.outputs import OutputFolder

        console = Console()
        folder = None
        try:
            with handle_signals():
                try:
                    b = load_bench(bench)
                    folder = OutputFolder(out, "linear").acquire()  # checked before the work
                    with console.status("linear analysis and force-controller design ..."), \
                            warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        res = write_linear_report(b, out, folder=folder)
                finally:
                    if folder is not None:
                        folder.release()
        except HftcError as e:
            fail(e)
        except KeyboardInterrupt as e:
            fail("interrupted; nothing was written",
                 e.exit_code if isinstance(e, Interrupted) else 130)
        s = res["summary"]
        nf = s["natural_frequencies"]
        op = s["operating_point"]["test"]
        t = Table(title=f"linear analysis — {s['bench']}")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        add = t.add_row

        def row(label: str, value: str) -> None:  # units in [...] are not Rich markup
            add(escape(label), escape(value))

        row("operating point p1 / p2 [bar], x_v (x = 25 mm, v = 30 mm/s)",
                  f"{op['p1_bar']:.1f} / {op['p2_bar']:.1f}, {op['xv_t']:.4f}")
        row("ω_n test cylinder at 25 mm (5.22) / linear model [rad/s]",
                  f"{_f(nf['test_5_22_rad_s'])} / {_f(nf['test_linear_model_rad_s'])}")
        row("ω_n coupled bench at 25 mm (5.23) / linear model [rad/s]",
                  f"{_f(nf['coupled_5_23_rad_s'])} / {_f(nf['coupled_linear_model_rad_s'])}")
        row("ω_n coupled at 25 mm, 6000 / 9000 kg [rad/s]",
                  f"{_f(nf['coupled_6000kg_rad_s'])} / {_f(nf['coupled_9000kg_rad_s'])}")
        row("valve ω_n [rad/s]", _f(nf["valve_rad_s"], ".0f"))
        lv = s["linear_vs_nonlinear"]
        row("linear vs nonlinear, max rel. force difference [%]",
                  _f(100 * lv["f_test_max_rel_diff"], ".2f"))
        for name, c in s["controllers"].items():
            for kind in ("continuous", "sampled"):
                w = c[kind]["worst"]
                ok = "meets" if c[kind]["meets_requirements"] else "fails"
                row(
                    f"{name}, {kind}: worst BW [Hz] / OS [%] / GM [dB] / PM [deg]",
                    f"{_f(w['bandwidth_hz'])} / {_f(w['overshoot_pct'])} / "
                    f"{_f(w['gain_margin_db'])} / {_f(w['phase_margin_deg'])} ({ok})")
        m = s["e2_best_method"]
        if m is not None:
            r = s["e2_check"][m]
            row("(E.2) is the c2d of (E.1) with",
                      f"{m} (max coeff. mismatch {r['max_abs_mismatch']:.2g}, "
                      f"{'equal' if r['matches_published_digits'] else 'not equal'} at the "
                      "published 4 digits)")
        console.print(t)
        for _, path in sorted(res["files"].items()):
            console.print(f"  wrote {escape(str(path))}")
