"""Glue between the IARC controller and the estimator of ch. 7.2 (filled in below)."""

from __future__ import annotations

from numba import njit

N_EP = 1
N_ES = 1


@njit(cache=True, error_model="numpy")
def init_state(ep, es, y, lp):
    es[0] = 0.0


@njit(cache=True, error_model="numpy")
def step(ep, es, y, u_prev, lp, dt, th, dth, eps_out):
    for i in range(7):
        dth[i] = 0.0
    return 0.0


def params(settings, theta_min, theta_max, dt):
    import numpy as np

    return np.zeros(N_EP)


def set_initial(ep, es, theta0):
    pass
