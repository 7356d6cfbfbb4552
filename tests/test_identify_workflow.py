"""End to end, as a user would: experiments -> recordings (the simulator on a perturbed
bench, noise on) -> ``hftc identify`` -> bench file -> ``hftc simulate`` with it, and a
controller built from the identified bench tracks the perturbed bench better than the
default one (issue 12, "Tested against truth")."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import hydraulic_ftc as hf
from hydraulic_ftc.cli import app
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.identify.fit import bench_for

BENCH = load_bench()
TRUTH = {"flow_gain_test": 0.88, "flow_gain_load": 0.88, "dead_volume_test": 1.4,
         "dead_volume_load": 1.4, "coulomb_friction_n": 260.0, "leak_internal_mm2": 0.3}
runner = CliRunner()


def _ok(*args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    d = tmp_path_factory.mktemp("e2e")
    import tomli_w

    truth = bench_for(BENCH, TRUTH)
    (d / "truth.toml").write_text(tomli_w.dumps(truth.model_dump(mode="json")))
    # 3 speeds: with 2 runs per direction F_c and B have no interval (issue 23)
    _ok("experiment", "friction", "--out", d / "friction.csv", "--speeds", "80,130,180")
    _ok("experiment", "leakage", "--out", d / "leakage.csv", "--positions", "-80,0,80",
        "--hold", "1.5")
    r = _ok("experiment", "step", "--out", d / "step.csv")
    assert "--controller open_loop --valves" in r.output
    _ok("simulate", "--bench", d / "truth.toml", "--trajectory", d / "friction.csv",
        "--seed", 1, "--out", d / "rec_friction", "--no-plot")
    _ok("simulate", "--bench", d / "truth.toml", "--trajectory", d / "leakage.csv",
        "--seed", 2, "--out", d / "rec_leakage", "--no-plot")
    _ok("simulate", "--bench", d / "truth.toml", "--controller", "open_loop", "--valves",
        d / "step.csv", "--trajectory", "constant", "--duration", "5.7", "--seed", 3,
        "--out", d / "rec_step", "--no-plot")
    r = _ok("identify", d / "rec_friction/timeseries.parquet",
            d / "rec_leakage/timeseries.parquet", d / "rec_step/timeseries.parquet",
            "--out", d / "identified.toml")
    return d, r.output


def test_identified_bench_recovers_the_truth_within_tolerances(identified):
    d, out = identified
    assert "+-0 " not in out and "V0/beta" in out  # issue 23: never "+-0"
    b = load_bench(d / "identified.toml")  # loads as any bench file
    doc = json.loads((d / "identified.identification.json").read_text())
    est = {p["name"]: p for p in doc["fit"]["parameters"]}
    assert all(p["determined"] for p in est.values())
    # stated tolerances (docs/identify.md): flow gains 2 %, volumes 5 %, leak 10 %, F_c 15 %
    assert b.test_valve.rated_flow_l_min == pytest.approx(0.88 * 40.0, rel=0.02)
    assert b.load_valve.rated_flow_l_min == pytest.approx(0.88 * 40.0, rel=0.02)
    # dead volumes and beta are fitted together (issue 23): the truth within the stated 95 %
    # intervals (wider than with beta held, which wrote a beta error into the volumes)
    print({k: (p["estimate"], p["ci95"]) for k, p in est.items()})
    for n in ("dead_volume_test", "dead_volume_load"):
        assert abs(est[n]["estimate"] - 1.4) <= est[n]["ci95"] <= 0.15 * 1.4
    assert b.test_cylinder.dead_volume_piston_l == pytest.approx(
        est["dead_volume_test"]["estimate"] * 1.534, rel=1e-9)
    assert b.leakage.internal_area_mm2 == pytest.approx(0.3, rel=0.1)
    assert b.mechanics.coulomb_friction_n == pytest.approx(260.0, rel=0.15)
    assert b.mechanics.viscous_friction_ns_m == pytest.approx(18000.0, rel=0.03)
    # beta is in the default fit (issue 23: the dead volumes need it); truth 7000 bar,
    # within its stated 95 % interval
    beta = est["bulk_modulus_bar"]
    assert abs(b.fluid.bulk_modulus_bar - 7000.0) <= beta["ci95"]
    assert len(doc["fit"]["capacitance"]) == 4
    assert all(c["determined"] for c in doc["fit"]["capacitance"])
    assert doc["fit"]["covariance"]["method"].startswith("cluster-robust")
    # untouched: what was not identified keeps the base value
    assert b.fluid.air_ratio == BENCH.fluid.air_ratio
    md = (d / "identified.identification.md").read_text()
    assert "F_c,max [N] (+0.75 bar)" in md and "Correlation of the estimates" in md
    assert "+-0 " not in md and "+-0 |" not in md and "V0/beta_F" in md


def test_identified_bench_runs_in_simulate_and_verify(identified, tmp_path):
    d, _ = identified
    _ok("simulate", "--bench", d / "identified.toml", "--trajectory", "sine", "--duration",
        "3", "--out", tmp_path / "sim", "--no-plot")
    r = _ok("verify", d / "rec_step/timeseries.parquet", "--bench", d / "identified.toml",
            "--out", tmp_path / "ver")
    m = json.loads((tmp_path / "ver/verify.json").read_text())
    assert m["model"]["x"]["nrmse"] < 0.02 and "NRMSE" in r.output


def test_controller_built_from_the_identified_bench_tracks_better(identified):
    """The baseline controller's model (flow inversion with k_q and areas) from the
    identified bench vs from the default bench, both on the perturbed plant."""
    d, _ = identified
    truth = load_bench(d / "truth.toml")
    ident = load_bench(d / "identified.toml")
    rms = {}
    for name, cb in (("default", BENCH), ("identified", ident)):
        res = hf.simulate(truth, trajectory="sine", duration=10, noise=True, seed=7,
                          controller_bench=cb)
        rms[name] = res.summary()["rms_position_error_mm"]
    assert rms["identified"] < 0.8 * rms["default"], rms
    # the controller bench really enters the build: same bench twice is the plain run
    a = hf.simulate(truth, trajectory="sine", duration=3, noise=False)
    b = hf.simulate(truth, trajectory="sine", duration=3, noise=False, controller_bench=truth)
    np.testing.assert_array_equal(a.data, b.data)


def test_verify_a_foreign_csv_at_500_hz_through_a_channel_map(tmp_path):
    """A CSV logged at 500 Hz in bar / mm / volts, read through a channel map, resampled to
    the bench's 1 kHz (commands held) and replayed: it matches the model it came from."""
    res = hf.simulate(BENCH, trajectory="sine", duration=3.0, noise=False)
    k = slice(None, None, 2)
    cols = {"Time": res["t"][k], "Pos": 1e3 * res["x_meas"][k],
            "Ut": 10 * res["u_t_cmd"][k], "Ul": 10 * res["u_l_cmd"][k]}
    for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
        cols[c.upper()] = 1e-5 * res[f"{c}_meas"][k]
    np.savetxt(tmp_path / "log.csv", np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.10g")
    lines = ["[time]", 'channel = "Time"', "[channels.Pos]", 'signal = "x"', 'unit = "mm"',
             "[channels.Ut]", 'signal = "u_t"', 'unit = "V"', "[channels.Ul]",
             'signal = "u_l"', 'unit = "V"']
    for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
        lines += [f"[channels.{c.upper()}]", f'signal = "{c}"', 'unit = "bar"']
    (tmp_path / "map.toml").write_text("\n".join(lines) + "\n")
    _ok("verify", tmp_path / "log.csv", "--channel-map", tmp_path / "map.toml", "--out",
        tmp_path / "ver")
    m = json.loads((tmp_path / "ver/verify.json").read_text())
    assert m["duration_s"] == pytest.approx(3.0, abs=1e-9)
    assert m["model"]["x"]["nrmse"] < 0.02  # held 2 ms commands vs the original 1 ms
    assert m["model"]["p1"]["nrmse"] < 0.05
