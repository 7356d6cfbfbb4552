"""``hftc simulate`` as a user meets it: files written, clear errors, non-zero exits."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
from typer.testing import CliRunner

from hydraulic_ftc.cli import app

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, list(args))


def test_simulate_writes_series_summary_and_figure(tmp_path):
    out = tmp_path / "sine"
    r = _run("simulate", "--trajectory", "sine", "--duration", "4", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert "RMS position error" in r.output
    table = pq.read_table(out / "timeseries.parquet")
    assert table.num_rows == 4001
    assert {"t", "x", "x_ref", "p1", "u_t", "x_meas"} <= set(table.column_names)
    assert table.schema.field("p1").metadata[b"unit"] == b"Pa"
    doc = json.loads((out / "summary.json").read_text())
    s = doc["summary"]
    assert 0 < s["rms_position_error_mm"] < s["max_position_error_mm"] < 5
    assert 0 < s["min_p1_bar"] < s["max_p1_bar"] < 181
    assert doc["bench"]["test_cylinder"]["piston_diameter_mm"] == 80.0
    assert (out / "figure.png").stat().st_size > 10_000


def test_bad_bench_file_fails_naming_the_field_and_writes_nothing(tmp_path):
    from hydraulic_ftc.config import DEFAULT_BENCH

    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_BENCH.read_text().replace("damping = 0.7 ", "damping = -1.0 ", 1))
    out = tmp_path / "out"
    r = _run("simulate", "--bench", str(bad), "--duration", "25", "--out", str(out))
    assert r.exit_code == 2
    assert "test_valve.damping" in r.output
    assert not out.exists()


def test_trajectory_csv_with_nan_fails(tmp_path):
    csv = tmp_path / "traj.csv"
    csv.write_text("t,x\n0,0\n0.5,0.01\n1.0,nan\n1.5,0.0\n")
    out = tmp_path / "out"
    r = _run("simulate", "--trajectory", str(csv), "--out", str(out))
    assert r.exit_code == 2
    assert "'x'" in r.output or "column x" in r.output
    assert not out.exists()


def test_trajectory_csv_with_non_increasing_time_fails(tmp_path):
    csv = tmp_path / "traj.csv"
    csv.write_text("t,x\n0,0\n0.5,0.01\n0.5,0.02\n1.5,0.0\n")
    r = _run("simulate", "--trajectory", str(csv), "--out", str(tmp_path / "o"))
    assert r.exit_code == 2
    assert "t" in r.output and "increasing" in r.output


def test_reference_outside_the_stroke_is_refused(tmp_path):
    csv = tmp_path / "far.csv"
    csv.write_text("t,x\n0,0\n1,0.1\n2,0.3\n3,0.3\n")
    r = _run("simulate", "--trajectory", str(csv), "--out", str(tmp_path / "o"))
    assert r.exit_code == 2
    assert "stroke" in r.output.lower() or "limit" in r.output.lower()


def test_unknown_trajectory_and_controller(tmp_path):
    r = _run("simulate", "--trajectory", "zigzag", "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "optimisation" in r.output
    r = _run("simulate", "--controller", "pid", "--out", str(tmp_path / "o"))
    assert r.exit_code == 2 and "baseline" in r.output


def test_open_loop_replay_from_csv(tmp_path):
    valves = tmp_path / "valves.csv"
    valves.write_text("t,u_t,u_l\n0,0,0\n0.2,0.2,-0.1\n0.6,-0.2,0.1\n1.0,0,0\n")
    traj = tmp_path / "hold.csv"
    traj.write_text("t,x\n0,0\n1.5,0\n")
    out = tmp_path / "ol"
    r = _run("simulate", "--controller", "open_loop", "--valves", str(valves),
             "--trajectory", str(traj), "--out", str(out), "--no-plot")
    assert r.exit_code == 0, r.output
    t = pq.read_table(out / "timeseries.parquet").to_pydict()
    i = t["t"].index(0.3)
    assert t["u_t"][i] == 0.2  # held from the row at 0.2 s
    assert max(t["x"]) > 0.005  # the rod moved out, then back


def test_supply_pressure_series(tmp_path):
    sup = tmp_path / "ps.csv"
    sup.write_text("t,ps_bar\n0,180\n2,180\n2.5,120\n4,120\n")
    out = tmp_path / "sup"
    r = _run("simulate", "--trajectory", "sine", "--duration", "4", "--supply", str(sup),
             "--out", str(out), "--no-plot")
    assert r.exit_code == 0, r.output
    t = pq.read_table(out / "timeseries.parquet").to_pydict()
    assert abs(t["ps"][-1] - 120e5) < 1.0
