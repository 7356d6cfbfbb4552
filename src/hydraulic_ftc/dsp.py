"""Discrete linear filters shared by sensors, controllers and estimators.

Designs come from scipy.signal (never hand-written); this module only *runs* them, one
sample at a time, inside compiled loops: direct form II transposed, as scipy.signal.lfilter.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy import signal


@njit(cache=True, error_model="numpy", fastmath=False)
def iir_step(b, a, z, x):
    """Advance a normalised (a[0] == 1) IIR filter one sample; ``z`` (len n-1) is updated.

    Same recursion as ``scipy.signal.lfilter`` (direct form II transposed).
    """
    n = b.shape[0]
    y = b[0] * x + (z[0] if n > 1 else 0.0)
    for i in range(n - 2):
        z[i] = b[i + 1] * x + z[i + 1] - a[i + 1] * y
    if n > 1:
        z[n - 2] = b[n - 1] * x - a[n - 1] * y
    return y


def pad_ba(b, a) -> tuple[np.ndarray, np.ndarray]:
    """Normalise and pad (b, a) to equal length so :func:`iir_step` can run them."""
    b = np.atleast_1d(np.asarray(b, dtype=float)).ravel()
    a = np.atleast_1d(np.asarray(a, dtype=float)).ravel()
    n = max(len(a), len(b))
    b = np.concatenate([b, np.zeros(n - len(b))])
    a = np.concatenate([a, np.zeros(n - len(a))])
    return b / a[0], a / a[0]


def c2d_tf(num, den, dt: float, method: str = "bilinear") -> tuple[np.ndarray, np.ndarray]:
    """Discretise a continuous transfer function with scipy.signal.cont2discrete."""
    numd, dend, _ = signal.cont2discrete((num, den), dt, method=method)
    return pad_ba(np.ravel(numd), dend)


def initial_state_for_constant(b, a, x0: float) -> np.ndarray:
    """Filter state so a constant input ``x0`` gives the steady-state output at once."""
    return signal.lfilter_zi(b, a) * x0 if len(a) > 1 else np.zeros(0)


def lag_factor(h: float, tau: float) -> float:
    """Update factor a of a first-order lag y += a (x - y) advanced by steps of ``h`` with the
    input held: a = 1 - exp(-h / tau), exact for a zero-order-held input; tau <= 0: 1 (no lag).
    The sensor model's pressure lag and the estimator's matching lag both use it."""
    import math

    return 1.0 if tau <= 0.0 else -math.expm1(-h / tau)
