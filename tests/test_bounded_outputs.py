"""Issue 20, "The memory estimate is within 20 % of the measured peak": a 600 s simulate
peaked at 1.9x its estimate, partly because the Parquet writer held a second copy of the
whole record and the figure drew every sample. The record is now written in row groups
and the figure min-max decimated; these tests check that neither changes what is written
or what is seen. (The estimate against the measured peak: bench/memory_estimate.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.analysis.plots import envelope
from hydraulic_ftc.sim import record as rc
from hydraulic_ftc.sim import result as result_mod


def test_parquet_in_row_groups_holds_the_record_exactly(tmp_path, monkeypatch):
    monkeypatch.setattr(result_mod, "PARQUET_ROWS", 700)
    res = hf.simulate(controller="iarc", scenario="nominal", trajectory="sine",
                      duration=2.5, noise=True, seed=2)
    p = res.to_parquet(tmp_path / "r.parquet")
    f = pq.ParquetFile(p)
    n = res.data.shape[0]
    assert f.metadata.num_row_groups == math.ceil(n / 700)
    tab = f.read()
    assert tab.num_rows == n
    for i, name in enumerate(rc.COLUMNS):  # bit for bit
        np.testing.assert_array_equal(tab.column(name).to_numpy(), res.data[:, i])
    from hydraulic_ftc.control.iarc_controller import DIAG_NAMES

    for i, (name, unit) in enumerate(DIAG_NAMES):
        np.testing.assert_array_equal(tab.column(name).to_numpy(), res.diag[:, i])
        assert tab.schema.field(name).metadata[b"unit"] == unit.encode()
    assert b"hydraulic_ftc" in tab.schema.metadata


@pytest.mark.parametrize("n, buckets", [(10, 100), (200_001, 2000), (12_345, 1000)])
def test_envelope_keeps_every_bucket_extreme(n, buckets):
    """Min-max decimation: at most 2 points per bucket, in time order, and each bucket's
    smallest and largest sample (a single-sample spike among them) are drawn."""
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-3
    y = rng.standard_normal(n)
    y[n // 3] = 50.0  # a spike a stride would miss
    tt, yy = envelope(t, y, buckets)
    if n <= 2 * buckets:
        assert len(tt) == n
        return
    assert len(tt) <= 2 * buckets
    assert np.all(np.diff(tt) >= 0)
    assert yy.max() == 50.0 and yy.min() == y.min()
    k = -(-n // buckets)
    for b in range(0, n, k):  # each bucket's extremes are among the drawn points
        seg = slice(b, min(b + k, n))
        inside = (tt >= t[seg][0]) & (tt <= t[seg][-1])
        assert yy[inside].max() == y[seg].max() and yy[inside].min() == y[seg].min()
