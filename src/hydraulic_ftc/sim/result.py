"""Result of one simulation: named columns, metadata, files a user can open."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# Reports come from the layer above (analysis): the package's __init__ registers them in
# hydraulic_ftc._reports (or use_reports()); sim never imports analysis. Either can be
# passed per call instead.
from hydraulic_ftc._reports import REPORTS as _REPORTS
from hydraulic_ftc.config import Bench
from hydraulic_ftc.errors import HftcError
from hydraulic_ftc.sim import record as rc

PARQUET_ROWS = 1 << 16  # rows per Parquet row group of timeseries.parquet


def use_reports(summary: Callable | None = None, plot: Callable | None = None) -> None:
    """Register the summary (``f(columns) -> dict``) and plot (``f(columns, path, title)``)
    functions :meth:`Result.summary` and :meth:`Result.save` use by default."""
    if summary is not None:
        _REPORTS["summary"] = summary
    if plot is not None:
        _REPORTS["plot"] = plot


def _report(name: str, given: Callable | None) -> Callable:
    fn = given or _REPORTS[name]
    if fn is None:
        raise HftcError(f"no {name} function registered (import hydraulic_ftc, or pass one)")
    return fn


@dataclass
class Result:
    """Recorded time series (``data``, one column per :data:`record.COLUMNS`) and metadata."""

    data: np.ndarray
    meta: dict[str, Any]
    bench: Bench | None = None
    diag: np.ndarray | None = None  # controller diagnostics (IARC: DIAG_NAMES columns)
    _summary: dict | None = field(default=None, repr=False)

    @property
    def columns(self) -> tuple[str, ...]:
        return rc.COLUMNS

    def _diag_index(self) -> dict[str, int]:
        if self.diag is None:
            return {}
        from hydraulic_ftc.control.iarc_controller import DIAG_NAMES

        return {n: i for i, (n, _) in enumerate(DIAG_NAMES)}

    def __getitem__(self, name: str) -> np.ndarray:
        if name in rc.COL:
            return self.data[:, rc.COL[name]]
        di = self._diag_index()
        if name in di:
            return self.diag[:, di[name]]
        raise KeyError(f"no column {name!r}; columns: {', '.join(rc.COLUMNS + tuple(di))}")

    def as_dict(self) -> dict[str, np.ndarray]:
        d = {c: self.data[:, i] for i, c in enumerate(rc.COLUMNS)}
        for n, i in self._diag_index().items():
            d[n] = self.diag[:, i]
        return d

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    def summary(self, summarise: Callable | None = None) -> dict[str, Any]:
        """Tracking summary (default: analysis.metrics.tracking_summary, registered)."""
        if summarise is not None:
            return summarise(self.as_dict())
        if self._summary is None:
            self._summary = _report("summary", None)(self.as_dict())
        return self._summary

    def to_parquet(self, path: str | Path) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        fields = [
            pa.field(name, pa.float64(), metadata={"unit": unit, "description": desc})
            for name, unit, _, desc in rc.COLUMN_SPEC
        ]
        blocks = [self.data]
        if self.diag is not None:
            from hydraulic_ftc.control.iarc_controller import DIAG_NAMES

            for name, unit in DIAG_NAMES:
                fields.append(pa.field(name, pa.float64(),
                                       metadata={"unit": unit, "description": "IARC"}))
            blocks.append(self.diag)
        schema = pa.schema(fields, metadata={"hydraulic_ftc": json.dumps(self.meta)})
        # in row groups of PARQUET_ROWS: the Arrow copy of the record is one group at a time
        # (a 600 s run held a second copy of its whole record here; limits.run_bytes)
        n = self.data.shape[0]
        with pq.ParquetWriter(path, schema) as w:
            for a in range(0, max(n, 1), PARQUET_ROWS):
                b = min(a + PARQUET_ROWS, n)
                arrays = [pa.array(blk[a:b, i]) for blk in blocks for i in range(blk.shape[1])]
                w.write_table(pa.Table.from_arrays(arrays, schema=schema))
        return Path(path)

    def save(self, outdir: str | Path, plot: bool = True, folder=None,
             plot_fn: Callable | None = None) -> dict[str, Path]:
        """Write ``timeseries.parquet``, ``summary.json`` and ``figure.png`` into ``outdir``.

        Through :class:`hydraulic_ftc.outputs.OutputFolder`: ``outdir`` must be new, empty
        or a previous ``simulate`` result (else :class:`~hydraulic_ftc.errors.ConfigError`);
        files are written to a temporary folder and moved in at the end, so a failure leaves
        nothing half-written; a previous run's ``figure.png`` goes when ``plot=False``.
        ``folder``: an OutputFolder already acquired (the CLI checks it before the run).
        ``plot_fn(columns, path, title=...)`` draws the figure (default: the registered
        analysis.plots.plot_run).
        """
        from hydraulic_ftc.outputs import OutputFolder

        plot_run = _report("plot", plot_fn) if plot else None
        own = folder is None
        f = folder or OutputFolder(outdir, "simulate", option="outdir").acquire()
        try:
            tmp = f.staging
            self.to_parquet(tmp / "timeseries.parquet")
            doc = {
                "summary": self.summary(),
                "run": self.meta,
                "bench": self.bench.model_dump() if self.bench is not None else None,
                "columns": {n: {"unit": u, "description": d} for n, u, _, d in rc.COLUMN_SPEC},
            }
            (tmp / "summary.json").write_text(strict_json(doc), encoding="utf-8")
            if plot:
                plot_run(self.as_dict(), tmp / "figure.png",
                         title=f"{self.meta.get('trajectory')} / {self.meta.get('controller')}")
            return f.commit()
        finally:
            if own:
                f.release()


def _settings_json(v):
    """Settings may hold infinity ("no limit"): written as the strings "inf" / "-inf"."""
    if isinstance(v, dict):
        return {k: _settings_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_settings_json(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def strict_json(doc: dict, results: tuple[str, ...] = ("summary",)) -> str:
    """Valid JSON (no NaN / Infinity tokens): a non-finite value among the ``results``
    sections is an error naming it; in settings it is written as a string."""
    from hydraulic_ftc.errors import SimulationError

    for sec in results:
        for k, v in (doc.get(sec) or {}).items():
            if isinstance(v, float) and not math.isfinite(v):
                raise SimulationError(f"result {k} is {v}: the run produced non-finite values; "
                                      "nothing written")
    return json.dumps(_settings_json(doc), indent=2, allow_nan=False)
