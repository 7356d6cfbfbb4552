"""Shared helpers of the issue-8 tests (bad input, output folders, limits, signals)."""

from __future__ import annotations

import re
from pathlib import Path

from typer.testing import CliRunner

from hydraulic_ftc.cli import app
from hydraulic_ftc.config import DEFAULT_BENCH

runner = CliRunner()


def run(*args, **kw):
    """Invoke ``hftc``; returns the result (exit_code, output, exception)."""
    return runner.invoke(app, [str(a) for a in args], **kw)


def bench_file(tmp_path: Path, name: str = "bench.toml", **fields) -> Path:
    """The default bench with ``key = value`` lines replaced (value as TOML text)."""
    text = DEFAULT_BENCH.read_text()
    for key, value in fields.items():
        section, _, key = key.rpartition("__")  # "load_cylinder__dead_volume_piston_l"
        start = text.index(f"[{section}]") if section else 0
        head, tail = text[:start], text[start:]
        tail, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", tail, count=1)
        assert n == 1, key
        text = head + tail
    p = tmp_path / name
    p.write_text(text)
    return p


def refused(r, *names) -> None:
    """Exit code 2, no traceback, and every name in the message."""
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert "Traceback" not in r.output
    flat = " ".join(r.output.split())
    for n in names:
        assert n in flat, (n, r.output)
