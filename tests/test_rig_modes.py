"""Issue 21, "Named layouts everywhere ... modes as an IntEnum": the runtime's mode numbers
are defined once (rig.modes.Mode); the loop's compiled constants, the recorder's filter,
the recorded column's description and the names of /status all come from it, and
panel/api.py and rig/commands.py no longer compare the mode with the literals 2 and 3."""

from __future__ import annotations

import re
from pathlib import Path

from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig import loop, recorder
from hydraulic_ftc.rig.modes import MODE_NAMES, MOVING, Mode

SRC = Path(loop.__file__).resolve().parents[1]


def test_one_numbering():
    assert [int(m) for m in Mode] == [0, 1, 2, 3, 4]  # the recorded files hold these
    assert MODE_NAMES == ("idle", "armed", "running", "stopping", "fault")
    assert (loop.IDLE, loop.ARMED, loop.RUNNING, loop.STOPPING, loop.FAULT) == tuple(Mode)
    assert all(type(v) is int for v in (loop.IDLE, loop.RUNNING, loop.FAULT))  # numba consts
    assert (recorder.MODE_IDLE, recorder.MODE_FAULT) == (Mode.IDLE, Mode.FAULT)
    assert MOVING == (Mode.RUNNING, Mode.STOPPING)
    desc = dict((n, d) for n, _, d in cl._SYSTEM)["mode"]
    assert desc == "0 idle, 1 armed, 2 running, 3 stopping, 4 fault"


def test_no_mode_literals_in_the_drivers():
    for rel in ("panel/api.py", "rig/commands.py", "cli_rig.py"):
        text = (SRC / rel).read_text(encoding="utf-8")
        assert not re.search(r"mode\"?\]?\)? *[!=]= *[0-9]", text), rel
        assert not re.search(r"mode (not )?in \(\"", text), rel
        assert not re.search(r"mode *[!=]= *\"(idle|armed|running|stopping|fault)\"", text), rel
