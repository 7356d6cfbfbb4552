"""hydraulic_ftc: fault-tolerant control of hydraulic servo-systems.

Quick start::

    import hydraulic_ftc as hf
    res = hf.simulate(trajectory="sine", duration=10)
    print(res.summary()["rms_position_error_mm"])

Importing the package is cheap (``hftc --help`` must not wait for numba, scipy or pydantic):
the names below are loaded on first use (PEP 562).
"""

from hydraulic_ftc import _numba_cache  # noqa: F401  (must run before numba compiles)
from hydraulic_ftc._reports import REPORTS as _REPORTS
from hydraulic_ftc.errors import ConfigError, HftcError, SimulationError, TrajectoryError

_LAZY = {
    "Bench": ("hydraulic_ftc.config", "Bench"),
    "load_bench": ("hydraulic_ftc.config", "load_bench"),
    "Result": ("hydraulic_ftc.sim.result", "Result"),
    "use_reports": ("hydraulic_ftc.sim.result", "use_reports"),
    "simulate": ("hydraulic_ftc.sim.simulate", "simulate"),
}


def __getattr__(name: str):
    spec = _LAZY.get(name)
    if spec is None:
        raise AttributeError(f"module 'hydraulic_ftc' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(spec[0]), spec[1])
    globals()[name] = value
    return value


def _summary(*args, **kwargs):  # analysis only when a summary is made
    from hydraulic_ftc.analysis.metrics import tracking_summary

    return tracking_summary(*args, **kwargs)


def _plot_run(*args, **kwargs):  # matplotlib only when a figure is drawn
    from hydraulic_ftc.analysis.plots import plot_run

    return plot_run(*args, **kwargs)


def _register_reports() -> None:  # the composition root: sim stays below analysis
    _REPORTS["summary"] = _REPORTS["summary"] or _summary
    _REPORTS["plot"] = _REPORTS["plot"] or _plot_run


_register_reports()

__version__ = "0.1.0"
__all__ = [
    "Bench",
    "ConfigError",
    "HftcError",
    "Result",
    "SimulationError",
    "TrajectoryError",
    "load_bench",
    "simulate",
]
