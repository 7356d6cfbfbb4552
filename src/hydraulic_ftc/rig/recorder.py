"""Lossless recording: a preallocated ring buffer filled by the loop, drained by a writer.

The loop writes row ``k % capacity`` and then publishes ``head = k + 1``; the writer copies
rows ``tail .. head`` out, advances ``tail`` and appends them to

* ``recording.tdms`` (npTDMS; groups ``system``, ``measurements``, ``commands``,
  ``estimates`` as the thesis's FIFO, E.1.2; the run's metadata as root properties), one
  segment per block, so the file is readable up to the last block even if the process dies;
* ``recording.parquet`` (pyarrow; one row group per block, units in the field metadata); its
  footer is written on :meth:`Recorder.close`, which the runtime calls after a normal stop,
  after a latch and on SIGINT/SIGTERM.

Where the writer runs (``writer=``):

* ``"process"`` (the default when writing files): the ring and its counters live in a
  memory-mapped file under ``/dev/shm`` shared with a writer *process* (spawned; it ignores
  SIGINT/SIGTERM and stops when told or when the runtime process is gone, after writing
  everything published). Converting and compressing blocks then never holds the loop's
  interpreter lock (GIL): with a writer thread, every block write was a pause of the 1 kHz
  loop. If the runtime is killed (SIGKILL), the writer still writes what was published and
  closes both files.
* ``"thread"``: the same drain in a thread of this process (used without files, for tests
  that keep every row in memory, ``keep=True``).

The loop never waits for the writer: if the ring were ever full the loop latches (reason
"recorder overflow") rather than overwrite a row that was not written. The counters are
published in program order (row first, then ``head``); x86's store ordering makes that safe
between processes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig.modes import Mode

# the int64 counters shared with the writer (after the ring in the shared file)
K_HEAD = 0  # rows published by the loop
K_TAIL = 1  # rows taken by the writer
K_WRITTEN = 2  # rows in the files
K_GAPS = 3  # sequence-number gaps seen by the writer
K_FAULT = 4  # why the writer stopped writing (FAULT_*); the loop latches on it
K_SKIPPED = 5  # rows not written by the recording policy (idle, long fault)
K_DROPPED = 6  # rows taken but not written after the writer stopped (disk space, limit)
N_COUNTERS = 8

FAULT_NONE, FAULT_DISK, FAULT_LIMIT, FAULT_ERROR = 0, 1, 2, 3
# the latch's display text when the writer stops (the supervisor's code 12, "external")
FAULT_TEXT = {FAULT_DISK: "disk space", FAULT_LIMIT: "recording limit",
              FAULT_ERROR: "recorder error"}
MODE_IDLE, MODE_FAULT = int(Mode.IDLE), int(Mode.FAULT)  # the "mode" column's numbers


def free_bytes(path: Path) -> int:
    """Free space for this user on the file system holding ``path`` (or its parent)."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    st = os.statvfs(p)
    return st.f_bavail * st.f_frsize


@dataclasses.dataclass(frozen=True)
class Policy:
    """What the writer writes (issue 20: ``hftc rig serve`` wrote ~65 MB/min while idle).

    ``record_idle``: rows of the idle mode too (``hftc rig run``: yes; ``rig serve``: only
    when asked, ``--record-idle``); ``fault_s``: a latched run is recorded this long after
    the latch, then no more until the mode changes; ``max_bytes``: the two files together at
    most (one block, ~2 s, over at worst), then the writer stops and the loop latches
    ("recording limit"); ``min_free_bytes``: before each block the file system must keep
    this much free after it, else the writer stops and the loop latches ("disk space")."""

    record_idle: bool = True
    fault_s: float | None = None
    max_bytes: float | None = None
    min_free_bytes: float | None = None


class _Drain:
    """Takes published rows out of the ring and appends them to the files (any host)."""

    def __init__(self, ring: np.ndarray, counters: np.ndarray, outdir: Path | None,
                 tdms: bool, parquet: bool, meta: dict, block_rows: int, keep: bool,
                 policy: Policy | None = None):
        self.policy = policy or Policy()
        self._last_active_seq = -np.inf  # seq of the newest row neither idle nor fault
        self.ring = ring
        self.k = counters
        self.outdir = outdir
        self.meta = meta
        self.block_rows = block_rows
        self.keep = keep
        self.blocks: list[np.ndarray] = []
        self.first_seq: int | None = None
        self.last_seq: int | None = None
        self.error: str | None = None
        self.paths: dict[str, Path] = {}
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self._tdms = None
        self._pq = None
        self._want_tdms = tdms and outdir is not None
        self._want_pq = parquet and outdir is not None

    def open(self) -> None:
        if self.outdir is None:
            return
        self.outdir.mkdir(parents=True, exist_ok=True)
        if self._want_tdms:
            from nptdms import TdmsWriter

            self.paths["tdms"] = self.outdir / "recording.tdms"
            self._tdms = TdmsWriter(str(self.paths["tdms"]))
            self._tdms.open()
            self._tdms_first = True
        if self._want_pq:
            import pyarrow as pa
            import pyarrow.parquet as pq

            fields = [pa.field(n, pa.float64(), metadata={"unit": u, "group": g,
                                                          "description": d})
                      for n, u, g, d in cl.SPEC]
            self._schema = pa.schema(fields, metadata={"hydraulic_ftc": json.dumps(
                self.meta, default=str)})
            self.paths["parquet"] = self.outdir / "recording.parquet"
            self._pq = pq.ParquetWriter(str(self.paths["parquet"]), self._schema)

    def _stop_writing(self, why: int, text: str) -> None:
        self.k[K_FAULT] = why
        self.error = self.error or text

    def write_block(self, block: np.ndarray) -> None:
        if block.shape[0] == 0:
            return
        pol = self.policy
        if self.outdir is not None and pol.min_free_bytes is not None:
            need = block.nbytes * 2 + pol.min_free_bytes  # both files, uncompressed at worst
            free = free_bytes(self.outdir)
            if free < need:
                self._stop_writing(FAULT_DISK, f"disk space: {free / 1e6:.0f} MB free on the "
                                   f"recording's file system, recording.min_free_mb is "
                                   f"{pol.min_free_bytes / 1e6:.0f}; the recording stopped")
                self.k[K_DROPPED] += block.shape[0]
                return
        if self.keep:
            self.blocks.append(block)
        if self._tdms is not None:
            from nptdms import ChannelObject, GroupObject, RootObject

            objs = []
            if self._tdms_first:
                objs.append(RootObject(properties={"hydraulic_ftc": json.dumps(
                    self.meta, default=str), "sample_period_s": self.meta.get(
                        "sample_period_s", 0.001)}))
                for g in ("system", "measurements", "commands", "estimates"):
                    objs.append(GroupObject(g))
            for i, (n, u, g, d) in enumerate(cl.SPEC):
                props = {"unit_string": u, "description": d} if self._tdms_first else {}
                objs.append(ChannelObject(g, n, np.ascontiguousarray(block[:, i]),
                                          properties=props))
            self._tdms.write_segment(objs)
            self._tdms_first = False
        if self._pq is not None:
            import pyarrow as pa

            arrays = [pa.array(block[:, i]) for i in range(cl.N_COLS)]
            self._pq.write_table(pa.Table.from_arrays(arrays, schema=self._schema))
        self.k[K_WRITTEN] += block.shape[0]
        if pol.max_bytes is not None and self.paths:
            size = sum(p.stat().st_size for p in self.paths.values() if p.exists())
            if size >= pol.max_bytes:
                self._stop_writing(FAULT_LIMIT, f"recording limit: the files reached "
                                   f"{size / 1e6:.0f} MB (recording.max_mb "
                                   f"{pol.max_bytes / 1e6:.0f}); the recording stopped")

    def _policy_rows(self, block: np.ndarray) -> np.ndarray:
        """The rows the policy writes (idle rows only if asked; a fault ``fault_s`` long)."""
        pol = self.policy
        if pol.record_idle and pol.fault_s is None:
            return block
        mode = block[:, cl.C_MODE]
        keep = np.ones(block.shape[0], dtype=bool)
        if not pol.record_idle:
            keep &= mode != MODE_IDLE
        if pol.fault_s is not None:
            seq = block[:, cl.C_SEQ]
            active = (mode != MODE_IDLE) & (mode != MODE_FAULT)
            last = np.maximum.accumulate(np.where(active, seq, -np.inf))
            last = np.maximum(last, self._last_active_seq)
            if active.any():
                self._last_active_seq = float(seq[active][-1])
            rows = pol.fault_s / float(self.meta.get("sample_period_s", 0.001))
            keep &= ~((mode == MODE_FAULT) & (seq - last > rows))
        n_skip = int(block.shape[0] - np.count_nonzero(keep))
        if n_skip:
            self.k[K_SKIPPED] += n_skip
            return block[keep]
        return block

    def take(self) -> None:
        """Copy the published rows out of the ring (checking sequence numbers)."""
        h = int(self.k[K_HEAD])
        t = int(self.k[K_TAIL])
        if h <= t:
            return
        cap = self.ring.shape[0]
        idx = np.arange(t, h) % cap
        block = self.ring[idx]  # a copy
        self.k[K_TAIL] = h
        seq = block[:, cl.C_SEQ]
        gaps = 0
        if self.first_seq is None:
            self.first_seq = int(seq[0])
        elif int(seq[0]) != self.last_seq + 1:
            gaps += 1
        gaps += int(np.count_nonzero(np.diff(seq) != 1.0))
        self.k[K_GAPS] += gaps
        self.last_seq = int(seq[-1])
        if self.k[K_FAULT] != FAULT_NONE:  # stopped writing: take (the loop goes on), drop
            self.k[K_DROPPED] += block.shape[0]
            return
        block = self._policy_rows(block)
        if block.shape[0]:
            self._pending.append(block)
            self._pending_rows += block.shape[0]

    def flush(self, force: bool = False) -> None:
        if self._pending and (force or self._pending_rows >= self.block_rows):
            block = np.concatenate(self._pending)
            self._pending = []
            self._pending_rows = 0
            # blocks of at most block_rows: the size limit and the disk check act
            # between them (one block over at worst, however long the writer slept)
            n = block.shape[0]
            step = max(self.block_rows, 1)
            for i in range(0, n, step):
                if self.k[K_FAULT] != FAULT_NONE:
                    self.k[K_DROPPED] += n - i
                    break
                self.write_block(block[i:i + step])

    def step(self) -> None:
        """One wake-up of the writer. After an error, a full disk or the size limit it
        stops writing (``K_FAULT`` says why; the loop latches on it, never silently) and
        only takes the rows, so that the loop runs on in the fault state."""
        try:
            self.take()
            if self.k[K_FAULT] == FAULT_NONE:
                self.flush()
        except Exception as e:
            self._stop_writing(FAULT_ERROR, f"{type(e).__name__}: {e}")

    def finish(self) -> None:
        """Everything published into the files, files closed."""
        try:
            self.take()
            if self.k[K_FAULT] == FAULT_NONE:
                self.flush(force=True)
        except Exception as e:
            self._stop_writing(FAULT_ERROR, f"{type(e).__name__}: {e}")
        for name in ("_tdms", "_pq"):
            f = getattr(self, name)
            if f is not None:
                try:
                    f.close()
                except Exception as e:
                    self.error = self.error or f"{type(e).__name__}: {e}"
                setattr(self, name, None)

    def result(self) -> dict:
        return {"rows_written": int(self.k[K_WRITTEN]), "first_seq": self.first_seq,
                "last_seq": self.last_seq, "seq_gaps": int(self.k[K_GAPS]),
                "rows_not_recorded": int(self.k[K_SKIPPED]),
                "rows_dropped": int(self.k[K_DROPPED]),
                "stopped": FAULT_TEXT.get(int(self.k[K_FAULT])), "error": self.error}


def ring_bytes(capacity: int) -> int:
    """Size of the shared ring file for ``capacity`` rows (ring + counters) [bytes]."""
    return (int(capacity) * cl.N_COLS + N_COUNTERS) * 8


class _Fd:
    """A file descriptor handed to the spawned writer (duplicated into it by
    multiprocessing, as it does for pipes); the file itself has no name any more."""

    def __init__(self, fd: int):
        self.fd = fd

    def __reduce__(self):
        from multiprocessing import reduction

        return _rebuild_fd, (reduction.DupFd(self.fd),)


def _rebuild_fd(dup) -> int:
    return dup.detach()


def _in_use(paths: set[str]) -> set[str]:
    """Those of ``paths`` some process has open or mapped (Linux ``/proc``)."""
    used: set[str] = set()
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            for fd in (proc / "fd").iterdir():
                try:
                    t = os.readlink(fd)
                except OSError:
                    continue
                if t in paths:
                    used.add(t)
            with open(proc / "maps", encoding="utf-8", errors="replace") as f:
                for line in f:
                    t = line.rstrip("\n").rpartition(" ")[2]
                    if t in paths:
                        used.add(t)
        except OSError:
            continue
    return used


def sweep_stale_rings(shm: str = "/dev/shm", min_age_s: float = 60.0) -> list[str]:
    """Remove ``hftc-ring-*`` files no process has open or mapped, older than ``min_age_s``
    (left by versions before issue 20, whose ring kept its name until the writer started);
    returns what was removed. Linux only (needs ``/proc``)."""
    if not (os.path.isdir(shm) and os.path.isdir("/proc/self/fd")):
        return []
    now = time.time()
    cand = set()
    for p in Path(shm).glob("hftc-ring-*.f64"):
        try:
            st = p.stat()
        except OSError:
            continue
        if st.st_uid == os.getuid() and now - st.st_mtime > min_age_s:
            cand.add(str(p))
    if not cand:
        return []
    gone = []
    for p in sorted(cand - _in_use(cand)):
        try:
            os.unlink(p)
            gone.append(p)
        except OSError:
            pass
    return gone


def shm_ring(capacity: int) -> int:
    """An open, already unlinked file of the ring's size under ``/dev/shm`` (its fd).

    The name exists only between ``mkstemp`` and ``unlink`` (microseconds): a killed or
    failed run leaves nothing there (issue 20: a ``rig run`` that failed before its writer
    started left a 26 MB ``hftc-ring-*`` each time). Rings such runs left are swept first
    (:func:`sweep_stale_rings`), then the free space is checked."""
    from hydraulic_ftc.errors import ConfigError

    shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
    if shm is not None:
        sweep_stale_rings(shm)
    need = ring_bytes(capacity)
    st = os.statvfs(shm or tempfile.gettempdir())
    free = st.f_bavail * st.f_frsize
    if need > free // 2:
        raise ConfigError(f"recording.ring_seconds: the ring needs {need / 1e6:.0f} MB in "
                          f"{shm or tempfile.gettempdir()}, {free / 1e6:.0f} MB are free "
                          "(use less than half of it: shorten ring_seconds)")
    fd, path = tempfile.mkstemp(prefix="hftc-ring-", suffix=".f64", dir=shm)
    try:
        os.unlink(path)
        os.ftruncate(fd, need)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _map(path, capacity: int, mode: str) -> tuple[np.memmap, np.ndarray, np.ndarray]:
    """Map the ring file (``path``: a name or an open file of the right size)."""
    mm = np.memmap(path, dtype=np.float64, mode=mode,
                   shape=(int(capacity) * cl.N_COLS + N_COUNTERS,))
    ring = mm[:int(capacity) * cl.N_COLS].reshape(int(capacity), cl.N_COLS)
    counters = mm[int(capacity) * cl.N_COLS:].view(np.int64)
    return mm, ring, counters


def _writer_main(fd: int, capacity: int, outdir: str, flush_s: float, tdms: bool,
                 parquet: bool, meta: dict, block_rows: int, conn,
                 policy: Policy | None = None) -> None:
    """The writer process: drain until told to stop or the runtime process is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runtime decides when to stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(5)  # below the loop (SCHED_OTHER writer, SCHED_FIFO loop where allowed)
    except OSError:
        pass
    with os.fdopen(fd, "r+b") as f:  # the ring's file, unlinked already (no name)
        mm, ring, counters = _map(f, capacity, "r+")
    drain = _Drain(ring, counters, Path(outdir), tdms, parquet, meta, block_rows, False,
                   policy)
    try:
        drain.open()
    except Exception as e:
        drain._stop_writing(FAULT_ERROR, f"{type(e).__name__}: {e}")
    try:
        conn.send({"ready": True, "paths": {k: str(v) for k, v in drain.paths.items()},
                   "error": drain.error})
    except (OSError, EOFError):
        pass
    while True:
        try:
            if conn.poll(flush_s):
                conn.recv()  # "stop"
                break
        except (EOFError, OSError):  # the runtime process is gone: write what it published
            break
        drain.step()
    drain.finish()
    try:
        conn.send(drain.result())
    except (OSError, EOFError):
        pass
    del ring, counters
    mm._mmap.close()


class Recorder:
    """The loop's ring (``ring``, ``head``, ``tail``) and its writer (see the module text)."""

    def __init__(self, outdir: str | Path | None, capacity: int, flush_s: float = 0.25,
                 tdms: bool = True, parquet: bool = True, meta: dict | None = None,
                 block_rows: int = 2000, keep: bool = False, writer: str = "auto",
                 policy: Policy | None = None):
        self.outdir = None if outdir is None else Path(outdir)
        if writer == "auto":
            writer = "process" if self.outdir is not None and not keep else "thread"
        if writer not in ("process", "thread"):
            raise ValueError(f"writer: 'process', 'thread' or 'auto', got {writer!r}")
        if writer == "process" and (self.outdir is None or keep):
            raise ValueError("writer: a writer process needs an output folder and keep=False")
        self.writer = writer
        self.policy = policy or Policy()
        if self.outdir is not None and self.policy.min_free_bytes is not None:
            free = free_bytes(self.outdir)
            if free < self.policy.min_free_bytes:
                from hydraulic_ftc.errors import ConfigError

                raise ConfigError(f"recording.min_free_mb: {free / 1e6:.0f} MB free on the "
                                  f"file system of {self.outdir}, the recording needs "
                                  f"{self.policy.min_free_bytes / 1e6:.0f} MB kept free")
        self.capacity = int(capacity)
        self.flush_s = flush_s
        self.block_rows = block_rows
        self.meta = meta or {}
        self.keep = keep
        self._tdms, self._parquet = tdms, parquet
        self.spare = np.zeros((1, cl.N_COLS))
        self.paths: dict[str, Path] = {}
        self._result: dict | None = None
        self._proc = None
        self._conn = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._fd = None
        if writer == "process":
            self._fd = shm_ring(capacity)  # no name in /dev/shm: nothing left on any exit
            with os.fdopen(os.dup(self._fd), "r+b") as f:
                self._mm, self.ring, self._k = _map(f, capacity, "r+")
            self._drain = None
        else:
            self.ring = np.zeros((self.capacity, cl.N_COLS))
            self._k = np.zeros(N_COUNTERS, dtype=np.int64)
            self._drain = _Drain(self.ring, self._k, self.outdir, tdms, parquet, self.meta,
                                 block_rows, keep, self.policy)
        self.ring.fill(0.0)  # touch every page now, not in the 1 kHz loop
        self.head = self._k[K_HEAD:K_HEAD + 1]  # views: the loop writes head, reads tail
        self.tail = self._k[K_TAIL:K_TAIL + 1]
        self.fault = self._k[K_FAULT:K_FAULT + 1]  # the loop latches when it is set

    @property
    def rows_written(self) -> int:
        return int(self._k[K_WRITTEN])

    @property
    def seq_gaps(self) -> int:
        return int(self._k[K_GAPS])

    @property
    def error(self) -> str | None:
        if self._drain is not None:
            return self._drain.error
        return None if self._result is None else self._result.get("error")

    @property
    def blocks(self) -> list[np.ndarray]:
        return [] if self._drain is None else self._drain.blocks

    # ---- start / stop ----
    def start(self) -> Recorder:
        if self.writer == "thread":
            self._drain.open()
            self.paths = self._drain.paths
            self._thread = threading.Thread(target=self._run, name="hftc-recorder",
                                            daemon=True)
            self._thread.start()
            return self
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_writer_main, name="hftc-recorder", daemon=False,
                                 args=(_Fd(self._fd), self.capacity, str(self.outdir),
                                       self.flush_s, self._tdms, self._parquet, self.meta,
                                       self.block_rows, child, self.policy))
        self._proc.start()
        child.close()
        os.close(self._fd)  # the writer has its own copy; the mapping keeps the memory
        self._fd = None
        self._conn = parent
        hello = self._recv(60.0)
        if hello is None:
            self._kill()
            raise RuntimeError("the recorder's writer process did not start")
        self.paths = {k: Path(v) for k, v in hello.get("paths", {}).items()}
        if hello.get("error"):
            self._result = {"error": hello["error"]}
        return self

    def _recv(self, timeout: float):
        try:
            if self._conn.poll(timeout):
                return self._conn.recv()
        except (EOFError, OSError):
            pass
        return None

    def _kill(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5)

    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            self._drain.step()

    def close(self) -> dict:
        """Drain everything published, close the files; returns counts."""
        if self.writer == "thread":
            self._stop.set()
            if self._thread is not None:
                self._thread.join()
            self._drain.finish()
            return self._drain.result()
        if self._fd is not None:  # never started: the memory goes with the mapping
            os.close(self._fd)
            self._fd = None
        if self._result is not None and "rows_written" in self._result:
            return self._result  # closed before
        res = None
        if self._proc is not None:
            try:
                self._conn.send("stop")
            except (OSError, EOFError):
                pass
            res = self._recv(300.0)
            self._proc.join(30)
            self._kill()
            self._conn.close()
            self._proc = None
        if res is None:
            err = (self._result or {}).get("error") or "the writer process ended without a report"
            res = {"rows_written": self.rows_written, "first_seq": None, "last_seq": None,
                   "seq_gaps": self.seq_gaps, "error": err}
        self._result = res
        return res

    def data(self) -> dict[str, np.ndarray]:
        """The kept rows by column name (``keep=True``)."""
        b = self.blocks
        a = np.concatenate(b) if b else np.zeros((0, cl.N_COLS))
        return {n: a[:, i] for i, n in enumerate(cl.NAMES)}


def read_parquet(path: str | Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(str(path), columns=columns)
    return {n: t.column(n).to_numpy() for n in t.column_names}
