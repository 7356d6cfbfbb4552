"""State-variable filter (SVF) bank for the estimator, thesis (7.73)-(7.76).

The filter H_f is an analog Butterworth low-pass (7.73) realised in companion form, so its
state *is* the filtered signal and its derivatives::

    ξ = [y_f, s·y_f, s²·y_f, ...],   ξ̇ = A ξ + B u,
    A = [[0, 1, 0], [0, 0, 1], [-a3, -a2, -a1]],   B = [0, 0, b0]ᵀ   (order 3)

with H_f(s) = b0 / (s³ + a1 s² + a2 s + a3). ``s·y_f`` is therefore the exact derivative of
the filtered signal (never a numerical difference), as (7.74)-(7.76) need for s·x2f, s·x3f
and s·x4f. The design comes from ``scipy.signal.butter`` and the discretisation from
``scipy.signal.cont2discrete`` (zero-order hold by default: the sampled states are exact for
an input held over each 1 kHz sample). The compiled steps only *run* the result.

All channels of a bank share one filter (one ``(Ad, Bd)`` pair), since (7.74)-(7.76) apply
the same H_f to every signal; the state of channel ``i`` is row ``Z[i]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import signal


def butter_svf(
    cutoff_hz: float, dt: float, order: int = 3, method: str = "zoh"
) -> tuple[np.ndarray, np.ndarray]:
    """Discrete companion-form state-variable Butterworth filter, (7.73).

    Parameters
    ----------
    cutoff_hz : float
        Cut-off (-3 dB) frequency [Hz]; 0 < cutoff_hz < 1 / (2 dt). The thesis used 1 Hz
        (ch. 7.2) and 15 Hz (ch. 12).
    dt : float
        Sample period [s] (1e-3 on the bench).
    order : int, optional
        Filter order (3 in the thesis: velocity, acceleration and jerk are needed).
    method : str, optional
        ``scipy.signal.cont2discrete`` method. Only methods that keep the discrete state
        equal to the continuous one (C = I, D = 0), e.g. ``"zoh"`` (default) or
        ``"euler"``, are accepted.

    Returns
    -------
    Ad : numpy.ndarray
        ``(order, order)`` C-contiguous float64 state matrix.
    Bd : numpy.ndarray
        ``(order,)`` float64 input vector. With ``z = [y_f, s·y_f, ...]``,
        ``z[k+1] = Ad z[k] + Bd u[k]``.

    Raises
    ------
    ValueError
        If ``cutoff_hz`` is not in (0, Nyquist), ``dt`` is not positive, ``order`` < 1, or
        ``method`` does not preserve the state.
    """
    if not (isinstance(order, int | np.integer) and order >= 1):
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive, finite sample period [s], got {dt!r}")
    nyquist = 0.5 / dt
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist):
        raise ValueError(
            f"cutoff_hz must be in (0, {nyquist:g}) Hz (the Nyquist frequency of dt={dt:g} s), "
            f"got {cutoff_hz!r}"
        )
    b, a = signal.butter(int(order), 2.0 * math.pi * cutoff_hz, btype="low", analog=True)
    b = np.atleast_1d(b) / a[0]
    a = np.asarray(a, dtype=float) / a[0]  # a = [1, a1, ..., an]
    n = int(order)
    A = np.zeros((n, n))
    A[np.arange(n - 1), np.arange(1, n)] = 1.0
    A[n - 1, :] = -a[:0:-1]  # [-an, ..., -a1]
    B = np.zeros((n, 1))
    B[n - 1, 0] = b[-1]  # b0: all-pole low-pass, numerator is the constant term
    C = np.eye(n)
    D = np.zeros((n, 1))
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), dt, method=method)
    if not (np.allclose(Cd, C, rtol=0, atol=1e-12) and np.allclose(Dd, D, rtol=0, atol=1e-12)):
        raise ValueError(
            f"method={method!r} changes the output equation (C, D), so the discrete state is "
            "no longer [y_f, s·y_f, ...]; use 'zoh'"
        )
    return np.ascontiguousarray(Ad, dtype=np.float64), np.ascontiguousarray(
        Bd[:, 0], dtype=np.float64
    )


def svf_steady_state(order: int, u0) -> np.ndarray:
    """Filter state at rest on a constant input ``u0`` (y_f = u0, derivatives 0).

    The Butterworth low-pass has unit DC gain, so a bank started here sees no transient.

    Parameters
    ----------
    order : int
        Filter order.
    u0 : float or array_like
        Constant input; a scalar gives a ``(order,)`` state, a vector of ``m`` channel
        inputs gives an ``(m, order)`` bank state.

    Returns
    -------
    numpy.ndarray
        The state, float64, C-contiguous.
    """
    u0 = np.asarray(u0, dtype=np.float64)
    if u0.ndim == 0:
        z = np.zeros(order)
        z[0] = float(u0)
        return z
    if u0.ndim != 1:
        raise ValueError(f"u0 must be a scalar or a 1-D array of channel inputs, got {u0.shape}")
    Z = np.zeros((u0.shape[0], order))
    Z[:, 0] = u0
    return Z


@njit(cache=True, error_model="numpy")
def svf_step(Ad, Bd, z, u):
    """Advance one filter channel one sample in place: ``z <- Ad z + Bd u``.

    Parameters
    ----------
    Ad, Bd : numpy.ndarray
        From :func:`butter_svf`.
    z : numpy.ndarray
        ``(order,)`` state ``[y_f, s·y_f, ...]``, updated in place.
    u : float
        Input sample (held over the sample period for ``"zoh"``).
    """
    n = z.shape[0]
    if n == 3:  # the thesis filter: no scratch array needed
        z0 = z[0]
        z1 = z[1]
        z2 = z[2]
        for i in range(3):
            z[i] = Ad[i, 0] * z0 + Ad[i, 1] * z1 + Ad[i, 2] * z2 + Bd[i] * u
        return
    tmp = z.copy()
    for i in range(n):
        s = Bd[i] * u
        for j in range(n):
            s += Ad[i, j] * tmp[j]
        z[i] = s


@njit(cache=True, error_model="numpy")
def svf_bank_step(Ad, Bd, Z, u):
    """Advance every channel of a filter bank one sample in place, (7.74)-(7.76).

    Parameters
    ----------
    Ad, Bd : numpy.ndarray
        From :func:`butter_svf` (shared by all channels).
    Z : numpy.ndarray
        ``(n_channels, order)`` states; ``Z[i, 0]`` = y_f and ``Z[i, 1]`` = s·y_f of
        channel ``i`` after the call.
    u : numpy.ndarray
        ``(n_channels,)`` input samples.
    """
    m = Z.shape[0]
    n = Z.shape[1]
    if n == 3:
        for c in range(m):
            z0 = Z[c, 0]
            z1 = Z[c, 1]
            z2 = Z[c, 2]
            uc = u[c]
            for i in range(3):
                Z[c, i] = Ad[i, 0] * z0 + Ad[i, 1] * z1 + Ad[i, 2] * z2 + Bd[i] * uc
        return
    tmp = np.empty(n)
    for c in range(m):
        for j in range(n):
            tmp[j] = Z[c, j]
        for i in range(n):
            s = Bd[i] * u[c]
            for j in range(n):
                s += Ad[i, j] * tmp[j]
            Z[c, i] = s
