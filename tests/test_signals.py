"""Issue 8, item 6: SIGINT and SIGTERM stop workers, remove temporary files, exit non-zero.

Real ``hftc`` processes get a real signal. Before: ``kill -TERM`` left the worker
processes running and ``.tmp-*`` folders behind, SIGINT waited for the compiled loop, and
one SIGINT during a campaign was swallowed (exit 0).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import hydraulic_ftc
from issue8_helpers import bench_file

SRC = Path(hydraulic_ftc.__file__).resolve().parent.parent
WAIT_S = 120  # generous bound for start-up on a loaded 2-core machine (not a timing test)


@pytest.fixture(scope="module", autouse=True)
def _warm_kernel_cache():
    """Compile (or load) the kernels in this process first: the subprocesses then load
    them from numba's disk cache instead of compiling while the test waits."""
    from hydraulic_ftc.tuning.problems import warm_kernel

    hydraulic_ftc.simulate(trajectory="constant", duration=0.1)
    warm_kernel()


def _env(**env):
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(SRC)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]),
        **env)


def _start(args, cwd, **env):
    return subprocess.Popen([sys.executable, "-c", "from hydraulic_ftc.cli import app; app()",
                             *map(str, args)], cwd=cwd, env=_env(**env), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(cond, what: str):
    t_end = time.monotonic() + WAIT_S
    while not cond():
        if time.monotonic() > t_end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.2)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith(".tmp-") or p.name.endswith(".hftc-lock"))


def _stop(proc, sig) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"hftc did not stop after {signal.Signals(sig).name}")
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_campaign_stops_its_workers_on_a_signal(tmp_path, sig):
    out = tmp_path / "camp"
    proc = _start(["campaign", "--scenarios", "nominal,mass_step,leakage,air_ratio",
                   "--trajectories", "sine,pulse", "--duration", 50, "--workers", 2,
                   "--out", out], tmp_path)
    _wait_for(lambda: len(_children(proc.pid)) >= 2 or proc.poll() is not None, "workers")
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2
    time.sleep(1.0)  # let them get into their runs
    rc, err = _stop(proc, sig)
    assert rc == 128 + sig, err  # non-zero: 143 for SIGTERM, 130 for SIGINT
    assert "interrupted" in err and "Traceback" not in err
    _wait_for(lambda: not any(_alive(w) for w in workers), "the workers to end")
    assert not out.exists()
    assert _leftovers(tmp_path) == []


def test_tune_stops_its_workers_on_sigterm_and_keeps_a_valid_checkpoint(tmp_path):
    from hydraulic_ftc.tuning.ga import load_checkpoint

    out = tmp_path / "tune"
    proc = _start(["tune", "gains", "--generations", 200, "--population", 4, "--duration", 2,
                   "--workers", 2, "--out", out], tmp_path)
    ck = out / "checkpoint.pkl"
    _wait_for(lambda: ck.exists() or proc.poll() is not None, "the first checkpoint")
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2
    rc, err = _stop(proc, signal.SIGTERM)
    assert rc == 143, err
    assert "--resume" in " ".join(err.split()) and "Traceback" not in err
    _wait_for(lambda: not any(_alive(w) for w in workers), "the workers to end")
    assert _leftovers(tmp_path) == [] and _leftovers(out) == []
    assert len(load_checkpoint(ck)["history"]) >= 1


def test_sigint_stops_a_long_serial_simulation(tmp_path):
    # 1000 sub-steps per sample for 300 s: minutes of compiled loop in one process (a bench
    # that needs that many is refused by the stiffness cap, so the count is set by hand)
    b = bench_file(tmp_path, simulation__plant_substeps="1000")
    out = tmp_path / "run"
    proc = _start(["simulate", "--bench", b, "--trajectory", "constant", "--duration", 300,
                   "--no-plot", "--out", out], tmp_path, HFTC_MAX_SUBSTEPS="1e12")
    lock = tmp_path / ".run.hftc-lock"
    _wait_for(lambda: lock.exists() or proc.poll() is not None, "the run to start")
    assert proc.poll() is None
    time.sleep(3.0)  # into the compiled loop
    rc, err = _stop(proc, signal.SIGINT)
    assert rc == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not out.exists() and _leftovers(tmp_path) == []


def test_terminate_pool_unregisters_the_pools_exit_wakeup():
    """CI saw an exit traceback after SIGTERM ("OSError: Bad file descriptor" in
    concurrent.futures' exit hook writing to a stopped pool's wake-up pipe). The hook wakes
    every pool left in ``_threads_wakeups``; a pool stopped by terminate_pool must not be there
    (its shutdown() sets the manager-thread attribute to None, so it is taken before)."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures import process as cfp

    from hydraulic_ftc.interrupts import terminate_pool

    ex = ProcessPoolExecutor(max_workers=1)
    ex.submit(time.sleep, 30)
    manager = ex._executor_manager_thread
    assert manager in cfp._threads_wakeups
    terminate_pool(ex)
    assert manager not in cfp._threads_wakeups


def test_exit_does_not_wait_for_a_manager_stuck_on_a_half_sent_result(tmp_path):
    """CI saw `hftc campaign` print its clean-up message after SIGTERM and then not exit: a
    worker terminated while sending its result leaves the pool's manager thread in recv() of
    a message that never completes (the parent holds the pipe's write end, so no EOF), and
    the interpreter joins that non-daemon thread at exit. Reproduced here without timing: a
    length header for 1000 bytes and 3 bytes of them written into the result pipe by hand.
    Without the fix in terminate_pool the child process never exits."""
    script = tmp_path / "stuck.py"
    script.write_text(
        "import os, struct, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from hydraulic_ftc.interrupts import terminate_pool\n"
        "ex = ProcessPoolExecutor(max_workers=1)\n"
        "ex.submit(int, 1).result()\n"
        "manager = ex._executor_manager_thread\n"
        "os.write(ex._result_queue._writer.fileno(), struct.pack('!i', 1000) + b'abc')\n"
        "time.sleep(0.5)\n"
        "terminate_pool(ex)\n"
        "print('stuck' if manager.is_alive() else 'free', flush=True)\n")
    proc = subprocess.Popen([sys.executable, str(script)], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("the interpreter waited for the stuck manager thread at exit")
    assert out.strip() == "stuck", (out, err)  # the situation was reproduced
    assert proc.returncode == 0, err
