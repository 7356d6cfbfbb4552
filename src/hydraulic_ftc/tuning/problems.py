"""Tuning problems of thesis ch. 8.2-8.3 / app. D: decision variables and cost functions.

Each problem is a small frozen, picklable description (preset names and numbers, never
arrays). ``problem.evaluate(x)`` runs one closed-loop simulation in the calling process and
returns metrics only (a dict with ``"cost"``); :mod:`hydraulic_ftc.tuning.ga` ships these
calls to worker processes or a Dask cluster. Decision vectors are in the thesis's
*normalised* units (tables 8.2 / D.2 / D.13): the SI value is ``x * scale``.

* :class:`GainProblem` (8.2, D.2): k1, k2, k3, k_scale (and by default eps2, eps3);
  cost = RMS acceleration error (8.2)-(8.3) on the optimisation trajectory with the
  initial estimation error of table 8.1 and the load force controller in the loop.
* :class:`EstimatorProblem` (8.3, D.3): the 26 estimator settings of table D.13; cost =
  weighted sum of RMS parameter errors (8.7)/(D.9) with weights (8.8)/(D.10) on the 50 s
  ``all_parameters`` scenario.
* :class:`AnalyticProblem`: a cheap function with a known optimum for testing the
  optimiser through the same evaluation machinery.

Runs whose unlimited test-valve command exceeds 1.5 are stopped early and penalised (D.2);
a run whose state becomes non-finite is penalised more.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hydraulic_ftc.errors import ConfigError, HftcError, SimulationError

# ------------------------------------------------------------------------------------------
# decision variables
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variable:
    """One decision variable: bounds in normalised units; SI value = normalised * scale."""

    name: str
    low: float
    high: float
    scale: float
    unit: str
    source: str

    def si(self, value: float) -> float:
        return float(value) * self.scale

    def normalised(self, si_value: float) -> float:
        return float(si_value) / self.scale


# Table 8.2's bounds (main text, p. "Control Law Parameter Optimisation") and table D.2's
# (appendix, the first optimisation) differ for k3 and k_scale; both are offered. Note the
# thesis's own optima lie outside both in places (table 8.2: k2 = 285, 294 > 200;
# k_scale = 471, 578 > 300 (8.2) / > 500 (D.2)), so its GA cannot have used either exactly.
GAIN_BOUNDS: dict[str, tuple[Variable, ...]] = {
    "table_8_2": (
        Variable("k1", 1.0, 250.0, 0.05, "1/s", "table 8.2 bounds"),
        Variable("k2", 1.0, 200.0, 1.0, "Ns/m", "table 8.2 bounds"),
        Variable("k3", 1.0, 1550.0, 1e-10, "m2/(s N)", "table 8.2 bounds"),
        Variable("k_scale", 1.0, 300.0, 1.0, "1/m", "table 8.2 bounds"),
    ),
    "table_d_2": (
        Variable("k1", 1.0, 250.0, 0.05, "1/s", "app. D.2 bounds"),
        Variable("k2", 1.0, 200.0, 1.0, "Ns/m", "app. D.2 bounds"),
        Variable("k3", 1.0, 1500.0, 1e-10, "m2/(s N)", "app. D.2 bounds"),
        Variable("k_scale", 1.0, 500.0, 1.0, "1/m", "app. D.2 bounds"),
    ),
    # the space of the Sobol search that produced gains_tuned.toml (tuning/simple.py)
    "wide": (
        Variable("k1", 20.0, 250.0, 0.05, "1/s", "tuning/simple.py space"),
        Variable("k2", 1.0, 2000.0, 1.0, "Ns/m", "tuning/simple.py space"),
        Variable("k3", 1.0, 1000.0, 1e-10, "m2/(s N)", "tuning/simple.py space"),
        Variable("k_scale", 1.0, 2000.0, 1.0, "1/m", "tuning/simple.py space"),
    ),
    # `wide` with k1 and k2, k3 further up: the `robust` gains ended at k1's bound of `wide`
    "wide2": (
        Variable("k1", 20.0, 600.0, 0.05, "1/s", "wide, k1 x2.4 (robust ended at 250)"),
        Variable("k2", 1.0, 5000.0, 1.0, "Ns/m", "wide, x2.5"),
        Variable("k3", 1.0, 3000.0, 1e-10, "m2/(s N)", "wide, x3"),
        Variable("k_scale", 1.0, 2000.0, 1.0, "1/m", "tuning/simple.py space"),
    ),
}
# cost of the gain problem: (8.2) is the thesis's final choice; (D.2) its first one
GAIN_COSTS = {
    "acceleration": ("RMS acceleration error (8.2)", "m/s^2", "(8.2)-(8.3)"),
    "velocity": ("RMS velocity error (D.2)", "m/s", "(D.2)-(D.3)"),
    "position": ("RMS position error", "m", "beyond the thesis"),
}
GAIN_FIELDS = {"k1": "k1_1_s", "k2": "k2_ns_m", "k3": "k3_m2_sn", "k_scale": "k_scale_1_m",
               "eps2": "eps2", "eps3": "eps3"}
# eps2, eps3 as decision variables (beyond the thesis, which fixed them per run, table 8.1):
# on this model the thesis's 200 / 8 make the loop oscillate (docs/iarc.md).
EPS_DEFAULT_BOUNDS = ((50.0, 5000.0), (1.0, 200.0))
# table 8.1 rows: which ranges preset goes with which thesis gains / eps preset (table 8.2)
RANGES_TO_THESIS_GAINS = {
    "table_8_1_range1": "table_8_2_range1",
    "table_8_1_range2": "table_8_2_range2",
    "table_9_1": "table_9_2",
}

# Table D.13: bounds and normalisation scales of the estimator settings. Gamma3;1,1(0) is not
# a variable (it shares Gamma2;1,1(0), D.13 note), and theta_dot_M;5 is shared by
# estimators 2 and 3 ("assumed equal for the bulk modulus in each chamber").
_D13 = "table D.13"
ESTIMATOR_VARIABLES: tuple[Variable, ...] = (
    Variable("gamma1_11", 1.0, 5000.0, 1.0, "SI", _D13),
    Variable("gamma1_22", 1.0, 5000.0, 1.0, "SI", _D13),
    Variable("gamma1_33", 1.0, 5000.0, 1.0, "SI", _D13),
    Variable("gamma1_44", 1.0, 3000.0, 1.0, "SI", _D13),
    Variable("gamma2_11", 1.0, 3000.0, 1e-12, "SI", _D13),
    Variable("gamma2_22", 1.0, 3000.0, 1e-4, "SI", _D13),
    Variable("gamma3_22", 1.0, 3000.0, 1e-4, "SI", _D13),
    Variable("theta_dot_m1", 1.0, 400.0, 20.0, "kg/s", _D13),
    Variable("theta_dot_m2", 1.0, 400.0, 70.0, "Ns/m/s", _D13),
    Variable("theta_dot_m3", 1.0, 400.0, 2.0, "N/s", _D13),
    Variable("theta_dot_m4", 1.0, 400.0, 20.0, "N/s", _D13),
    Variable("theta_dot_m5", 1.0, 400.0, 1e-8, "1/(Pa s)", _D13),
    Variable("theta_dot_m6", 1.0, 400.0, 1e-6, "m3/s2", _D13),
    Variable("theta_dot_m7", 1.0, 400.0, 1e-6, "m3/s2", _D13),
    Variable("nu1", 0.0, 1.0, 1.0, "-", _D13),
    Variable("nu2", 0.0, 1.0, 1.0, "-", _D13),
    Variable("nu3", 0.0, 1.0, 1.0, "-", _D13),
    Variable("alpha1", 0.0, 1.0, 1.0, "1/s", _D13),
    Variable("alpha2", 0.0, 1.0, 1.0, "1/s", _D13),
    Variable("alpha3", 0.0, 1.0, 1.0, "1/s", _D13),
    Variable("rho_max1", 1.0, 2000.0, 1e4, "SI", _D13),
    Variable("rho_max2", 1.0, 2000.0, 1e4, "SI", _D13),
    Variable("rho_max3", 1.0, 2000.0, 1e4, "SI", _D13),
    Variable("rho_min1", 1.0, 20.0, 1e-2, "SI", _D13),
    Variable("rho_min2", 1.0, 20.0, 1e-10, "SI", _D13),
    Variable("rho_min3", 1.0, 20.0, 1e-10, "SI", _D13),
)
# variable -> (estimator section, field, index or None); theta_dot_m5 and gamma2_11 are
# written to estimators 2 and 3 both
_EST_TARGETS: dict[str, tuple[tuple[str, str, int | None], ...]] = {
    "gamma1_11": (("estimator1", "gamma0", 0),),
    "gamma1_22": (("estimator1", "gamma0", 1),),
    "gamma1_33": (("estimator1", "gamma0", 2),),
    "gamma1_44": (("estimator1", "gamma0", 3),),
    "gamma2_11": (("estimator2", "gamma0", 0), ("estimator3", "gamma0", 0)),
    "gamma2_22": (("estimator2", "gamma0", 1),),
    "gamma3_22": (("estimator3", "gamma0", 1),),
    "theta_dot_m1": (("estimator1", "theta_dot_max", 0),),
    "theta_dot_m2": (("estimator1", "theta_dot_max", 1),),
    "theta_dot_m3": (("estimator1", "theta_dot_max", 2),),
    "theta_dot_m4": (("estimator1", "theta_dot_max", 3),),
    "theta_dot_m5": (("estimator2", "theta_dot_max", 0), ("estimator3", "theta_dot_max", 0)),
    "theta_dot_m6": (("estimator2", "theta_dot_max", 1),),
    "theta_dot_m7": (("estimator3", "theta_dot_max", 1),),
    "nu1": (("estimator1", "nu", None),),
    "nu2": (("estimator2", "nu", None),),
    "nu3": (("estimator3", "nu", None),),
    "alpha1": (("estimator1", "alpha", None),),
    "alpha2": (("estimator2", "alpha", None),),
    "alpha3": (("estimator3", "alpha", None),),
    "rho_max1": (("estimator1", "rho_max", None),),
    "rho_max2": (("estimator2", "rho_max", None),),
    "rho_max3": (("estimator3", "rho_max", None),),
    "rho_min1": (("estimator1", "rho_min", None),),
    "rho_min2": (("estimator2", "rho_min", None),),
    "rho_min3": (("estimator3", "rho_min", None),),
}
# (8.8) / (D.10): weights of the RMS parameter errors; D1n (theta4) is not weighted
ESTIMATOR_WEIGHTS = (1 / 5000, 1 / 10000, 1 / 900, 0.0, 7000e5, 12e4, 12e4)

# GA population sizes: the thesis used Matlab's GA with its standard settings (D.2: "The GA
# setting used are the standard in Matlab"); Matlab's defaults are 50 individuals for up to
# 5 variables and 200 above, and 100 x n_variables generations, which is the "full run with
# 2600 generations" that 8.3 calls unfeasible for the 26 estimator variables.
def matlab_population(n_var: int) -> int:
    return 50 if n_var <= 5 else 200


# ------------------------------------------------------------------------------------------
# shared helpers
# ------------------------------------------------------------------------------------------


def penalty_cost(penalty: float, status: str, fraction_done: float) -> float:
    """Cost of a stopped run (D.2): ``penalty * (2 - fraction done)``; non-finite: 3 x."""
    if status == "non-finite":
        return 3.0 * penalty
    return penalty * (2.0 - min(max(fraction_done, 0.0), 1.0))


def rms_acceleration_error(t: np.ndarray, v: np.ndarray, a_ref: np.ndarray) -> float:
    """(8.2)-(8.3): RMS of a_ref - a [m/s^2].

    The plant acceleration is not recorded; it is the central difference (``np.gradient``)
    of the recorded true rod velocity, which at the 1 kHz record rate is the plant's
    acceleration averaged over 2 ms.
    """
    a = np.gradient(v, t)
    e = a_ref - a
    return float(np.sqrt(np.mean(e * e)))


def weighted_parameter_error(t: np.ndarray, est: np.ndarray, truth: np.ndarray,
                             weights=ESTIMATOR_WEIGHTS,
                             smooth_s: float | None = None) -> tuple[float, list[float]]:
    """(8.7) / (D.9): sum_i RMS(theta_tilde_i * weight_i); returns (cost, terms).

    ``truth`` of theta5..theta7 (bulk modulus and leakage flows vary with every stroke) is
    compared as a centred ``smooth_s`` moving mean, as the campaign compares them
    (:data:`hydraulic_ftc.analysis.campaign.TRUTH_SMOOTH_S`); ``None`` uses that value.
    """
    from hydraulic_ftc.analysis import campaign

    smooth_s = campaign.TRUTH_SMOOTH_S if smooth_s is None else smooth_s
    n_s = max(1, int(round(smooth_s / (t[1] - t[0])))) if len(t) > 1 else 1
    terms = []
    for i in range(7):
        tr_i = truth[:, i] if i < 4 else campaign.moving_mean(truth[:, i], n_s)
        e = (est[:, i] - tr_i) * weights[i]
        terms.append(float(np.sqrt(np.mean(e * e))))
    return float(np.sum(terms)), terms


def truncated_trajectory(name: str, duration: float | None, default: float, dt: float):
    """The named trajectory; shorter than its minimum length it is built whole and cut."""
    from hydraulic_ftc import trajectories as tr

    full = max(default, duration or default)
    traj = tr.make(name, duration=full, dt=dt)
    if duration is None or duration >= full - 1e-12:
        return traj
    n = int(round(duration / dt)) + 1
    return tr.Trajectory(name=f"{traj.name}[:{duration:g}s]", t=traj.t[:n].copy(),
                         x=traj.x[:n].copy(), v=traj.v[:n].copy(), a=traj.a[:n].copy(),
                         j=traj.j[:n].copy())


@dataclass
class _Context:
    prep: Any  # sim.simulate.Prepared with a base IARC set-up; cp/cs replaced per run
    scenario: Any


@functools.lru_cache(maxsize=8)
def _context(scenario: str, trajectory: str | None, duration: float | None, noise: bool,
             load_mode: str | None, u_abort: float) -> _Context:
    """Prepared run shared by every evaluation in this process (built once per worker)."""
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.sim.simulate import prepare

    bench = load_bench()
    sc = load_scenario(scenario)
    if load_mode is not None:
        sc = sc.model_copy(update={"load_mode": load_mode})
    dt = 1.0 / bench.sensors.sample_rate_hz
    traj_name = trajectory or sc.trajectory
    default = sc.duration_s if trajectory is None else None
    from hydraulic_ftc import trajectories as tr

    if default is None:
        default = float(tr.make(traj_name, dt=dt).duration)
    traj = truncated_trajectory(traj_name, duration, default, dt)
    prep = prepare(bench, traj, None, "iarc", noise, 0, None, scenario=sc,
                   iarc=iarc_options(CampaignOptions()), u_abort=u_abort)
    return _Context(prep=prep, scenario=sc)


def _run(ctx: _Context, iarc, record_every: int, model=None):
    """One run with IARC options ``iarc`` on the shared prepared problem.

    ``model``: (bench, parameter vector) the controller is built from; default the plant's.

    Returns (result or None, status, fraction done). The arrays of the controller are
    rebuilt by the same ``iarc_arrays`` that ``prepare`` calls; nothing else differs.
    """
    from hydraulic_ftc.sim.simulate import iarc_arrays, run_prepared

    prep = ctx.prep
    opt = iarc
    if opt.initial is None:
        opt = dataclasses.replace(opt, initial=ctx.scenario.initial_estimates)
    cbench, cp_model = model if model is not None else (prep.bench, prep.p)
    cp, cs = iarc_arrays(cbench, cp_model, prep.dt, opt)
    run = dataclasses.replace(prep, cp=cp, cs=cs)
    n = prep.ref.shape[0]
    try:
        res = run_prepared(run, record_every=record_every, allow_abort=True)
    except SimulationError as e:
        msg = str(e)
        done = 0.0
        if "t = " in msg:
            try:
                done = float(msg.split("t = ")[1].split(" ")[0]) / (prep.dt * (n - 1))
            except ValueError:
                done = 0.0
        return None, "non-finite", done
    done = res.meta["samples_done"] / n
    return res, res.meta["status"], done


def warm_kernel() -> None:
    """Load (or compile) the closed-loop kernel in this process with a 0.2 s run."""
    import hydraulic_ftc as hf

    hf.simulate(controller="iarc", scenario="nominal", trajectory="constant", duration=0.2,
                noise=False)


# ------------------------------------------------------------------------------------------
# problems
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GainProblem:
    """IARC control-gain tuning, thesis 8.2 / D.2.

    Parameters (all data, picklable): ``ranges`` preset name, TOML path or a
    :class:`~hydraulic_ftc.config.iarc.Bounds` (table 8.1 rows); ``bounds`` the decision
    bounds table (:data:`GAIN_BOUNDS`); ``free_eps`` adds eps2, eps3 as decision variables
    (default; beyond the thesis), else they are fixed to ``eps2``/``eps3`` or, when those
    are None, to the thesis preset paired with the ranges (:data:`RANGES_TO_THESIS_GAINS`);
    ``base_gains`` supplies the fields that are not tuned (the pressure input filter);
    ``estimator`` the estimator preset in the loop (the thesis used hand-tuned settings);
    ``noise`` sensor noise (ch. 8 tunes without noise); ``duration`` [s] shortens the run.
    """

    ranges: Any = "table_9_1"
    bounds: str = "table_8_2"
    free_eps: bool = True
    eps2: float | None = None
    eps3: float | None = None
    eps2_bounds: tuple[float, float] = EPS_DEFAULT_BOUNDS[0]
    eps3_bounds: tuple[float, float] = EPS_DEFAULT_BOUNDS[1]
    base_gains: str = "tuned"
    estimator: str | None = "cutoff_4hz"
    scenario: str = "nominal"
    trajectory: str = "optimisation"
    duration: float | None = None
    noise: bool = False
    load_mode: str | None = None
    u_abort: float = 1.5
    penalty: float = 100.0  # a good run costs ~0.05-1 m/s^2 (~1 mm/s, ~0.1 mm)
    record_every: int = 1
    cost: str = "acceleration"
    acceleration_estimate: str = "model"  # the law form tuned for (IarcSettings)

    kind = "gains"

    @property
    def cost_name(self) -> str:
        return GAIN_COSTS.get(self.cost, ("?", "?", ""))[0]

    @property
    def cost_unit(self) -> str:
        return GAIN_COSTS.get(self.cost, ("?", "?", ""))[1]

    # -- set-up -----------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ConfigError for unknown presets or bad numbers (before any worker runs)."""
        if self.cost not in GAIN_COSTS:
            raise ConfigError(f"unknown gain cost {self.cost!r}; known: {', '.join(GAIN_COSTS)}")
        if self.bounds not in GAIN_BOUNDS:
            raise ConfigError(f"unknown gain bounds {self.bounds!r}; known: "
                              f"{', '.join(GAIN_BOUNDS)}")
        for name, (lo, hi) in (("eps2_bounds", self.eps2_bounds),
                               ("eps3_bounds", self.eps3_bounds)):
            if not (0 < lo < hi and math.isfinite(hi)):
                raise ConfigError(f"{name}: need 0 < low < high, got [{lo}, {hi}]")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0.5):
            raise ConfigError(f"--duration must be a finite number > 0.5 s, got "
                              f"{self.duration}")
        if self.record_every < 1:
            raise ConfigError("record_every must be >= 1")
        for name, v in (("--eps2", self.eps2), ("--eps3", self.eps3)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)
                                      and v > 0):
                raise ConfigError(f"{name}: a positive finite robust-term gain, got {v!r}")
        self.fixed_eps()
        self.iarc_options(self.base())
        _context(*self._ctx_key())

    def _ctx_key(self):
        return (self.scenario, self.trajectory, self.duration, self.noise, self.load_mode,
                self.u_abort)

    def variables(self) -> tuple[Variable, ...]:
        out = GAIN_BOUNDS[self.bounds]
        if self.free_eps:
            out = out + (
                Variable("eps2", *self.eps2_bounds, 1.0, "N m/s",
                         "chosen (docs/tuning.md); thesis fixes 200 (table 8.1)"),
                Variable("eps3", *self.eps3_bounds, 1.0, "N m2/s",
                         "chosen (docs/tuning.md); thesis fixes 1/3/8 (table 8.1)"),
            )
        return out

    def fixed_eps(self) -> tuple[float, float]:
        """eps2, eps3 when they are not decision variables."""
        if self.eps2 is not None and self.eps3 is not None:
            return float(self.eps2), float(self.eps3)
        thesis = self.thesis_gains()
        if thesis is None:
            if self.free_eps:
                return (float("nan"), float("nan"))
            raise ConfigError("ranges: no thesis gains preset is paired with these ranges; "
                              "give eps2 and eps3 (--eps2, --eps3)")
        return (float(self.eps2 if self.eps2 is not None else thesis.eps2),
                float(self.eps3 if self.eps3 is not None else thesis.eps3))

    def ranges_name(self) -> str:
        from hydraulic_ftc.config.iarc import Bounds

        return self.ranges.name if isinstance(self.ranges, Bounds) else str(self.ranges)

    def thesis_gains(self):
        """The thesis's optimum for these ranges (table 8.2 / 9.2 preset) or None."""
        from hydraulic_ftc.config.iarc import load_gains

        name = RANGES_TO_THESIS_GAINS.get(self.ranges_name())
        return None if name is None else load_gains(name)

    def base(self):
        from hydraulic_ftc.config.iarc import load_gains

        return load_gains(self.base_gains)

    # -- decision vector <-> settings ---------------------------------------------------
    def settings_from(self, x) -> Any:
        """Gains from a normalised decision vector."""
        from hydraulic_ftc.config.iarc import Gains

        vals = {GAIN_FIELDS[v.name]: v.si(xi) for v, xi in zip(self.variables(), x,
                                                               strict=True)}
        if not self.free_eps:
            vals["eps2"], vals["eps3"] = self.fixed_eps()
        b = self.base()
        return Gains(name="ga", pressure_filter_hz=b.pressure_filter_hz,
                     acceleration_estimate=self.acceleration_estimate,
                     source="hydraulic_ftc.tuning (pymoo GA)", **vals)

    def x_from(self, gains) -> np.ndarray:
        return np.array([v.normalised(getattr(gains, GAIN_FIELDS[v.name]))
                         for v in self.variables()])

    def iarc_options(self, gains):
        from hydraulic_ftc.analysis.campaign import _preset as est_path
        from hydraulic_ftc.config.estimator import load_estimator
        from hydraulic_ftc.control.setup import IarcOptions, iarc_settings

        est = None if self.estimator is None else _load_cached(load_estimator,
                                                               est_path(self.estimator))
        return IarcOptions(settings=iarc_settings(gains=gains, ranges=self.ranges),
                           estimator=est)

    # -- evaluation ---------------------------------------------------------------------
    def evaluate(self, x_or_settings) -> dict:
        """Cost (8.2) of one decision vector (or a Gains object): metrics only."""
        t0 = time.perf_counter()
        gains = (x_or_settings if not isinstance(x_or_settings, (np.ndarray, list, tuple))
                 else self.settings_from(x_or_settings))
        ctx = _context(*self._ctx_key())
        res, status, done = _run(ctx, self.iarc_options(gains), self.record_every)
        out = {"status": status, "fraction_done": done}
        if status != "ok":
            out["cost"] = penalty_cost(self.penalty, status, done)
        else:
            acc = rms_acceleration_error(res["t"], res["v"], res["a_ref"])
            e = res["x_ref"] - res["x"]
            ev = res["v_ref"] - res["v"]
            rms_x = float(np.sqrt(np.mean(e * e)))
            rms_v = float(np.sqrt(np.mean(ev * ev)))
            out.update({
                "cost": {"acceleration": acc, "velocity": rms_v, "position": rms_x}[self.cost],
                "rms_acceleration_error_m_s2": acc,
                "rms_velocity_error_mm_s": 1e3 * rms_v,
                "rms_position_error_mm": 1e3 * rms_x,
                "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
                "max_abs_valve_command": float(np.max(np.abs(res["u_t_cmd"]))),
            })
        out["wall_s"] = time.perf_counter() - t0
        return out

    def describe(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["ranges"] = self.ranges_name()
        d["kind"] = self.kind
        return d


@dataclass(frozen=True)
class EstimatorProblem:
    """Estimator tuning, thesis 8.3 / D.3: the 26 variables of table D.13.

    ``gains`` the gains preset in the loop (the tuned one by default); ``base_estimator``
    supplies what is not tuned (SVF cut-off, excitation gates); ``scenario`` the 50 s
    all-parameter fault run of 8.3; ``record_every`` thins the recorded estimates (the cost
    only needs smooth signals); ``noise`` sensor noise (ch. 8 tunes without noise).
    """

    gains: str = "tuned"
    ranges: Any = "table_9_1"
    base_estimator: str = "cutoff_4hz"
    scenario: str = "all_parameters"
    trajectory: str | None = None
    duration: float | None = None
    noise: bool = False
    load_mode: str | None = None
    u_abort: float = 1.5
    penalty: float = 1000.0  # a good run costs ~1-10
    record_every: int = 5
    truth_smooth_s: float | None = None  # None: the campaign's TRUTH_SMOOTH_S

    kind = "estimator"
    cost_name = "weighted RMS parameter error (8.7)"
    cost_unit = "-"

    def validate(self) -> None:
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0.5):
            raise ConfigError(f"--duration must be a finite number > 0.5 s, got "
                              f"{self.duration}")
        if self.record_every < 1:
            raise ConfigError("record_every must be >= 1")
        b = self.base()
        for sec in ("estimator1", "estimator2", "estimator3"):  # alpha1..3 are tuned
            if getattr(b, sec).alpha_per_parameter is not None:
                raise ConfigError(
                    f"base estimator {self.base_estimator!r}: {sec}.alpha_per_parameter is set, "
                    f"so the tuned {sec}.alpha would have no effect; use a base without it "
                    "(e.g. cutoff_4hz)")
        self.iarc_options(b)
        _context(*self._ctx_key())

    def _ctx_key(self):
        return (self.scenario, self.trajectory, self.duration, self.noise, self.load_mode,
                self.u_abort)

    def variables(self) -> tuple[Variable, ...]:
        return ESTIMATOR_VARIABLES

    def base(self):
        from hydraulic_ftc.analysis.campaign import _preset as est_path
        from hydraulic_ftc.config.estimator import load_estimator

        return _load_cached(load_estimator, est_path(self.base_estimator))

    def thesis_settings(self):
        """Table 8.3 (= D.14) with this problem's cut-off and gates."""
        from hydraulic_ftc.config.estimator import load_estimator

        t83 = load_estimator()
        b = self.base()
        return t83.model_copy(update={"cutoff_hz": b.cutoff_hz,
                                      "velocity_gate_mm_s": b.velocity_gate_mm_s,
                                      "acceleration_gate_m_s2": b.acceleration_gate_m_s2,
                                      "flow_velocity_gate_mm_s": b.flow_velocity_gate_mm_s})

    def settings_from(self, x):
        from hydraulic_ftc.config.estimator import EstimatorSettings
        from hydraulic_ftc.config.loader import validate_dict

        d = self.base().model_dump()
        for v, xi in zip(self.variables(), x, strict=True):
            for sec, fld, idx in _EST_TARGETS[v.name]:
                if idx is None:
                    d[sec][fld] = v.si(xi)
                else:
                    d[sec][fld][idx] = v.si(xi)
        return validate_dict(EstimatorSettings, d, source="estimator decision vector")

    def x_from(self, settings) -> np.ndarray:
        d = settings.model_dump()
        out = []
        for v in self.variables():
            sec, fld, idx = _EST_TARGETS[v.name][0]
            val = d[sec][fld] if idx is None else d[sec][fld][idx]
            out.append(v.normalised(val))
        return np.array(out)

    def iarc_options(self, est):
        from hydraulic_ftc.control.setup import IarcOptions, iarc_settings

        return IarcOptions(settings=iarc_settings(gains=self.gains, ranges=self.ranges),
                           estimator=est)

    def evaluate(self, x_or_settings) -> dict:
        """Cost (8.7) of one decision vector (or EstimatorSettings): metrics only."""
        from hydraulic_ftc.analysis.campaign import true_parameters

        t0 = time.perf_counter()
        est = (x_or_settings if not isinstance(x_or_settings, (np.ndarray, list, tuple))
               else self.settings_from(x_or_settings))
        ctx = _context(*self._ctx_key())
        res, status, done = _run(ctx, self.iarc_options(est), self.record_every)
        out = {"status": status, "fraction_done": done}
        if status != "ok":
            out["cost"] = penalty_cost(self.penalty, status, done)
        else:
            truth = true_parameters(res, ctx.scenario)
            th = np.column_stack([res[f"theta{i + 1}_hat"] for i in range(7)])
            cost, terms = weighted_parameter_error(res["t"], th, truth,
                                                   smooth_s=self.truth_smooth_s)
            e = res["x_ref"] - res["x"]
            out.update({
                "cost": cost,
                "weighted_rms_terms": terms,
                "rms_position_error_mm": 1e3 * float(np.sqrt(np.mean(e * e))),
                "max_abs_valve_command": float(np.max(np.abs(res["u_t_cmd"]))),
            })
        out["wall_s"] = time.perf_counter() - t0
        return out

    def describe(self) -> dict:
        from hydraulic_ftc.config.iarc import Bounds

        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if isinstance(self.ranges, Bounds):
            d["ranges"] = self.ranges.name
        d["kind"] = self.kind
        return d


@dataclass(frozen=True)
class AnalyticProblem:
    """A cheap test function with a known optimum, evaluated like the real problems.

    ``sphere``: sum(((x - optimum) / width)^2), minimum 0 at ``optimum``;
    ``rastrigin``: shifted Rastrigin (many local minima), minimum 0 at ``optimum``.
    ``sleep_s`` makes each evaluation cost some wall time (tests of the parallel paths).
    """

    function: str = "sphere"
    optimum: tuple[float, ...] = (0.3, -1.2, 2.0)
    low: float = -5.0
    high: float = 5.0
    sleep_s: float = 0.0

    kind = "analytic"
    cost_name = "test function"
    cost_unit = "-"

    def validate(self) -> None:
        if self.function not in ("sphere", "rastrigin"):
            raise ConfigError(f"unknown analytic function {self.function!r}")

    def variables(self) -> tuple[Variable, ...]:
        return tuple(Variable(f"x{i}", self.low, self.high, 1.0, "-", "test")
                     for i in range(len(self.optimum)))

    def settings_from(self, x):
        return np.asarray(x, dtype=float)

    def x_from(self, settings) -> np.ndarray:
        return np.asarray(settings, dtype=float)

    def evaluate(self, x) -> dict:
        if self.sleep_s:
            time.sleep(self.sleep_s)
        z = np.asarray(x, dtype=float) - np.asarray(self.optimum)
        if self.function == "sphere":
            f = float(np.sum(z * z))
        else:
            f = float(10 * len(z) + np.sum(z * z - 10 * np.cos(2 * np.pi * z)))
        return {"cost": f, "status": "ok", "fraction_done": 1.0}

    def describe(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["kind"] = self.kind
        return d


def _load_cached(loader, path):
    return _cached_load(loader, str(path))


@functools.lru_cache(maxsize=32)
def _cached_load(loader, path: str):
    return loader(path)


def make_problem(kind: str, **kw):
    """A problem by kind name: ``gains``, ``estimator`` or ``analytic``."""
    classes = {"gains": GainProblem, "estimator": EstimatorProblem,
               "analytic": AnalyticProblem, "robust": RobustGainProblem}
    if kind not in classes:
        raise ConfigError(f"unknown problem {kind!r}; known: {', '.join(classes)}")
    try:
        p = classes[kind](**kw)
    except TypeError as e:
        raise ConfigError(f"{kind} problem: {e}") from None
    return p


__all__ = [
    "AnalyticProblem",
    "ESTIMATOR_VARIABLES",
    "ESTIMATOR_WEIGHTS",
    "EstimatorProblem",
    "GAIN_BOUNDS",
    "GainProblem",
    "HftcError",
    "ROBUST_CONDITIONS",
    "LIGHT_LOAD_CONDITIONS",
    "robust_conditions",
    "RobustCondition",
    "RobustGainProblem",
    "Variable",
    "make_problem",
    "matlab_population",
    "penalty_cost",
    "rms_acceleration_error",
    "truncated_trajectory",
    "weighted_parameter_error",
]


# ------------------------------------------------------------------------------------------
# robust gain tuning (issue 10 item 2): worst case over plant conditions
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobustCondition:
    """One plant condition of the robust problem: load mode, mismatch, noise seed.

    ``mismatch`` is a tuple of (field, value) pairs of
    :class:`hydraulic_ftc.config.scenario.Mismatch` (the plant relative to the controller's
    bench, which stays the nominal AAU bench); ``seed`` the sensor-noise seed (never one of
    the campaign's scenario seeds 1-12). ``emulated_mass_kg`` replaces the scenario's
    emulated mass by a constant (with ``load_mode = "ideal"`` a real inertia of that mass plus
    the bench's own): the light loads the default conditions do not contain
    (:data:`LIGHT_LOAD_CONDITIONS`; docs/robustness.md "What is still open").
    """

    name: str
    load_mode: str
    seed: int
    mismatch: tuple[tuple[str, float], ...] = ()
    emulated_mass_kg: float | None = None


# the corners of issue 10 item 2: flow gain +-15 %, volumes +-30 %, beta +-30 %, +1 ms.
# "soft": volumes x1.3, beta x0.7 (the lowest hydraulic natural frequency, sqrt(beta/V)
# x0.73); with the flow gain x1.15 it is the stability corner (highest loop gain at the
# lowest hydraulic frequency), with x0.85 the tracking corner (least valve authority).
# "stiff": volumes x0.7, beta x1.3, flow gain x1.15: the highest-bandwidth plant.
_SOFT_FAST = (("test_valve_flow_gain_factor", 1.15), ("test_dead_volumes_factor", 1.3),
              ("bulk_modulus_factor", 0.7), ("extra_delay_samples", 1))
_SOFT_SLOW = (("test_valve_flow_gain_factor", 0.85), ("test_dead_volumes_factor", 1.3),
              ("bulk_modulus_factor", 0.7), ("extra_delay_samples", 1))
_STIFF_FAST = (("test_valve_flow_gain_factor", 1.15), ("test_dead_volumes_factor", 0.7),
               ("bulk_modulus_factor", 1.3), ("extra_delay_samples", 1))
# noise seeds 101-108: the campaign's scenarios use seeds 1-12 (scenario files), so the
# tuning never sees the campaign's noise
ROBUST_CONDITIONS: tuple[RobustCondition, ...] = (
    RobustCondition("emulated nominal", "force_controller", 101),
    RobustCondition("ideal nominal", "ideal", 102),
    RobustCondition("emulated soft/fast +1 ms", "force_controller", 103, _SOFT_FAST),
    RobustCondition("ideal soft/fast +1 ms", "ideal", 104, _SOFT_FAST),
    RobustCondition("emulated soft/slow +1 ms", "force_controller", 105, _SOFT_SLOW),
    RobustCondition("ideal soft/slow +1 ms", "ideal", 106, _SOFT_SLOW),
    RobustCondition("emulated stiff/fast +1 ms", "force_controller", 107, _STIFF_FAST),
    RobustCondition("ideal stiff/fast +1 ms", "ideal", 108, _STIFF_FAST),
)
# real inertias the default conditions leave out (not used by default): the bench alone
# (25 kg, the `no_mass_emulation` fault), and 1.5 t / 3 t, where the fixed `robust` gains
# (without their mass schedule) limit-cycle (1.5 t) or are marginal (docs/robustness.md
# "What is still open before the schedule")
LIGHT_LOAD_CONDITIONS: tuple[RobustCondition, ...] = (
    RobustCondition("ideal 25 kg", "ideal", 109, emulated_mass_kg=0.0),
    RobustCondition("ideal 1.5 t", "ideal", 110, emulated_mass_kg=1500.0),
    RobustCondition("ideal 3 t", "ideal", 111, emulated_mass_kg=3000.0),
)


def robust_conditions(light_loads: bool = False) -> tuple[RobustCondition, ...]:
    """The robust problem's conditions: :data:`ROBUST_CONDITIONS`, with
    :data:`LIGHT_LOAD_CONDITIONS` appended when ``light_loads``."""
    return ROBUST_CONDITIONS + (LIGHT_LOAD_CONDITIONS if light_loads else ())


@dataclass
class _RobustContext:
    prep: Any  # prepared run on the PLANT bench (mismatch applied)
    scenario: Any
    cbench: Any  # the controller's (nominal) bench
    cp_plant: Any  # plant_params of the controller's bench (the controller's model)


@functools.lru_cache(maxsize=32)
def _robust_context(scenario: str, trajectory: str, duration: float | None, noise: bool,
                    cond: RobustCondition, u_abort: float) -> _RobustContext:
    """Prepared run of one condition (built once per worker and condition)."""
    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config import load_bench, plant_params
    from hydraulic_ftc.config.loader import validate_dict
    from hydraulic_ftc.config.scenario import Mismatch, load_scenario
    from hydraulic_ftc.sim.simulate import prepare

    cbench = load_bench()
    sc = load_scenario(scenario)
    upd: dict[str, Any] = {"load_mode": cond.load_mode, "seed": int(cond.seed)}
    if cond.mismatch:
        upd["mismatch"] = validate_dict(Mismatch, dict(cond.mismatch),
                                        source=f"robust condition {cond.name!r}: mismatch")
    if cond.emulated_mass_kg is not None:  # its range is checked with the scenario's signals
        from hydraulic_ftc.faults import Constant

        m = validate_dict(Constant, {"kind": "constant", "value": cond.emulated_mass_kg},
                          source=f"robust condition {cond.name!r}: emulated_mass_kg")
        upd["signals"] = sc.signals.model_copy(update={"emulated_mass_kg": m})
    sc = sc.model_copy(update=upd)
    dt = 1.0 / cbench.sensors.sample_rate_hz
    default = float(tr.make(trajectory, dt=dt).duration)
    traj = truncated_trajectory(trajectory, duration, default, dt)
    # seed 0 would mean "the scenario's"; the condition's seed is set in the scenario too
    prep = prepare(cbench, traj, None, "iarc", noise, int(cond.seed), None, scenario=sc,
                   iarc=iarc_options(CampaignOptions()), u_abort=u_abort)
    return _RobustContext(prep=prep, scenario=sc, cbench=cbench,
                          cp_plant=plant_params(cbench))


def _run_robust(ctx: _RobustContext, iarc, record_every: int):
    """As :func:`_run`, but the controller arrays come from the controller's bench."""
    return _run(ctx, iarc, record_every, model=(ctx.cbench, ctx.cp_plant))


@dataclass(frozen=True)
class RobustGainProblem(GainProblem):
    """Gain tuning on the worst case over plant conditions (issue 10 item 2).

    Same decision variables and gains <-> vector mapping as :class:`GainProblem` (default
    bounds ``wide``, eps free, so the ``tuned`` and ``ga`` presets lie inside). The cost of
    a gain set is the maximum (``quantile`` None) or the ``quantile`` of the RMS position
    error [m] over ``conditions`` (:data:`ROBUST_CONDITIONS`: both load modes, nominal and
    three mismatch corners each), each run on the optimisation trajectory with sensor
    noise from a seed the campaign does not use. The controller always keeps the nominal
    bench; the plant differs (scenario ``mismatch``). A stopped run makes the whole cost
    the penalty (the other conditions are not run). ``initial`` names gain presets put
    into the GA's initial population.
    """

    bounds: str = "wide"
    noise: bool = True
    cost: str = "position"
    conditions: tuple[RobustCondition, ...] = ROBUST_CONDITIONS
    quantile: float | None = None
    initial: tuple[str, ...] = ("tuned", "ga")

    kind = "gains"

    @property
    def cost_name(self) -> str:
        q = "max" if self.quantile is None else f"{100 * self.quantile:g} % quantile"
        return f"{q} over {len(self.conditions)} conditions of the RMS position error"

    @property
    def cost_unit(self) -> str:
        return "m"

    def validate(self) -> None:
        if self.cost != "position":
            raise ConfigError("robust gain problem: cost must be 'position'")
        if not self.conditions:
            raise ConfigError("robust gain problem: conditions must not be empty")
        if self.quantile is not None and not (0.0 < self.quantile <= 1.0):
            raise ConfigError(f"quantile must be in (0, 1], got {self.quantile}")
        for c in self.conditions:
            if c.seed in range(0, 13):
                raise ConfigError(f"condition {c.name!r}: seed {c.seed} is 0 or one of the "
                                  "campaign's scenario seeds (1-12); use another")
        super().validate()
        for c in self.conditions:
            _robust_context(self.scenario, self.trajectory, self.duration, self.noise, c,
                            self.u_abort)

    def initial_x(self) -> np.ndarray:
        """Normalised vectors of the ``initial`` presets, clipped into the bounds."""
        from hydraulic_ftc.config.iarc import load_gains

        if not self.initial:
            return np.zeros((0, len(self.variables())))
        lo = np.array([v.low for v in self.variables()])
        hi = np.array([v.high for v in self.variables()])
        return np.array([np.clip(self.x_from(load_gains(g)), lo, hi) for g in self.initial])

    def evaluate_conditions(self, gains) -> list[dict]:
        """Metrics of ``gains`` in every condition (all run; for reports)."""
        return [self._one(gains, c) for c in self.conditions]

    def _one(self, gains, cond: RobustCondition) -> dict:
        ctx = _robust_context(self.scenario, self.trajectory, self.duration, self.noise,
                              cond, self.u_abort)
        res, status, done = _run_robust(ctx, self.iarc_options(gains), self.record_every)
        out = {"condition": cond.name, "status": status, "fraction_done": done}
        if status != "ok":
            out["cost"] = penalty_cost(self.penalty, status, done)
            return out
        e = res["x_ref"] - res["x"]
        out.update({
            "cost": float(np.sqrt(np.mean(e * e))),
            "rms_position_error_mm": 1e3 * float(np.sqrt(np.mean(e * e))),
            "max_position_error_mm": 1e3 * float(np.max(np.abs(e))),
            "max_abs_valve_command": float(np.max(np.abs(res["u_t_cmd"]))),
        })
        return out

    def evaluate(self, x_or_settings) -> dict:
        t0 = time.perf_counter()
        gains = (x_or_settings if not isinstance(x_or_settings, (np.ndarray, list, tuple))
                 else self.settings_from(x_or_settings))
        per = []
        status = "ok"
        for c in self.conditions:
            r = self._one(gains, c)
            per.append(r)
            if r["status"] != "ok":
                status = r["status"]
                break
        costs = np.array([r["cost"] for r in per])
        if status != "ok":
            cost = float(np.max(costs))
        elif self.quantile is None:
            cost = float(np.max(costs))
        else:
            cost = float(np.quantile(costs, self.quantile))
        worst = per[int(np.argmax(costs))]
        out = {"cost": cost, "status": status,
               "fraction_done": float(np.mean([r["fraction_done"] for r in per])),
               "worst_condition": worst["condition"],
               "rms_position_error_mm": 1e3 * cost if status == "ok" else None,
               "per_condition_rms_mm": {r["condition"]: r.get("rms_position_error_mm")
                                        for r in per},
               "wall_s": time.perf_counter() - t0}
        return out

    def describe(self) -> dict:
        d = super().describe()
        d["conditions"] = [dataclasses.asdict(c) for c in self.conditions]
        d["kind"] = "robust gains"
        return d
