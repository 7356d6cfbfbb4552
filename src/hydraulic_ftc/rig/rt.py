"""Real-time helpers shared by the runtime loop and the virtual bench.

* :func:`sleep_until`: absolute-deadline wait, ``time.sleep`` for all but the last
  ``spin_ns``, then a busy wait on the monotonic clock (sleep overshoots by 50-100 µs on a
  VM; the spin absorbs it);
* :func:`request_realtime`: CPU affinity and SCHED_FIFO where the OS permits; the report says
  plainly what was refused;
* :class:`GcPaused`: collect, freeze and disable the garbage collector around a loop.
"""

from __future__ import annotations

import gc
import os
import sys
import time

monotonic_ns = time.monotonic_ns


def sleep_until(deadline_ns: int, spin_ns: int) -> int:
    """Wait until ``deadline_ns`` (monotonic clock); returns the wake-up time [ns]."""
    now = monotonic_ns()
    rem = deadline_ns - now
    if rem > spin_ns:
        time.sleep((rem - spin_ns) * 1e-9)
        now = monotonic_ns()
    while now < deadline_ns:
        now = monotonic_ns()
    return now


def request_realtime(cpu: int | None = None, fifo_priority: int | None = None) -> dict:
    """Try CPU affinity and SCHED_FIFO for this process; report what the OS allowed."""
    rep: dict = {"cpu_affinity": None, "scheduler": "SCHED_OTHER", "notes": []}
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {int(cpu)})
            rep["cpu_affinity"] = sorted(os.sched_getaffinity(0))
        except (OSError, AttributeError, ValueError) as e:
            rep["notes"].append(f"CPU affinity {{{cpu}}} refused: {e}")
    else:
        try:
            rep["cpu_affinity"] = sorted(os.sched_getaffinity(0))
        except (OSError, AttributeError):
            pass
    if fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo_priority)))
            rep["scheduler"] = f"SCHED_FIFO {int(fifo_priority)}"
        except (OSError, AttributeError) as e:
            rep["notes"].append(f"SCHED_FIFO priority {fifo_priority} refused: {e} "
                                "(needs root or CAP_SYS_NICE / an rtprio limit); running "
                                "SCHED_OTHER")
    return rep


class GcPaused:
    """Context: ``gc.collect(); gc.freeze(); gc.disable()``, then restore; finer GIL switching.

    A shorter GIL switch interval bounds how long another thread of the process (recorder
    writer, command server) can keep the loop thread waiting.
    """

    def __init__(self, switch_interval_s: float = 2e-4):
        self.si = switch_interval_s

    def __enter__(self):
        self._old_si = sys.getswitchinterval()
        self._was = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        sys.setswitchinterval(self.si)
        return self

    def __exit__(self, *exc):
        sys.setswitchinterval(self._old_si)
        gc.unfreeze()
        if self._was:
            gc.enable()
        return False
