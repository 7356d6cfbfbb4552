"""hydraulic_ftc: fault-tolerant control of hydraulic servo-systems.

Quick start::

    import hydraulic_ftc as hf
    res = hf.simulate(trajectory="sine", duration=10)
    print(res.summary()["rms_position_error_mm"])
"""

from hydraulic_ftc import _numba_cache  # noqa: F401  (must run before numba compiles)
from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError, HftcError, SimulationError, TrajectoryError
from hydraulic_ftc.sim.result import Result
from hydraulic_ftc.sim.simulate import simulate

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
