"""Issue 8, "done when": a property-based test (hypothesis) over bench files and CSVs.

For generated bench files (1-3 fields of the AAU bench replaced by scaled, zero, negative,
huge, infinite, NaN, string or boolean values) and generated trajectory / supply CSVs:

* an **accepted** input runs (``hftc simulate``, 0.2-0.3 s) and writes valid JSON
  (no NaN / Infinity tokens) whose numbers are finite, a time series without NaN, and no
  chamber pressure below 0 bar absolute (p + p_atm >= 0; gauge pressures in the model);
* a **refused** one exits with code 2, names the field (or CSV column / row), and prints
  no traceback.

Derandomised (the same examples every run) and sized to about a minute.
"""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydraulic_ftc.config import DEFAULT_BENCH
from issue8_helpers import run

BASE = tomllib.loads(DEFAULT_BENCH.read_text())
FIELDS = [(sec, key) for sec, d in BASE.items() if isinstance(d, dict) for key in d]
SETTINGS = settings(max_examples=60, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
SPECIAL = [0.0, -1.0, math.inf, -math.inf, math.nan, 1e300, -1e300, 1e-300, "80.0", True]


def _strict_json(text: str):
    def bad(token):
        raise AssertionError(f"invalid JSON constant {token}")
    return json.loads(text, parse_constant=bad)


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, float):
        yield obj


@st.composite
def field_value(draw, default):
    if isinstance(default, bool):
        return draw(st.sampled_from([True, False, "yes", 1, 0.0]))
    if isinstance(default, int):
        return draw(st.one_of(st.integers(-3, 12), st.sampled_from([1.0, "1", math.nan])))
    if isinstance(default, list):
        return [draw(field_value(default[0])), draw(field_value(default[1]))]
    if isinstance(default, str):
        return draw(st.sampled_from(["", "x[/red]", "b\u00e4nk"]))
    kind = draw(st.sampled_from(["scaled", "scaled", "scaled", "free", "special"]))
    if kind == "scaled" and default != 0:
        return float(default) * 10 ** draw(st.floats(-2.0, 2.0))
    if kind in ("scaled", "free"):
        return draw(st.floats(-1e3, 1e3, allow_nan=False))
    return draw(st.sampled_from(SPECIAL))


@st.composite
def bench_variant(draw):
    picks = draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=3, unique=True))
    data = json.loads(json.dumps(BASE))  # deep copy
    for sec, key in picks:
        data[sec][key] = draw(field_value(BASE[sec][key]))
    return picks, data


def _check_accepted(r, out, bench_data):
    assert r.exit_code == 0, (r.exit_code, r.output, r.exception)
    doc = _strict_json((out / "summary.json").read_text())
    assert all(math.isfinite(x) for x in _numbers(doc["summary"]))
    t = pq.read_table(out / "timeseries.parquet")
    p_atm = 1e5 * float(bench_data["fluid"]["atmospheric_pressure_bar"])
    for c in ("x", "v", "p1", "p2", "p3", "p4", "x_meas", "u_t"):
        a = t.column(c).to_numpy()
        assert np.all(np.isfinite(a)), c
    for c in ("p1", "p2", "p3", "p4"):
        a = t.column(c).to_numpy()
        assert float(a.min()) + p_atm >= -1e-6 * p_atm, (c, float(a.min()))


def _check_refused(r, names):
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    flat = " ".join(r.output.split())
    assert any(n in flat for n in names), (names, r.output)


@pytest.mark.filterwarnings("ignore")
@SETTINGS
@given(variant=bench_variant())
def test_every_bench_file_runs_cleanly_or_is_refused_naming_the_field(tmp_path_factory,
                                                                       variant):
    picks, data = variant
    d = tmp_path_factory.mktemp("bench")
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return  # not representable in TOML: not an input a user can write
    b = d / "bench.toml"
    b.write_text(text, encoding="utf-8")
    out = d / "out"
    r = run("simulate", "--bench", b, "--trajectory", "constant", "--duration", 0.2,
            "--no-plot", "--out", out)
    if r.exit_code == 0:
        _check_accepted(r, out, data)
    else:
        _check_refused(r, [k for _, k in picks])
        assert not out.exists()


@st.composite
def csv_text(draw, columns, value):
    n = draw(st.integers(0, 6))
    t = sorted(draw(st.lists(st.floats(0, 0.3, allow_nan=False), min_size=n, max_size=n)))
    if draw(st.booleans()):
        t = [round(0.06 * i, 3) for i in range(n)]  # usually increasing
    rows = []
    for ti in t:
        v = draw(value)
        cell = draw(st.sampled_from(["num", "num", "num", "num", "nan", "text", "blank"]))
        vs = {"num": repr(v), "nan": "nan", "text": "abc", "blank": ""}[cell]
        rows.append(f"{ti!r},{vs}")
    header = draw(st.sampled_from([",".join(columns), ", ".join(columns), columns[0],
                                   f" {columns[0]} ,{columns[1]} "]))
    return header + "\n" + "\n".join(rows) + "\n"


@pytest.mark.filterwarnings("ignore")
@settings(max_examples=40, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=csv_text(("t", "x"), st.floats(-0.25, 0.25)))
def test_every_trajectory_csv_runs_cleanly_or_is_refused(tmp_path_factory, text):
    d = tmp_path_factory.mktemp("traj")
    c = d / "traj.csv"
    c.write_text(text, encoding="utf-8")
    out = d / "out"
    r = run("simulate", "--trajectory", c, "--no-plot", "--out", out)
    if r.exit_code == 0:
        _check_accepted(r, out, BASE)
    else:
        _check_refused(r, ["'t'", "'x'", "column", "row", "stroke", "empty"])
        assert not out.exists()


@pytest.mark.filterwarnings("ignore")
@settings(max_examples=30, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=csv_text(("t", "ps_bar"), st.floats(-50.0, 500.0)))
def test_every_supply_csv_runs_cleanly_or_is_refused(tmp_path_factory, text):
    d = tmp_path_factory.mktemp("supply")
    c = d / "supply.csv"
    c.write_text(text, encoding="utf-8")
    out = d / "out"
    r = run("simulate", "--supply", c, "--trajectory", "constant", "--duration", 0.3,
            "--no-plot", "--out", out)
    if r.exit_code == 0:
        _check_accepted(r, out, BASE)
    else:
        _check_refused(r, ["'t'", "ps_bar", "'ps'", "row"])
        assert not out.exists()
