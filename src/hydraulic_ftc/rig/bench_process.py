"""The virtual bench as a child process of a runtime: wait until it answers, stop it.

Used by ``hftc rig run`` / ``hftc rig serve`` and the panel's server. A runtime speaks only
to *its own* bench: the status reply carries the bench's process id, and a bench that is not
the spawned child (another run's bench on the same port) is refused and never sent a
shutdown. Measured once on this machine: a second ``hftc rig run`` on the default ports
found the first run's bench answering, used it, and shut it down at its end.

The bench dies with its runtime, however the runtime ends (issue 20: a SIGKILLed ``hftc rig
run`` left its bench running under SCHED_FIFO with parent 1): :func:`spawn` starts it with
``--parent PID`` and the bench's first act is :func:`die_with_parent`, which asks the kernel
to send it SIGTERM when that process dies (``prctl(PR_SET_PDEATHSIG)``; the bench stops its
loop on SIGTERM). Both spawners (``hftc rig run`` and the panel's ``hftc rig serve``) use it.

While it runs, the spawned bench's control address is published in a small state file
(:func:`publish`, one per bench under :func:`state_dir`), which ``hftc rig bench-control``
reads when no ``--address`` is given (:func:`published_address`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hydraulic_ftc.errors import ConfigError, HftcError


def die_with_parent(parent: int) -> bool:
    """In the bench process: SIGTERM from the kernel when process ``parent`` dies (Linux).

    If the parent died before this call (the child then has another parent already), the
    bench terminates itself at once. Returns whether the kernel took the request."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(1, int(signal.SIGTERM), 0, 0, 0) == 0  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent:  # the parent died before prctl
        os.kill(os.getpid(), signal.SIGTERM)
    return ok


def spawn(cmd: list[str], log_path: Path | None) -> subprocess.Popen:
    """Start a bench command (``cmd`` takes ``--parent PID``) that dies with this process.

    Its own session (Ctrl-C in the terminal reaches the runtime, which stops the bench in
    order), output to ``log_path``; the parent's death reaches it through PR_SET_PDEATHSIG,
    which follows the thread that forks: spawn from the thread that lives as long as the
    runtime (the main thread)."""
    cmd = [*cmd, "--parent", str(os.getpid())]
    if log_path is None:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                start_new_session=True)
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)


def state_dir() -> Path:
    """Where spawned benches publish their control address (private to this user)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    d = Path(base) / "hftc" if base and os.path.isdir(base) else Path(
        tempfile.gettempdir()) / f"hftc-{os.getuid()}"
    return d


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return False
    return True


def publish(proc: subprocess.Popen, addr, what: str) -> Path | None:
    """Write the spawned bench's control address (``bench-PID.json``); removed by
    :func:`stop_bench`, and ignored (then deleted) once that process is gone."""
    d = state_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        p = d / f"bench-{proc.pid}.json"
        tmp = p.with_suffix(".tmp")
        tmp.write_text(json.dumps({"pid": proc.pid, "runtime_pid": os.getpid(),
                                   "address": f"{addr[0]}:{addr[1]}", "started_by": what,
                                   "time": time.time()}))
        tmp.replace(p)
        return p
    except OSError:
        return None


def published_address() -> tuple[str, int] | None:
    """The control address of the newest published bench that is still running."""
    best = None
    try:
        files = list(state_dir().glob("bench-*.json"))
    except OSError:
        return None
    for f in files:
        try:
            doc = json.loads(f.read_text())
            pid = int(doc["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not _alive(pid):
            try:
                f.unlink()
            except OSError:
                pass
            continue
        if best is None or doc.get("time", 0) > best.get("time", 0):
            best = doc
    if best is None:
        return None
    host, _, port = str(best["address"]).rpartition(":")
    return host, int(port)


def _unpublish(proc: subprocess.Popen) -> None:
    try:
        (state_dir() / f"bench-{proc.pid}.json").unlink()
    except OSError:
        pass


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
    _unpublish(proc)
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
