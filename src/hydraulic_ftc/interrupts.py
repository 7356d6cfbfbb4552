"""SIGINT and SIGTERM handled alike: stop workers, remove temporary files, exit non-zero.

:func:`handle_signals` (used by the CLI commands) turns both signals into
:class:`Interrupted`, a :class:`KeyboardInterrupt`, raised in the main thread; ``finally``
blocks and context managers then remove temporary folders and locks
(:mod:`hydraulic_ftc.outputs`) and stop worker pools (:func:`terminate_pool`). The
simulator runs the compiled loop in chunks (:func:`hydraulic_ftc.sim.simulate.run_prepared`)
so the signal is seen within a fraction of a second even in a serial run.

Worker processes ignore SIGINT (a Ctrl-C in a terminal reaches the whole process group; the
parent decides) and die on SIGTERM (:func:`worker_signals`, their pool initializer).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread on SIGINT or SIGTERM."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        """The shell convention: 128 + signal number (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


@contextmanager
def handle_signals():
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` (once: a second
    signal while the first is being handled is ignored, so clean-up is not cut short)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = []

    def handler(signum, frame):
        if fired:
            return
        fired.append(signum)
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    except Interrupted:
        raise
    except BaseException:
        # a library may turn the KeyboardInterrupt into another error (numba does, when
        # it arrives during compilation): the signal still wins
        if fired:
            raise Interrupted(fired[0]) from None
        raise
    else:
        if fired:  # swallowed on the way (e.g. by a worker pool): never end with success
            raise Interrupted(fired[0])
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def worker_signals() -> None:
    """Pool-worker initializer: ignore SIGINT, default action (terminate) on SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def terminate_pool(ex) -> None:
    """Stop a ``ProcessPoolExecutor`` now: cancel queued work, terminate its processes."""
    procs = list((getattr(ex, "_processes", None) or {}).values())
    # taken before shutdown(), which sets both attributes to None (CPython 3.11)
    manager = getattr(ex, "_executor_manager_thread", None)
    wakeup = getattr(ex, "_executor_manager_thread_wakeup", None)
    for p in procs:
        try:
            p.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass
    try:  # queued calls are dropped: the exit must not wait for its feeder thread
        ex._call_queue.cancel_join_thread()
    except Exception:  # noqa: BLE001 - no such queue (another CPython), already closed
        pass
    try:
        ex.shutdown(wait=False, cancel_futures=True)
    except Exception:  # noqa: BLE001
        pass
    for p in procs:
        try:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        except Exception:  # noqa: BLE001
            pass
    # let the pool's manager thread finish and forget it, so that the interpreter's exit
    # hook does not write to its closed wake-up pipe (an OSError traceback at exit)
    if manager is not None:
        manager.join(timeout=10)
        if manager.is_alive():
            # A worker terminated while it was sending its result leaves the manager thread
            # in recv() of a message that will never complete (the parent holds the pipe's
            # write end too, so no EOF comes). The thread is not a daemon: the interpreter's
            # exit would join it for ever (CI saw `hftc campaign` hang after SIGTERM, its
            # clean-up message already printed). Nothing is left for it to do: let the exit
            # skip it (CPython 3.11 joins the threads whose locks are in _shutdown_locks).
            with threading._shutdown_locks_lock:
                threading._shutdown_locks.discard(getattr(manager, "_tstate_lock", None))
    try:
        from concurrent.futures import process as _cfp

        # forget it even if it is still winding down (a loaded machine): the exit hook
        # would otherwise wake it through a pipe the shutdown may already have closed
        for t, w in list(_cfp._threads_wakeups.items()):
            if t is manager or w is wakeup:
                _cfp._threads_wakeups.pop(t, None)
    except Exception:  # noqa: BLE001
        pass
