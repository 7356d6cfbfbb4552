"""Controller model != plant (issue 10 item 1): controller_bench, scenario mismatch, --plant-bench.

The reference for the flow gain is (5.18): K_v = Q_N / sqrt(p_N), linear in the rated flow, so
a 0.85 factor on the rated flow is a 15 % lower flow gain of the plant.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

import hydraulic_ftc as hf
from hydraulic_ftc.analysis.metrics import rms
from hydraulic_ftc.cli import app
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.config.derived import plant_params
from hydraulic_ftc.config.loader import DEFAULT_BENCH
from hydraulic_ftc.config.scenario import Mismatch, apply_mismatch, load_scenario
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.sim.simulate import prepare

DUR = 2.0


def _run(**kw):
    return hf.simulate(controller="iarc", trajectory="sine", duration=DUR, **kw)


def test_controller_bench_equal_to_plant_is_bit_identical():
    sc = load_scenario("nominal")
    b = load_bench()
    r0 = _run(scenario=sc)
    r1 = _run(scenario=sc, controller_bench=b)
    r2 = _run(scenario=sc, controller_bench=DEFAULT_BENCH)  # a path too
    for r in (r1, r2):
        assert np.array_equal(r0.data, r.data) and np.array_equal(r0.diag, r.diag)
        assert r.meta["controller_bench"] == b.name and r.meta["controller_bench_is_plant"]
    # baseline as well
    rb0 = hf.simulate(controller="baseline", trajectory="sine", duration=DUR)
    rb1 = hf.simulate(controller="baseline", trajectory="sine", duration=DUR, controller_bench=b)
    assert np.array_equal(rb0.data, rb1.data)


def _kq(bench):
    return plant_params(bench)[ix.KQ_T]


def test_plant_with_lower_flow_gain_changes_tracking_and_meta_names_controller_bench():
    b = load_bench()
    plant = apply_mismatch(b, {"test_valve_flow_gain_factor": 0.85})
    plant = plant.model_copy(update={"name": "plant -15 % flow gain"})
    assert math.isclose(_kq(plant), 0.85 * _kq(b), rel_tol=1e-12)  # (5.18)
    sc = load_scenario("nominal")
    nominal = _run(scenario=sc)
    mism = _run(bench=plant, scenario=sc, controller_bench=b)
    assert mism.meta["controller_bench"] == b.name
    assert mism.meta["bench"] == "plant -15 % flow gain"
    assert not mism.meta["controller_bench_is_plant"]
    e0 = rms(nominal["x_ref"] - nominal["x"])
    e1 = rms(mism["x_ref"] - mism["x"])
    assert abs(e1 - e0) > 0.01 * e0  # the plant differs: the tracking does
    # the controller kept the controller bench's flow gain, the plant got the lower one
    prep = prepare(plant, "sine", DUR, "iarc", scenario=sc, controller_bench=b)
    assert prep.params.param_layout.view(prep.cp, "law.kq")[0] == pytest.approx(_kq(b))
    assert prep.p[ix.KQ_T] == pytest.approx(0.85 * _kq(b))
    # the same plant from a scenario's mismatch section gives the same run, bit for bit
    sc_m = sc.model_copy(update={"mismatch": Mismatch(test_valve_flow_gain_factor=0.85)})
    via_scenario = _run(scenario=sc_m)
    assert np.array_equal(via_scenario.data, mism.data)
    assert via_scenario.meta["mismatch"]["test_valve_flow_gain_factor"] == 0.85
    # baseline: the controller's parameter vector is the controller bench's
    pb = prepare(plant, "sine", DUR, "baseline", controller_bench=b)
    assert pb.params.param_layout.view(pb.cp, "kq_t")[0] == pytest.approx(_kq(b))


def test_mismatch_factors_and_delay_reach_the_plant():
    b = load_bench()
    m = Mismatch(test_dead_volumes_factor=1.3, bulk_modulus_factor=0.7, moving_mass_factor=1.1,
                 viscous_friction_factor=2.0, coulomb_friction_factor=0.5,
                 load_valve_flow_gain_factor=1.15, extra_delay_samples=1)
    p = apply_mismatch(b, m)
    tc = b.test_cylinder
    assert p.test_cylinder.dead_volume_rod_l == pytest.approx(1.3 * tc.dead_volume_rod_l)
    assert p.load_cylinder.dead_volume_rod_l == b.load_cylinder.dead_volume_rod_l
    assert p.fluid.bulk_modulus_bar == pytest.approx(0.7 * b.fluid.bulk_modulus_bar)
    assert p.mechanics.moving_mass_kg == pytest.approx(1.1 * b.mechanics.moving_mass_kg)
    assert p.mechanics.coulomb_friction_n == pytest.approx(0.5 * b.mechanics.coulomb_friction_n)
    assert p.load_valve.rated_flow_l_min == pytest.approx(1.15 * b.load_valve.rated_flow_l_min)
    assert p.sensors.control_delay_samples == b.sensors.control_delay_samples + 1
    sc = load_scenario("nominal").model_copy(update={"mismatch": Mismatch(extra_delay_samples=2)})
    prep = prepare(None, "sine", DUR, "iarc", scenario=sc)
    assert prep.delay == b.sensors.control_delay_samples + 2
    assert prep.meta["control_delay_samples"] == prep.delay
    assert Mismatch().is_identity() and not m.is_identity()


def _scenario_dict(**mismatch):
    d = tomllib.loads((hf.config.scenario.SCENARIO_DIR / "nominal.toml").read_text())
    d["mismatch"] = mismatch
    return d


@pytest.mark.parametrize("mm, field", [
    ({"test_valve_flow_gain_factor": -0.1}, "mismatch.test_valve_flow_gain_factor"),
    ({"flow_gain": 0.9}, "mismatch.flow_gain"),
    ({"extra_delay_samples": 1.5}, "mismatch.extra_delay_samples"),
    ({"bulk_modulus_factor": "0.7"}, "mismatch.bulk_modulus_factor"),
])
def test_mismatch_section_is_validated_with_field_names(tmp_path, mm, field):
    f = tmp_path / "s.toml"
    import tomli_w

    f.write_text(tomli_w.dumps(_scenario_dict(**mm)))
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_scenario(f)


def test_mismatch_giving_an_invalid_plant_names_the_bench_field():
    with pytest.raises(ConfigError, match=r"mismatch.*sensors\.control_delay_samples"):
        apply_mismatch(load_bench(), {"extra_delay_samples": 10})


def test_mismatch_with_a_different_controller_bench_is_refused():
    b = load_bench()
    other = apply_mismatch(b, {"moving_mass_factor": 1.2})
    sc = load_scenario("nominal").model_copy(
        update={"mismatch": Mismatch(test_valve_flow_gain_factor=0.85)})
    with pytest.raises(ConfigError, match="mismatch section"):
        prepare(b, "sine", DUR, "iarc", scenario=sc, controller_bench=other)


def test_sample_rate_must_agree():
    b = load_bench()
    d = b.model_dump()
    d["sensors"]["sample_rate_hz"] = 500.0
    other = hf.config.loader.validate_dict(type(b), d)
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        prepare(b, "sine", DUR, "baseline", controller_bench=other)


runner = CliRunner()


def _plant_file(tmp_path):
    import tomli_w

    d = load_bench().model_dump()
    d["test_valve"]["rated_flow_l_min"] *= 0.85
    d["name"] = "low flow plant"
    d["sensors"]["velocity_filter_hz"] = list(d["sensors"]["velocity_filter_hz"])
    f = tmp_path / "plant.toml"
    f.write_text(tomli_w.dumps(d))
    return f


def test_cli_plant_bench(tmp_path):
    import json

    pf = _plant_file(tmp_path)
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "--scenario", "nominal", "--trajectory", "sine",
                            "--duration", "2.5", "--plant-bench", str(pf), "--out", str(out),
                            "--no-plot"])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "summary.json").read_text())
    meta = meta["run"]
    assert meta["bench"] == "low flow plant" and meta["controller_bench"] == "AAU test bench"


def test_cli_plant_bench_conflicts_are_refused(tmp_path):
    import tomli_w

    pf = _plant_file(tmp_path)
    sc = tmp_path / "mm.toml"
    sc.write_text(tomli_w.dumps(_scenario_dict(test_valve_flow_gain_factor=0.9)))
    r = runner.invoke(app, ["simulate", "--scenario", str(sc), "--duration", "1",
                            "--plant-bench", str(pf), "--out", str(tmp_path / "a")])
    assert r.exit_code == 2 and "conflicts" in r.output
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())
    r = runner.invoke(app, ["simulate", "--controller", "open_loop", "--plant-bench", str(pf),
                            "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "open-loop" in r.output
