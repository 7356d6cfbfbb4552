"""Issue 20, "Tracebacks or silent acceptance instead of exit 2": each bad input of the
non-rig commands that ended in a traceback (MemoryError, ValueError) or was accepted
silently is refused with exit code 2 and a one-line message naming the option or field,
before any work and without writing anything; a likely unit mix-up in a bench file is
refused (below 1 mm) or warned about.
"""

from __future__ import annotations

import warnings

import pytest

import hydraulic_ftc as hf
from issue8_helpers import bench_file, refused, run


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A short simulated recording (Parquet) to hand to verify / identify."""
    d = tmp_path_factory.mktemp("rec")
    res = hf.simulate(trajectory="sine", duration=2.5, noise=True, seed=3)
    res.save(d, plot=False)
    return d / "timeseries.parquet"


# ---- sizes that used to raise MemoryError (7.28 TiB for 1e9 s) ----------------------------

def test_campaign_duration_1e9_is_refused_before_any_run(tmp_path):
    out = tmp_path / "c"
    r = run("campaign", "--duration", "1e9", "--out", out)
    refused(r, "--duration", "run too large")
    assert not out.exists()


def test_tune_duration_1e9_is_refused(tmp_path):
    out = tmp_path / "t"
    r = run("tune", "gains", "--duration", "1e9", "--out", out, "--generations", 1,
            "--population", 4)
    refused(r, "run too large")
    assert not out.exists()


@pytest.mark.parametrize("hold, words", [("1e9", ("run too large",)),
                                         ("-1", ("--hold",)), ("nan", ("--hold",))])
def test_experiment_hold_out_of_range_is_refused(tmp_path, hold, words):
    out = tmp_path / "leak.csv"
    refused(run("experiment", "leakage", "--hold", hold, "--out", out), *words)
    assert not out.exists()


def test_experiment_infinite_speed_is_refused(tmp_path):
    out = tmp_path / "fr.csv"
    refused(run("experiment", "friction", "--speeds", "50,inf", "--out", out), "speeds")
    assert not out.exists()


# ---- replay windows and fit options --------------------------------------------------------

@pytest.mark.parametrize("window", ["nan", "-1", "inf"])
def test_verify_window_must_be_a_length(tmp_path, recording, window):
    out = tmp_path / "v"
    refused(run("verify", recording, "--window", window, "--out", out), "--window")
    assert not out.exists()


@pytest.mark.parametrize("args, option", [
    (("--window", "nan"), "--window"),
    (("--window", "-2"), "--window"),
    (("--max-misfit", "-1"), "--max-misfit"),
    (("--max-misfit", "nan"), "--max-misfit"),
    (("--max-evaluations", "0"), "--max-evaluations"),
])
def test_identify_fit_options_are_checked(tmp_path, recording, args, option):
    out = tmp_path / "id.toml"
    refused(run("identify", recording, *args, "--out", out), option)
    assert not out.exists()


def test_identify_max_evaluations_checked_without_a_fit(tmp_path, recording):
    """``--fit none`` runs the friction regression only; a zero budget is still an error
    (it was accepted silently)."""
    out = tmp_path / "id.toml"
    refused(run("identify", recording, "--fit", "none", "--max-evaluations", "0",
                "--out", out), "--max-evaluations")


def test_tune_fixed_eps_must_be_finite(tmp_path):
    out = tmp_path / "t"
    refused(run("tune", "gains", "--eps-fixed", "--eps2", "nan", "--eps3", "1", "--out", out),
            "--eps2")
    refused(run("tune", "gains", "--eps-fixed", "--eps2", "200", "--eps3", "-1", "--out", out),
            "--eps3")
    assert not out.exists()


# ---- a TDMS recording cut mid-write ---------------------------------------------------------

def test_tdms_cut_mid_write_is_refused_unless_allowed(tmp_path):
    """npTDMS reads a cut file with only a library warning; the readers now refuse it and
    name the remedy, and with ``allow_truncated`` read the complete segments (the lead-in
    walk of NI's TDMS format, as the panel's download does)."""
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.identify.recording import (
        TruncatedRecordingWarning,
        read_recording,
        tdms_complete_size,
    )

    good = tmp_path / "rec.tdms"
    res = hf.simulate(trajectory="sine", duration=2.5, noise=True, seed=5)
    _write_runtime_like_tdms(good, res, segments=3)
    full = read_recording(good)
    assert tdms_complete_size(good) == good.stat().st_size
    cut = tmp_path / "cut.tdms"
    data = good.read_bytes()
    cut.write_bytes(data[: len(data) - 100])  # the last segment loses its last 100 bytes
    assert tdms_complete_size(cut) < cut.stat().st_size
    with pytest.raises(ConfigError, match="cut mid-write.*--allow-truncated"):
        read_recording(cut)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        part = read_recording(cut, allow_truncated=True)
    assert any(issubclass(x.category, TruncatedRecordingWarning) for x in w)
    assert 0 < len(part.t) < len(full.t)  # two of the three segments
    # and through the CLI: exit 2 with the option named, nothing written
    out = tmp_path / "v"
    refused(run("verify", cut, "--out", out), "cut mid-write", "--allow-truncated")
    assert not out.exists()


def _write_runtime_like_tdms(path, res, segments: int) -> None:
    """The run in the runtime's TDMS layout (groups system / measurements / commands, as
    tests/test_identify_recording.py writes it), in ``segments`` segments as the runtime's
    writer appends them."""
    import numpy as np
    from nptdms import ChannelObject, TdmsWriter

    parts = np.array_split(np.arange(len(res["t"])), segments)
    with TdmsWriter(str(path)) as w:
        for idx in parts:
            chans = [ChannelObject("system", "t", res["t"][idx],
                                   properties={"unit_string": "s"}),
                     ChannelObject("measurements", "x_meas", res["x_meas"][idx],
                                   properties={"unit_string": "m"})]
            for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
                chans.append(ChannelObject("measurements", f"{c}_meas",
                                           res[f"{c}_meas"][idx] * 1e-5,
                                           properties={"unit_string": "bar"}))
            chans += [ChannelObject("commands", "u_t_cmd", res["u_t_cmd"][idx]),
                      ChannelObject("commands", "u_l_cmd", res["u_l_cmd"][idx])]
            w.write_segment(chans)


# ---- scenarios whose faults lie after the end ----------------------------------------------

def test_robustness_duration_before_the_faults_is_refused(tmp_path):
    out = tmp_path / "r"
    refused(run("robustness", "--scenarios", "leakage", "--duration", "3", "--runs", "2",
                "--out", out), "--duration", "leakage", "after the end")
    assert not out.exists()


# ---- unit mix-ups in the bench file ------------------------------------------------------

def test_a_bench_in_metres_is_refused_with_the_unit_named(tmp_path):
    b = bench_file(tmp_path, test_cylinder__piston_diameter_mm="0.08",
                   test_cylinder__rod_diameter_mm="0.04")
    out = tmp_path / "s"
    refused(run("simulate", "--bench", b, "--duration", 1, "--out", out),
            "piston_diameter_mm", "millimetres")
    assert not out.exists()


def test_a_suspicious_bench_value_is_warned_about(tmp_path):
    """A 10 bar supply is allowed (a pump test) but looks like MPa: one warning line."""
    b = bench_file(tmp_path, supply__supply_pressure_bar="16.0")
    r = run("show-bench", "--bench", b)
    assert r.exit_code == 0, r.output
    b2 = bench_file(tmp_path, "b2.toml", supply__supply_pressure_bar="8.0",
                    supply__tank_pressure_bar="0.5")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        from hydraulic_ftc.config import load_bench
        from hydraulic_ftc.config.bench import PlausibilityWarning

        load_bench(b2)
    msgs = [str(x.message) for x in w if issubclass(x.category, PlausibilityWarning)]
    assert any("supply.supply_pressure_bar" in m and "MPa" in m for m in msgs), msgs
