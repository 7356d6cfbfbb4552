"""Sensor model (ch. 10, 11 intro, app. E.2.1): noise, pressure lag, sampling, differentiation.

* zero-mean white noise with the sensors' sigma, drawn from a seeded NumPy generator before
  the run, so a run repeats exactly;
* pressure transducers: first-order lag with 10-90 % rise time 4 ms (tau = t_r / ln 9),
  advanced at every plant sub-step, noise added after the lag;
* position and velocity are sampled without lag (their 0.5 ms rise time is below the 1 ms
  sample period, ch. 11 intro);
* no velocity sensor (``velocity_sensor = false``): the velocity channel is NaN; a sensor
  failing during a run (scenario ``sensor_faults``) reads 0 or NaN from then on;
* optional velocity from position: s / ((s/w1 + 1)(s/w2 + 1)) on the noisy position,
  discretised with scipy (Tustin) at the sample rate (E.2.1, corners 15 and 5 Hz).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydraulic_ftc.dsp import c2d_tf, iir_step, lag_factor
from hydraulic_ftc.physics import indices as ix

# sensor parameter vector for the compiled code
SP_ALPHA = 0  # per-sub-step lag factor 1 - exp(-h / tau) (1 = no lag)
SP_VEL_FROM_POS = 1  # 1.0: velocity from differentiated position
SP_VEL_SENSOR = 2  # 1.0: a velocity sensor is fitted (0: y_vel = NaN, no measurement)
SP_VEL_FAILED = 3  # what a failed velocity sensor reads (0.0 or NaN); see measure
N_SP = 4


def velocity_differentiator(corners_hz, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete filtered differentiator x -> v of E.2.1 (Tustin, via scipy)."""
    w1, w2 = (2 * math.pi * f for f in corners_hz)
    num = [w1 * w2, 0.0]
    den = np.polymul([1.0, w1], [1.0, w2])
    return c2d_tf(num, den, dt, method="bilinear")


def sensor_vector(sp, substep: float) -> np.ndarray:
    """Pack :class:`~hydraulic_ftc.config.derived.SensorParams` for the kernel."""
    v = np.zeros(N_SP)
    v[SP_ALPHA] = lag_factor(substep, sp.pressure_tau)
    v[SP_VEL_FROM_POS] = 1.0 if sp.velocity_from_position else 0.0
    v[SP_VEL_SENSOR] = 1.0 if sp.velocity_sensor else 0.0
    v[SP_VEL_FAILED] = 0.0
    return v


def make_noise(sigma: np.ndarray, n: int, seed: int | None, enabled: bool = True) -> np.ndarray:
    """(n, N_MEAS) white noise, seeded; zeros when disabled."""
    if not enabled:
        return np.zeros((n, ix.N_MEAS))
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, ix.N_MEAS)) * sigma[None, :]


@njit(cache=True, error_model="numpy")
def lag_init(lag, s, sched):
    """Start the pressure-sensor lag at the true pressures (sensor settled)."""
    lag[0] = s[ix.P1]
    lag[1] = s[ix.P2]
    lag[2] = s[ix.P3]
    lag[3] = s[ix.P4]
    lag[4] = sched[ix.S_PS]
    lag[5] = sched[ix.S_PT]


@njit(cache=True, error_model="numpy")
def lag_update(lag, s, sched, alpha):
    """Advance the first-order pressure lag by one plant sub-step (exact for a held input)."""
    lag[0] += alpha * (s[ix.P1] - lag[0])
    lag[1] += alpha * (s[ix.P2] - lag[1])
    lag[2] += alpha * (s[ix.P3] - lag[2])
    lag[3] += alpha * (s[ix.P4] - lag[3])
    lag[4] += alpha * (sched[ix.S_PS] - lag[4])
    lag[5] += alpha * (sched[ix.S_PT] - lag[5])


@njit(cache=True, error_model="numpy")
def measure(s, lag, noise_k, sp, vb, va, zv, y):
    """Sample the sensors: writes the measurement vector ``y`` (indices Y_*)."""
    y[ix.Y_POS] = s[ix.X_POS] + noise_k[ix.Y_POS]
    if sp[SP_VEL_FROM_POS] > 0.5:
        y[ix.Y_VEL] = iir_step(vb, va, zv, y[ix.Y_POS])
    elif sp[SP_VEL_SENSOR] < 0.5:
        y[ix.Y_VEL] = np.nan  # no velocity sensor
    elif np.isfinite(noise_k[ix.Y_VEL]):
        y[ix.Y_VEL] = s[ix.X_VEL] + noise_k[ix.Y_VEL]
    else:  # a NaN noise sample marks a failed sensor (scenario sensor_faults)
        y[ix.Y_VEL] = sp[SP_VEL_FAILED]
    y[ix.Y_P1] = lag[0] + noise_k[ix.Y_P1]
    y[ix.Y_P2] = lag[1] + noise_k[ix.Y_P2]
    y[ix.Y_P3] = lag[2] + noise_k[ix.Y_P3]
    y[ix.Y_P4] = lag[3] + noise_k[ix.Y_P4]
    y[ix.Y_PS] = lag[4] + noise_k[ix.Y_PS]
    y[ix.Y_PT] = lag[5] + noise_k[ix.Y_PT]
