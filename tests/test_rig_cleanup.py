"""Issue 20 ("safe to leave running"), the rig's part: nothing orphaned, nothing leaked,
bounded recordings, the truth in the summary, bad input refused before anything starts.

The process tests start a real ``hftc rig run`` (virtual bench, short trajectory); the
recording tests run the loop against the in-process plant on a free-running clock.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hydraulic_ftc.cli import app
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig import recorder as rc
from hydraulic_ftc.rig.commands import Runtime
from hydraulic_ftc.rig.controller import ControllerChoice
from hydraulic_ftc.rig.loop import FreeClock, SyncBackend
from hydraulic_ftc.rig.settings import RigSettings, load_settings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant

runner = CliRunner()
BENCH = load_bench()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (dead, not yet reaped by its new parent) is gone for our purpose
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return False


def _rings() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("hftc-ring-*")} if Path(
        "/dev/shm").is_dir() else set()


def _start_run(tmp_path, *args) -> tuple[subprocess.Popen, Path]:
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "xdg"))
    (tmp_path / "xdg").mkdir(exist_ok=True)
    rec = tmp_path / "rec"
    proc = subprocess.Popen(
        [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "run",
         "--duration", "20", "--record", str(rec), *args],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    proc.record = rec
    return proc, tmp_path / "xdg" / "hftc"


def _bench_child(proc, timeout_s=240.0) -> int:
    """The pid of the run's virtual bench (its child running `rig virtual-bench`), once the
    loop runs (the recording has its first block)."""
    end = time.monotonic() + timeout_s
    pid = None
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stdout.read()
        if pid is None:
            try:
                kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
            except OSError:
                kids = []
            for k in kids:
                try:
                    if b"virtual-bench" in Path(f"/proc/{k}/cmdline").read_bytes():
                        pid = int(k)
                except OSError:
                    pass
        tdms = proc.record / "recording.tdms"
        if pid is not None and tdms.is_file() and tdms.stat().st_size > 0:
            return pid
        time.sleep(0.2)
    raise AssertionError("the run's bench and loop did not start")


def test_kill9_of_rig_run_leaves_no_bench_and_no_ring(tmp_path):
    """Issue 20 "nothing orphaned": SIGKILL of `hftc rig run` left its virtual bench running
    (SCHED_FIFO, parent 1), and a killed run its ring in /dev/shm."""
    before = _rings()
    proc, _ = _start_run(tmp_path)
    try:
        bench_pid = _bench_child(proc)
        assert _alive(bench_pid)
        proc.kill()
        proc.wait(10)
        end = time.monotonic() + 10
        while _alive(bench_pid) and time.monotonic() < end:
            time.sleep(0.1)
        assert not _alive(bench_pid), "the virtual bench outlived its runtime"
        assert _rings() - before == set(), "a ring file was left in /dev/shm"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_sigterm_summary_tells_the_truth_and_bench_control_finds_the_bench(tmp_path):
    """Issue 20: the summary of a SIGTERM'd `rig run` said final_mode "running"; and
    `hftc rig bench-control` could not find the bench `rig run` started on private ports
    (now it reads the address the run published, without --address)."""
    proc, _ = _start_run(tmp_path)
    try:
        bench_pid = _bench_child(proc)
        env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "xdg"))
        st = subprocess.run([sys.executable, "-c", "from hydraulic_ftc.cli import app; app()",
                             "rig", "bench-control", "status"], env=env, capture_output=True,
                            text=True, timeout=60)
        assert st.returncode == 0, st.stdout + st.stderr
        assert json.loads(st.stdout)["pid"] == bench_pid
        end = time.monotonic() + 120
        tdms = tmp_path / "rec" / "recording.tdms"
        while time.monotonic() < end and tdms.stat().st_size < 3_000_000:
            time.sleep(0.5)  # until the trajectory is under way
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, out
    doc = json.loads((tmp_path / "rec" / "summary.json").read_text())
    assert doc["final_mode"] == "interrupted"
    assert doc["mode_at_exit"] in ("running", "stopping", "armed")
    assert "SIGTERM" in doc["stop_reason"]


def test_ring_has_no_name_in_dev_shm(tmp_path):
    """Issue 20: a `rig run` that failed before its writer started (e.g. the bench refused
    its seed) left its 26 MB ring in /dev/shm; now the file is unlinked as it is made."""
    before = _rings()
    r = rc.Recorder(tmp_path / "r", capacity=2000, writer="process")
    try:
        assert _rings() - before == set()
        r.ring[0, cl.C_SEQ] = 0.0
        r.head[0] = 1
        r.start()
        res = r.close()
        assert res["rows_written"] == 1
    finally:
        r.close()
    assert _rings() - before == set()


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="rings are made in /dev/shm only "
                    "where it exists (Linux); elsewhere there is nothing to sweep")
def test_stale_rings_of_dead_runs_are_swept():
    """Issue 20: rings left in /dev/shm by killed or failed runs (of versions that named
    them until the writer started) are removed by the next recorder; one in use stays."""
    import tempfile

    stale = tempfile.mkstemp(prefix="hftc-ring-", suffix=".f64", dir="/dev/shm")
    held = tempfile.mkstemp(prefix="hftc-ring-", suffix=".f64", dir="/dev/shm")
    os.close(stale[0])
    old = time.time() - 3600
    try:
        for p in (stale[1], held[1]):
            os.utime(p, (old, old))
        gone = rc.sweep_stale_rings()
        assert stale[1] in gone and not os.path.exists(stale[1])
        assert os.path.exists(held[1])  # this process has it open
    finally:
        os.close(held[0])
        for p in (stale[1], held[1]):
            if os.path.exists(p):
                os.unlink(p)


def test_ring_seconds_is_bounded(tmp_path):
    """Issue 20: `ring_seconds = 1e9` made an 864 TB sparse file in /dev/shm."""
    p = tmp_path / "s.toml"
    p.write_text("[recording]\nring_seconds = 1e9\n")
    with pytest.raises(ConfigError, match="recording.ring_seconds"):
        load_settings(p)
    with pytest.raises(ConfigError, match="ring_seconds"):  # more than /dev/shm can hold
        rc.shm_ring(10**12)


def _one_line_exit2(args, *names):
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    text = " ".join(r.output.split())  # one message (rich wraps it at the width)
    assert "Traceback" not in text and text.count("error:") == 1, text
    assert text.startswith("error:"), text
    for n in names:
        assert n in text, text
    return text


@pytest.mark.parametrize("args,name", [
    (["--bench-port", "99999"], "--bench-port"),
    (["--listen-port", "0"], "--listen-port"),
    (["--after-latch-s", "nan"], "--after-latch-s"),
    (["--seed", "-1"], "--seed"),
    (["--max-record-mb", "-5"], "--max-record-mb"),
])
def test_rig_run_bad_options_exit_2_before_anything(tmp_path, args, name):
    """Issue 20: these gave a traceback (bench port), ran (nan), or failed late leaving
    files (seed -1: the bench's numpy refused it after the ring was made)."""
    before = _rings()
    out = tmp_path / "r"
    _one_line_exit2(["rig", "run", "--record", str(out), *args], name)
    assert not out.exists() and _rings() - before == set()


@pytest.mark.parametrize("option", ["--bench-port", "--listen-port"])
def test_rig_run_udp_port_in_use_says_so(tmp_path, option):
    """Issue 20 "a port in use must say so clearly": `--bench-port` of a port in use ended
    in "the virtual bench exited with code 2 (see virtual_bench.log)" after the build."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        _one_line_exit2(["rig", "run", "--record", str(tmp_path / "r"), option,
                         str(s.getsockname()[1])], option, "in use")
    finally:
        s.close()
    assert not (tmp_path / "r").exists()


def test_rig_serve_bad_options(tmp_path):
    """Issue 20: `rig serve --port 99999` said "port in use?", `--record-root` a file
    gave a traceback; a port in use must say so."""
    _one_line_exit2(["rig", "serve", "--port", "99999", "--record-root", str(tmp_path)],
                    "--port", "65535")
    f = tmp_path / "a_file"
    f.write_text("x")
    _one_line_exit2(["rig", "serve", "--record-root", str(f)], "--record-root", "file")
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        port = s.getsockname()[1]
        _one_line_exit2(["rig", "serve", "--port", str(port), "--record-root",
                         str(tmp_path / "rr")], "--port", "in use")
    finally:
        s.close()
    _one_line_exit2(["rig", "serve", "--seed", "-1", "--record-root", str(tmp_path / "rr")],
                    "--seed")
    assert not (tmp_path / "rr").exists()


# ---- bounded recordings -------------------------------------------------------------------


def _runtime(tmp_path, record_idle, **recording):
    st = RigSettings.model_validate({"timing": {"fifo_priority": None},
                                     "recording": {"writer": "thread", **recording}})
    return Runtime(BENCH, ControllerChoice(scenario="nominal", duration_s=2.0), st,
                   record_dir=tmp_path, backend=SyncBackend(VirtualPlant(BENCH, seed=1)),
                   clock=FreeClock(), record_idle=record_idle)


def _files_bytes(d: Path) -> int:
    return sum((d / n).stat().st_size for n in ("recording.tdms", "recording.parquet")
               if (d / n).exists())


def test_idle_serve_records_almost_nothing(tmp_path):
    """Issue 20 done-when: an hour of idle `rig serve` writes < 10 MB (it recorded ~65 MB
    per minute idle). 20 s idle, extrapolated to the hour; then an armed stretch is
    recorded, so the policy records what matters."""
    rt = _runtime(tmp_path / "idle", record_idle=False)
    rt.recorder.start()
    rt.loop.run(max_samples=20_000)  # 20 s of idle samples
    time.sleep(1.0)  # the writer's wake-ups
    idle_bytes = _files_bytes(tmp_path / "idle")
    assert idle_bytes * 180 < 10e6, idle_bytes  # 20 s -> 1 h
    assert rt.recorder._k[rc.K_SKIPPED] == 20_000
    rt.loop.submit("arm")
    rt.loop.run(max_samples=rt.loop.k + 3000)
    rt.recorder.close()
    from hydraulic_ftc.rig.recorder import read_parquet

    d = read_parquet(tmp_path / "idle" / "recording.parquet")
    assert len(d["seq"]) >= 2900 and np.all(d["mode"] == 1)  # the armed rows only
    # the same 20 s with --record-idle: every row (the old behaviour, by choice)
    rt2 = _runtime(tmp_path / "all", record_idle=True)
    rt2.run(max_samples=20_000, handle_signals=False)
    assert _files_bytes(tmp_path / "all") > 50 * max(idle_bytes, 1)


def test_idle_rig_serve_writes_almost_nothing_and_kill9_leaves_nothing(tmp_path):
    """Issue 20 done-when, on the real server: 20 s of an idle `hftc rig serve` (it wrote
    ~65 MB per minute idle) extrapolated to an hour stay under 10 MB; then `kill -9` of the
    server leaves no bench process and no ring in /dev/shm."""
    before = _rings()
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "xdg"))
    (tmp_path / "xdg").mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "serve",
         "--port", "0", "--record-root", str(tmp_path / "rec")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 240
        line = ""
        while "panel:" not in line and time.monotonic() < end:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "rig serve ended"
        assert "panel:" in line
        kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        bench = [int(k) for k in kids
                 if b"bench_child" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(bench) == 1
        session = next((tmp_path / "rec").iterdir())

        def size():
            return sum(p.stat().st_size for p in session.glob("recording.*"))

        s0 = size()
        time.sleep(20.0)
        grown = size() - s0
        assert grown * 180 < 10e6, grown  # 20 s -> 1 h
        proc.kill()
        proc.wait(10)
        end = time.monotonic() + 10
        while _alive(bench[0]) and time.monotonic() < end:
            time.sleep(0.1)
        assert not _alive(bench[0]), "the bench outlived rig serve"
        assert _rings() - before == set()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_summary_of_a_session_that_stayed_idle(tmp_path):
    """An idle-only `rig serve` session records no rows; its summary must still be written
    (timing of nothing, no tracking), not fail on empty arrays."""
    from hydraulic_ftc.rig.commands import summary
    from hydraulic_ftc.rig.recorder import read_parquet

    rt = _runtime(tmp_path, record_idle=False)
    info = rt.run(max_samples=3000, handle_signals=False)
    doc = summary(read_parquet(tmp_path / "recording.parquet"), rt, info)
    assert doc["samples_recorded"] == 0 and doc["samples_run"] == 3000
    assert doc["recording"]["rows_not_recorded"] == 3000 and "tracking" not in doc
    assert doc["final_mode"] == "idle" and doc["sequence_gaps"] == 0


def _until_fault(lp) -> bool:
    """Stop at the latch; give the writer (waking every 0.25 s) wall time meanwhile."""
    if lp.k % 500 == 0:
        time.sleep(0.01)
    return lp.mode == "fault"


def test_size_limit_latches_recording_limit(tmp_path):
    """Issue 20 "bounded": no cap before; now reaching recording.max_mb latches with the
    reason and the writer stops (the run ends cleanly, files readable)."""
    rt = _runtime(tmp_path, record_idle=True, max_mb=1.0)
    rt.loop.run(max_samples=50)
    rt.loop.submit("arm")
    info = rt.run(max_samples=25_000, until=_until_fault, handle_signals=False)
    assert rt.loop.mode == "fault"
    assert rt.loop.latches[0]["reason"] == "recording limit"
    assert rt.status()["latch_reason"] == "recording limit"
    assert info["recording"]["stopped"] == "recording limit"
    assert _files_bytes(tmp_path) < 1e6 + 4e6  # one block over at worst


def test_disk_space_latches_before_the_disk_is_full(tmp_path, monkeypatch):
    """Issue 20: no disk-space check; now the writer stops before the file system's free
    space falls under recording.min_free_mb and the loop latches "disk space"."""
    rt = _runtime(tmp_path, record_idle=True, min_free_mb=100.0)
    rt.loop.run(max_samples=50)
    rt.loop.submit("arm")
    monkeypatch.setattr(rc, "free_bytes", lambda p: 50e6)  # the disk is nearly full now
    info = rt.run(max_samples=25_000, until=_until_fault, handle_signals=False)
    assert rt.loop.mode == "fault" and rt.loop.latches[0]["reason"] == "disk space"
    assert info["recording"]["stopped"] == "disk space"
    # and at start: too little free space is an error naming the setting
    with pytest.raises(ConfigError, match="recording.min_free_mb"):
        _runtime(tmp_path / "b", record_idle=True)


def test_play_does_not_stall_the_bench(monkeypatch):
    """Issue 20: the README's first `rig run` latched on "lost datagrams at 0.244 s": the
    virtual bench built the scenario's schedule (30-40 ms) inside its 1 kHz loop when the
    run started. Now it is built in a thread and the loop goes on."""
    import socket

    from hydraulic_ftc.rig import virtual_bench as vb

    def slow(*a, **k):
        time.sleep(0.5)
        return np.zeros((10, 10))

    monkeypatch.setattr(vb, "scenario_plant_schedule", slow)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        srv = vb.BenchServer(VirtualPlant(BENCH, seed=1), sock, ("127.0.0.1", 9))
        t = time.perf_counter()
        rep = srv._op("play", {"scenario": "leakage", "delay_s": 0.0})
        assert time.perf_counter() - t < 0.2 and rep["accepted"]
        end = time.monotonic() + 5
        while srv.play is None and time.monotonic() < end:
            time.sleep(0.05)
        assert srv.play is not None
    finally:
        sock.close()
