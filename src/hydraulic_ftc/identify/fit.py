"""Simulation-error fit of bench parameters (scipy.optimize.least_squares).

The residuals are the differences between the recording's measured signals and the
model's replay of the same recorded valve commands and supply/tank pressures
(:mod:`hydraulic_ftc.identify.replay`), each divided by its sensor's noise sigma, over
windows that each start from the measured state. At the optimum, the covariance of the
estimates is the cluster-robust sandwich over the replay windows (:func:`_sandwich`; the
residuals are correlated within a window), from which come 95 % confidence intervals and
the correlation matrix; ``s^2 (J^T J)^-1`` (independent residuals) is kept for comparison.
A parameter is *determined* when its 95 % half-width is below its tolerance (relative,
or absolute for quantities whose nominal is zero); otherwise it is reported as not
determined and not written to the bench file. Only parameter names listed in
:data:`PARAMETERS` exist; each maps to fields of :class:`hydraulic_ftc.config.Bench`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from hydraulic_ftc.config import Bench
from hydraulic_ftc.config.loader import validate_dict
from hydraulic_ftc.errors import ConfigError, SimulationError
from hydraulic_ftc.identify import replay as rp
from hydraulic_ftc.identify.recording import Recording


def _scale_fields(section: str, *prefixes: str) -> Callable[[dict, float], None]:
    """Multiply every numeric field of ``section`` whose name starts with one of
    ``prefixes`` (robust to per-chamber fields added later)."""

    def apply(d: dict, f: float) -> None:
        for k, v in d[section].items():
            if k.startswith(prefixes) and isinstance(v, (int, float)) and \
                    not isinstance(v, bool):
                d[section][k] = v * f

    return apply


def _set(section: str, key: str) -> Callable[[dict, float], None]:
    def apply(d: dict, v: float) -> None:
        d[section][key] = v

    return apply


@dataclass(frozen=True)
class Parameter:
    """One identifiable quantity.

    ``kind = "factor"``: the value multiplies the base bench's field(s) (nominal 1);
    ``"value"``: the value replaces the field (its unit is ``unit``).
    ``tol`` is the 95 % half-width below which it counts as determined: relative to the
    estimate for factors and positive values, absolute (``unit``) if ``absolute``.
    """

    name: str
    kind: str
    unit: str
    lo: float
    hi: float
    description: str
    apply: Callable[[dict, float], None]
    get: Callable[[Bench], float] = field(default=lambda b: 1.0)
    tol: float = 0.1
    absolute: bool = False
    typical: float = 1.0  # scale for the optimiser


PARAMETERS: dict[str, Parameter] = {p.name: p for p in [
    Parameter("flow_gain_test", "factor", "-", 0.3, 2.0,
              "test valve flow gain k_q (5.18), positive spool direction, x rated flow",
              _scale_fields("test_valve", "rated_flow_l_min")),
    Parameter("flow_gain_test_neg", "factor", "-", 0.5, 2.0,
              "test valve flow gain, negative spool direction, relative to the positive",
              lambda d, v: None),  # applied in the replay as a command scale
    Parameter("flow_gain_load", "factor", "-", 0.3, 2.0,
              "load valve flow gain k_q (5.18), x rated flow",
              _scale_fields("load_valve", "rated_flow_l_min")),
    Parameter("spool_bandwidth_test", "value", "rad/s", 50.0, 3000.0,
              "test valve spool natural frequency (5.21)",
              _set("test_valve", "natural_frequency_rad_s"),
              lambda b: b.test_valve.natural_frequency_rad_s, tol=0.2, typical=377.0),
    Parameter("spool_bandwidth_load", "value", "rad/s", 50.0, 3000.0,
              "load valve spool natural frequency (5.21)",
              _set("load_valve", "natural_frequency_rad_s"),
              lambda b: b.load_valve.natural_frequency_rad_s, tol=0.2, typical=377.0),
    Parameter("dead_volume_test", "factor", "-", 0.2, 5.0,
              "test cylinder hose + dead volumes (5.6)-(5.7), x both chambers",
              _scale_fields("test_cylinder", "dead_volume", "hose_volume"), tol=0.15),
    Parameter("dead_volume_load", "factor", "-", 0.2, 5.0,
              "load cylinder hose + dead volumes, x both chambers",
              _scale_fields("load_cylinder", "dead_volume", "hose_volume"), tol=0.15),
    Parameter("bulk_modulus_bar", "value", "bar", 1000.0, 20000.0,
              "pure-oil bulk modulus beta_F (5.12)",
              _set("fluid", "bulk_modulus_bar"), lambda b: b.fluid.bulk_modulus_bar,
              tol=0.15, typical=7000.0),
    Parameter("air_ratio", "value", "-", 0.0, 0.05,
              "free air at atmospheric pressure eps_A0 (5.15)",
              _set("fluid", "air_ratio"), lambda b: b.fluid.air_ratio,
              tol=0.002, absolute=True, typical=0.005),
    Parameter("valve_leakage_test_l_min", "value", "L/min", 0.0, 20.0,
              "test valve internal leakage at its rating pressure (C.2.1)",
              _set("test_valve", "leakage_l_min"), lambda b: b.test_valve.leakage_l_min,
              tol=0.3, absolute=True, typical=1.0),
    Parameter("leak_internal_mm2", "value", "mm2", 0.0, 10.0,
              "internal leakage orifice A_LeakInt (5.9)",
              _set("leakage", "internal_area_mm2"), lambda b: b.leakage.internal_area_mm2,
              tol=0.02, absolute=True, typical=0.1),
    Parameter("leak_external_1_mm2", "value", "mm2", 0.0, 10.0,
              "external leakage orifice chamber 1 A_LeakExt1 (5.10)",
              _set("leakage", "external_1_area_mm2"),
              lambda b: b.leakage.external_1_area_mm2, tol=0.02, absolute=True, typical=0.1),
    Parameter("leak_external_2_mm2", "value", "mm2", 0.0, 10.0,
              "external leakage orifice chamber 2 A_LeakExt2 (5.11)",
              _set("leakage", "external_2_area_mm2"),
              lambda b: b.leakage.external_2_area_mm2, tol=0.02, absolute=True, typical=0.1),
    Parameter("viscous_friction_ns_m", "value", "Ns/m", 0.0, 1e5,
              "viscous friction B (5.3)", _set("mechanics", "viscous_friction_ns_m"),
              lambda b: b.mechanics.viscous_friction_ns_m, tol=0.15, typical=1e4),
    Parameter("coulomb_friction_n", "value", "N", 0.0, 2e4,
              "Coulomb friction F_c (5.3)", _set("mechanics", "coulomb_friction_n"),
              lambda b: b.mechanics.coulomb_friction_n, tol=0.3, typical=200.0),
]}

#: signals compared and the sensor sigma that scales each (bench.sensors field, factor)
SIGNAL_SIGMA = {
    "x": ("position_sigma_mm", 1e-3),
    "p1": ("test_pressure_sigma_bar", 1e5),
    "p2": ("test_pressure_sigma_bar", 1e5),
    "p3": ("load_pressure_sigma_bar", 1e5),
    "p4": ("load_pressure_sigma_bar", 1e5),
}
MIN_SIGMA = {"x": 1e-5, "p1": 0.1e5, "p2": 0.1e5, "p3": 0.1e5, "p4": 0.1e5}


def bench_for(base: Bench, values: dict[str, float]) -> Bench:
    """``base`` with identified values applied (validated like a bench file)."""
    d = base.model_dump()
    for name, v in values.items():
        if name not in PARAMETERS:
            raise ConfigError(f"unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
        PARAMETERS[name].apply(d, float(v))
    return validate_dict(Bench, d, source="identified bench")


#: how the intervals are computed (reported in the JSON); see :func:`_sandwich`
COVARIANCE_METHOD = ("cluster-robust over replay windows (linearised delete-one-window "
                     "jackknife, CR3), t quantile with "
                     "the parameter's effective number of windows - 1 dof: residuals "
                     "correlated within a window, windows independent")


@dataclass
class FitResult:
    names: list[str]
    estimate: np.ndarray
    ci95: np.ndarray  # half-widths
    correlation: np.ndarray
    determined: list[bool]
    start: np.ndarray
    cost_start: float
    cost: float
    n_residuals: int
    nfev: int
    signals: list[str]
    rms_scaled_residual: float
    message: str = ""
    misfit: bool = False
    #: 95 % half-widths from the independent-residual formula s^2 (J^T J)^-1 (for
    #: comparison only: 3-8x too narrow on correlated residuals, bench/identify_coverage.py)
    ci95_independent: np.ndarray | None = None
    #: why a parameter is not determined (None where it is)
    reasons: list[str | None] = field(default_factory=list)
    covariance_method: str = COVARIANCE_METHOD
    n_windows: int = 0
    #: chamber hydraulic capacitances V0_i / beta_F (what the data determine, V/beta)
    capacitance: list[dict] = field(default_factory=list)

    def table(self) -> list[dict]:
        out = []
        for i, n in enumerate(self.names):
            p = PARAMETERS[n]
            ci = float(self.ci95[i])
            ind = None if self.ci95_independent is None else float(self.ci95_independent[i])
            out.append({"name": n, "unit": p.unit, "start": float(self.start[i]),
                        "estimate": float(self.estimate[i]),
                        "ci95": ci if np.isfinite(ci) else None,
                        "ci95_if_independent": ind if ind is None or np.isfinite(ind)
                        else None,
                        "determined": bool(self.determined[i]),
                        "reason": self.reasons[i] if i < len(self.reasons) else None,
                        "description": p.description})
        return out

    def values(self, only_determined: bool = True) -> dict[str, float]:
        return {n: float(self.estimate[i]) for i, n in enumerate(self.names)
                if self.determined[i] or not only_determined}

    def correlated_pairs(self, threshold: float = 0.9) -> list[tuple[str, str, float]]:
        out = []
        for i in range(len(self.names)):
            for j in range(i + 1, len(self.names)):
                r = self.correlation[i, j]
                if np.isfinite(r) and abs(r) >= threshold:
                    out.append((self.names[i], self.names[j], float(r)))
        return out

    def as_dict(self) -> dict:
        return {"parameters": self.table(),
                "correlation": {"names": self.names,
                                "matrix": [[None if not np.isfinite(c) else float(c)
                                            for c in row] for row in self.correlation]},
                "correlated_pairs": [list(p) for p in self.correlated_pairs()],
                "cost_start": self.cost_start, "cost": self.cost,
                "n_residuals": self.n_residuals, "nfev": self.nfev,
                "signals": self.signals, "rms_scaled_residual": self.rms_scaled_residual,
                "misfit": self.misfit, "message": self.message,
                "covariance": {"method": self.covariance_method,
                               "n_windows": self.n_windows},
                "capacitance": self.capacitance}


class Problem:
    """Residuals of the replay of ``recs`` as a function of the named parameters."""

    def __init__(self, base: Bench, recs: list[Recording], names: list[str],
                 window_s: float | None = 1.0, signals=("x", "p1", "p2", "p3", "p4"),
                 decimate: int = 2):
        unknown = [n for n in names if n not in PARAMETERS]
        if unknown:
            raise ConfigError(f"unknown parameter(s) {', '.join(unknown)}; known: "
                              f"{', '.join(PARAMETERS)}")
        if not names:
            raise ConfigError("no parameters to fit")
        self.base = base
        self.names = list(names)
        self.signals = [s for s in signals if s in SIGNAL_SIGMA]
        self.decimate = max(1, int(decimate))
        dt = 1.0 / base.sensors.sample_rate_hz
        self.windows: list[rp.Prepared] = []
        for r in recs:
            r = rp.resample(r, dt)
            sm = rp.smooth_signals(r)
            u = np.column_stack([r["u_t"], r["u_l"]])
            for a, b in rp.windows(len(r.t), dt, window_s, u):
                self.windows.append(rp.prepare_window(r, a, b, sm))
        self.sigma = {s: max(getattr(base.sensors, SIGNAL_SIGMA[s][0]) * SIGNAL_SIGMA[s][1],
                             MIN_SIGMA[s]) for s in self.signals}
        self.nfev = 0
        self._prep0 = [None] * len(self.windows)
        self._checked = False

    def start(self) -> np.ndarray:
        return np.array([PARAMETERS[n].get(self.base) for n in self.names], dtype=float)

    def bench(self, theta: np.ndarray) -> tuple[Bench, float]:
        vals = dict(zip(self.names, theta, strict=True))
        neg = vals.pop("flow_gain_test_neg", 1.0)
        return bench_for(self.base, vals), float(neg)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        self.nfev += 1
        try:
            bench, neg = self.bench(theta)
        except ConfigError:
            if self.nfev <= 1:
                raise
            return np.full(self.n_res, 1e3)  # a trial bench its validation refuses
        parts = []
        for i, w in enumerate(self.windows):
            try:
                if self._prep0[i] is None:
                    self._prep0[i] = rp.prepare_replay(self.base, w)
                if not self._checked:
                    self._check_fast_path(bench, w, neg, self._prep0[i])
                res = rp.replay_window(bench, w, neg, self._prep0[i])
            except (SimulationError, ConfigError):
                if self.nfev <= 1:  # at the start: a real problem of the inputs
                    raise
                return np.full(self.n_res, 1e3)  # a trial point the model cannot run
            for s in self.signals:
                col = rp.COMPARED[s]
                parts.append(((res[col] - w.rec[s]) / self.sigma[s])[::self.decimate])
        return np.concatenate(parts)

    def _check_fast_path(self, bench, w, neg, prep0) -> None:
        """The re-used problem must equal a fresh :func:`sim.simulate.prepare` (once)."""
        a = rp.prepare_replay(bench, w, neg)
        b = rp.reprepare(prep0, bench, w, neg)
        for f in ("p", "sched", "sp", "u_profile", "s0", "lag0", "noise", "ref", "cp", "u0"):
            if hasattr(a, f) and not np.array_equal(getattr(a, f), getattr(b, f)):
                raise SimulationError(f"internal: replay fast path differs in {f!r}")
        if a.n_sub != b.n_sub:
            raise SimulationError("internal: replay fast path differs in n_sub")
        self._checked = True

    @property
    def window_ids(self) -> np.ndarray:
        """Replay window of each residual (the order of :meth:`residuals`)."""
        n = [len(range(0, len(w.rec.t), self.decimate)) * len(self.signals)
             for w in self.windows]
        return np.repeat(np.arange(len(self.windows)), n)

    @property
    def n_res(self) -> int:
        return sum(len(range(0, len(w.rec.t), self.decimate)) for w in self.windows) * len(
            self.signals)


#: largest RMS of the sigma-scaled residuals at which estimates still count (1 = the
#: residuals are sensor noise only); above it the model does not explain the recording
MAX_MISFIT = 1.5


def check_options(window_s: float | None, max_nfev: int, max_misfit: float,
                  decimate: int = 1) -> None:
    """Refuse fit options that cannot work (named by their CLI options), before any replay."""
    rp.check_window(window_s)
    if isinstance(max_nfev, bool) or not isinstance(max_nfev, (int, np.integer)) \
            or max_nfev < 1:
        raise ConfigError(f"--max-evaluations: at least 1 evaluation of the fit, got "
                          f"{max_nfev!r}")
    if not (isinstance(max_misfit, (int, float)) and np.isfinite(max_misfit)
            and max_misfit > 0):
        raise ConfigError(f"--max-misfit: a positive RMS of the noise-scaled residuals "
                          f"(1 = sensor noise only), got {max_misfit!r}")
    if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) \
            or decimate < 1:
        raise ConfigError(f"decimate: an integer >= 1, got {decimate!r}")


def fit(base: Bench, recs: list[Recording], names: list[str], window_s: float | None = 1.0,
        signals=("x", "p1", "p2", "p3", "p4"), decimate: int = 2, max_nfev: int = 200,
        start: dict[str, float] | None = None, max_misfit: float = MAX_MISFIT) -> FitResult:
    """Least-squares simulation-error fit; see the module docstring.

    If the RMS scaled residual at the optimum exceeds ``max_misfit`` no estimate counts as
    determined: small intervals around a fit that does not explain the data (a wrong
    structure, parameters left out) would be invented precision.
    """
    check_options(window_s, max_nfev, max_misfit, decimate)
    prob = Problem(base, recs, names, window_s, signals, decimate)
    x0 = prob.start()
    if start:
        for i, n in enumerate(prob.names):
            if n in start:
                x0[i] = start[n]
    lo = np.array([PARAMETERS[n].lo for n in prob.names])
    hi = np.array([PARAMETERS[n].hi for n in prob.names])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    typ = np.array([PARAMETERS[n].typical for n in prob.names])
    # the optimiser works on z = 1 + (theta - theta0) / typical: O(1) variables whose
    # finite-difference steps (relative to |z|) are 1e-3 typical, also where theta0 = 0
    def theta(z):
        return x0 + typ * (z - 1.0)

    def res_z(z):
        return prob.residuals(np.clip(theta(z), lo, hi))

    r0 = prob.residuals(x0)
    sol = least_squares(res_z, np.ones_like(x0), bounds=(1 + (lo - x0) / typ,
                                                         1 + (hi - x0) / typ),
                        diff_step=1e-3, method="trf", max_nfev=max_nfev, xtol=1e-6,
                        ftol=1e-8)
    m, k = len(sol.fun), len(x0)
    s2 = float(sol.fun @ sol.fun) / max(m - k, 1)
    J = sol.jac / typ[None, :]  # d r / d theta
    sol.x = np.clip(theta(sol.x), lo, hi)
    groups = prob.window_ids
    n_win = int(groups.max()) + 1 if groups.size else 0
    cov_ind = _covariance(J, s2)
    cov, q = _sandwich(J, sol.fun, groups)
    ci_ind = 1.96 * _sd(cov_ind)
    sd = _sd(cov)
    ci = np.where(np.isfinite(sd), q * sd, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr[~np.isfinite(corr)] = np.nan
    det, why = [], []
    for i, n in enumerate(prob.names):
        p = PARAMETERS[n]
        lim = p.tol if p.absolute else p.tol * abs(sol.x[i])
        at_bound = min(sol.x[i] - lo[i], hi[i] - sol.x[i]) < 1e-6 * (hi[i] - lo[i])
        reason = None
        if not np.isfinite(ci[i]):
            reason = "no interval: the recordings do not see this parameter"
        elif ci[i] > lim:
            reason = f"95 % interval +-{ci[i]:.3g} wider than the tolerance {lim:.3g}"
        elif at_bound and not (p.absolute and sol.x[i] - lo[i] < 1e-6 * (hi[i] - lo[i])):
            # stuck at a limit: the data push it outside the physical range
            reason = f"at the limit of its range [{lo[i]:g}, {hi[i]:g}]"
        elif n in HELD_BIAS and not any(h in prob.names for h in HELD_BIAS[n]):
            reason = HELD_REASON[n].format(value=_held_value(base, HELD_BIAS[n][0]))
        det.append(reason is None)
        why.append(reason)
    msg = sol.message
    misfit = bool(np.sqrt(s2) > max_misfit)
    if misfit:
        det = [False] * len(det)
        msg = (f"the model does not explain the recordings: RMS scaled residual "
               f"{np.sqrt(s2):.2f} > {max_misfit:g} (1 = sensor noise); no estimate is "
               "taken. Fit the parameters the experiment excites together, or check the "
               "recording and the channel map")
        why = [f"misfit: RMS scaled residual {np.sqrt(s2):.2f} > {max_misfit:g}"] * len(det)
    caps = capacitances(base, prob.names, sol.x, cov, q, misfit)
    return FitResult(prob.names, sol.x, ci, corr, det, x0, float(0.5 * r0 @ r0),
                     float(sol.cost), m, prob.nfev, prob.signals, float(np.sqrt(s2)),
                     msg, misfit, ci_ind, why, COVARIANCE_METHOD, n_win, caps)


#: parameters whose error a held (not fitted) parameter would be absorbed into: a dead
#: volume and beta_F enter the pressure build-up only as V/beta (5.12), so a dead volume
#: fitted with beta_F held takes up beta's error (issue 23: +25 % with beta 6000 bar in
#: the plant, "determined")
HELD_BIAS = {"dead_volume_test": ("bulk_modulus_bar",),
             "dead_volume_load": ("bulk_modulus_bar",)}
HELD_REASON = {n: ("bulk_modulus_bar held at {value:g} bar: dead volume and bulk modulus "
                   "enter the pressure dynamics as V/beta, so a beta error goes into the "
                   "volume; the capacitance V/beta is reported instead (fit "
                   "bulk_modulus_bar too to separate them)") for n in HELD_BIAS}


def _held_value(base: Bench, name: str) -> float:
    return float(PARAMETERS[name].get(base))


def _sd(cov: np.ndarray) -> np.ndarray:
    d = np.diag(cov)
    sd = np.sqrt(np.clip(np.where(np.isfinite(d), d, 0.0), 0, None))
    sd[~np.isfinite(d)] = np.inf
    return sd


#: the chambers and which cylinder's dead-volume factor scales them
_CHAMBERS = (("1 (test, piston side)", "dead_volume_test", 0, "test_cylinder",
              "dead_volume_piston_l"),
             ("2 (test, rod side)", "dead_volume_test", 1, "test_cylinder", "dead_volume_rod_l"),
             ("3 (load, piston side)", "dead_volume_load", 2, "load_cylinder",
              "dead_volume_piston_l"),
             ("4 (load, rod side)", "dead_volume_load", 3, "load_cylinder",
              "dead_volume_rod_l"))
CAPACITANCE_UNIT = "cm3/bar"
CAPACITANCE_TOL = 0.15  # relative 95 % half-width below which it counts as determined


def capacitances(base: Bench, names: list[str], est: np.ndarray, cov: np.ndarray,
                 q, misfit: bool = False) -> list[dict]:
    """Hydraulic capacitance C_i = V0_i / beta_F of each chamber at mid-stroke [cm3/bar]
    (V0_i of (5.6)-(5.7), the dead volume scaled by the fitted factor) with its 95 %
    interval (delta method on the fit's covariance, the largest quantile ``q`` of the
    parameters involved). Only for the cylinders whose dead
    volume, or beta_F, is fitted. With beta_F held the value and interval are reported but
    not as determined: they are conditional on the held beta_F."""
    from hydraulic_ftc.config.derived import chamber_volumes_at_zero

    idx = {n: i for i, n in enumerate(names)}
    ib = idx.get("bulk_modulus_bar")
    beta = float(est[ib]) if ib is not None else base.fluid.bulk_modulus_bar
    v0 = chamber_volumes_at_zero(base)
    d = base.model_dump()
    out = []
    for label, vname, j, sec, fld in _CHAMBERS:
        iv = idx.get(vname)
        if iv is None and ib is None:
            continue
        vd = d[sec][fld] * 1e-3  # m3
        f = float(est[iv]) if iv is not None else 1.0
        vol = v0[j] + (f - 1.0) * vd
        c = vol / beta  # m3/bar
        g = np.zeros(len(names))
        if iv is not None:
            g[iv] = vd / beta
        if ib is not None:
            g[ib] = -c / beta
        var = float(g @ cov @ g) if np.all(np.isfinite(cov[np.ix_(g != 0, g != 0)])) \
            else np.inf
        qc = float(np.max(np.broadcast_to(q, (len(names),))[g != 0])) if g.any() else np.inf
        hw = qc * np.sqrt(max(var, 0.0)) if np.isfinite(var) else np.inf
        ok = bool(np.isfinite(hw) and hw <= CAPACITANCE_TOL * c and not misfit)
        reason = None
        if misfit:
            reason = "misfit: no estimate is taken"
        elif not np.isfinite(hw):
            reason = "no interval: the recordings do not see it"
        elif hw > CAPACITANCE_TOL * c:
            reason = "95 % interval wider than 15 %"
        elif ib is None:
            ok = False  # V0 = dead + stroke part: one beta error biases each chamber apart
            reason = (f"conditional on bulk_modulus_bar held at {beta:g} bar: the stroke "
                      "part of the chamber volume is not scaled with beta, so a beta error "
                      "biases each chamber differently (beyond this interval, "
                      "bench/identify_coverage.py); fit bulk_modulus_bar")
        out.append({"chamber": label, "unit": CAPACITANCE_UNIT,
                    "estimate": c * 1e6, "ci95": hw * 1e6 if np.isfinite(hw) else None,
                    "determined": ok, "reason": reason,
                    "beta": "fitted" if ib is not None else f"held at {beta:g} bar",
                    "volume_l": vol * 1e3})
    return out


def _sandwich(J: np.ndarray, r: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray,
                                                                         np.ndarray]:
    """Cluster-robust covariance over replay windows and the 95 % quantile per parameter.

    The delete-one-window jackknife, linearised at the optimum (CR3):
    cov = (G-1)/G sum_w (d_w - mean d)(d_w - mean d)^T, d_w = (J^T J - J_w^T J_w)^-1 J_w^T r_w
    the change of the estimate without window w, G the number of windows (the plain sandwich
    with J_w^T r_w under-counts the windows that carry most of a parameter's information, whose
    residuals the fit has pulled in: measured 1.5x too narrow for the test flow gain, which the
    few valve-step windows determine). Each window is a replay started from the measured state,
    so the errors that make the residuals correlated (initial-state error, pressure-sensor lag,
    closed-loop drift, model error) live within a window and are taken as they are, at every lag
    and across signals; windows are taken as independent. The quantile is Student's t with G* -
    1 degrees of freedom, G* the effective number of windows of that parameter (Kish: (sum_w
    c_w)^2 / sum_w c_w^2, c_w the window's share of the parameter's variance from the design,
    e_j^T B J_w^T J_w B e_j), so a parameter that only a few windows inform (the valve steps)
    gets the wider quantile of few clusters (Carter, Schnepel and Steigerwald 2017). Directions
    the data do not see get infinite variance (as :func:`_covariance`).
    """
    from scipy import stats

    m, k = J.shape
    bread = _covariance(J, 1.0)  # (J^T J)^-1, inf on unseen directions
    G = int(groups.max()) + 1 if groups.size else 0
    if G < 2:
        return np.full((k, k), np.inf), np.full(k, np.inf)
    S = np.zeros((G, k))
    np.add.at(S, groups, J * r[:, None])
    H = np.zeros((G, k, k))
    np.add.at(H, groups, J[:, :, None] * J[:, None, :])
    fin = np.isfinite(np.diag(bread))
    cov = np.full((k, k), np.inf)
    b = bread[np.ix_(fin, fin)]
    q = np.full(k, np.inf)
    if fin.any():
        Hf = H[:, fin][:, :, fin]
        A = Hf.sum(0)
        dsc = np.sqrt(np.diag(A))
        dsc[dsc == 0] = 1.0
        # delete-one-window jackknife, linearised: theta_(-w) - theta = -(A - H_w)^-1 s_w
        # (CR3); a window whose removal leaves a direction unseen makes it infinite
        d = np.empty((G, int(fin.sum())))
        for w in range(G):
            Aw = (A - Hf[w]) / np.outer(dsc, dsc)
            try:
                if np.linalg.cond(Aw) > 1e12:
                    raise np.linalg.LinAlgError
                d[w] = np.linalg.solve(Aw, S[w, fin] / dsc) / dsc
            except np.linalg.LinAlgError:
                d[w] = np.inf
        if np.all(np.isfinite(d)):
            dc = d - d.mean(0)
            cov[np.ix_(fin, fin)] = (G - 1) / G * dc.T @ dc
        BJ = np.einsum("ij,gjl,lm->gim", b, Hf, b)
        c = np.einsum("gii->gi", BJ)  # window shares of each parameter's variance
        g_eff = c.sum(0) ** 2 / np.maximum((c**2).sum(0), 1e-300)
        q[fin] = stats.t.ppf(0.975, np.maximum(g_eff - 1.0, 1.0))
    return cov, q


def _covariance(J: np.ndarray, s2: float) -> np.ndarray:
    """s^2 (J^T J)^-1 by SVD; directions the data do not see get infinite variance."""
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    tol = np.finfo(float).eps * max(J.shape) * (sv[0] if sv.size else 0.0) * 1e3
    k = J.shape[1]
    if sv.size == 0 or sv[0] == 0:
        return np.full((k, k), np.inf)
    inv = np.zeros(k)
    ok = sv > tol
    inv[ok] = 1.0 / sv[ok] ** 2
    cov = (vt.T * inv) @ vt * s2
    if not ok.all():  # unobservable direction: infinite variance on the parameters in it
        for j in np.flatnonzero(~ok):
            bad = np.abs(vt[j]) > 1e-6
            cov[bad, :] = np.inf
            cov[:, bad] = np.inf
    return cov
