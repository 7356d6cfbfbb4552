"""Issue 8, items 3, 4, 5, 7: bad input is refused with the field named and exit code 2.

Each test reproduces one input of the issue that used to pass silently, end in a traceback
(exit 1), or mangle the message, and checks the message names the field or option.
"""

from __future__ import annotations

import json
import math

import pytest

from hydraulic_ftc.config.loader import DATA_DIR
from issue8_helpers import bench_file, refused, run

SCEN = DATA_DIR / "scenarios"
PRESETS = DATA_DIR / "presets"


def _strict_json(text: str):
    """json.loads that refuses NaN / Infinity (not JSON, RFC 8259)."""
    def bad(token):
        raise ValueError(f"invalid JSON constant {token}")
    return json.loads(text, parse_constant=bad)


# ---- item 3: validation gaps --------------------------------------------------------------

@pytest.mark.parametrize("key, value, field", [
    ("moving_mass_kg", "inf", "mechanics.moving_mass_kg"),          # rule only > 0
    ("coulomb_friction_n", "inf", "mechanics.coulomb_friction_n"),   # rule only >= 0
    ("bulk_modulus_bar", "nan", "fluid.bulk_modulus_bar"),
    ("position_sigma_mm", "inf", "sensors.position_sigma_mm"),       # gave Infinity in JSON
    ("piston_diameter_mm", '"80.0"', "test_cylinder.piston_diameter_mm"),  # was converted
    ("velocity_from_position", '"yes"', "sensors.velocity_from_position"),
    ("control_delay_samples", "1.0", "sensors.control_delay_samples"),
    ("end_stop_stiffness_n_m", "1e300", "mechanics.end_stop_stiffness_n_m"),  # OverflowError
    ("stroke_mm", "1e300", "test_cylinder.stroke_mm"),
])
def test_bench_values_are_strict_and_finite(tmp_path, key, value, field):
    b = bench_file(tmp_path, **{key: value})
    out = tmp_path / "out"
    refused(run("simulate", "--bench", b, "--trajectory", "sine", "--duration", 3,
                "--out", out), field)
    refused(run("show-bench", "--bench", b), field)
    assert not out.exists()


def _scenario(tmp_path, base: str, replace: dict[str, str]) -> str:
    text = (SCEN / f"{base}.toml").read_text()
    for a, b in replace.items():
        assert a in text, a
        text = text.replace(a, b)
    p = tmp_path / f"{base}_edited.toml"
    p.write_text(text)
    return str(p)


def test_nan_in_step_times_and_initial_estimates_is_refused(tmp_path):
    sc = _scenario(tmp_path, "mass_step", {"times = [15.0, 35.0]": "times = [nan, 35.0]"})
    refused(run("simulate", "--scenario", sc, "--duration", 3, "--out", tmp_path / "o"),
            "signals.emulated_mass_kg", "times")
    sc = _scenario(tmp_path, "mass_step", {"mass_kg = 7000.0": "mass_kg = nan"})
    refused(run("simulate", "--scenario", sc, "--duration", 3, "--out", tmp_path / "o"),
            "initial_estimates.mass_kg")
    sc = _scenario(tmp_path, "mass_step", {"seed = 2": 'seed = "2"'})
    refused(run("simulate", "--scenario", sc, "--duration", 3, "--out", tmp_path / "o"), "seed")
    assert not (tmp_path / "o").exists()


def test_a_step_after_the_end_of_the_run_is_reported(tmp_path):
    out = tmp_path / "o"
    r = run("simulate", "--scenario", "mass_step", "--duration", 3, "--no-plot", "--out", out)
    assert r.exit_code == 0, r.output
    flat = " ".join(r.output.split())
    assert "signals.emulated_mass_kg" in flat and "15, 35 s" in flat and "do not happen" in flat
    doc = _strict_json((out / "summary.json").read_text())
    assert any("emulated_mass_kg" in w for w in doc["run"]["warnings"])


def test_emulated_mass_below_minus_the_bench_mass_is_refused(tmp_path):
    # a 5 kg bench with -20 kg emulated gave "math domain error"
    b = bench_file(tmp_path, moving_mass_kg="5.0")
    sc = _scenario(tmp_path, "mass_step",
                   {"values = [6500.0, 8500.0, 6500.0]": "values = [6500.0, -20.0, 6500.0]",
                    "times = [15.0, 35.0]": "times = [1.0, 35.0]"})
    for mode in ("force_controller", "ideal"):
        r = run("simulate", "--bench", b, "--scenario", sc, "--load-mode", mode, "--duration",
                3, "--out", tmp_path / "o")
        refused(r, "mechanics.moving_mass_kg", "total mass", "-15")
        assert "math domain" not in r.output


def test_summary_json_is_valid_json(tmp_path):
    out = tmp_path / "o"
    r = run("simulate", "--scenario", "nominal", "--trajectory", "sine", "--duration", 3,
            "--no-plot", "--out", out)
    assert r.exit_code == 0, r.output
    doc = _strict_json((out / "summary.json").read_text())  # no Infinity / NaN tokens
    assert math.isfinite(doc["summary"]["rms_position_error_mm"])


# ---- item 4: tracebacks instead of a message ----------------------------------------------

LATIN1 = "# Gr\xfc\xdfe\n".encode("latin-1")


def test_non_utf8_files_are_refused_with_exit_2(tmp_path):
    from hydraulic_ftc.config import DEFAULT_BENCH

    b = tmp_path / "bench.toml"
    b.write_bytes(LATIN1 + DEFAULT_BENCH.read_bytes())
    refused(run("show-bench", "--bench", b), "bench.toml", "UTF-8")
    s = tmp_path / "scen.toml"
    s.write_bytes(LATIN1 + (SCEN / "nominal.toml").read_bytes())
    refused(run("simulate", "--scenario", s, "--out", tmp_path / "o"), "scen.toml", "UTF-8")
    c = tmp_path / "traj.csv"
    c.write_bytes(b"t,x\n0,0\n" + "1,0.01 \xb5\n".encode("latin-1"))
    refused(run("simulate", "--trajectory", c, "--out", tmp_path / "o"), "traj.csv", "UTF-8")
    sup = tmp_path / "supply.csv"
    sup.write_bytes("t,ps_bar\n0,180\n1,170\xb0\n".encode("latin-1"))
    refused(run("simulate", "--supply", sup, "--trajectory", "sine", "--duration", 3,
                "--out", tmp_path / "o"), "supply.csv", "UTF-8")
    v = tmp_path / "valves.csv"
    v.write_bytes("t,u_t\n0,0\n1,0.1\xb0\n".encode("latin-1"))
    refused(run("simulate", "--controller", "open_loop", "--valves", v, "--trajectory",
                "constant", "--duration", 2, "--out", tmp_path / "o"), "valves.csv", "UTF-8")
    assert not (tmp_path / "o").exists()


def test_negative_seed_and_workers_are_refused(tmp_path):
    refused(run("simulate", "--seed", -1, "--out", tmp_path / "o"), "--seed")
    refused(run("campaign", "--workers", -2, "--out", tmp_path / "o"), "--workers")
    refused(run("campaign", "--workers", 0, "--out", tmp_path / "o"), "--workers")
    refused(run("tune", "gains", "--workers", -2, "--out", tmp_path / "o"), "--workers")
    assert not (tmp_path / "o").exists()


def test_estimator_cutoff_above_nyquist_is_refused(tmp_path):
    est = tmp_path / "est.toml"
    text = (PRESETS / "estimator_cutoff_4hz.toml").read_text()
    assert "cutoff_hz = 4.0" in text
    est.write_text(text.replace("cutoff_hz = 4.0", "cutoff_hz = 600.0"))
    r = run("simulate", "--scenario", "nominal", "--estimator", est, "--trajectory", "sine",
            "--duration", 3, "--out", tmp_path / "o")
    refused(r, "cutoff_hz", "Nyquist", "500")
    r = run("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--estimator", est,
            "--duration", 3, "--workers", 1, "--out", tmp_path / "o")
    assert r.exit_code == 2, r.output


# ---- item 5: Rich markup ------------------------------------------------------------------

def test_user_text_and_units_are_not_rich_markup(tmp_path):
    r = run("show-bench", "--bench", "x[/red].toml")  # was a MarkupError traceback
    refused(r, "x[/red].toml")
    r = run("simulate", "--help")
    assert r.exit_code == 0
    flat = " ".join(r.output.split())
    assert "length [s]" in flat and "t [s], u_t, u_l in [-1, 1]" in flat
    out = tmp_path / "o"
    r = run("simulate", "--trajectory", "sine", "--duration", 3, "--no-plot", "--out", out)
    assert "RMS position error [mm]" in r.output and "p1 min / max [bar]" in r.output
    b = bench_file(tmp_path, name="bench[mm].toml", damping="-1.0")
    refused(run("show-bench", "--bench", b), "bench[mm].toml", "damping")


# ---- item 7: smaller defects --------------------------------------------------------------

def test_campaign_runs_only_the_trajectories_asked_for(tmp_path):
    # failed on the optimisation run (>= 25 s) that --trajectories sine did not ask for
    out = tmp_path / "c"
    r = run("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 3,
            "--workers", 1, "--out", out)
    assert r.exit_code == 0, r.output
    cases = json.loads((out / "campaign.json").read_text())["cases"]
    assert [(c["scenario"], c["trajectory"]) for c in cases] == [("nominal", "sine")]
    # the default set includes it: a too short --duration is refused before any run
    r = run("campaign", "--scenarios", "nominal", "--duration", 3, "--workers", 1,
            "--out", tmp_path / "d")
    refused(r, "--duration", "optimisation", "--trajectories")
    assert not (tmp_path / "d").exists()


def test_supply_csv_header_may_have_spaces(tmp_path):
    sup = tmp_path / "supply.csv"
    sup.write_text("t, ps_bar\n0, 180\n1.5, 150\n3, 150\n")
    out = tmp_path / "o"
    r = run("simulate", "--supply", sup, "--trajectory", "sine", "--duration", 3, "--no-plot",
            "--out", out)
    assert r.exit_code == 0, r.output
    s = _strict_json((out / "summary.json").read_text())
    assert s["run"]["inputs_overridden"] == ["ps"]


def test_conflicting_options_are_refused_or_say_which_wins(tmp_path):
    o = tmp_path / "o"
    refused(run("simulate", "--gains", "table_9_2", "--trajectory", "sine", "--duration", 3,
                "--out", o), "--gains", "--controller baseline")
    refused(run("simulate", "--load-mode", "ideal", "--trajectory", "sine", "--duration", 3,
                "--out", o), "--load-mode")
    sup = tmp_path / "supply.csv"
    sup.write_text("t,ps_bar\n0,180\n3,150\n")
    refused(run("simulate", "--scenario", "supply_drop", "--supply", sup, "--duration", 3,
                "--out", o), "--supply", "signals.supply_pressure_bar")
    assert not o.exists()
    r = run("simulate", "--scenario", "nominal", "--trajectory", "sine", "--load-mode", "ideal",
            "--duration", 3, "--no-plot", "--out", o)
    assert r.exit_code == 0, r.output
    assert "--load-mode ideal overrides" in " ".join(r.output.split())
    assert _strict_json((o / "summary.json").read_text())["run"]["load_mode"] == "ideal"


def test_a_name_is_the_shipped_preset_even_if_a_file_of_that_name_exists(tmp_path,
                                                                         monkeypatch):
    from hydraulic_ftc.config.iarc import load_gains
    from hydraulic_ftc.config.scenario import load_scenario

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mass_step").mkdir()          # a folder named like a scenario
    (tmp_path / "ga").write_text("junk = 1")  # a file named like a gains preset
    assert load_scenario("mass_step").name == "mass_step"
    assert load_gains("ga").k1_1_s > 0
    # a path is a path: it has a suffix or a folder separator
    (tmp_path / "mine.toml").write_text((SCEN / "nominal.toml").read_text())
    assert load_scenario("mine.toml").name == "nominal"
    assert load_scenario("./mine.toml").name == "nominal"
    r = run("simulate", "--scenario", "./mass_step", "--out", tmp_path / "o")
    refused(r, "mass_step")
