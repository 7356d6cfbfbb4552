"""Validated configuration: the bench model and its SI parameter vector.

The names are loaded on first use (PEP 562), so that importing a light submodule
(``config.defaults``) does not build every pydantic model.
"""

_LAZY = {
    "Bench": "hydraulic_ftc.config.bench",
    "bench_travel": "hydraulic_ftc.config.derived",
    "natural_frequency": "hydraulic_ftc.config.derived",
    "plant_params": "hydraulic_ftc.config.derived",
    "sensor_params": "hydraulic_ftc.config.derived",
    "DEFAULT_BENCH": "hydraulic_ftc.config.loader",
    "bench_with": "hydraulic_ftc.config.loader",
    "load_bench": "hydraulic_ftc.config.loader",
    "validate_dict": "hydraulic_ftc.config.loader",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'hydraulic_ftc.config' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
