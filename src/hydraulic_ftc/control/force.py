"""Load-cylinder force controller: reference force (B.1)-(B.2), PI-lead (E.1), design, c2d.

Units (app. B, E.2; see docs/linear.md for the reasoning):

* input: force error ``e = F_ref - F_load`` [N], with ``F_load = p3 A3 - p4 A4`` the load
  cylinder's pressure force (pushing towards -x);
* output: the load valve command, the *normalised* spool reference x_v,ref in [-1, 1] of
  (5.21) with K_v = 1 — the input of the linear model (A.8) that app. B designs on; E.1.2
  converts the "valve openings" to the ±10 V valve signal after the controller. A volt output
  would make the loop ten times slower than the 78 Hz the thesis reports.

Runtime part (plain arrays, numba, used by the compiled kernel)::

    rt = runtime(bench, "aau_redesign")        # once, Python: b, a (a[0] = 1), k_ff, dt
    b, a, k_ff = rt.b, rt.a, rt.k_ff           # or discretise(controller, dt, method)
    z = make_state(b)                           # filter state, zeros(len(b) - 1)
    f_ref = reference_force(a_ref, v_ref, m_emul, b_emul, fc_emul, kc)   # (B.2) [N]
    u_l = force_step(b, a, z, f_ref - f_load, v_ref, k_ff)             # [-], (E.7) + FF

``k_ff`` [1/(m/s)] is the passive velocity feed-forward of app. B (valve opening per rod
velocity from the DC gain of the load cylinder, :func:`velocity_feedforward_gain`).

Design helpers (Python, python-control) are imported lazily so the runtime part stays light.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from hydraulic_ftc.dsp import c2d_tf, iir_step, pad_ba
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics.rig import friction_force

# --- the thesis's published controller ------------------------------------------------------
# (E.1): G_force(s) = (2.195e-7 s^2 + 6.551e-5 s + 0.004889) / (2.25e-8 s^3 + 0.0003 s^2 + s)
E1_NUM = (2.195e-7, 6.551e-5, 0.004889)
E1_DEN = (2.25e-8, 3.0e-4, 1.0, 0.0)
# (E.2): its discretisation at 1 kHz, coefficients of z^3 .. z^0 (numerator has no z^3 term)
E2_NUM = (0.0, 8.072e-5, -8.779e-5, 1.195e-5)
E2_DEN = (1.0, -1.003, 0.002547, -1.62e-6)
E2_DT = 1e-3  # [s], E.2: "1 kHz sampling time"

# requirements of app. B, in order of importance
REQ_BANDWIDTH_HZ = 50.0
REQ_OVERSHOOT_PCT = 30.0

C2D_METHODS = ("zoh", "foh", "tustin", "matched", "impulse", "backward_diff", "euler")


# ---------------------------------------------------------------------------------------------
# runtime (compiled)
# ---------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def reference_force(a_ref, v_ref, m_emul, b_emul, fc_emul, kc):
    """Load force that emulates extra mass and friction, (B.2) [N].

    ``F_load = M_emu a + B_emu v + F_c,emu tanh(v / k_c)``, from the reference acceleration
    ``a_ref`` [m/s2] and velocity ``v_ref`` [m/s]; ``m_emul`` [kg], ``b_emul`` [Ns/m],
    ``fc_emul`` [N], ``kc`` [m/s] (the tanh of (5.3) in place of the sign of (B.1)).
    Positive = opposing +x, the sign of ``F_load = p3 A3 - p4 A4``.
    """
    return m_emul * a_ref + friction_force(v_ref, b_emul, fc_emul, kc)


@njit(cache=True, error_model="numpy")
def force_step(b, a, z, e, v_ref, k_ff):
    """One 1 kHz step of the force controller: (E.7) on the error plus velocity feed-forward.

    Parameters
    ----------
    b, a : ndarray
        Discrete controller, normalised (``a[0] == 1``) and padded to equal length
        (:func:`discretise`); input [N], output [-].
    z : ndarray
        Filter state (length ``len(b) - 1``), updated in place (:func:`make_state`).
    e : float
        Force error F_ref - F_load [N].
    v_ref : float
        Reference rod velocity [m/s].
    k_ff : float
        Velocity feed-forward gain [1/(m/s)] (:func:`velocity_feedforward_gain`).

    Returns
    -------
    float
        Load valve command in [-1, 1]. No anti-windup, as (E.7); the clip only bounds the
        command.
    """
    u = iir_step(b, a, z, e) + k_ff * v_ref
    return min(max(u, -1.0), 1.0)


def make_state(b: np.ndarray) -> np.ndarray:
    """Zero filter state for :func:`force_step` (controller at rest, zero error)."""
    return np.zeros(max(len(b) - 1, 0))


# ---------------------------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PILead:
    """PI-lead force controller of app. B, the structure of (E.1).

    ``C(s) = (kd s^2 + kp s + ki) / (s (tau s + 1)^2)``: a PID whose derivative is rolled off
    by a double pole at 1/tau ("the effect of the double zero has been removed ... by a
    double pole"). Input force error [N], output normalised valve command [-].

    Attributes
    ----------
    kp : float
        Proportional gain [1/N].
    ki : float
        Integral gain [1/(N s)].
    kd : float
        Derivative gain [s/N].
    tau : float
        Roll-off time constant [s] (double pole at -1/tau).
    """

    kp: float
    ki: float
    kd: float
    tau: float
    name: str = "PI-lead"

    def __post_init__(self):
        for f in ("kp", "ki", "kd", "tau"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"force controller {f} must be finite and >= 0, got {v}")
        if self.tau <= 0:
            raise ConfigError("force controller tau must be > 0")

    @property
    def num(self) -> tuple[float, float, float]:
        return (self.kd, self.kp, self.ki)

    @property
    def den(self) -> tuple[float, float, float, float]:
        t = self.tau
        return (t * t, 2.0 * t, 1.0, 0.0)

    def tf(self):
        """The continuous controller as a python-control transfer function."""
        import control

        return control.tf(list(self.num), list(self.den), inputs="e", outputs="u")

    def scaled(self, k: float, name: str | None = None) -> PILead:
        """The same shape with all gains times ``k``."""
        return replace(self, kp=k * self.kp, ki=k * self.ki, kd=k * self.kd,
                       name=name or self.name)

    def as_dict(self) -> dict:
        return {"name": self.name, "kp_1_N": self.kp, "ki_1_Ns": self.ki, "kd_s_N": self.kd,
                "tau_s": self.tau, "num": list(self.num), "den": list(self.den)}


# (E.1): kd = 2.195e-7, kp = 6.551e-5, ki = 0.004889; (tau s + 1)^2 = 2.25e-8 s^2 + 3e-4 s + 1
THESIS = PILead(kp=6.551e-5, ki=0.004889, kd=2.195e-7, tau=1.5e-4, name="thesis (E.1)")

# Redesigns for the AAU bench file (data/aau_bench.toml) by :func:`design` with the default
# DesignSpec (Ms <= 2) and with ms_max = 2.5, sampled loop at 1 kHz, Tustin. Design
# artefacts like (E.1), stored so a simulation need not re-run the optimiser; the tests
# re-check them on the current bench model (docs/linear.md has their figures).
AAU_REDESIGN = PILead(kp=1.3058e-4, ki=3.1885e-3, kd=7.9156e-7, tau=1.0693e-3,
                      name="AAU redesign (Ms<=2)")
AAU_REDESIGN_MS25 = PILead(kp=1.3573e-4, ki=1.7565e-3, kd=1.0179e-6, tau=1.2782e-3,
                           name="AAU redesign (Ms<=2.5)")
PRESETS = {"thesis": THESIS, "aau_redesign": AAU_REDESIGN, "aau_redesign_ms25": AAU_REDESIGN_MS25}
PRESET_C2D = {"thesis": "zoh", "aau_redesign": "tustin", "aau_redesign_ms25": "tustin"}


@dataclass(frozen=True)
class ForceRuntime:
    """Everything the compiled loop needs for :func:`force_step` (SI, see module notes)."""

    b: np.ndarray  # numerator, z^n .. z^0, [valve opening / N]
    a: np.ndarray  # denominator, a[0] = 1
    k_ff: float  # velocity feed-forward [1/(m/s)]
    dt: float  # sample period [s]
    method: str  # c2d method used
    name: str


def runtime(bench, preset: str | PILead = "aau_redesign", method: str | None = None,
            v_ff: float = 0.03) -> ForceRuntime:
    """(b, a) at the bench's sample rate and the feed-forward gain for the compiled loop.

    ``preset``: a name in :data:`PRESETS` or a :class:`PILead`; ``method`` defaults to the
    preset's (ZOH for the thesis's, reproducing (E.2)/(E.7); Tustin for the redesigns).
    """
    if isinstance(preset, PILead):
        ctrl, m = preset, method or "tustin"
    elif preset in PRESETS:
        ctrl, m = PRESETS[preset], method or PRESET_C2D[preset]
    else:
        raise ConfigError(f"unknown force-controller preset {preset!r}; valid: "
                          f"{', '.join(PRESETS)}")
    dt = 1.0 / bench.sensors.sample_rate_hz
    b, a = discretise(ctrl, dt, m)
    return ForceRuntime(b=b, a=a, k_ff=velocity_feedforward_gain(bench, v_ff), dt=dt,
                        method=m, name=ctrl.name)


# ---------------------------------------------------------------------------------------------
# discretisation (E.2) and the difference equation (E.7)
# ---------------------------------------------------------------------------------------------


def discretise(
    controller, dt: float = 1e-3, method: str = "tustin"
) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the controller sampled with python-control's ``sample_system``.

    ``controller`` is a :class:`PILead` or a (num, den) pair in s. Returned normalised
    (a[0] = 1) and padded to equal length, ready for :func:`force_step`. ``method="zoh"``
    reproduces the thesis's (E.2) from (E.1) (see :func:`e2_check`).
    """
    import control

    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be a positive number of seconds, got {dt}")
    num, den = _num_den(controller)
    with np.errstate(all="ignore"):
        cd = control.sample_system(control.tf(list(num), list(den)), dt, method=method)
    b = np.ravel(cd.num[0][0])
    a = np.ravel(cd.den[0][0])
    # right-align b to a (a strictly proper numerator lacks the leading z^n terms)
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    return pad_ba(b, a)


def _num_den(controller):
    if isinstance(controller, PILead):
        return controller.num, controller.den
    num, den = controller
    return tuple(num), tuple(den)


def e2_check(methods=C2D_METHODS, dt: float = E2_DT) -> dict[str, dict]:
    """Discretise (E.1) with each method and compare with the published (E.2).

    Per method: ``b``, ``a`` (z^3 .. z^0), ``max_abs_mismatch`` (largest |coefficient
    difference|), ``max_rel_mismatch`` (each difference over the published coefficient, or
    over the largest coefficient of its polynomial when the published one is 0) and
    ``matches_published_digits`` (each coefficient rounded to the published 4 significant
    digits equals (E.2)). A method python-control cannot apply gives ``error``.
    """
    nE, dE = np.array(E2_NUM), np.array(E2_DEN)
    out = {}
    for m in methods:
        try:
            b, a = discretise((E1_NUM, E1_DEN), dt, m)
        except Exception as err:  # noqa: BLE001 - report, not fail
            out[m] = {"error": f"{type(err).__name__}: {err}"}
            continue
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            out[m] = {"error": "non-finite coefficients (the integrator pole at s = 0 has no "
                               "finite DC gain to match)"}
            continue
        b = _fit(b, 4)
        a = _fit(a, 4)
        diff = np.concatenate([b - nE, a - dE])
        ref = np.concatenate([np.where(nE != 0, np.abs(nE), np.max(np.abs(nE))),
                              np.where(dE != 0, np.abs(dE), np.max(np.abs(dE)))])
        rounded = np.concatenate([_round_sig(b, 4), _round_sig(a, 4)])
        out[m] = {
            "b": b.tolist(),
            "a": a.tolist(),
            "max_abs_mismatch": float(np.max(np.abs(diff))),
            "max_rel_mismatch": float(np.max(np.abs(diff) / ref)),
            "matches_published_digits": bool(
                np.allclose(rounded, np.concatenate([nE, dE]), rtol=1e-12, atol=1e-15)),
        }
    return out


def _fit(c, n):
    c = np.asarray(c, dtype=float)
    if len(c) >= n:
        return c[len(c) - n:] if np.allclose(c[: len(c) - n], 0.0) else c[:n]
    return np.concatenate([np.zeros(n - len(c)), c])


def _round_sig(c, sig):
    c = np.asarray(c, dtype=float)
    out = np.zeros_like(c)
    nz = c != 0
    mag = np.floor(np.log10(np.abs(c[nz])))
    out[nz] = np.round(c[nz] / 10 ** (mag - sig + 1)) * 10 ** (mag - sig + 1)
    return out


def difference_equation(b, a, out: str = "Output", inp: str = "E", digits: int = 4) -> str:
    """The recursion y(k) = sum b_i e(k-i) - sum a_i y(k-i) as text, as (E.7).

    ``b, a`` are coefficients of z^n .. z^0 (normalised, a[0] = 1); zero terms are left out.
    """
    b, a = pad_ba(b, a)
    terms = []
    for i, c in enumerate(b):
        if c != 0.0:
            terms.append((c, f"{inp}(k{'-' + str(i) if i else ''})"))
    for i, c in enumerate(a[1:], start=1):
        if c != 0.0:
            terms.append((-c, f"{out}(k-{i})"))
    if not terms:
        return f"{out}(k) = 0"
    parts = []
    for j, (c, sym) in enumerate(terms):
        mag = f"{abs(c):.{digits}g}"
        sign = "-" if c < 0 else "+"
        parts.append(f"{'-' if c < 0 else ''}{mag}·{sym}" if j == 0 else f" {sign} {mag}·{sym}")
    return f"{out}(k) = " + "".join(parts)


# ---------------------------------------------------------------------------------------------
# plants: the load cylinder linearised along its stroke (fig. B.2)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoadPlant:
    """Linear model u_l [-] -> F_load [N] at one rod position (SISO python-control ss)."""

    x: float  # rod position [m]
    sys: object  # control.StateSpace
    natural_frequency: float  # hydraulic mode |lambda| of the full linear model [rad/s]


def load_plants(
    bench,
    n_points: int = 7,
    v0: float = 0.03,
    f_load: float = 0.0,
    model: str = "coupled",
    margin: float = 2e-3,
) -> list[LoadPlant]:
    """The load cylinder linearised at ``n_points`` equally spaced positions (fig. B.2).

    ``model="coupled"`` (default): the whole bench with the test valve held at its operating
    opening — at the force loop's frequencies (tens of Hz and up) the test cylinder's
    position loop does not react, its oil columns act as springs on the 25 kg rod.
    ``model="load"``: the load cylinder alone on the moving mass (app. B's "similar model";
    pass a bench with the emulated mass to mimic the thesis). Positions span the travel,
    ``margin`` [m] inside the end stops (whose spring is not smooth at the limit).
    States kept: pressures, velocity, load spool; the position (a pure integrator, zero
    column at a steady state) and the test spool (not driven by u_l) are dropped exactly.
    """
    from hydraulic_ftc.analysis import linear as lin

    if n_points < 1:
        raise ConfigError("n_points must be >= 1")
    plants = []
    for x in lin.positions(bench, n_points, margin):
        full = lin.linearise(bench, x0=float(x), v0=v0, model=model, f_load=f_load)
        if model == "coupled":
            keep = ["p1", "p2", "p3", "p4", "v", "xv_dot_l", "xv_l"]
        elif model == "load":
            keep = ["p3", "p4", "v", "xv_dot", "xv"]
        else:
            raise ConfigError("load_plants: model must be 'coupled' or 'load'")
        g = lin.subsystem(full, keep, ["u_l"], ["f_load"])
        plants.append(LoadPlant(float(x), g, lin.hydraulic_natural_frequency(full)))
    return plants


def slowest_index(plants: list[LoadPlant], by: str = "natural_frequency",
                  omega: float = 377.0) -> int:
    """Index of the "slowest" linearisation point of app. B.

    ``by="natural_frequency"`` (the thesis's "slowest peak"): the lowest hydraulic natural
    frequency of the linear model. ``by="gain"``: the lowest |G(j omega)| at ``omega``
    [rad/s] (default: the valve's natural frequency, near the force loop's crossover) — with
    a fixed controller that point has the lowest crossover.
    """
    if by == "natural_frequency":
        return int(np.argmin([p.natural_frequency for p in plants]))
    if by == "gain":
        return int(np.argmin([abs(p.sys(1j * omega)) for p in plants]))
    raise ConfigError(f"slowest_index: by must be 'natural_frequency' or 'gain', got {by!r}")


# ---------------------------------------------------------------------------------------------
# loops and their figures of merit
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sampling:
    """How the controller runs on the bench: period, command delay, sensor lag, c2d method."""

    dt: float = 1e-3  # [s]
    delay_samples: int = 1  # command applied one sample later (ch. 10)
    sensor_tau: float = 0.0  # first-order pressure-sensor lag [s] (ch. 10: 4 ms rise time)
    method: str = "tustin"  # c2d method of the controller


def bench_sampling(bench, method: str = "tustin") -> Sampling:
    """:class:`Sampling` of the bench file (sample rate, delay, pressure-sensor lag)."""
    from hydraulic_ftc.config.derived import pressure_time_constant

    s = bench.sensors
    return Sampling(dt=1.0 / s.sample_rate_hz, delay_samples=s.control_delay_samples,
                    sensor_tau=pressure_time_constant(s.pressure_rise_time_ms * 1e-3),
                    method=method)


def open_loop(controller, plant, sampling: Sampling | None = None):
    """Loop transfer L = C G (continuous), or the sampled loop when ``sampling`` is given.

    Sampled: C discretised with ``sampling.method``; the plant, with the pressure-sensor lag
    1/(tau s + 1) in series, sampled with a zero-order hold; ``z^-delay`` for the command
    delay — the loop as the 1 kHz simulator runs it.
    """
    import control

    g = plant.sys if isinstance(plant, LoadPlant) else plant
    if sampling is None:
        return controller.tf() * g if isinstance(controller, PILead) else controller * g
    b, a = discretise(controller, sampling.dt, sampling.method)
    return control.series(control.ss(control.tf(b, a, sampling.dt)),
                          _sampled_plant(g, sampling))


def closed_loop_bandwidth(t_sys, dbdrop: float = -3.0) -> float:
    """-3 dB bandwidth [rad/s] of a closed loop.

    Continuous: ``control.bandwidth``. Discrete: the same definition evaluated at
    z = exp(j w dt) (python-control 0.10.2's ``bandwidth`` evaluates a discrete system at
    z = j w, which is not its frequency response), on a 4000-point grid up to Nyquist.
    Returns the Nyquist frequency if the response never drops by ``dbdrop`` below DC.
    """
    import control

    if t_sys.isctime():
        return float(control.bandwidth(t_sys, dbdrop))
    dt = t_sys.dt
    dc = abs(complex(np.squeeze(t_sys.dcgain())))
    lim = dc * 10 ** (dbdrop / 20)
    w = np.logspace(-1, np.log10(0.9999 * np.pi / dt), 4000)
    m = np.abs(np.squeeze(control.frequency_response(t_sys, w).complex)) - lim
    below = np.nonzero(m < 0)[0]
    if len(below) == 0:
        return float(np.pi / dt)
    i = below[0]
    if i == 0:
        return float(w[0])
    # linear interpolation in log(w) between the bracketing grid points (0.2 % spacing)
    f = m[i - 1] / (m[i - 1] - m[i])
    return float(np.exp(np.log(w[i - 1]) + f * (np.log(w[i]) - np.log(w[i - 1]))))


def loop_metrics(controller, plant, sampling: Sampling | None = None,
                 t_end: float = 0.3) -> dict:
    """Figures of merit of the force loop (python-control throughout).

    Returns bandwidth [rad/s and Hz] of T = L/(1+L) (:func:`closed_loop_bandwidth`),
    overshoot [%], 10-90 % rise and 2 % settling time [s] of its unit step
    (``control.step_info``), gain margin [dB] / phase margin [deg] with their frequencies and
    the sensitivity peak Ms [-] (``control.stability_margins`` of ``control.frd(L, grid)``,
    grid 0.01 rad/s .. 1e5 rad/s or Nyquist, 3000 points), and ``stable`` (closed-loop poles).
    """
    import control

    lp = open_loop(controller, plant, sampling)
    t_sys = control.feedback(lp, 1)
    poles = t_sys.poles()
    stable = bool(np.all(np.real(poles) < 0)) if t_sys.isctime() else bool(
        np.all(np.abs(poles) < 1))
    # margins of the frequency response on a dense grid (python-control's FRD method): its
    # default grid/polynomial paths misplace Ms of these sampled high-order loops
    w_hi = 1e5 if sampling is None else 0.999 * np.pi / sampling.dt
    frd = control.frd(lp, np.logspace(-2.0, np.log10(w_hi), 3000))
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, wms = control.stability_margins(frd)
    out = {
        "stable": stable,
        "gain_margin_db": float(20 * np.log10(gm)) if gm and np.isfinite(gm) else float("inf"),
        "phase_margin_deg": float(pm),
        "phase_crossover_rad_s": float(wpc),
        "gain_crossover_rad_s": float(wgc),
        "ms": float(1.0 / sm) if sm > 0 else float("inf"),
    }
    if not stable:
        out.update(bandwidth_rad_s=float("nan"), bandwidth_hz=float("nan"),
                   overshoot_pct=float("nan"), rise_time_s=float("nan"),
                   settling_time_s=float("nan"))
        return out
    bw = closed_loop_bandwidth(t_sys)
    if t_sys.isctime():
        tt = np.linspace(0.0, t_end, 30001)
    else:
        tt = np.arange(0.0, t_end + 0.5 * t_sys.dt, t_sys.dt)
    si = control.step_info(t_sys, T=tt)
    out.update(
        bandwidth_rad_s=bw,
        bandwidth_hz=bw / (2 * np.pi),
        overshoot_pct=float(si["Overshoot"]),
        rise_time_s=float(si["RiseTime"]),
        settling_time_s=float(si["SettlingTime"]),
    )
    return out


def evaluate(controller, plants: list[LoadPlant], sampling: Sampling | None = None) -> dict:
    """:func:`loop_metrics` at every plant, the worst case and the requirement verdict.

    Requirements (app. B): bandwidth above 50 Hz and overshoot under 30 % at every point.
    """
    rows = []
    for p in plants:
        r = loop_metrics(controller, p, sampling)
        r["x_mm"] = 1e3 * p.x
        rows.append(r)
    ok = all(r["stable"] for r in rows)
    worst = {
        "bandwidth_hz": min((r["bandwidth_hz"] for r in rows), default=float("nan")),
        "overshoot_pct": max((r["overshoot_pct"] for r in rows), default=float("nan")),
        "gain_margin_db": min(r["gain_margin_db"] for r in rows),
        "phase_margin_deg": min(r["phase_margin_deg"] for r in rows),
        "rise_time_s": max(r["rise_time_s"] for r in rows),
        "settling_time_s": max(r["settling_time_s"] for r in rows),
    }
    meets = bool(ok and worst["bandwidth_hz"] > REQ_BANDWIDTH_HZ
                 and worst["overshoot_pct"] < REQ_OVERSHOOT_PCT)
    return {"controller": controller.as_dict() if isinstance(controller, PILead) else None,
            "sampled": sampling is not None, "points": rows, "worst": worst,
            "all_stable": ok, "meets_requirements": meets}


# ---------------------------------------------------------------------------------------------
# design for our bench
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DesignSpec:
    """Objective and constraints of :func:`design` (constraints at every point).

    ``objective``: ``"bandwidth"`` maximises the closed-loop -3 dB bandwidth at the slowest
    point (requirement 1 of app. B); ``"itae"`` minimises the ITAE of its unit step.
    Constraints: ``ms_max`` bounds the sensitivity peak (Ms = 2 guarantees GM >= 6 dB,
    PM >= 29 deg) and ``overshoot_max`` [%] the step overshoot (requirement 2, with margin),
    both at every point; ``settling_max`` [s] (None: free) the slowest point's 2 % settling;
    ``noise_u_max`` the valve-command noise |C(e^{jw})| sigma_F over the upper half of the
    band for the load-force noise ``sigma_force`` [N]; ``tau_min``/``tau_max`` [s] the
    roll-off pole.
    """

    objective: str = "bandwidth"
    ms_max: float = 2.0
    overshoot_max: float = 25.0
    settling_max: float | None = None
    noise_u_max: float = 0.05
    sigma_force: float = 180.0
    tau_min: float = 1.5e-4
    tau_max: float = 5e-3
    t_end: float = 0.2


def force_noise_sigma(bench) -> float:
    """sigma of the measured load force p3 A3 - p4 A4 [N] from the load-pressure noise."""
    from hydraulic_ftc.config.derived import BAR, areas

    a3, a4 = areas(bench.load_cylinder)
    return bench.sensors.load_pressure_sigma_bar * BAR * math.hypot(a3, a4)


def design(
    plants: list[LoadPlant],
    sampling: Sampling,
    spec: DesignSpec = DesignSpec(),
    start: PILead = THESIS,
    name: str = "redesign",
    slowest_by: str = "natural_frequency",
) -> PILead:
    """PI-lead of the (E.1) structure for our bench, designed at the slowest point.

    Optimises the *sampled* loop (:func:`open_loop`: controller discretised with
    ``sampling.method``, ZOH plant with sensor lag and command delay) at the slowest
    linearisation point (:func:`slowest_index`) over (kp, ki, kd, tau), subject to closed-loop
    stability, Ms and overshoot at *every* point (the check of fig. B.5 built in), the
    noise bound and optionally the settling time. The search is scipy
    Nelder-Mead on log-gains from the thesis's controller times 1, 2, 4, 8 (penalty method,
    frequency and step responses on a grid); :func:`evaluate` then re-checks the result with
    python-control.
    """
    import control
    from scipy import optimize, signal

    if spec.objective not in ("bandwidth", "itae"):
        raise ConfigError(f"design objective must be 'bandwidth' or 'itae', got {spec.objective!r}")
    dt = sampling.dt
    w = np.logspace(0.0, np.log10(0.999 * np.pi / dt), 600)
    zw = np.exp(1j * w * dt)
    hi = w > 0.5 * np.pi / dt
    k_slow = slowest_index(plants, slowest_by)
    n_step = int(round(spec.t_end / dt)) + 1
    tk = np.arange(n_step) * dt
    resp, polys = [], []
    for p in plants:
        # the sampled plant (sensor lag, ZOH, delay) once; only the controller varies
        lp = _sampled_plant(p.sys, sampling)
        resp.append(np.squeeze(control.frequency_response(lp, w).complex))
        tfp = control.ss2tf(lp)
        polys.append((np.ravel(tfp.num[0][0]), np.ravel(tfp.den[0][0])))
    lo_t, hi_t = np.log(spec.tau_min), np.log(spec.tau_max)

    def unpack(zz):
        kp, ki, kd = np.exp(zz[:3])
        tau = float(np.exp(np.clip(zz[3], lo_t, hi_t)))
        return kp, ki, kd, tau

    def score(zz):
        kp, ki, kd, tau = unpack(zz)
        num, den = (kd, kp, ki), (tau * tau, 2 * tau, 1.0, 0.0)
        with np.errstate(all="ignore"):
            if sampling.method in ("tustin", "bilinear"):  # scipy's direct bilinear map
                b, a = pad_ba(*signal.bilinear(num, den, fs=1.0 / dt))
            else:
                b, a = c2d_tf(num, den, dt, sampling.method)
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            return 1e6
        cz = np.polyval(b, zw) / np.polyval(a, zw)
        pen = 20.0 * max(0.0, np.max(np.abs(cz[hi])) * spec.sigma_force - spec.noise_u_max)
        obj = 0.0
        for k, (g, (nu, de)) in enumerate(zip(resp, polys, strict=True)):
            char = np.polyadd(np.polymul(a, de), np.polymul(b, nu))
            rmax = np.max(np.abs(np.roots(char)))
            if rmax >= 1.0:
                return 1e3 + 1e3 * (rmax - 1.0)
            lw = cz * g
            pen += max(0.0, np.max(1.0 / np.abs(1.0 + lw)) - spec.ms_max)
            y = signal.lfilter(np.polymul(b, nu), char, np.ones(n_step))  # unit step of T
            pen += max(0.0, 100.0 * (np.max(y) - 1.0) - spec.overshoot_max) / 10.0
            if k != k_slow:
                continue
            if spec.settling_max is not None:
                outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
                ts = tk[outside[-1]] + dt if len(outside) else 0.0
                pen += max(0.0, ts - spec.settling_max) / spec.settling_max
            if spec.objective == "itae":
                obj = np.sum(tk * np.abs(y - 1.0)) * dt / 1e-4  # [s^2] / 1e-4
            else:
                t = np.abs(lw / (1.0 + lw))
                below = np.nonzero(t < 10 ** (-3 / 20))[0]
                obj = -(w[below[0]] if len(below) else w[-1]) / 100.0
        return obj + 100.0 * pen

    z0 = np.log([start.kp, start.ki, start.kd, max(start.tau, spec.tau_min)])
    cands = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's BadCoefficients for near-cancelling terms
        for k in (1.0, 2.0, 4.0, 8.0):
            zs = z0 + np.log([k, k, k, 1.0])
            r = optimize.minimize(score, zs, method="Nelder-Mead",
                                  options={"maxfev": 2000, "xatol": 1e-4, "fatol": 1e-7})
            cands.append((r.fun, r.x))
    _, zz = min(cands, key=lambda c: c[0])
    kp, ki, kd, tau = unpack(zz)
    return PILead(kp=float(kp), ki=float(ki), kd=float(kd), tau=float(tau), name=name)


def _sampled_plant(g, sampling: Sampling):
    """ZOH-sampled plant with sensor lag and command delay (the loop without controller)."""
    import control

    gp = g
    if sampling.sensor_tau > 0:
        gp = control.series(g, control.ss(control.tf([1.0], [sampling.sensor_tau, 1.0])))
    gd = control.ss(control.sample_system(gp, sampling.dt, "zoh"))
    if sampling.delay_samples > 0:
        delay = control.tf([1.0], [1.0] + [0.0] * sampling.delay_samples, sampling.dt)
        gd = control.series(gd, control.ss(delay))
    return gd


# ---------------------------------------------------------------------------------------------
# velocity feed-forward (app. B, fig. B.7)
# ---------------------------------------------------------------------------------------------


def velocity_feedforward_gain(bench, v0: float = 0.03, x0: float = 0.0,
                              f_load: float = 0.0) -> float:
    """Load-valve opening per rod velocity [1/(m/s)] from the steady state of the bench.

    App. B: "a passive feedforward ... based on the DC gain from the transfer function of
    each system": the load spool opening that lets the load cylinder follow the rod at
    ±``v0`` without building force (the (A.4)-(A.5) balance of chambers 3 and 4, solved by
    :func:`hydraulic_ftc.analysis.linear.operating_point`), averaged over both directions
    (the metering edges differ). Negative: +x retracts the load cylinder, which must drain
    chamber 3.
    """
    from hydraulic_ftc.analysis.linear import operating_point

    if not v0 > 0:
        raise ConfigError("v0 must be > 0")
    gains = []
    for v in (v0, -v0):
        op = operating_point(bench, x0=x0, v0=v, model="coupled", f_load=f_load)
        gains.append(op.u[1] / v)
    return float(np.mean(gains))
