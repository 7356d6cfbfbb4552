"""Bounds on the size of a run, checked before anything is allocated or computed.

Two estimates, each refused beyond a stated limit with a message naming the options that
set it (:class:`~hydraulic_ftc.errors.ConfigError`, exit code 2 in the CLI):

* **memory** of the process running one run: the process itself, the per-sample input
  arrays (trajectory, schedules, noise), the record, one Parquet row group's copy of it
  and the figure's temporaries (:func:`run_bytes`, within 20 % of the measured peak:
  ``bench/memory_estimate.py``). Limit :func:`max_run_bytes` (default 4 GiB; environment
  variable ``HFTC_MAX_RUN_MB``);
* **work**: samples x RK4 plant sub-steps per sample. Limit :func:`max_substeps`
  (default 1e8, about 3 minutes of one core at the 1.8 us per sub-step measured on the
  project's 2-core Xeon; ``HFTC_MAX_SUBSTEPS``; a 50 s run needs 5e4). The sub-step count is
  chosen automatically from the stiffest mode of the bench (``config.derived``); a tiny
  dead volume or a huge end-stop stiffness asks for very many.
"""

from __future__ import annotations

import math
import os

from hydraulic_ftc.errors import ConfigError

DEFAULT_MAX_RUN_MB = 4096.0
DEFAULT_MAX_SUBSTEPS = 1e8


def _env_float(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        v = float(raw)
    except ValueError:
        raise ConfigError(f"environment variable {name}={raw!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"environment variable {name}={raw!r} must be a positive number")
    return v


def max_run_bytes() -> float:
    return 1024.0 ** 2 * _env_float("HFTC_MAX_RUN_MB", DEFAULT_MAX_RUN_MB)


def max_substeps() -> float:
    return _env_float("HFTC_MAX_SUBSTEPS", DEFAULT_MAX_SUBSTEPS)


# the process before its first per-sample array: interpreter, numpy / scipy / pyarrow /
# matplotlib, the compiled kernel loaded from numba's cache. Measured by
# bench/memory_estimate.py (peak RSS of `hftc simulate` runs of 30-600 s, less their arrays)
BASE_PROCESS_MB = 470.0


def run_bytes(n_samples: float, record_every: int = 1, n_diag: int = 0,
              plot: bool = False) -> float:
    """Estimated peak memory [bytes] of the process running one run of ``n_samples``
    samples: the process itself (:data:`BASE_PROCESS_MB`), the per-sample input arrays
    (trajectory, schedules, noise), the record, one Parquet row group's copy of it, and the
    figure's temporaries. Within 20 % of the measured peak (bench/results.json
    ``memory_estimate``)."""
    from hydraulic_ftc.control import iarc_controller as ic
    from hydraulic_ftc.physics import indices as ix
    from hydraulic_ftc.sim import record as rc
    from hydraulic_ftc.sim.result import PARQUET_ROWS

    per_sample_inputs = 5 + 4 + ix.N_SCHED + ix.N_MEAS + 2 + ic.N_CSCHED + 12  # + temporaries
    n_rec = math.ceil(n_samples / max(record_every, 1))
    per_row = rc.N_COLS + n_diag
    group = 2 * min(n_rec, PARQUET_ROWS) * per_row  # Arrow arrays + encoded pages
    figure = 3 * n_rec if plot else 0  # a scaled column and its envelope at a time
    return 1024.0 ** 2 * BASE_PROCESS_MB + 8.0 * (
        n_samples * per_sample_inputs + n_rec * per_row + group + figure)


def check_memory(n_samples: float, dt: float, record_every: int = 1, n_diag: int = 0) -> None:
    """Refuse a run whose arrays would exceed :func:`max_run_bytes`."""
    if not math.isfinite(n_samples):
        raise ConfigError("duration / sensors.sample_rate_hz: the number of samples is not "
                          "finite")
    need = run_bytes(n_samples, record_every, n_diag, plot=True)  # the figure: small
    lim = max_run_bytes()
    if need > lim:
        raise ConfigError(
            f"run too large: {n_samples:.4g} samples ({n_samples * dt:.4g} s at "
            f"{1 / dt:.4g} Hz) need a process of about {need / 2**20:.0f} MiB, above the "
            "limit of "
            f"{lim / 2**20:.0f} MiB; shorten --duration (or the scenario's duration_s / the "
            "CSV), lower the bench's sensors.sample_rate_hz, or raise the limit with the "
            "environment variable HFTC_MAX_RUN_MB")


def check_work(n_samples: int, n_sub: int, dt: float) -> None:
    """Refuse a run needing more than :func:`max_substeps` plant sub-steps."""
    work = float(n_samples) * float(n_sub)
    lim = max_substeps()
    if work > lim:
        raise ConfigError(
            f"run too long to compute: {n_samples} samples x {n_sub} RK4 sub-steps per "
            f"sample = {work:.3g} sub-steps, above the limit of {lim:.3g}; the sub-step count "
            "follows the bench's fastest mode over the sample period: small test_cylinder / "
            "load_cylinder dead_volume_*_l, a large fluid.bulk_modulus_bar, a small "
            "mechanics.moving_mass_kg, large mechanics.viscous_friction_ns_m / "
            "coulomb_friction_n over coulomb_velocity_mm_s, mechanics.end_stop_stiffness_n_m "
            "/ end_stop_damping_ns_m, fast valve natural_frequency_rad_s / damping, and "
            "sensors.sample_rate_hz; shorten --duration, check those fields, or raise the "
            "limit with the environment variable HFTC_MAX_SUBSTEPS")
