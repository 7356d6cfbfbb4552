"""Force-controller design for the load cylinder (app. B, E.2): plants, loop metrics, design.

Offline, Python (python-control, scipy): the linearised load plants along the stroke
(fig. B.2), loop figures of merit, the PI-lead optimiser for our bench, the (E.2) check of
the thesis's discretisation, and the velocity feed-forward gain from an operating point.
The runtime part (reference force, the difference equation, scipy c2d, the presets) is in
:mod:`hydraulic_ftc.control.force` and re-exported here, so ``design.force`` is the one
namespace for design work.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np

from hydraulic_ftc.config.units import MS
from hydraulic_ftc.control.force import (  # noqa: F401  (re-exported)
    AAU_REDESIGN,
    AAU_REDESIGN_MS25,
    PRESET_C2D,
    PRESETS,
    RUNTIME_C2D_METHODS,
    THESIS,
    PILead,
    _num_den,
    force_step,
    make_state,
    reference_force,
)
from hydraulic_ftc.control.force import discretise as _discretise_scipy
from hydraulic_ftc.dsp import c2d_tf, pad_ba
from hydraulic_ftc.errors import ConfigError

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
    """(b, a) of the controller sampled at ``dt``; as :func:`control.force.discretise`.

    The scipy methods go through :func:`hydraulic_ftc.control.force.discretise`; ``matched``
    (pole-zero matching) through python-control's ``sample_system``.
    """
    if method != "matched":
        return _discretise_scipy(controller, dt, method)
    import control

    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be a positive number of seconds, got {dt}")
    num, den = _num_den(controller)
    with np.errstate(all="ignore"):
        cd = control.sample_system(control.tf(list(num), list(den)), dt, method=method)
    b = np.ravel(cd.num[0][0])
    a = np.ravel(cd.den[0][0])
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    return pad_ba(b, a)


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
    from hydraulic_ftc.design import linear as lin  # design for app. B needs the Jacobian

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
                    sensor_tau=pressure_time_constant(s.pressure_rise_time_ms * MS),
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
    from hydraulic_ftc.config.derived import areas
    from hydraulic_ftc.config.units import BAR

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
    """Load-valve opening per rod velocity [1/(m/s)]; cached per bench (see :func:`_ff_gain`)."""
    return _ff_gain(bench.model_dump_json(), float(v0), float(x0), float(f_load))


@functools.lru_cache(maxsize=32)
def _ff_gain(bench_json: str, v0: float, x0: float, f_load: float) -> float:
    """Load-valve opening per rod velocity [1/(m/s)] from the steady state of the bench.

    App. B: "a passive feedforward ... based on the DC gain from the transfer function of
    each system": the load spool opening that lets the load cylinder follow the rod at
    ±``v0`` without building force (the (A.4)-(A.5) balance of chambers 3 and 4, solved by
    :func:`hydraulic_ftc.design.operating_point.operating_point`), averaged over both directions
    (the metering edges differ). Negative: +x retracts the load cylinder, which must drain
    chamber 3.
    """
    from hydraulic_ftc.config import Bench
    from hydraulic_ftc.design.operating_point import operating_point

    bench = Bench.model_validate_json(bench_json)
    if not v0 > 0:
        raise ConfigError("v0 must be > 0")
    gains = []
    for v in (v0, -v0):
        op = operating_point(bench, x0=x0, v0=v, model="coupled", f_load=f_load)
        gains.append(op.u[1] / v)
    return float(np.mean(gains))
