"""``hftc faults``: print the fault catalogue (config/fault_catalogue.py, issue 21).

Light at start-up: typer and rich only; the catalogue is imported inside the command.
"""

from __future__ import annotations

from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the ``faults`` command to ``app``."""

    @app.command("faults")
    def faults(
        json_out: Annotated[bool, typer.Option(
            "--json", help="print the catalogue as JSON (one object per fault class)")] = False,
    ) -> None:
        """The fault classes: scenario signal, virtual-bench field, unit, range, where each
        acts, the schedule column it drives and the estimates θ it moves."""
        from hydraulic_ftc.config import fault_catalogue as fc

        if json_out:
            import json

            typer.echo(json.dumps({"faults": fc.as_records(),
                                   "theta_labels": list(fc.THETA_LABELS)}, indent=2,
                                  ensure_ascii=False))
            return
        from rich.console import Console
        from rich.table import Table

        where = {fc.PLANT: "plant", fc.LOAD: "load cylinder *",
                 fc.VALVE: "valve", fc.SENSOR: "sensor"}
        table = Table(title="Fault catalogue (config/fault_catalogue.py)")
        for col in ("class", "scenario signal", "bench / panel field", "unit", "range",
                    "to SI", "acts on", "schedule column", "moves", "label"):
            table.add_column(col)
        for f in fc.CATALOGUE:
            col = f.column + (f" / {f.emulated_column}" if f.emulated_column else "")
            table.add_row(f.name, f.signal, f.bench_field, f.unit, f"[{f.lo:g}, {f.hi:g}]",
                          f"x {f.si_factor:g}", where[f.where], col,
                          ", ".join(f"θ{i}" for i in f.thetas) or "—", f.label)
        con = Console()
        con.print(table)
        con.print("* emulated by the load cylinder's force controller (column after the /); on "
                  "the plant with load_mode = \"ideal\" and on the virtual bench.")
        con.print("θ (thesis ch. 7): " + "; ".join(fc.THETA_LABELS) + ".")
