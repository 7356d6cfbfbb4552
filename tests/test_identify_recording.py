"""Reading recordings: the simulator's Parquet, the runtime's TDMS layout, foreign TDMS/CSV
with a channel map; bad files and maps are refused naming the channel or field."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import hydraulic_ftc as hf
from hydraulic_ftc.cli import app
from hydraulic_ftc.identify.recording import RecordingError, read_recording


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    res = hf.simulate(trajectory="sine", duration=2.5, noise=True, seed=4)
    res.save(d, plot=False)
    return res, d / "timeseries.parquet"


def test_simulator_parquet_reads_measured_signals_and_commanded_valves(sim_run):
    res, path = sim_run
    rec = read_recording(path)
    assert rec.dt == pytest.approx(1e-3)
    # measured (noisy) signals, not the true state; the computed command, not the delayed one
    np.testing.assert_array_equal(rec["x"], res["x_meas"])
    np.testing.assert_array_equal(rec["p3"], res["p3_meas"])
    np.testing.assert_array_equal(rec["u_t"], res["u_t_cmd"])
    np.testing.assert_array_equal(rec["ps"], res["ps_meas"])
    assert rec.meta["bench"]["name"] == "AAU test bench"


def _write_runtime_tdms(path, res, bar_unit=True):
    from nptdms import ChannelObject, RootObject, TdmsWriter

    f = 1e-5 if bar_unit else 1.0
    unit = "bar" if bar_unit else "Pa"
    chans = [ChannelObject("system", "t", res["t"], properties={"unit_string": "s"}),
             ChannelObject("measurements", "x_meas", res["x_meas"],
                           properties={"unit_string": "m"})]
    for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
        chans.append(ChannelObject("measurements", f"{c}_meas", res[f"{c}_meas"] * f,
                                   properties={"unit_string": unit}))
    chans += [ChannelObject("commands", "u_t_cmd", res["u_t_cmd"]),
              ChannelObject("commands", "u_l_cmd", res["u_l_cmd"]),
              ChannelObject("estimates", "theta1_hat", np.zeros(len(res["t"])))]
    with TdmsWriter(path) as w:
        w.write_segment([RootObject(properties={"bench": "virtual"})] + chans)


def test_runtime_tdms_layout_with_units(sim_run, tmp_path):
    res, _ = sim_run
    p = tmp_path / "recording.tdms"
    _write_runtime_tdms(p, res)
    rec = read_recording(p)
    np.testing.assert_allclose(rec["p1"], res["p1_meas"], rtol=1e-12)  # bar -> Pa
    np.testing.assert_array_equal(rec["u_l"], res["u_l_cmd"])
    assert rec.meta["bench"] == "virtual"


def test_foreign_tdms_and_csv_through_a_channel_map(sim_run, tmp_path):
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    res, _ = sim_run
    # a LabVIEW-style file: position in mm with a gain/offset calibration, pressures in
    # bar, valve commands in volts (+-10 V = +-1)
    raw_x = (1e3 * res["x_meas"] - 0.5) / 2.0  # the file holds (x_mm - 0.5) / 2
    chans = {"Pos": raw_x, "V_test": 10 * res["u_t_cmd"], "V_load": 10 * res["u_l_cmd"]}
    for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
        chans[f"P_{c}"] = 1e-5 * res[f"{c}_meas"]
    with TdmsWriter(tmp_path / "lv.tdms") as w:
        w.write_segment([GroupObject("Data")] + [
            ChannelObject("Data", k, v, properties={"wf_increment": 1e-3})
            for k, v in chans.items()])
    mp = tmp_path / "map.toml"
    lines = ['group = "Data"', "[time]", "sample_rate_hz = 1000.0",
             '[channels.Pos]', 'signal = "x"', 'unit = "mm"', "gain = 2.0", "offset = 0.5",
             '[channels.V_test]', 'signal = "u_t"', 'unit = "V"',
             '[channels.V_load]', 'signal = "u_l"', 'unit = "V"']
    for c in ("p1", "p2", "p3", "p4", "ps", "pt"):
        lines += [f"[channels.P_{c}]", f'signal = "{c}"', 'unit = "bar"']
    mp.write_text("\n".join(lines) + "\n")
    rec = read_recording(tmp_path / "lv.tdms", mp)
    np.testing.assert_allclose(rec["x"], res["x_meas"], atol=1e-12)
    np.testing.assert_allclose(rec["u_t"], res["u_t_cmd"], atol=1e-12)
    np.testing.assert_allclose(rec["p4"], res["p4_meas"], rtol=1e-12)
    # the same data as CSV, time in ms in a column
    csvp = tmp_path / "lv.csv"
    cols = {"time_ms": 1e3 * res["t"], **chans}
    np.savetxt(csvp, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.12g")
    mp2 = tmp_path / "map_csv.toml"
    mp2.write_text(mp.read_text().replace('group = "Data"\n', "").replace(
        "sample_rate_hz = 1000.0", 'channel = "time_ms"\nunit = "ms"'))
    rec2 = read_recording(csvp, mp2)
    np.testing.assert_allclose(rec2["x"], res["x_meas"], atol=1e-9)
    assert rec2.dt == pytest.approx(1e-3)


def _csv(tmp_path, text, name="r.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


MAP_OK = """[time]
channel = "t"
[channels.pos]
signal = "x"
unit = "mm"
[channels.cmd]
signal = "u_t"
unit = "-"
"""


@pytest.mark.parametrize("map_text, needle", [
    (MAP_OK.replace('signal = "x"', 'signal = "xx"'), "channels.pos: Value error, unknown signal"),
    (MAP_OK.replace('unit = "mm"', 'unit = "bar"'), "channels.pos: Value error, unit 'bar'"),
    (MAP_OK.replace('signal = "u_t"', 'signal = "x"\nunit2 = 1'), "channels.cmd.unit2"),
    (MAP_OK.replace('signal = "u_t"\nunit = "-"', 'signal = "x"\nunit = "m"'),
     "signal 'x' mapped twice"),
    (MAP_OK.replace('channel = "t"', 'channel = "t"\nsample_rate_hz = 5.0'), "time"),
])
def test_bad_channel_maps_are_refused_naming_the_field(tmp_path, map_text, needle):
    rec = _csv(tmp_path, "t,pos,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)))
    with pytest.raises(RecordingError, match="map.toml") as e:
        read_recording(rec, _csv(tmp_path, map_text, "map.toml"))
    assert needle in str(e.value)


@pytest.mark.parametrize("body, needle", [
    ("t,pos,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)).replace(
        "0.005,5,0", "0.005,nan,0"), "channel 'pos': NaN or infinity at sample 5"),
    ("t,pos,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)).replace(
        "0.005,5,0", "0.005,abc,0"), "column 'pos', row 7: not a number"),
    ("t,pos,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)).replace(
        "0.005,", "0.002,"), "channel 't': time not strictly increasing"),
    ("t,pos,cmd\n" + "".join(f"{k * 0.001},{k},2\n" for k in range(20)),
     "channel 'cmd' (u_t): valve command outside [-1, 1]"),
    ("t,position,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)),
     "channel 'pos' of the channel map not in the file"),
])
def test_bad_recordings_are_refused_naming_the_channel(tmp_path, body, needle):
    with pytest.raises(RecordingError) as e:
        read_recording(_csv(tmp_path, body), _csv(tmp_path, MAP_OK, "map.toml"))
    assert needle in str(e.value)


def test_csv_without_map_and_foreign_tdms_without_map_are_refused(tmp_path, sim_run):
    from nptdms import ChannelObject, TdmsWriter

    with pytest.raises(RecordingError, match="needs a channel map"):
        read_recording(_csv(tmp_path, "t,x\n0,0\n"))
    with TdmsWriter(tmp_path / "f.tdms") as w:
        w.write_segment([ChannelObject("Data", "Pos", np.zeros(20))])
    with pytest.raises(RecordingError, match="not a hydraulic_ftc runtime recording"):
        read_recording(tmp_path / "f.tdms")
    (tmp_path / "broken.tdms").write_bytes(b"not a tdms file at all")
    with pytest.raises(RecordingError, match="not a readable TDMS file"):
        read_recording(tmp_path / "broken.tdms")


def test_cli_verify_refuses_a_bad_map_with_exit_2_and_writes_nothing(tmp_path):
    rec = _csv(tmp_path, "t,pos,cmd\n" + "".join(f"{k * 0.001},{k},0\n" for k in range(20)))
    mp = _csv(tmp_path, MAP_OK.replace('unit = "mm"', 'unit = "furlong"'), "map.toml")
    out = tmp_path / "ver"
    r = CliRunner().invoke(app, ["verify", str(rec), "--channel-map", str(mp),
                                 "--out", str(out)])
    assert r.exit_code == 2
    assert "channels.pos" in r.output and "furlong" in r.output
    assert not out.exists()
    # a readable recording without the signals a replay needs: named, exit 2
    mp.write_text(MAP_OK)
    r = CliRunner().invoke(app, ["verify", str(rec), "--channel-map", str(mp),
                                 "--out", str(out)])
    assert r.exit_code == 2 and "needs signal(s) p1, p2" in r.output
    assert not out.exists()


def test_runtime_layout_uses_the_sent_commands_and_si_units(sim_run, tmp_path):
    """The runtime (rig/, issue 9) records seq, unit "SI", the controller's unlimited
    u_t_cmd and the limited command sent, u_t: the replay needs the one sent."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    res, _ = sim_run
    n = len(res["t"])
    sent = res["u_t_cmd"]
    unlimited = sent.copy()
    unlimited[:5] = 1.3  # what the controller asked for before the limit
    cols = [("seq", "-", "system", np.arange(n, dtype=float)), ("t", "s", "system", res["t"])]
    cols += [(f"{c}_meas", "SI", "measurements", res[f"{c}_meas"])
             for c in ("x", "v", "p1", "p2", "p3", "p4", "ps", "pt")]
    cols += [("x", "m", "measurements", np.full(n, np.nan)),  # true state: NaN on hardware
             ("u_t_cmd", "-", "commands", unlimited), ("u_l_cmd", "-", "commands",
                                                       res["u_l_cmd"]),
             ("u_t", "-", "commands", sent), ("u_l", "-", "commands", res["u_l_cmd"])]
    with TdmsWriter(tmp_path / "recording.tdms") as w:
        w.write_segment([RootObject()] + [GroupObject(g) for g in
                                          ("system", "measurements", "commands",
                                           "estimates")]
                        + [ChannelObject(g, name, v, properties={"unit_string": u})
                           for name, u, g, v in cols])
    fields = [pa.field(name, pa.float64(), metadata={"unit": u, "group": g})
              for name, u, g, _ in cols]
    pq.write_table(pa.Table.from_arrays([pa.array(v) for *_, v in cols],
                                        schema=pa.schema(fields)),
                   tmp_path / "recording.parquet")
    for f in ("recording.tdms", "recording.parquet"):
        rec = read_recording(tmp_path / f)
        np.testing.assert_array_equal(rec["u_t"], sent)
        np.testing.assert_array_equal(rec["x"], res["x_meas"])
        np.testing.assert_array_equal(rec["p2"], res["p2_meas"])
