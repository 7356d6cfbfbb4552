"""hftc robustness (issue 10 item 3): study files, draws, failure detectors, checkpoint/resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hydraulic_ftc.analysis import robustness as rb
from hydraulic_ftc.config.loader import validate_dict
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.outputs import OutputFolder

CRIT = rb.FailureCriteria()


def _small(**kw) -> rb.Study:
    doc = rb.load_study("default").model_dump()
    doc.update(runs=2, scenarios=["nominal"], duration_s=2.5, trajectory="sine")
    doc.update(kw)
    return validate_dict(rb.Study, doc)


# -- failure detector -------------------------------------------------------------------------


def test_limit_cycle_detector_flags_a_sustained_oscillation_only():
    dt = 1e-3
    t = np.arange(0, 10, dt)
    track = 2e-4 * np.sin(2 * np.pi * 0.5 * t)  # tracking error at the reference frequency
    u_track = 0.3 * np.sin(2 * np.pi * 0.5 * t)
    # a constructed 8 Hz limit cycle of 0.5 mm / 0.3 valve amplitude throughout
    e_lc = track + 5e-4 * np.sin(2 * np.pi * 8 * t)
    u_lc = u_track + 0.3 * np.sin(2 * np.pi * 8 * t + 1.0)
    d = rb.detect_limit_cycle(t, e_lc, u_lc, CRIT)
    assert d["limit_cycle"] and d["frequency_hz"] == pytest.approx(8.0, abs=0.5)
    # the same oscillation decaying (time constant 0.5 s, from t = 6 s): a transient, not a cycle
    env = np.where(t < 6, 1.0, np.exp(-(t - 6) / 0.5))
    d = rb.detect_limit_cycle(t, track + 5e-4 * env * np.sin(2 * np.pi * 8 * t),
                              u_track + 0.3 * env * np.sin(2 * np.pi * 8 * t), CRIT)
    assert not d["limit_cycle"]
    # only the error oscillating (the valve quiet) is not a control-loop limit cycle
    assert not rb.detect_limit_cycle(t, e_lc, u_track, CRIT)["limit_cycle"]
    # slow tracking content alone (below the band) is not one either
    assert not rb.detect_limit_cycle(t, 20 * track, u_track, CRIT)["limit_cycle"]


def test_clean_simulated_run_is_not_flagged():
    st = _small(runs=1, duration_s=5.0)  # longer than the 3 s window
    row = rb.run_one(st.model_dump(), rb.tasks(st)[0])  # the nominal plant
    assert row["status"] == "ok" and row["failure"] == "", row
    assert row["error_hp_rms_mm"] < CRIT.error_rms_mm


# -- study and draws --------------------------------------------------------------------------


def test_draws_are_reproducible_and_independent_of_the_number_of_runs():
    a = rb.draws(_small(runs=3))
    b = rb.draws(_small(runs=5))
    assert a == b[:4] and a[0] == (rb.NOMINAL_DRAW, {})
    for _, v in b[1:]:
        assert 0.85 <= v["test_valve_flow_gain_factor"] <= 1.15
        assert v["extra_delay_samples"] in (0.0, 1.0)
    assert len({json.dumps(v, sort_keys=True) for _, v in b}) == len(b)


def test_sensitivity_d4_is_one_at_a_time_plus_minus_5_percent():
    st = rb.load_study("sensitivity_d4")
    d = rb.draws(st)
    assert len(d) == 1 + 2 * len(st.parameters)
    for _, v in d[1:]:
        (name, f), = v.items()
        assert name in st.parameters and f in (pytest.approx(1.05), pytest.approx(0.95))


@pytest.mark.parametrize("change, field", [
    ({"parameters": {"flow_gain": {"distribution": "uniform", "low": 0.9, "high": 1.1}}},
     "parameters"),
    ({"parameters": {"bulk_modulus_factor": {"distribution": "normal", "mean": 1.0}}},
     "parameters.bulk_modulus_factor"),
    ({"parameters": {"extra_delay_samples": {"distribution": "uniform", "low": 0, "high": 1}}},
     "parameters"),
    ({"scenarios": ["no_such_fault"]}, "scenarios"),
    ({"failure": {"window_s": -1.0}}, "failure.window_s"),
])
def test_study_validation_names_the_field(change, field):
    doc = rb.load_study("default").model_dump()
    doc.update(change)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        validate_dict(rb.Study, doc, source="study")


# -- checkpoint and resume --------------------------------------------------------------------


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _run(st, out, **kw):
    folder = OutputFolder(out, "robustness").acquire()
    try:
        path, done = rb.prepare_folder(st, folder)
        rows = rb.run_study(st, path, done, workers=0, **kw)
        rb.write_report(st, rows, folder, 1.0, "in-process")
        return rows
    finally:
        folder.release()


def test_interrupted_study_resumes_and_gives_the_same_results(tmp_path):
    st = _small()
    full = _run(st, tmp_path / "full")
    assert len(full) == 3 and all(r["status"] == "ok" for r in full)

    class Stop(KeyboardInterrupt):
        pass

    calls = []

    def stop_after_one(done, total, row):
        if row is not None:
            calls.append(row["run_id"])
            raise Stop

    out = tmp_path / "resumed"
    with pytest.raises(Stop):
        _run(st, out, progress=stop_after_one)
    kept = rb.read_results(out / rb.RESULTS_NAME)
    assert [r["run_id"] for r in kept] == calls  # the finished run was checkpointed
    ran = []
    resumed = _run(st, out, runner=lambda doc, t: (ran.append(t["run_id"]),
                                                   rb.run_one(doc, t))[1])
    assert calls[0] not in ran and len(ran) == 2  # done runs are skipped
    assert _strip(resumed) == _strip(full)
    assert (out / "results.parquet").is_file() and (out / "report.md").is_file()
    # a torn last line (killed mid-write) is dropped, the rest kept
    p = out / rb.RESULTS_NAME
    p.write_text(p.read_text() + '{"run_id": "x', encoding="utf-8")
    assert len(rb.read_results(p)) == 3
    # another study into the same folder is refused
    with pytest.raises(ConfigError, match="another study"):
        _run(_small(rng_seed=5), out)


def test_dask_local_cluster_gives_the_in_process_results(tmp_path):
    pytest.importorskip("distributed")
    st = _small(runs=1)
    p1 = tmp_path / "a.jsonl"
    p2 = tmp_path / "b.jsonl"
    serial = rb.run_study(st, p1, [], workers=0)
    dask = rb.run_study(st, p2, [], workers=1)
    assert _strip(dask) == _strip(serial)
    assert len(rb.read_results(p2)) == 2


# -- CLI ----------------------------------------------------------------------------------------


def test_cli_refuses_bad_input_with_exit_2(tmp_path):
    from typer.testing import CliRunner

    from hydraulic_ftc.cli import app

    run = CliRunner().invoke
    r = run(app, ["robustness", "--study", "no_such_study", "--out", str(tmp_path / "a")])
    assert r.exit_code == 2 and "not found" in r.output
    r = run(app, ["robustness", "--study", "sensitivity_d4", "--runs", "5",
                  "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "one at a time" in r.output
    r = run(app, ["robustness", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2",
                  "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "--workers" in r.output
    r = run(app, ["robustness", "--scenarios", "nominal,bogus", "--out", str(tmp_path / "d")])
    assert r.exit_code == 2 and "scenarios" in r.output
    other = tmp_path / "other"
    other.mkdir()
    (other / "mine.txt").write_text("x")
    r = run(app, ["robustness", "--out", str(other)])
    assert r.exit_code == 2 and (other / "mine.txt").read_text() == "x"
    assert sorted(p.name for p in other.iterdir()) == ["mine.txt"]


def test_cli_small_study_in_process(tmp_path):
    from typer.testing import CliRunner

    from hydraulic_ftc.cli import app

    out = tmp_path / "rb"
    args = ["robustness", "--runs", "1", "--duration", "2.5", "--scenarios", "nominal",
            "--workers", "0", "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert len(rb.read_results(out / rb.RESULTS_NAME)) == 2
    assert "Per fault" in (out / "report.md").read_text()
    r = CliRunner().invoke(app, args)  # again: everything done, nothing re-run
    assert r.exit_code == 0 and "2 of 2 runs already" in r.output
