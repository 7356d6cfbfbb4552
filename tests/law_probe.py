"""One evaluation of the compiled IARC law at a fixed operating point, for the tests of the
law's mass-dependent terms (tests/test_damping_mass_floor.py, tests/test_mass_schedule.py)."""

from __future__ import annotations

import numpy as np

from hydraulic_ftc.control import iarc as law

# x1 [m], x2 [m/s], p1, p2, ps, pt [Pa], reference (position, velocity, acceleration, jerk)
ARGS = (0.0102, 0.049, 80e5, 100e5, 180e5, 1e5, np.array([0.01, 0.05, 0.2, 0.0]))


def evaluate(lp, theta1, dth=None):
    """(u, out) of law.iarc_law with theta_hat = [theta1, 16 500, 120, 0, 1/7e8, 0, 0]."""
    th = np.array([theta1, 16500.0, 120.0, 0.0, 1 / 7e8, 0.0, 0.0])
    out = np.zeros(law.N_LO)
    u = law.iarc_law(lp, th, np.zeros(7) if dth is None else dth, *ARGS, out)
    return u, out


def theta1_rate_term(lp, theta1, h=1e-3):
    """(analytic, finite difference) of d alpha2 / d theta1: the law's (7.41) term for a unit
    theta1 rate, and a central difference of alpha2 (7.15) over theta1."""
    _, o_p = evaluate(lp, theta1 + h)
    _, o_m = evaluate(lp, theta1 - h)
    fd = (o_p[law.LO_ALPHA2] - o_m[law.LO_ALPHA2]) / (2 * h)
    dth = np.zeros(7)
    dth[0] = 1.0
    _, o1 = evaluate(lp, theta1, dth)
    _, o0 = evaluate(lp, theta1)
    return o1[law.LO_DALPHA2C] - o0[law.LO_DALPHA2C], fd
