"""Issue 21, "a cli/ package whose commands share one error path": every command family
ends bad input in ``cli_common.fail``, which prints the message literally. Before, ``hftc
rig``'s own ``_fail`` did not escape it: a file named ``[bold]x[/].toml`` was reported as
``x.toml`` (rich ate the brackets)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hydraulic_ftc import cli_common
from hydraulic_ftc.cli import app

NAME = "[bold]x[/].toml"  # a name that is also rich markup; it does not exist
CASES = {
    "simulate": ["simulate", "--bench", NAME],
    "tune": ["tune", "gains", "--estimator", NAME],
    "identify": ["identify", NAME],
    "rig run": ["rig", "run", "--settings", NAME],
    "rig virtual-bench": ["rig", "virtual-bench", "--bench", NAME],
    "rig serve": ["rig", "serve", "--settings", NAME],
    "robustness": ["robustness", "--study", NAME],
    "linear": ["linear", "--bench", NAME],
}


@pytest.mark.parametrize("family", sorted(CASES))
def test_a_message_with_markup_is_printed_literally(family, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written; and NAME is not found here
    r = CliRunner().invoke(app, CASES[family])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error: "), r.output
    assert NAME in r.output, r.output
    assert list(tmp_path.iterdir()) == []


def test_one_fail_in_the_cli_modules():
    """No command module defines its own error printer any more."""
    src = Path(cli_common.__file__).parent
    own = [p.name for p in src.glob("cli*.py")
           if re.search(r"^def _?fail\b", p.read_text(encoding="utf-8"), re.M)
           and p.name != "cli_common.py"]
    assert own == []
    assert not [p.name for p in src.glob("cli*.py")
                if '"[bold red]error:[/] {' in p.read_text(encoding="utf-8")
                and p.name != "cli_common.py"]
