"""Issue 8, item 2: the size of a run is bounded, and the compiled loop runs in chunks.

* memory and work are estimated before anything is allocated and refused beyond the
  stated limits (:mod:`hydraulic_ftc.limits`) naming the option;
* the kernel runs in chunks carrying its state; the result is bit-identical to one call
  over the whole run (the reference here is the same kernel called once), and Python gets
  control between chunks, so an interrupt stops a long run.
"""

from __future__ import annotations

import numpy as np
import pytest

from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
from hydraulic_ftc.config import bench_with, load_bench
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.sim import simulate as S
from issue8_helpers import bench_file, refused, run


@pytest.mark.parametrize("duration", ["1e9", "1e6"])
def test_huge_duration_is_refused_before_allocating(tmp_path, duration):
    # 1e6 s was killed at 24 GB, 1e9 s a MemoryError traceback
    out = tmp_path / "o"
    r = run("simulate", "--trajectory", "constant", "--duration", duration, "--no-plot",
            "--out", out)
    refused(r, "run too large", "--duration", "HFTC_MAX_RUN_MB")
    assert not out.exists()


def test_a_csv_spanning_a_huge_time_is_refused_before_resampling(tmp_path):
    c = tmp_path / "long.csv"
    c.write_text("t,x\n0,0\n1e7,0.01\n")
    refused(run("simulate", "--trajectory", c, "--no-plot", "--out", tmp_path / "o"),
            "run too large", "CSV")
    assert not (tmp_path / "o").exists()


def test_high_sample_rate_is_refused_naming_it(tmp_path):
    # sample_rate_hz = 1e7 wrote 4.3 GB for 2 s
    b = bench_file(tmp_path, sample_rate_hz="1e6")
    r = run("simulate", "--bench", b, "--trajectory", "constant", "--duration", 20,
            "--no-plot", "--out", tmp_path / "o")
    refused(r, "sensors.sample_rate_hz", "--duration")
    b = bench_file(tmp_path, sample_rate_hz="1e7")
    refused(run("show-bench", "--bench", b), "sensors.sample_rate_hz")
    assert not (tmp_path / "o").exists()


def test_tiny_dead_volume_is_refused_by_the_work_estimate(tmp_path):
    # 1e-12 L asked for ~1e5 sub-steps per sample and ran for minutes without progress
    b = bench_file(tmp_path, load_cylinder__dead_volume_piston_l="1e-12")
    r = run("simulate", "--bench", b, "--trajectory", "constant", "--duration", 10,
            "--no-plot", "--out", tmp_path / "o")
    # refused by the sub-step cap of the stiffness estimate (issue 10, config.derived), before
    # the work estimate of limits.check_work is reached; either names the field
    refused(r, "sub-steps", "dead_volume")
    assert not (tmp_path / "o").exists()


def test_limits_are_configurable_and_checked(monkeypatch):
    from hydraulic_ftc import limits

    monkeypatch.setenv("HFTC_MAX_SUBSTEPS", "1000")
    with pytest.raises(ConfigError, match="HFTC_MAX_SUBSTEPS"):
        S.prepare(trajectory="constant", duration=2.0)
    monkeypatch.setenv("HFTC_MAX_SUBSTEPS", "-3")
    with pytest.raises(ConfigError, match="HFTC_MAX_SUBSTEPS"):
        limits.max_substeps()
    monkeypatch.delenv("HFTC_MAX_SUBSTEPS")
    monkeypatch.setenv("HFTC_MAX_RUN_MB", "1")
    with pytest.raises(ConfigError, match="run too large"):
        S.prepare(trajectory="constant", duration=10.0)
    monkeypatch.delenv("HFTC_MAX_RUN_MB")
    S.prepare(trajectory="constant", duration=10.0)  # within the defaults


def _both(prep, record_every=1, chunk=997, allow_abort=False):
    """The run as one kernel call and in chunks of ``chunk`` sub-steps."""
    old = S.CHUNK_SUBSTEPS
    try:
        S.CHUNK_SUBSTEPS = None  # one kernel call for the whole run
        whole = S.run_prepared(prep, record_every, allow_abort=allow_abort)
        S.CHUNK_SUBSTEPS = chunk
        calls = []
        parts = S.run_prepared(prep, record_every, allow_abort=allow_abort,
                               on_chunk=lambda d, n: calls.append(d))
    finally:
        S.CHUNK_SUBSTEPS = old
    return whole, parts, calls


@pytest.mark.parametrize("record_every", [1, 3])
def test_chunked_iarc_run_is_bit_identical(record_every):
    prep = S.prepare(controller="iarc", scenario="mass_step", trajectory="sine", duration=6.0,
                     iarc=iarc_options(CampaignOptions()))
    whole, parts, calls = _both(prep, record_every)
    assert len(calls) > 5  # really in chunks
    np.testing.assert_array_equal(whole.data, parts.data)
    np.testing.assert_array_equal(whole.diag, parts.diag)
    assert whole.meta == parts.meta


def test_chunked_baseline_run_with_substeps_and_no_delay_is_bit_identical():
    b = bench_with(load_bench(), sensors={"control_delay_samples": 0},
                   simulation={"plant_substeps": 3})
    prep = S.prepare(b, trajectory="pulse", duration=9.0, seed=4)
    whole, parts, calls = _both(prep, record_every=2, chunk=301)
    assert len(calls) > 10
    np.testing.assert_array_equal(whole.data, parts.data)


@pytest.mark.parametrize("delay", [3, 10])
def test_a_long_delay_line_is_stepped_sample_by_sample_bit_identically(delay):
    b = bench_with(load_bench(), sensors={"control_delay_samples": delay})
    prep = S.prepare(b, controller="iarc", scenario="coulomb_steps", trajectory="sine",
                     duration=3.0, iarc=iarc_options(CampaignOptions()))
    whole, parts, calls = _both(prep, record_every=2, chunk=500)
    assert len(calls) >= 6
    np.testing.assert_array_equal(whole.data, parts.data)
    np.testing.assert_array_equal(whole.diag, parts.diag)


def test_chunked_run_stops_at_the_same_sample_on_abort():
    prep = S.prepare(trajectory="sine", duration=6.0, u_abort=0.3)
    whole, parts, _ = _both(prep, allow_abort=True)
    assert whole.meta["status"] == parts.meta["status"] == "aborted"
    assert whole.meta["samples_done"] == parts.meta["samples_done"] < len(prep.traj.t)
    np.testing.assert_array_equal(whole.data, parts.data)


def test_an_interrupt_between_chunks_stops_the_run():
    prep = S.prepare(trajectory="sine", duration=10.0)
    seen = []

    def stop(done, total):
        seen.append(done)
        if len(seen) == 2:
            raise KeyboardInterrupt  # what a SIGINT handler raises between two chunks

    old = S.CHUNK_SUBSTEPS
    S.CHUNK_SUBSTEPS = 1000
    try:
        with pytest.raises(KeyboardInterrupt):
            S.run_prepared(prep, on_chunk=stop)
    finally:
        S.CHUNK_SUBSTEPS = old
    assert seen == [1000, 2000]  # stopped after 2 of 11 chunks
