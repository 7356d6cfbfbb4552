"""Result of one simulation: named columns, metadata, files a user can open."""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hydraulic_ftc.analysis.metrics import tracking_summary
from hydraulic_ftc.config import Bench
from hydraulic_ftc.sim import record as rc


@dataclass
class Result:
    """Recorded time series (``data``, one column per :data:`record.COLUMNS`) and metadata."""

    data: np.ndarray
    meta: dict[str, Any]
    bench: Bench | None = None
    _summary: dict | None = field(default=None, repr=False)

    @property
    def columns(self) -> tuple[str, ...]:
        return rc.COLUMNS

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in rc.COL:
            raise KeyError(f"no column {name!r}; columns: {', '.join(rc.COLUMNS)}")
        return self.data[:, rc.COL[name]]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {c: self.data[:, i] for i, c in enumerate(rc.COLUMNS)}

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    def summary(self) -> dict[str, Any]:
        if self._summary is None:
            self._summary = tracking_summary(self.as_dict())
        return self._summary

    def to_parquet(self, path: str | Path) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        fields = [
            pa.field(name, pa.float64(), metadata={"unit": unit, "description": desc})
            for name, unit, _, desc in rc.COLUMN_SPEC
        ]
        schema = pa.schema(fields, metadata={"hydraulic_ftc": json.dumps(self.meta)})
        table = pa.Table.from_arrays([pa.array(self.data[:, i]) for i in range(rc.N_COLS)],
                                     schema=schema)
        pq.write_table(table, path)
        return Path(path)

    def save(self, outdir: str | Path, plot: bool = True) -> dict[str, Path]:
        """Write ``timeseries.parquet``, ``summary.json`` and ``figure.png`` into ``outdir``.

        Files are written to a temporary folder first and moved in at the end, so a failure
        leaves nothing half-written.
        """
        from hydraulic_ftc.analysis.plots import plot_run

        outdir = Path(outdir)
        outdir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=outdir.parent))
        try:
            self.to_parquet(tmp / "timeseries.parquet")
            doc = {
                "summary": self.summary(),
                "run": self.meta,
                "bench": self.bench.model_dump() if self.bench is not None else None,
                "columns": {n: {"unit": u, "description": d} for n, u, _, d in rc.COLUMN_SPEC},
            }
            (tmp / "summary.json").write_text(json.dumps(doc, indent=2))
            if plot:
                plot_run(self.as_dict(), tmp / "figure.png",
                         title=f"{self.meta.get('trajectory')} / {self.meta.get('controller')}")
            outdir.mkdir(exist_ok=True)
            written = {}
            for f in tmp.iterdir():
                dest = outdir / f.name
                f.replace(dest)
                written[f.name] = dest
            return written
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
