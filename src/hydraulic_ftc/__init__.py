"""hydraulic_ftc: fault-tolerant control of hydraulic servo-systems.

Quick start::

    import hydraulic_ftc as hf
    res = hf.simulate(trajectory="sine", duration=10)
    print(res.summary()["rms_position_error_mm"])
"""

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError, HftcError, SimulationError, TrajectoryError
from hydraulic_ftc.sim.result import Result
try:
    from hydraulic_ftc.sim.simulate import simulate
except ImportError:  # TEMP until trajectories lands
    simulate = None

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
