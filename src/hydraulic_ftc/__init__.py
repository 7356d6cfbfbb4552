"""hydraulic_ftc: fault-tolerant control of hydraulic servo-systems.

Quick start::

    import hydraulic_ftc as hf
    res = hf.simulate(trajectory="sine", duration=10)
    print(res.summary()["rms_position_error_mm"])
"""

from hydraulic_ftc import _numba_cache  # noqa: F401  (must run before numba compiles)
from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError, HftcError, SimulationError, TrajectoryError
from hydraulic_ftc.sim.result import Result, use_reports
from hydraulic_ftc.sim.simulate import simulate


def _plot_run(*args, **kwargs):  # matplotlib only when a figure is drawn
    from hydraulic_ftc.analysis.plots import plot_run

    return plot_run(*args, **kwargs)


def _register_reports() -> None:  # the composition root: sim stays below analysis
    from hydraulic_ftc.analysis.metrics import tracking_summary

    use_reports(summary=tracking_summary, plot=_plot_run)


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
