"""Lossless recording: a preallocated ring buffer filled by the loop, drained by a writer thread.

The loop writes row ``k % capacity`` and then publishes ``head = k + 1``; the writer copies
rows ``tail .. head`` out, advances ``tail`` and appends them to

* ``recording.tdms`` (npTDMS; groups ``system``, ``measurements``, ``commands``,
  ``estimates`` as the thesis's FIFO, E.1.2; the run's metadata as root properties), one
  segment per block, so the file is readable up to the last block even if the process dies;
* ``recording.parquet`` (pyarrow; one row group per block, units in the field metadata); its
  footer is written on :meth:`Recorder.close`, which the runtime calls after a normal stop,
  after a latch and on SIGINT/SIGTERM.

The loop never waits for the writer: if the ring were ever full the loop latches (reason
"recorder overflow") rather than overwrite a row that was not written.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from hydraulic_ftc.rig import columns as cl


class Recorder:
    def __init__(self, outdir: str | Path | None, capacity: int, flush_s: float = 0.25,
                 tdms: bool = True, parquet: bool = True, meta: dict | None = None,
                 block_rows: int = 2000, keep: bool = False):
        self.outdir = None if outdir is None else Path(outdir)
        self.ring = np.zeros((int(capacity), cl.N_COLS))
        self.spare = np.zeros((1, cl.N_COLS))
        self.head = np.zeros(1, dtype=np.int64)  # rows published by the loop
        self.tail = np.zeros(1, dtype=np.int64)  # rows taken by the writer
        self.flush_s = flush_s
        self.block_rows = block_rows
        self.meta = meta or {}
        self.rows_written = 0
        self.first_seq = None
        self.last_seq = None
        self.seq_gaps = 0
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tdms = None
        self._pq = None
        self._want_tdms = tdms and self.outdir is not None
        self._want_pq = parquet and self.outdir is not None
        self.keep = keep  # also keep every row in memory (tests)
        self.blocks: list[np.ndarray] = []
        self.error: str | None = None
        self.paths: dict[str, Path] = {}

    # ---- files ----
    def _open(self) -> None:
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

    def _write_block(self, block: np.ndarray) -> None:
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
        self.rows_written += block.shape[0]

    # ---- draining ----
    def _take(self) -> None:
        """Copy the published rows out of the ring (checking sequence numbers)."""
        h = int(self.head[0])
        t = int(self.tail[0])
        if h <= t:
            return
        cap = self.ring.shape[0]
        idx = np.arange(t, h) % cap
        block = self.ring[idx]  # a copy
        self.tail[0] = h
        seq = block[:, cl.C_SEQ]
        if self.first_seq is None:
            self.first_seq = int(seq[0])
        elif int(seq[0]) != self.last_seq + 1:
            self.seq_gaps += 1
        self.seq_gaps += int(np.count_nonzero(np.diff(seq) != 1.0))
        self.last_seq = int(seq[-1])
        self._pending.append(block)
        self._pending_rows += block.shape[0]

    def _flush(self, force: bool = False) -> None:
        if self._pending and (force or self._pending_rows >= self.block_rows):
            block = np.concatenate(self._pending)
            self._pending = []
            self._pending_rows = 0
            self._write_block(block)

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.flush_s):
                self._take()
                self._flush()
        except Exception as e:  # keep the loop alive; reported by close()
            self.error = f"{type(e).__name__}: {e}"

    def start(self) -> Recorder:
        self._open()
        self._thread = threading.Thread(target=self._run, name="hftc-recorder", daemon=True)
        self._thread.start()
        return self

    def close(self) -> dict:
        """Drain everything published, close the files; returns counts."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.error is None:
            self._take()
            self._flush(force=True)
        if self._tdms is not None:
            self._tdms.close()
            self._tdms = None
        if self._pq is not None:
            self._pq.close()
            self._pq = None
        return {"rows_written": self.rows_written, "first_seq": self.first_seq,
                "last_seq": self.last_seq, "seq_gaps": self.seq_gaps, "error": self.error}


    def data(self) -> dict[str, np.ndarray]:
        """The kept rows by column name (``keep=True``)."""
        a = np.concatenate(self.blocks) if self.blocks else np.zeros((0, cl.N_COLS))
        return {n: a[:, i] for i, n in enumerate(cl.NAMES)}


def read_parquet(path: str | Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(str(path), columns=columns)
    return {n: t.column(n).to_numpy() for n in t.column_names}
