"""Friction from constant-velocity runs, thesis app. C.1.1 (table C.1.1).

At constant velocity the acceleration term of (C.1) vanishes, and the net pressure force
equals the friction (C.4). The rod of this bench also carries the load piston, so the net
force is

    F = p1 A1 - p2 A2 - (p3 A3 - p4 A4) - f_ext = B v + F_c sign(v)        (C.4)

Per run, the velocity is the slope of a first-order polynomial fitted to the position over
the constant-speed part (as fig. C.1), the force its mean; per direction a straight line
F(|v|) = F_c + B |v| is fitted (fig. C.2). The calibration sensitivity of C.1.1 is the
same fit with every pressure offset by +-0.75 bar in the worst-case sense (each offset
pushes the same way): it moves F_c by 0.75 bar * (A1 + A2 + A3 + A4) = 811 N, exactly the
spread of table C.1.1 (2195 - 1384 = 1384 - 572 = 811 N), and leaves B unchanged.
A Stribeck term is estimated only when the recording has slow runs that support it
(an F-test on the added term); otherwise it is reported as not determined.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import stats

from hydraulic_ftc.config import Bench
from hydraulic_ftc.config.derived import areas
from hydraulic_ftc.identify.recording import Recording
from hydraulic_ftc.identify.replay import _smooth

CALIBRATION_ERROR_PA = 0.75e5  # app. C.1.1: "assuming errors of up to 0.75 bar"


@dataclass
class Segment:
    i0: int
    i1: int
    velocity_m_s: float
    force_n: float
    force_sem_n: float  # standard error of the mean force (white-noise estimate)


@dataclass
class DirectionFit:
    direction: str  # "positive" | "negative"
    n_runs: int
    coulomb_n: float | None = None
    coulomb_ci95_n: float | None = None
    viscous_ns_m: float | None = None
    viscous_ci95_ns_m: float | None = None
    coulomb_min_n: float | None = None  # calibration -0.75 bar (table C.1.1)
    coulomb_max_n: float | None = None  # calibration +0.75 bar
    stribeck: dict = field(default_factory=dict)
    note: str = ""
    #: F_c and B have 95 % intervals (>= 3 runs at different speeds); a value without an
    #: interval is reported with the reason and not written
    determined: bool = False


@dataclass
class FrictionResult:
    segments: list[Segment]
    positive: DirectionFit
    negative: DirectionFit
    calibration_sensitivity_n: float

    def as_dict(self) -> dict:
        return {
            "runs": [asdict(s) for s in self.segments],
            "positive": asdict(self.positive),
            "negative": asdict(self.negative),
            "calibration_sensitivity_n": self.calibration_sensitivity_n,
        }

    @property
    def determined(self) -> bool:
        return self.positive.determined and self.negative.determined

    def combined(self) -> dict[str, float] | None:
        """Direction-averaged values for the bench file (which holds one F_c and one B)."""
        if not self.determined:
            return None
        return {
            "coulomb_friction_n": 0.5 * (self.positive.coulomb_n + self.negative.coulomb_n),
            "viscous_friction_ns_m": 0.5 * (self.positive.viscous_ns_m
                                            + self.negative.viscous_ns_m),
        }


def area_vector(bench: Bench) -> np.ndarray:
    a1, a2 = areas(bench.test_cylinder)
    a3, a4 = areas(bench.load_cylinder)
    return np.array([a1, -a2, -a3, a4])  # F = sum(a_i p_i), signs of (C.4)


def net_force(rec: Recording, bench: Bench) -> np.ndarray:
    a = area_vector(bench)
    f = sum(a[i] * rec[c] for i, c in enumerate(("p1", "p2", "p3", "p4")))
    if rec.has("f_ext"):
        f = f - rec["f_ext"]
    return f


def find_segments(rec: Recording, bench: Bench, min_speed_m_s: float = 0.005,
                  min_duration_s: float = 0.25, tolerance: float = 0.05,
                  trim: float = 0.15) -> list[Segment]:
    """Constant-velocity runs of the recording, each trimmed by ``trim`` at both ends."""
    rec.require(("x", "p1", "p2", "p3", "p4"), "the friction identification")
    dt = rec.dt
    v = _smooth(rec["x"], 1, dt)
    if len(v) > 101:  # a longer smoother for the segmentation only
        from scipy.signal import savgol_filter

        v = savgol_filter(rec["x"], 101, 2, deriv=1, delta=dt)
    f = net_force(rec, bench)
    segs = []
    n = len(v)
    i = 0
    min_len = max(10, int(min_duration_s / dt))
    while i < n:
        if abs(v[i]) < min_speed_m_s:
            i += 1
            continue
        j = i
        ref = v[i]
        while j < n and abs(v[j] - ref) <= tolerance * abs(ref) + 1e-4 and \
                np.sign(v[j]) == np.sign(ref):
            j += 1
            # follow a slowly settling speed: the reference is the running median
            if (j - i) % 50 == 0:
                ref = float(np.median(v[i:j]))
        if j - i >= min_len:
            cut = int(trim * (j - i))
            a, b = i + cut, j - cut
            tt = rec.t[a:b]
            slope, _ = np.polyfit(tt, rec["x"][a:b], 1)  # fig. C.1: linear fit of x(t)
            fm = f[a:b]
            segs.append(Segment(a, b, float(slope), float(np.mean(fm)),
                                float(np.std(fm, ddof=1) / np.sqrt(len(fm)))))
        i = max(j, i + 1)
    return segs


def _line_fit(speed: np.ndarray, force: np.ndarray):
    """F = F_c + B |v| by least squares; returns (F_c, B, ci_Fc, ci_B, residual SS)."""
    X = np.column_stack([np.ones_like(speed), speed])
    coef, ss, *_ = np.linalg.lstsq(X, force, rcond=None)
    dof = len(force) - 2
    resid = force - X @ coef
    ssr = float(resid @ resid)
    if dof <= 0:
        return coef[0], coef[1], None, None, ssr
    cov = ssr / dof * np.linalg.inv(X.T @ X)
    q = stats.t.ppf(0.975, dof)
    return coef[0], coef[1], q * np.sqrt(cov[0, 0]), q * np.sqrt(cov[1, 1]), ssr


def _stribeck(speed, force, ssr_lin, slow_speed):
    """Fit F = F_c + B v + F_s exp(-(v/v_s)^2); keep it only if the F-test says so."""
    n_slow = int(np.sum(speed < slow_speed))
    if n_slow < 2 or len(speed) < 5:
        return {"determined": False,
                "reason": f"needs >= 2 runs slower than {1e3 * slow_speed:.0f} mm/s "
                          f"(has {n_slow}) and >= 5 runs"}
    best = None
    for vs in np.geomspace(1e-3, slow_speed, 25):
        X = np.column_stack([np.ones_like(speed), speed, np.exp(-(speed / vs) ** 2)])
        coef, *_ = np.linalg.lstsq(X, force, rcond=None)
        r = force - X @ coef
        if best is None or r @ r < best[0]:
            best = (float(r @ r), vs, coef)
    ssr, vs, coef = best
    dof = len(speed) - 4
    if dof <= 0 or ssr <= 0:
        return {"determined": False, "reason": "too few runs for the 4-parameter model"}
    fstat = (ssr_lin - ssr) / 2 / (ssr / dof)
    pval = float(stats.f.sf(fstat, 2, dof))
    out = {"p_value": pval, "stribeck_force_n": float(coef[2]),
           "stribeck_velocity_mm_s": float(1e3 * vs)}
    out["determined"] = bool(pval < 0.01 and coef[2] > 0)
    if not out["determined"]:
        out["reason"] = f"not supported by the data (F-test p = {pval:.2g})"
    return out


def identify_friction(recs: list[Recording], bench: Bench, min_runs: int = 2,
                      slow_speed_m_s: float = 0.02, **seg_kw) -> FrictionResult:
    """Friction per direction from the constant-velocity runs of the recordings (C.1.1)."""
    segs = []
    for r in recs:
        segs += find_segments(r, bench, **seg_kw)
    sens = float(CALIBRATION_ERROR_PA * np.sum(np.abs(area_vector(bench))))
    fits = []
    for name, sgn in (("positive", 1.0), ("negative", -1.0)):
        ss = [s for s in segs if np.sign(s.velocity_m_s) == sgn]
        d = DirectionFit(name, len(ss))
        speeds = np.array([abs(s.velocity_m_s) for s in ss])
        forces = np.array([sgn * s.force_n for s in ss])  # friction magnitude, opposes v
        if len(ss) < min_runs or (len(ss) and np.ptp(speeds) < 0.2 * np.max(speeds)):
            d.note = (f"not determined: {len(ss)} constant-velocity run(s) in this direction; "
                      f"needs >= {min_runs} at clearly different speeds")
            fits.append(d)
            continue
        fc, b, cfc, cb, ssr = _line_fit(speeds, forces)
        d.coulomb_n, d.viscous_ns_m = float(fc), float(b)
        d.coulomb_ci95_n = None if cfc is None else float(cfc)
        d.viscous_ci95_ns_m = None if cb is None else float(cb)
        d.determined = cfc is not None and cb is not None
        if not d.determined:
            d.note = (f"not determined: {len(ss)} runs for the 2 parameters F_c and B leave "
                      "no degree of freedom for an interval; needs >= 3 runs at different "
                      "speeds")
        # worst-case calibration offsets: the net force moves by -+ sens (C.1.1)
        d.coulomb_min_n, d.coulomb_max_n = float(fc - sens), float(fc + sens)
        d.stribeck = _stribeck(speeds, forces, ssr, slow_speed_m_s)
        fits.append(d)
    return FrictionResult(segs, fits[0], fits[1], sens)
