"""What every ``hftc`` command module shares: the one error path (issue 21).

Bad input and failed runs end in :func:`fail`: one line ``error: <message>`` on stderr, the
message printed literally (rich markup in it, e.g. a file name ``[bold]x[/].csv``, is
escaped) and exit code 2 unless told otherwise. Imports only typer and rich, so that
``hftc --help`` stays light (tests/test_startup_imports.py).
"""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

err_console = Console(stderr=True)


def fail(msg: object, code: int = 2) -> NoReturn:
    """Print ``error: msg`` (escaped) on stderr and exit with ``code``."""
    err_console.print(f"[bold red]error:[/] {escape(str(msg))}")
    raise typer.Exit(code)


class TextTable(Table):
    """A Rich table whose cells and headers are text: "[mm]" is shown, not parsed."""

    def add_column(self, header="", *args, **kw):
        return super().add_column(escape(header) if isinstance(header, str) else header,
                                  *args, **kw)

    def add_row(self, *cells, **kw):
        return super().add_row(*(escape(c) if isinstance(c, str) else c for c in cells), **kw)
