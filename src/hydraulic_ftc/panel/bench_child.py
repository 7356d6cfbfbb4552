"""The virtual bench as a child process of ``hftc rig serve``.

``python -m hydraulic_ftc.panel.bench_child --port P --peer-port Q ...`` runs
:func:`hydraulic_ftc.rig.virtual_bench.serve`. On Linux the child asks the kernel to send it
SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``,
:func:`hydraulic_ftc.rig.bench_process.die_with_parent`, the mechanism ``hftc rig run``'s
bench uses too), so a killed panel never leaves a bench process behind; the parent also
stops it explicitly (``shutdown`` control message, then SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import argparse
import os
import sys


def _die_with_parent(parent: int) -> None:
    from hydraulic_ftc.rig.bench_process import die_with_parent

    die_with_parent(parent)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hydraulic_ftc.panel.bench_child")
    ap.add_argument("--bench", default=None)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--peer-port", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--fifo-priority", type=int, default=None)
    ap.add_argument("--parent", type=int, default=os.getppid())
    a = ap.parse_args(argv)
    _die_with_parent(a.parent)
    from hydraulic_ftc.errors import HftcError
    from hydraulic_ftc.rig.virtual_bench import serve

    def ready(srv):
        print(f"virtual bench on udp://127.0.0.1:{a.port} -> 127.0.0.1:{a.peer_port}",
              flush=True)

    try:
        serve(a.bench, "127.0.0.1", a.port, ("127.0.0.1", a.peer_port), a.seed,
              not a.no_noise, fifo_priority=a.fifo_priority, ready=ready)
    except HftcError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
