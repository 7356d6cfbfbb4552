"""Validated configuration: the bench model and its SI parameter vector."""

from hydraulic_ftc.config.bench import Bench
from hydraulic_ftc.config.derived import (
    bench_travel,
    natural_frequency,
    plant_params,
    sensor_params,
)
from hydraulic_ftc.config.loader import DEFAULT_BENCH, bench_with, load_bench, validate_dict

__all__ = [
    "Bench",
    "DEFAULT_BENCH",
    "bench_travel",
    "bench_with",
    "load_bench",
    "natural_frequency",
    "plant_params",
    "sensor_params",
    "validate_dict",
]
