"""Issue 21, "One of each small thing: one units module": the conversion factors live in
``config/units.py`` only, with the exact literals the modules used before (so that moving
them changed no result by a bit)."""

from __future__ import annotations

import re
from pathlib import Path

from hydraulic_ftc.config import units

SRC = Path(units.__file__).resolve().parents[1]
NAMES = ("BAR", "_BAR", "MM", "MM2", "LITRE", "L_MIN", "MS", "PER_BAR", "PER_MM", "PER_L_MIN")


def test_factors_are_the_literals():
    assert units.BAR == 1e5 and units.PER_BAR == 1e-5
    assert units.MM == 1e-3 and units.PER_MM == 1e3 and units.LITRE == 1e-3
    assert units.MM2 == 1e-6
    assert units.L_MIN == 1e-3 / 60.0 and units.PER_L_MIN == 6e4
    assert units.MS == 1e-3


def test_no_module_defines_its_own_factor():
    """Before: BAR = 1e5 in config/derived.py, config/iarc.py, design/operating_point.py and
    analysis/linear.py, L_MIN twice, MM twice, _BAR in sim/record.py."""
    pat = re.compile(rf"^({'|'.join(NAMES)})\s*=", re.M)
    own = [f"{p.relative_to(SRC)}: {m.group(1)}" for p in SRC.rglob("*.py")
           if p.name != "units.py" for m in pat.finditer(p.read_text(encoding="utf-8"))]
    assert own == []
