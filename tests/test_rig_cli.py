"""`hftc rig` refuses bad input with exit code 2, naming the field, and leaves nothing behind."""

from typer.testing import CliRunner

from hydraulic_ftc.cli import app

runner = CliRunner()


def test_unknown_scenario(tmp_path):
    out = tmp_path / "r"
    r = runner.invoke(app, ["rig", "run", "--scenario", "no_such", "--record", str(out)])
    assert r.exit_code == 2 and "no_such" in r.output
    assert not out.exists()


def test_unknown_backend(tmp_path):
    r = runner.invoke(app, ["rig", "run", "--backend", "serial", "--record", str(tmp_path / "r")])
    assert r.exit_code == 2 and "backend" in r.output


def test_bad_settings_file_names_the_field(tmp_path):
    st = tmp_path / "s.toml"
    st.write_text("[limits]\nlost_periods_max = 0\n")
    r = runner.invoke(app, ["rig", "run", "--settings", str(st), "--record", str(tmp_path / "r")])
    assert r.exit_code == 2 and "limits.lost_periods_max" in r.output
    st.write_text("[limits]\nfrozen_channels = ['x_meas', 'nonsense']\n")
    r = runner.invoke(app, ["rig", "run", "--settings", str(st), "--record", str(tmp_path / "r")])
    assert r.exit_code == 2 and "nonsense" in r.output


def test_bench_control_without_a_bench():
    r = runner.invoke(app, ["rig", "bench-control", "status", "--address", "127.0.0.1:9"])
    assert r.exit_code == 2 and "no reply" in r.output


def test_channel_map_in_the_bench_file(tmp_path):
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.loader import DEFAULT_BENCH
    from hydraulic_ftc.errors import ConfigError

    text = DEFAULT_BENCH.read_text() + "\n[io.p1_meas]\ngain = 0.0\n"
    p = tmp_path / "b.toml"
    p.write_text(text)
    try:
        load_bench(p)
    except ConfigError as e:
        assert "io.p1_meas" in str(e) and "gain" in str(e)
    else:
        raise AssertionError("a zero gain was accepted")
    p.write_text(DEFAULT_BENCH.read_text() + "\n[io.p1_meas]\ngain = 2e5\noffset = 1e5\n")
    b = load_bench(p)
    assert b.io.p1_meas.gain == 2e5 and b.io.x_meas.gain == 0.02  # others keep defaults
