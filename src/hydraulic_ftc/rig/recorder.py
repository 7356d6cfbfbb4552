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

import json
import multiprocessing as mp
import os
import signal
import tempfile
import threading
from pathlib import Path

import numpy as np

from hydraulic_ftc.rig import columns as cl

# the int64 counters shared with the writer (after the ring in the shared file)
K_HEAD = 0  # rows published by the loop
K_TAIL = 1  # rows taken by the writer
K_WRITTEN = 2  # rows in the files
K_GAPS = 3  # sequence-number gaps seen by the writer
N_COUNTERS = 8


class _Drain:
    """Takes published rows out of the ring and appends them to the files (any host)."""

    def __init__(self, ring: np.ndarray, counters: np.ndarray, outdir: Path | None,
                 tdms: bool, parquet: bool, meta: dict, block_rows: int, keep: bool):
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

    def write_block(self, block: np.ndarray) -> None:
        if block.shape[0] == 0:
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
        self._pending.append(block)
        self._pending_rows += block.shape[0]

    def flush(self, force: bool = False) -> None:
        if self._pending and (force or self._pending_rows >= self.block_rows):
            block = np.concatenate(self._pending)
            self._pending = []
            self._pending_rows = 0
            self.write_block(block)

    def step(self) -> None:
        """One wake-up of the writer; after an error it stops taking rows (the loop's
        overflow latch then ends the run rather than lose rows silently)."""
        if self.error is not None:
            return
        try:
            self.take()
            self.flush()
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"

    def finish(self) -> None:
        """Everything published into the files, files closed."""
        if self.error is None:
            try:
                self.take()
                self.flush(force=True)
            except Exception as e:
                self.error = f"{type(e).__name__}: {e}"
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
                "error": self.error}


def _map(path: str, capacity: int, mode: str) -> tuple[np.memmap, np.ndarray, np.ndarray]:
    mm = np.memmap(path, dtype=np.float64, mode=mode,
                   shape=(int(capacity) * cl.N_COLS + N_COUNTERS,))
    ring = mm[:int(capacity) * cl.N_COLS].reshape(int(capacity), cl.N_COLS)
    counters = mm[int(capacity) * cl.N_COLS:].view(np.int64)
    return mm, ring, counters


def _writer_main(path: str, capacity: int, outdir: str, flush_s: float, tdms: bool,
                 parquet: bool, meta: dict, block_rows: int, conn) -> None:
    """The writer process: drain until told to stop or the runtime process is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runtime decides when to stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(5)  # below the loop (SCHED_OTHER writer, SCHED_FIFO loop where allowed)
    except OSError:
        pass
    mm, ring, counters = _map(path, capacity, "r+")
    try:
        os.unlink(path)  # both ends have it mapped: nothing is left behind, even on a kill
    except OSError:
        pass
    drain = _Drain(ring, counters, Path(outdir), tdms, parquet, meta, block_rows, False)
    try:
        drain.open()
    except Exception as e:
        drain.error = f"{type(e).__name__}: {e}"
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
                 block_rows: int = 2000, keep: bool = False, writer: str = "auto"):
        self.outdir = None if outdir is None else Path(outdir)
        if writer == "auto":
            writer = "process" if self.outdir is not None and not keep else "thread"
        if writer not in ("process", "thread"):
            raise ValueError(f"writer: 'process', 'thread' or 'auto', got {writer!r}")
        if writer == "process" and (self.outdir is None or keep):
            raise ValueError("writer: a writer process needs an output folder and keep=False")
        self.writer = writer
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
        if writer == "process":
            shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, self._path = tempfile.mkstemp(prefix="hftc-ring-", suffix=".f64", dir=shm)
            os.close(fd)
            self._mm, self.ring, self._k = _map(self._path, capacity, "w+")
            self._drain = None
        else:
            self._path = None
            self.ring = np.zeros((self.capacity, cl.N_COLS))
            self._k = np.zeros(N_COUNTERS, dtype=np.int64)
            self._drain = _Drain(self.ring, self._k, self.outdir, tdms, parquet, self.meta,
                                 block_rows, keep)
        self.ring.fill(0.0)  # touch every page now, not in the 1 kHz loop
        self.head = self._k[K_HEAD:K_HEAD + 1]  # views: the loop writes head, reads tail
        self.tail = self._k[K_TAIL:K_TAIL + 1]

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
                                 args=(self._path, self.capacity, str(self.outdir),
                                       self.flush_s, self._tdms, self._parquet, self.meta,
                                       self.block_rows, child))
        self._proc.start()
        child.close()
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
        if self._path is not None and os.path.exists(self._path):
            os.unlink(self._path)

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
