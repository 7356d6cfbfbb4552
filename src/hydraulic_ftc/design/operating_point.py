"""Operating points of the bench model: steady states at constant velocity (A.3)-(A.5).

The steady state solves ``derivative(...) = 0`` of :func:`hydraulic_ftc.physics.rig.derivative`
(the function the simulator integrates) for the pressures and spool positions at a given
position and velocity. Used offline by the force-controller design (feed-forward gain,
:mod:`hydraulic_ftc.design.force`) and by the linear analysis
(:mod:`hydraulic_ftc.analysis.linear`, which re-exports these names). Choices: docs/linear.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from hydraulic_ftc.config import Bench, bench_travel, plant_params
from hydraulic_ftc.config.derived import constant_schedule_row
from hydraulic_ftc.config.units import BAR
from hydraulic_ftc.errors import ConfigError, SimulationError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import derivative, friction_force, load_force, test_force

MODELS = ("test", "load", "coupled")


def model_params(bench: Bench, model: str = "test") -> np.ndarray:
    """SI parameter vector of ``model``: the bench's, with the other cylinder disconnected.

    ``"test"``: A3 = A4 = 0, the load cylinder exerts no force and adds no stiffness (the
    test-cylinder model of (A.6)-(A.12)); ``"load"``: A1 = A2 = 0, the load cylinder alone
    on the moving mass (the "similar model with the appropriate changes in dimensions" of
    app. B); ``"coupled"``: the whole bench.
    """
    if model not in MODELS:
        raise ConfigError(f"model must be one of {MODELS}, got {model!r}")
    p = plant_params(bench)
    if model == "test":
        p[ix.A3] = 0.0
        p[ix.A4] = 0.0
    elif model == "load":
        p[ix.A1] = 0.0
        p[ix.A2] = 0.0
    return p


@dataclass(frozen=True)
class OperatingPoint:
    """A steady state of the bench model at constant velocity (A.3)-(A.5), SI.

    ``s`` is the full 10-state vector, ``u = (u_t, u_l)`` the valve commands holding it,
    ``sched`` the schedule row, ``p`` the parameter vector of ``model``.
    """

    model: str
    s: np.ndarray
    u: tuple[float, float]
    sched: np.ndarray
    p: np.ndarray
    residual: float = 0.0  # max |scaled derivative| left by the solver [-]
    meta: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Engineering-unit view (bar, mm, mm/s, N) for reports; cf. (A.7)."""
        s, p = self.s, self.p
        out = {
            "model": self.model,
            "x_mm": 1e3 * s[ix.X_POS],
            "v_mm_s": 1e3 * s[ix.X_VEL],
            "p1_bar": s[ix.P1] / BAR,
            "p2_bar": s[ix.P2] / BAR,
            "xv_t": s[ix.XV_T],
            "f_test_n": float(test_force(s, p)),
        }
        if self.model == "coupled":
            out.update(
                p3_bar=s[ix.P3] / BAR,
                p4_bar=s[ix.P4] / BAR,
                xv_l=s[ix.XV_L],
                f_load_n=float(load_force(s, p)),
            )
        return out


def _scales(p: np.ndarray, sched: np.ndarray) -> np.ndarray:
    """Per-state magnitudes used to scale solver variables and difference steps."""
    sc = np.empty(ix.N_STATE)
    sc[ix.X_POS] = 0.1  # m
    sc[ix.X_VEL] = 0.1  # m/s
    sc[[ix.P1, ix.P2, ix.P3, ix.P4]] = max(sched[ix.S_PS], BAR)  # Pa
    sc[[ix.XV_T, ix.XV_L]] = 1.0
    sc[ix.XVD_T] = p[ix.WN_T]  # 1/s
    sc[ix.XVD_L] = p[ix.WN_L]
    sc[list(ix.VOID_STATES)] = 1e-6  # m3; cavitation voids (0 at any operating point)
    return sc


def _initial_guess(p, sched, v0, f_t, a_p, a_r, kq):
    """Turbulent, leak-free closed form of (A.3)-(A.5) for one cylinder.

    ``a_p, a_r`` are the areas of the chamber that grows and shrinks with +v; ``f_t`` the
    pressure force needed (a_p p_a - a_r p_b). Returns (p_a, p_b, xv).
    """
    ps, pt = sched[ix.S_PS], sched[ix.S_PT]
    r = (a_p / a_r) ** 2
    if v0 >= 0.0:  # (ps - pa) = r (pb - pt)
        pb = (a_p * ps + a_p * r * pt - f_t) / (a_p * r + a_r)
        pa = ps - r * (pb - pt)
        dp = max(ps - pa, BAR)
    else:  # (pa - pt) = r (ps - pb)
        pb = (a_p * pt + a_p * r * ps - f_t) / (a_p * r + a_r)
        pa = pt + r * (ps - pb)
        dp = max(pa - pt, BAR)
    xv = a_p * v0 / (kq * np.sqrt(dp))
    lo, hi = -p[ix.P_ATM] + BAR, ps
    return float(np.clip(pa, lo, hi)), float(np.clip(pb, lo, hi)), float(xv)


def operating_point(
    bench: Bench,
    x0: float = 0.025,
    v0: float = 0.03,
    model: str = "test",
    f_load: float = 0.0,
    f_ext: float = 0.0,
    p: np.ndarray | None = None,
) -> OperatingPoint:
    """Solve the steady state of (A.3)-(A.5) at position ``x0`` [m], velocity ``v0`` [m/s].

    Unknowns: p1, p2 and the test spool position (``"test"``), p3, p4 and the load spool
    position (``"load"``), all six with the load force fixed to ``f_load`` [N]
    (``"coupled"``, one equation more).
    Equations: dp_i/dt = 0, dv/dt = 0 of :func:`~hydraulic_ftc.physics.rig.derivative`
    (spool at rest at its command, K_v = 1). ``f_ext`` [N] is the external force of (5.1).

    Parameters
    ----------
    bench : Bench
    x0, v0 : float
        Position [m] (0 = mid-stroke) and constant velocity [m/s].
    model : {"test", "load", "coupled"}
    f_load : float
        Coupled model: load-cylinder force p3 A3 - p4 A4 at the operating point [N].
    f_ext : float
        External force opposing +x [N].
    p : ndarray, optional
        Parameter vector (default :func:`model_params`).

    Raises
    ------
    SimulationError
        If no steady state exists (e.g. v0 beyond the valve's capacity) or the solver fails.
    """
    if p is None:
        p = model_params(bench, model)
    elif model not in MODELS:
        raise ConfigError(f"model must be one of {MODELS}, got {model!r}")
    lo, hi = bench_travel(bench)
    if not (lo < x0 < hi):
        raise ConfigError(f"x0 = {x0} m lies outside the travel ({lo}, {hi}) m")
    if not np.isfinite(v0):
        raise ConfigError("v0 must be finite")
    sched = constant_schedule_row(bench)
    sched[ix.S_FEXT] = f_ext
    ps, pt = sched[ix.S_PS], sched[ix.S_PT]
    sc = _scales(p, sched)
    ds = np.zeros(ix.N_STATE)
    q = np.zeros(4)
    s = np.zeros(ix.N_STATE)
    s[ix.X_POS], s[ix.X_VEL] = x0, v0
    mid = 0.5 * (ps + pt)
    s[[ix.P1, ix.P2, ix.P3, ix.P4]] = mid  # disconnected chambers: any value, no effect
    fric = friction_force(v0, p[ix.B_VISC], p[ix.F_COUL], p[ix.K_C])  # guess only
    with_test = model in ("test", "coupled")
    with_load = model in ("load", "coupled")
    idx, z0 = [], []
    if with_test:
        f_t = fric + f_ext + (f_load if model == "coupled" else 0.0)
        p1, p2, xt = _initial_guess(p, sched, v0, f_t, p[ix.A1], p[ix.A2], p[ix.KQ_T])
        idx += [ix.P1, ix.P2, ix.XV_T]
        z0 += [p1, p2, xt]
    if with_load:
        # chamber 4 grows with +v (a_p = A4, a_r = A3); A4 p4 - A3 p3 = -F_load
        f_l = -f_load if model == "coupled" else fric + f_ext
        p4, p3, xl = _initial_guess(p, sched, v0, f_l, p[ix.A4], p[ix.A3], p[ix.KQ_L])
        idx += [ix.P3, ix.P4, ix.XV_L]
        z0 += [p3, p4, -xl]  # spool > 0 feeds chamber 3; chamber 4 is fed by xv < 0
    for k, zk in zip(idx, z0, strict=True):
        if k in (ix.XV_T, ix.XV_L) and abs(zk) >= 1.0:
            raise SimulationError(
                f"v0 = {v0} m/s needs the {'test' if k == ix.XV_T else 'load'} valve more than "
                f"fully open (turbulent estimate x_v = {zk:.2f}): beyond its capacity, no "
                "linearisation point"
            )
    z0 = np.array(z0) / sc[idx]
    q_ref = max(p[ix.KQ_T], p[ix.KQ_L]) * np.sqrt(ps)  # m3/s
    f_ref = max(p[ix.A1], p[ix.A3]) * ps  # N
    v0i = np.array([p[ix.V01], p[ix.V02], p[ix.V03], p[ix.V04]])
    chambers = ([0, 1] if with_test else []) + ([2, 3] if with_load else [])
    p_idx = (ix.P1, ix.P2, ix.P3, ix.P4)

    def fill(z):
        st = s.copy()
        st[idx] = z * sc[idx]
        st[ix.XVD_T] = st[ix.XVD_L] = 0.0
        return st

    def resid(z):
        st = fill(z)
        derivative(st, st[ix.XV_T], st[ix.XV_L], sched, p, ds, q)
        # (A.4)-(A.5) as flow balances [-], (A.3) as a force balance [-]
        r = [ds[p_idx[c]] * v0i[c] / p[ix.BETA_F] / q_ref for c in chambers]
        r.append(ds[ix.X_VEL] * p[ix.MASS] / f_ref)
        if model == "coupled":
            r.append((load_force(st, p) - f_load) / f_ref)
        return np.array(r)

    sol = optimize.root(resid, z0, method="hybr", options={"xtol": 1e-13})
    res = float(np.max(np.abs(resid(sol.x))))
    st = fill(sol.x)
    if not (np.all(np.isfinite(st)) and res < 1e-9):
        raise SimulationError(
            f"no steady state found at x0 = {x0} m, v0 = {v0} m/s ({model} model): "
            f"residual {res:.2e}; {sol.message}"
        )
    for k in (ix.XV_T, ix.XV_L):
        if abs(st[k]) >= 1.0:
            raise SimulationError(
                f"v0 = {v0} m/s needs the valve fully open ({ix.STATE_NAMES[k]} = "
                f"{st[k]:.3f}): beyond its capacity, no linearisation point"
            )
    if np.any(st[[ix.P1, ix.P2, ix.P3, ix.P4]] <= -p[ix.P_ATM] + BAR):
        raise SimulationError(f"operating point at x0 = {x0} m cavitates (pressure < 1 bar abs)")
    return OperatingPoint(
        model=model, s=st, u=(float(st[ix.XV_T]), float(st[ix.XV_L])), sched=sched, p=p,
        residual=res, meta={"x0": x0, "v0": v0, "f_load": f_load, "f_ext": f_ext},
    )

