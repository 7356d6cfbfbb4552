"""End to end in real time: `hftc rig run` spawns the virtual bench process and runs a short
trajectory over loopback UDP; the recording survives SIGTERM; the bench's watchdog closes the
valves when the commands stop. No timing assertions (timing is in bench/bench_rig.py): the
latch thresholds of the runs here are wide so a loaded machine cannot trip them.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hydraulic_ftc.cli_rig import free_udp_port
from hydraulic_ftc.rig import protocol as pr
from hydraulic_ftc.rig.recorder import read_parquet

TOLERANT = """
[limits]
command_limit_samples = 500
late_window_max = 1000
late_trip_ms = 2000.0
lost_periods_max = 2000
"""


def _cmd(tmp_path, out, duration):
    st = tmp_path / "settings.toml"
    st.write_text(TOLERANT)
    return [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "run",
            "--scenario", "nominal", "--duration", str(duration), "--record", str(out),
            "--settings", str(st), "--bench-port", str(free_udp_port()),
            "--listen-port", str(free_udp_port())]


def _env():
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), "..", "src")
    env["PYTHONPATH"] = os.path.abspath(src) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _check_files(out):
    from nptdms import TdmsFile

    doc = json.loads((out / "summary.json").read_text())
    d = read_parquet(out / "recording.parquet")
    n = len(d["seq"])
    assert n == doc["samples_recorded"] == doc["samples_run"] > 0
    np.testing.assert_array_equal(d["seq"], np.arange(n))  # every sample, no gaps
    tdms = TdmsFile.read(out / "recording.tdms")
    assert {g.name for g in tdms.groups()} == {"system", "measurements", "commands",
                                                "estimates"}
    np.testing.assert_array_equal(tdms["system"]["seq"][:], d["seq"])
    np.testing.assert_array_equal(tdms["measurements"]["x_meas"][:], d["x_meas"])
    assert tdms["measurements"]["p1_meas"].properties["unit_string"] == "SI"
    return doc, d


def test_rig_run_end_to_end(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(_cmd(tmp_path, out, 8.0), env=_env(), capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    doc, d = _check_files(out)
    assert not doc["latches"] and doc["final_mode"] == "armed"
    tr = doc["tracking"]
    assert tr["position_is_true"] and tr["trajectory_completed_s"] == pytest.approx(8.0)
    # It tracks. The reference is a 35 mm sine (RMS 24.7 mm); the simulator's nominal sine
    # (hftc simulate, 8 s) gives RMS 0.153 mm, median |e| 0.145 mm. A loop stalled by a
    # loaded machine for 100 ms lets the bench watchdog close the valves, which adds up to
    # v_ref * 100 ms = 11 mm for a moment: measured in CI, RMS 1.07 mm with median 0.15 mm.
    # So the median carries the tight bound and the RMS a loose one that an untracked or
    # unstable loop still fails.
    assert tr["median_abs_position_error_mm"] < 0.4
    assert tr["rms_position_error_mm"] < 3.0
    # the same figure over the samples no stall disturbed (rig.commands.undisturbed_mask)
    und = tr["undisturbed"]
    assert 0.0 <= und["fraction_of_trajectory"] <= 1.0
    if und["fraction_of_trajectory"] > 0.1:
        assert und["median_abs_mm"] < 0.4, und
    # the measurements came over UDP from the bench process, commands went back
    moving = d["mode"] == 2
    assert np.all(d["enable"][moving] == 1) and np.max(np.abs(d["u_t_v"][moving])) > 0.5
    assert np.max(d["echo_seq"]) > 0.9 * len(d["seq"])
    log = (out / "virtual_bench.log").read_text()
    assert "virtual bench on udp://" in log and '"ticks"' in log


def test_recording_survives_sigterm(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_cmd(tmp_path, out, 60.0), env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 300
        while time.monotonic() < end:  # until the trajectory is under way
            if (out / "recording.tdms").exists() and (out / "recording.tdms").stat().st_size > 4e6:
                break
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        text, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, text
    doc, d = _check_files(out)
    assert doc["run"]["signal"] == "SIGTERM"
    assert d["enable"][-1] == 1 or d["mode"][-1] in (2, 3)  # it was stopped while running


def _serve_bench(port, peer):
    from hydraulic_ftc.rig.virtual_bench import serve

    box = {}
    th = threading.Thread(target=lambda: box.setdefault("srv", serve(
        None, "127.0.0.1", port, peer, noise=False, fifo_priority=None,
        ready=lambda s: box.setdefault("ready", s))), daemon=True)
    th.start()
    for _ in range(600):
        if "ready" in box:
            return box["ready"], th
        time.sleep(0.05)
    raise AssertionError("bench did not start")


def test_bench_watchdog_closes_valves_when_commands_stop():
    import socket

    from hydraulic_ftc.rig.virtual_bench import control

    bport, rport = free_udp_port(), free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", rport))
    rx.settimeout(2.0)
    srv, th = _serve_bench(bport, ("127.0.0.1", rport))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for seq in range(1, 301):  # 5 V on the test valve, enabled, for ~0.3 s
            tx.sendto(pr.pack(pr.KIND_CMD, seq, 0, flags=pr.FLAG_ENABLE, volts=[5.0, 0.0]),
                      ("127.0.0.1", bport))
            time.sleep(0.001)
        # then silence (the runtime "killed"): the bench reports the watchdog by itself
        seen = []
        t_end = time.monotonic() + 5
        while time.monotonic() < t_end:
            m = pr.unpack(rx.recv(256))
            seen.append((m.fields["echo_seq"], m.fields["status"] & pr.ST_WATCHDOG))
            if m.fields["status"] & pr.ST_WATCHDOG and m.fields["echo_seq"] == 300:
                break
        assert seen[-1] == (300, pr.ST_WATCHDOG)
        st = control({"op": "status"}, ("127.0.0.1", bport))
        assert st["watchdog_active"] and st["watchdog_trips"] >= 1
        # the rod moved while commanded (the plant ran), and nearly stops once closed
        # (what remains is valve leakage: C.2.1)
        s1 = control({"op": "status"}, ("127.0.0.1", bport))
        time.sleep(0.2)
        s2 = control({"op": "status"}, ("127.0.0.1", bport))
        v_open = s1["x_m"] / 0.3
        v_closed = (s2["x_m"] - s1["x_m"]) / (s2["plant_time_s"] - s1["plant_time_s"])
        assert s1["x_m"] > 5e-3 and abs(v_closed) < 0.1 * v_open
        # fault injection while it runs, validated with the field's name
        rep = control({"op": "fault", "set": {"internal_leak_mm2": 1.5}}, ("127.0.0.1", bport))
        assert rep["ok"] and rep["faults"]["internal_leak_mm2"] == pytest.approx(1.5)
        bad = control({"op": "fault", "set": {"air_ratio": 2.0}}, ("127.0.0.1", bport))
        assert not bad["ok"] and "air_ratio" in bad["error"]
    finally:
        control({"op": "shutdown"}, ("127.0.0.1", bport))
        th.join(timeout=10)
        rx.close()
        tx.close()


def test_a_runtime_never_takes_or_stops_another_runs_bench():
    """Found by running two `hftc rig run` at once on the default ports: the second saw the
    first's bench answer, used it, and shut it down at its end (the first run then latched
    "lost datagrams"). Now a spawned bench must answer with its own pid, a foreign one is
    refused by name, and it is never sent a shutdown."""
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.rig.bench_process import stop_bench, wait_bench
    from hydraulic_ftc.rig.virtual_bench import control

    bport, rport = free_udp_port(), free_udp_port()
    srv, th = _serve_bench(bport, ("127.0.0.1", rport))  # "another run's" bench
    ours = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        addr = ("127.0.0.1", bport)
        assert control({"op": "status"}, addr)["pid"] == os.getpid()
        with pytest.raises(ConfigError, match="another virtual bench"):
            wait_bench(ours, addr, timeout_s=10)
        stop_bench(ours, addr)  # stops our child ...
        assert ours.poll() is not None
        assert srv.running and control({"op": "status"}, addr)["pid"] == os.getpid()  # ... only
        # and the CLI picks private ports for a bench it spawns
        from hydraulic_ftc.cli_rig import _settings
        from hydraulic_ftc.rig.settings import Link

        st = _settings(None, None, None, False, spawn=True)
        assert st.link.bench_port != Link().bench_port
        assert st.link.listen_port != Link().listen_port
        assert _settings(None, 50001, None, False, spawn=True).link.bench_port == 50001
        assert _settings(None, None, None, False).link.bench_port == Link().bench_port
    finally:
        if ours.poll() is None:
            ours.kill()
        control({"op": "shutdown"}, ("127.0.0.1", bport))
        th.join(timeout=10)


def test_undisturbed_mask_leaves_out_half_a_second_after_a_stall():
    """rig.commands.undisturbed_mask: a sample counts when nothing in the preceding 0.5 s was
    late by more than 3 ms, a bench stall (health bit 4) or a bench-watchdog closure (bit 2);
    samples outside the trajectory (mode != 2 or traj_t < 0) never count."""
    from hydraulic_ftc.rig.commands import undisturbed_mask, undisturbed_tracking

    n = 3000
    d = {"mode": np.full(n, 2.0), "traj_t": (np.arange(n) - 100) * 1e-3,
         "health": np.ones(n), "lateness": np.full(n, 2e-4),
         "x": np.zeros(n), "x_meas": np.zeros(n), "x_ref": np.zeros(n)}
    d["lateness"][1000] = 0.03  # one 30 ms late wake-up
    d["health"][2000] = 1 + 4  # one bench stall
    d["x"][1000:1500] = 1e-3  # 1 mm error only while disturbed
    ok = undisturbed_mask(d)
    assert not ok[:100].any()  # before the trajectory
    assert ok[100:1000].all() and not ok[1000:1500].any() and ok[1500:2000].all()
    assert not ok[2000:2500].any() and ok[2500:].all()
    tr = undisturbed_tracking(d)
    assert tr["rms_mm"] == 0.0 and tr["median_abs_mm"] == 0.0
    assert tr["rms_disturbed_mm"] == pytest.approx(np.sqrt(0.5))  # 500 of 1000 samples at 1 mm
    assert tr["fraction_of_trajectory"] == pytest.approx(1900 / 2900)
