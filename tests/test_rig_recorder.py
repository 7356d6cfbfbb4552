"""The recorder's writer process (issue 9: "a ring buffer drained by a writer outside the
loop"; the recording must survive a stop, a fault and a signal).

Rows are published the way the loop does it (row first, then ``head``); the files must hold
every published row exactly once, in order, also when the runtime process is killed with
SIGKILL (the writer then finishes both files itself), and the shared ring file must not be
left behind in /dev/shm.
"""

import glob
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig.recorder import Recorder, read_parquet


def _publish(rec, k0, n):
    cap = rec.ring.shape[0]
    for k in range(k0, k0 + n):
        row = rec.ring[k % cap]
        row[:] = 0.0
        row[cl.C_SEQ] = k
        row[cl.COL["x_meas"]] = 1e-3 * k
        rec.head[0] = k + 1


def _rings():
    return set(glob.glob("/dev/shm/hftc-ring-*"))


def test_writer_process_writes_every_row_in_order(tmp_path):
    from nptdms import TdmsFile

    before = _rings()
    rec = Recorder(tmp_path, capacity=1000, flush_s=0.02, block_rows=100,
                   meta={"sample_period_s": 0.001}).start()
    assert rec.writer == "process"
    n = 0
    for _ in range(25):  # 25 x 300 rows through a 1000-row ring: it must keep up
        while rec.head[0] - rec.tail[0] > 600:
            time.sleep(0.005)
        _publish(rec, n, 300)
        n += 300
    res = rec.close()
    assert res == {"rows_written": n, "first_seq": 0, "last_seq": n - 1, "seq_gaps": 0,
                   "rows_not_recorded": 0, "rows_dropped": 0, "stopped": None,
                   "error": None}
    d = read_parquet(tmp_path / "recording.parquet")
    np.testing.assert_array_equal(d["seq"], np.arange(n))
    np.testing.assert_allclose(d["x_meas"], 1e-3 * np.arange(n))
    t = TdmsFile.read(tmp_path / "recording.tdms")
    np.testing.assert_array_equal(t["system"]["seq"][:], np.arange(n))
    assert _rings() <= before  # the shared ring file is gone


def test_writer_ignores_sigint_until_told_to_stop(tmp_path):
    rec = Recorder(tmp_path, capacity=1000, flush_s=0.02).start()
    _publish(rec, 0, 500)
    os.kill(rec._proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    time.sleep(0.2)
    assert rec._proc.is_alive()
    _publish(rec, 500, 200)
    assert rec.close()["rows_written"] == 700
    assert len(read_parquet(tmp_path / "recording.parquet")["seq"]) == 700


KILLED = """
import os, signal, sys, time
from hydraulic_ftc.rig.recorder import Recorder
from hydraulic_ftc.rig import columns as cl
rec = Recorder(sys.argv[1], capacity=5000, flush_s=0.05).start()
for k in range(3000):
    rec.ring[k, cl.C_SEQ] = k
    rec.head[0] = k + 1
print(rec._proc.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_recording_survives_sigkill_of_the_runtime(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "src"))
    before = _rings()
    p = subprocess.run([sys.executable, "-c", KILLED, str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == -signal.SIGKILL, p.stderr
    pid = int(p.stdout.split()[0])
    end = time.monotonic() + 60
    while time.monotonic() < end:  # the orphaned writer finishes on its own
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the writer process did not finish after the runtime was killed")
    d = read_parquet(tmp_path / "recording.parquet")  # footer written: readable
    np.testing.assert_array_equal(d["seq"], np.arange(3000))
    assert _rings() <= before


def test_thread_writer_kept_for_in_memory_recordings(tmp_path):
    rec = Recorder(None, capacity=100, keep=True).start()
    assert rec.writer == "thread"
    _publish(rec, 0, 50)
    assert rec.close()["rows_written"] == 50
    np.testing.assert_array_equal(rec.data()["seq"], np.arange(50))
    with pytest.raises(ValueError, match="writer"):
        Recorder(None, capacity=10, writer="process")
