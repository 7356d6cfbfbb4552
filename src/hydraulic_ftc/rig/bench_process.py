"""The virtual bench as a child process of a runtime: wait until it answers, stop it.

Used by ``hftc rig run`` / ``hftc rig serve`` and the panel's server. A runtime speaks only
to *its own* bench: the status reply carries the bench's process id, and a bench that is not
the spawned child (another run's bench on the same port) is refused and never sent a
shutdown. Measured once on this machine: a second ``hftc rig run`` on the default ports
found the first run's bench answering, used it, and shut it down at its end.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from hydraulic_ftc.errors import ConfigError, HftcError


def _status(addr, timeout_s: float) -> dict:
    from hydraulic_ftc.rig.virtual_bench import control

    return control({"op": "status"}, addr, timeout_s)


def wait_bench(proc: subprocess.Popen | None, addr, timeout_s: float = 60.0,
               log_path: Path | None = None) -> dict:
    """Until the bench at ``addr`` answers; with ``proc``, it must be that process."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            tail = ""
            if log_path is not None and Path(log_path).is_file():
                tail = ": " + Path(log_path).read_text(errors="replace")[-2000:]
            raise ConfigError(f"the virtual bench exited with code {proc.returncode}"
                              + (tail or " (see virtual_bench.log)"))
        try:
            rep = _status(addr, 0.5)
        except HftcError:
            time.sleep(0.2)
            continue
        if proc is not None and rep.get("pid") != proc.pid:
            raise ConfigError(
                f"bench_port: another virtual bench (pid {rep.get('pid')}) answers on "
                f"{addr[0]}:{addr[1]}; stop it or choose another --bench-port")
        return rep
    raise ConfigError(f"the virtual bench did not answer within {timeout_s:.0f} s")


def stop_bench(proc: subprocess.Popen | None, addr) -> None:
    """Shut the spawned bench down (a shutdown datagram only if it is ours), then wait,
    terminate, kill."""
    if proc is None:
        return
    if proc.poll() is None:
        from hydraulic_ftc.rig.virtual_bench import control

        try:
            if _status(addr, 0.5).get("pid") == proc.pid:
                control({"op": "shutdown"}, addr, timeout_s=1.0)
        except HftcError:
            pass
    for action in (None, proc.terminate, proc.kill):
        if action is not None:
            action()
        try:
            proc.wait(timeout=5)
            return
        except subprocess.TimeoutExpired:
            continue
