"""Load-cylinder force controller, runtime part: reference force (B.2), PI-lead (E.1), c2d.

Units (app. B, E.2; see docs/linear.md for the reasoning):

* input: force error ``e = F_ref - F_load`` [N], with ``F_load = p3 A3 - p4 A4`` the load
  cylinder's pressure force (pushing towards -x);
* output: the load valve command, the *normalised* spool reference x_v,ref in [-1, 1] of
  (5.21) with K_v = 1 — the input of the linear model (A.8) that app. B designs on; E.1.2
  converts the "valve openings" to the ±10 V valve signal after the controller. A volt output
  would make the loop ten times slower than the 78 Hz the thesis reports.

Runtime part (plain arrays, numba, used by the compiled step)::

    b, a = discretise(controller, dt, method)   # once, Python (scipy): a[0] = 1
    z = make_state(b)                           # filter state, zeros(len(b) - 1)
    f_ref = reference_force(a_ref, v_ref, m_emul, b_emul, fc_emul, kc)   # (B.2) [N]
    u_l = force_step(b, a, z, f_ref - f_load, v_ref, k_ff)             # [-], (E.7) + FF

``k_ff`` [1/(m/s)] is the passive velocity feed-forward of app. B (valve opening per rod
velocity from the DC gain of the load cylinder); it needs an operating point of the bench
and is computed offline by :func:`hydraulic_ftc.design.force.velocity_feedforward_gain`.
The design of the controller (linearised plants, loop metrics, optimiser, the (E.2) check)
is in :mod:`hydraulic_ftc.design.force`; this module never imports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from scipy import signal

from hydraulic_ftc.dsp import iir_step, pad_ba
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics.rig import friction_force

# c2d methods of scipy.signal.cont2discrete usable at build time ("tustin" = "bilinear");
# "matched" needs python-control and lives in design.force
RUNTIME_C2D_METHODS = ("zoh", "foh", "tustin", "bilinear", "impulse", "backward_diff", "euler")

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


# ---------------------------------------------------------------------------------------------
# discretisation (E.2)
# ---------------------------------------------------------------------------------------------


def discretise(
    controller, dt: float = 1e-3, method: str = "tustin"
) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the controller sampled with ``scipy.signal.cont2discrete``.

    ``controller`` is a :class:`PILead` or a (num, den) pair in s. Returned normalised
    (a[0] = 1) and padded to equal length, ready for :func:`force_step`. ``method="zoh"``
    reproduces the thesis's (E.2) from (E.1) (:func:`hydraulic_ftc.design.force.e2_check`).
    python-control's ``sample_system`` calls the same scipy function for these methods, so
    the coefficients are bit for bit those of the earlier python-control path.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be a positive number of seconds, got {dt}")
    if method not in RUNTIME_C2D_METHODS:
        raise ConfigError(f"c2d method {method!r} not available at build time; valid: "
                          f"{', '.join(RUNTIME_C2D_METHODS)} (others: design.force.discretise)")
    num, den = _num_den(controller)
    m = "bilinear" if method == "tustin" else method
    with np.errstate(all="ignore"):
        numd, dend, _ = signal.cont2discrete((list(num), list(den)), dt, method=m)
    b = np.ravel(numd)
    a = np.ravel(dend)
    # right-align b to a (a strictly proper numerator lacks the leading z^n terms)
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    return pad_ba(b, a)


def _num_den(controller):
    if isinstance(controller, PILead):
        return controller.num, controller.den
    num, den = controller
    return tuple(num), tuple(den)
