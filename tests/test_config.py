"""Bench configuration: validation errors name the field; derived SI quantities."""

from __future__ import annotations

import tomllib

import pytest

from hydraulic_ftc.config import DEFAULT_BENCH, load_bench, validate_dict
from hydraulic_ftc.config.bench import Bench
from hydraulic_ftc.config.derived import flow_gain, plant_params, valve_leak_coefficient
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix


def _default_dict() -> dict:
    with DEFAULT_BENCH.open("rb") as fh:
        return tomllib.load(fh)


def _write(tmp_path, data: dict):
    import tomli_w

    path = tmp_path / "bench.toml"
    path.write_bytes(tomli_w.dumps(data).encode())
    return path


def test_default_bench_loads_and_every_value_has_a_source():
    b = load_bench()
    assert b.test_cylinder.piston_diameter_mm == 80.0
    # every key line in the shipped file carries a comment: its unit is in the key name,
    # its source (thesis section/equation or "chosen") in the comment
    for line in DEFAULT_BENCH.read_text().splitlines():
        s = line.strip()
        if s and not s.startswith(("#", "[")) and "=" in s and not s.startswith("name"):
            assert "#" in s, f"no source comment on: {s}"


def test_negative_diameter_is_refused_with_the_field_name(tmp_path):
    d = _default_dict()
    d["test_cylinder"]["piston_diameter_mm"] = -80.0
    with pytest.raises(ConfigError, match=r"test_cylinder\.piston_diameter_mm"):
        load_bench(_write(tmp_path, d))


def test_missing_field_is_refused_with_the_field_name(tmp_path):
    d = _default_dict()
    del d["fluid"]["bulk_modulus_bar"]
    with pytest.raises(ConfigError, match=r"fluid\.bulk_modulus_bar: required field is missing"):
        load_bench(_write(tmp_path, d))


@pytest.mark.parametrize("damping", [0.0, -0.5])
def test_non_positive_damping_is_refused(tmp_path, damping):
    d = _default_dict()
    d["load_valve"]["damping"] = damping
    with pytest.raises(ConfigError, match=r"load_valve\.damping"):
        load_bench(_write(tmp_path, d))


def test_unknown_key_is_refused(tmp_path):
    d = _default_dict()
    d["mechanics"]["moving_mas_kg"] = 25.0
    with pytest.raises(ConfigError, match=r"mechanics\.moving_mas_kg: unknown field"):
        load_bench(_write(tmp_path, d))


def test_air_ratio_range_and_rod_larger_than_piston(tmp_path):
    d = _default_dict()
    d["fluid"]["air_ratio"] = 0.2
    with pytest.raises(ConfigError, match=r"fluid\.air_ratio"):
        validate_dict(Bench, d)
    d = _default_dict()
    d["load_cylinder"]["rod_diameter_mm"] = 45.0
    with pytest.raises(ConfigError, match=r"load_cylinder.*rod_diameter_mm"):
        validate_dict(Bench, d)


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fluid\nbulk = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_bench(bad)
    with pytest.raises(ConfigError, match="file not found"):
        load_bench(tmp_path / "nope.toml")


def test_si_conversion():
    b = load_bench()
    p = plant_params(b)
    # (5.18): k_q = Q_N / sqrt(p_N) = (40 / 60000) / sqrt(35e5)
    assert flow_gain(b.test_valve) == pytest.approx((40 / 60000) / 35e5**0.5, rel=1e-12)
    # C.2.1: 1.2 L/min at 140 bar, linear
    assert valve_leak_coefficient(b.test_valve) == pytest.approx(1.2 / 60000 / 140e5, rel=1e-12)
    assert p[ix.BETA_F] == 7000e5
    assert p[ix.K_C] == pytest.approx(1e-3)
    assert p[ix.X_MIN] == pytest.approx(-0.2) and p[ix.X_MAX] == pytest.approx(0.2)
