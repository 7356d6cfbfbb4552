"""Issue 21, "one fault catalogue owned by config/": every fault class once
(config/fault_catalogue.py), read by scenarios, the simulator, the virtual bench, the panel,
the campaign report and ``hftc faults`` — and every result bit for bit as before."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hydraulic_ftc.config import fault_catalogue as fc
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.config.scenario import Scenario, Signals, load_scenario
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import virtual_bench as vb

DATA = Path(__file__).parent / "data"
QUICK = DATA / "every_fault_quick.toml"


def _scenario(signal: str, value: float) -> Scenario:
    base = load_scenario("nominal").model_dump(exclude_none=True)
    base["signals"] = {signal: {"kind": "constant", "value": value}}
    return Scenario.model_validate(base)


def test_every_copy_is_the_catalogue():
    """The scenario's signals, the virtual bench's FaultSet / FAULT_COLUMNS, the panel's
    fault list and the campaign's events are the catalogue's, with its ranges (before: five
    hand-kept copies)."""
    from hydraulic_ftc.analysis.campaign import EVENT_SIGNALS
    from hydraulic_ftc.control import iarc_controller as ic
    from hydraulic_ftc.panel.api import FAULT_FIELDS

    assert tuple(Signals.model_fields) == fc.SIGNALS
    assert tuple(vb.FaultSet.model_fields) == fc.BENCH_FIELDS
    assert FAULT_FIELDS == fc.BENCH_FIELDS
    schema = vb.FaultSet.model_json_schema()["properties"]
    for f in fc.CATALOGUE:
        assert (schema[f.bench_field]["minimum"], schema[f.bench_field]["maximum"]) == \
            (f.lo, f.hi)
        assert vb.FAULT_COLUMNS[f.bench_field] == (ix.SCHED_NAMES.index(f.column),
                                                  f.si_factor)
        assert f.where in fc.WHERE and all(1 <= i <= 7 for i in f.thetas)
        assert f.range_text in Signals.model_fields[f.signal].description
    assert [ic.CSCHED_NAMES.index(n) for n in ("m_emu", "b_emu", "fc_emu")] == \
        [ic.CS_M_EMU, ic.CS_B_EMU, ic.CS_FC_EMU]
    # the campaign's fault events per estimate, as they were written out before
    assert EVENT_SIGNALS == {
        0: ("emulated_mass_kg",), 1: ("emulated_viscous_ns_m",), 2: ("emulated_coulomb_n",),
        4: ("air_ratio",), 5: ("internal_leak_mm2", "external_leak_1_mm2"),
        6: ("internal_leak_mm2", "external_leak_2_mm2")}
    # the browser panel takes its fault table from the server, no list of its own
    js = (Path(vb.__file__).parents[1] / "panel" / "static" / "panel.js").read_text()
    assert "/panel/api/faults/catalogue" in js and "added_mass_kg" not in js


@pytest.mark.parametrize("f", fc.CATALOGUE, ids=lambda f: f.name)
def test_out_of_range_is_refused_alike_by_scenario_and_bench(f):
    """A value outside the one range: the scenario and the virtual bench refuse it with the
    same message (before: different ranges and messages)."""
    t = np.arange(11) * 1e-3
    text = f"values must lie in {f.range_text}"
    for bad in (f.lo - 1.0, f.hi * 1.5 + 1.0):
        with pytest.raises(ConfigError) as e_sc:
            _scenario(f.signal, bad).sampled(t)
        with pytest.raises(ConfigError) as e_vb:
            vb.validate_faults({f.bench_field: bad})
        assert str(e_sc.value).endswith(f"signals.{f.signal}: {text}")
        assert str(e_vb.value) == f"fault: {f.bench_field}: {text}"
    with pytest.raises(ConfigError) as e_vb:  # a scenario profile refuses NaN when parsed
        vb.validate_faults({f.bench_field: math.nan})
    assert str(e_vb.value) == f"fault: {f.bench_field}: {text}"
    for ok in (f.lo, f.hi):
        _scenario(f.signal, ok).sampled(t)
        assert vb.validate_faults({f.bench_field: ok}) == {f.schedule_index: ok * f.si_factor}


def test_supply_down_to_tank_pressure_on_the_virtual_bench_too():
    """The reconciled supply range [0, 400] bar: the virtual bench takes a lost pump
    (supply at the tank pressure, as scenario pump_loss does; before: refused below 1 bar and
    at the tank pressure) and still refuses less than the tank pressure, applying nothing."""
    bench = load_bench()
    plant = vb.VirtualPlant(bench, noise=False)
    pt_bar = plant.sched[ix.S_PT] / 1e5
    plant.apply_faults(vb.validate_faults({"supply_pressure_bar": pt_bar}))
    assert plant.faults_now()["supply_pressure_bar"] == pytest.approx(pt_bar)
    for _ in range(50):
        plant.tick(0.1, 0.0)
    assert np.all(np.isfinite(plant.s))
    before = plant.sched.copy()
    cols = vb.validate_faults({"supply_pressure_bar": 0.5 * pt_bar, "internal_leak_mm2": 1.0})
    with pytest.raises(ConfigError, match="supply_pressure_bar: must not fall below the tank"):
        plant.apply_faults(cols)
    assert np.array_equal(plant.sched, before)  # the leak of the refused set was not applied


def test_schedules_and_runs_are_bit_for_bit_the_saved_ones():
    """Must not change: the plant and controller schedules and the IARC runs of a scenario in
    which every fault signal changes, both load modes, equal those saved before the catalogue
    (tests/data/every_fault_quick_before.npz, written by the code of commit 9b6fb33)."""
    import hydraulic_ftc as hf
    from hydraulic_ftc.control import iarc_controller as ic
    from hydraulic_ftc.sim.simulate import build_schedule, scenario_inputs

    ref = np.load(DATA / "every_fault_quick_before.npz")
    bench = load_bench()
    for lm in ("force_controller", "ideal"):
        sc = load_scenario(QUICK).model_copy(update={"load_mode": lm})
        t = np.arange(int(round(sc.duration_s / 1e-3)) + 1) * 1e-3
        cs = np.zeros((len(t), ic.N_CSCHED))
        sched = build_schedule(bench, t, scenario_inputs(sc, t, {}, cs))
        assert np.array_equal(sched, ref[f"sched_{lm}"]), lm
        assert np.array_equal(cs, ref[f"csched_{lm}"]), lm
        assert np.array_equal(vb.scenario_plant_schedule(bench, str(QUICK), None, 1e-3, lm),
                              ref[f"sched_{lm}"]), lm
        res = hf.simulate(scenario=sc, controller="iarc")
        assert np.array_equal(np.asarray(res.data)[::10], ref[f"run_{lm}"]), lm
        assert np.array_equal(np.asarray(res.diag)[::10], ref[f"diag_{lm}"], equal_nan=True), lm


def test_hftc_faults_lists_the_catalogue():
    """``hftc faults`` prints every class; ``--json`` gives the catalogue for machines."""
    from hydraulic_ftc.cli import app

    runner = CliRunner()
    out = runner.invoke(app, ["faults"], env={"COLUMNS": "250"})
    assert out.exit_code == 0, out.output
    for f in fc.CATALOGUE:
        assert f.name in out.output and f.signal in out.output
    out = runner.invoke(app, ["faults", "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.output)
    assert [d["name"] for d in doc["faults"]] == [f.name for f in fc.CATALOGUE]
    assert doc["faults"][-1]["range"] == [0.0, 400.0] and doc["faults"][-1]["unit"] == "bar"


def test_campaign_report_labels_faults_from_the_catalogue():
    """The campaign report's "Faults injected" section names each scenario's fault classes
    with the catalogue's labels, sizes and estimates."""
    from hydraulic_ftc.analysis.campaign import CampaignOptions, _faults_markdown

    md = "\n".join(_faults_markdown(CampaignOptions(scenarios=("leakage", "supply_drop"))))
    assert ("`leakage`: extra mass M_eq 6500 kg (θ1); internal leakage (chamber 1 -> 2) "
            "0 to 3 mm2 (θ6, θ7); external leakage, chamber 1 0 to 0.6 mm2 (θ6)") in md
    assert "`supply_drop`: extra mass M_eq 6500 kg (θ1); supply pressure 140 to 180 bar" in md
