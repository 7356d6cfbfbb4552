"""The runtime's modes, one numbering for the loop, the recorder, the summaries and the panel.

IDLE (0 V, checks off) -> arm -> ARMED (0 V, checks on) -> start -> RUNNING (approach,
dwell, trajectory) -> STOPPING (hold, then 0 V) -> ARMED; any trip -> FAULT; reset -> IDLE
(:mod:`hydraulic_ftc.rig.loop`). The number is what the ``mode`` column of a recording and
the monitor stream hold; the lower-case name is what ``/status`` and the summaries say. The
compiled step (``rig.loop.rig_step``) uses plain ints taken from here (``int(Mode.RUNNING)``).
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    IDLE = 0
    ARMED = 1
    RUNNING = 2
    STOPPING = 3
    FAULT = 4

    @property
    def label(self) -> str:
        """``"idle"``, ``"armed"``, ... (the name of /status, the panel and the summaries)."""
        return self.name.lower()


MODE_NAMES = tuple(m.label for m in Mode)  # indexed by the mode number
# the modes that follow the reference (the tracking error is defined)
MOVING = (Mode.RUNNING, Mode.STOPPING)
