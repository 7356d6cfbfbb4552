"""Linear analysis of the bench: operating points, Jacobian models, natural frequencies.

Thesis app. A (eqs. A.1-A.12) and 5.1.3 (eqs. 5.22-5.23). There is no second, hand-written
linear model here: the state-space matrices are the numerical Jacobian (central differences)
of :func:`hydraulic_ftc.physics.rig.derivative`, the function the simulator integrates, at a
steady state of that same function. It is always called with its default arguments, i.e.
the full model (5.1)-(5.21) with the steep tanh of (5.3), not the integrator's split form.

Three models:

* ``"test"``: the 6-state test-cylinder model of (A.6)-(A.12), states
  ``[p1, p2, v, x, xv_dot, xv]``, input the test valve command, outputs (A.12)
  ``[F_test = A1 p1 - A2 p2, v, x]``. The load cylinder is *disconnected* by setting its
  areas A3 = A4 = 0 in a copy of the parameter vector: its chambers then exert no force and
  add no stiffness, exactly the situation (A.10) describes (the thesis's app. A model has
  the test cylinder only). The disconnected load states are dropped.
* ``"load"``: the load cylinder alone on the moving mass (A1 = A2 = 0), states
  ``[p3, p4, v, x, xv_dot, xv]``, the app. B analogue of (A.6).
* ``"coupled"``: the whole bench, states ``[p1, p2, p3, p4, v, x, xv_dot_t, xv_t, xv_dot_l,
  xv_l]``, inputs ``[u_t, u_l]``, outputs ``[F_test, v, x, F_load]`` with
  ``F_load = p3 A3 - p4 A4`` (pushing towards -x).

All signals are deviations from the operating point, SI (Pa, m/s, m, N, normalised spool).

Choices (see docs/linear.md):

* operating point: (A.3)-(A.5) generalised, i.e. ``derivative(...) = 0`` for the pressures
  and the spool position(s) at a given position x0 and *constant* velocity v0, with the
  valve spool at rest at its command. The model's friction, valve leakage and regularised
  orifice are kept (A.3 neglects F_c; here F_c tanh(v0/k_c) ~ F_c at 30 mm/s enters the
  force balance). The coupled bench has one more unknown than equations; the load
  cylinder's force at the operating point closes the system (default 0 N: no load, A.3).
* the moving operating point: at v0 != 0 the position ramps, x0 + v0 t; the Jacobian's
  position column is zero there (the net chamber flows vanish, so the volumes' dependence
  on x drops out), the model is exact to first order along that ramp.
* Coulomb friction: the tanh of (5.3) is saturated at v0 = 30 mm/s (slope
  F_c/k_c (1 - tanh^2) ~ 0), so the Jacobian carries only B. At v0 ~ 0 its slope
  F_c/k_c = 2e5 Ns/m would dominate the model (a stuck rod); ``coulomb="ignore"``
  linearises with F_c = 0 (the usual small-signal view of a sliding rod).
"""

from __future__ import annotations

import numpy as np

from hydraulic_ftc.config import Bench, bench_travel, natural_frequency

# operating points live in design/ (the force-controller design needs them too); re-exported
from hydraulic_ftc.design.operating_point import (  # noqa: F401
    OperatingPoint,
    _initial_guess,
    _scales,
    model_params,
    operating_point,
)
from hydraulic_ftc.errors import ConfigError, SimulationError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import derivative, load_force, test_force

MODELS = ("test", "load", "coupled")
COULOMB_OPTIONS = ("model", "ignore")

# (A.6) state order of the test-cylinder model, and the coupled bench's order
TEST_STATES = (ix.P1, ix.P2, ix.X_VEL, ix.X_POS, ix.XVD_T, ix.XV_T)
TEST_STATE_NAMES = ("p1", "p2", "v", "x", "xv_dot", "xv")
LOAD_STATES = (ix.P3, ix.P4, ix.X_VEL, ix.X_POS, ix.XVD_L, ix.XV_L)
LOAD_STATE_NAMES = ("p3", "p4", "v", "x", "xv_dot", "xv")
COUPLED_STATES = (
    ix.P1, ix.P2, ix.P3, ix.P4, ix.X_VEL, ix.X_POS, ix.XVD_T, ix.XV_T, ix.XVD_L, ix.XV_L,
)
COUPLED_STATE_NAMES = ("p1", "p2", "p3", "p4", "v", "x", "xv_dot_t", "xv_t", "xv_dot_l", "xv_l")



# ---------------------------------------------------------------------------------------------
# Jacobian and state-space models
# ---------------------------------------------------------------------------------------------


def jacobian(
    s: np.ndarray,
    u: tuple[float, float],
    sched: np.ndarray,
    p: np.ndarray,
    rel_step: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) = d derivative / d(state, input) by central differences, per-state scaling.

    The step for state i is ``rel_step * scale_i`` (0.1 m, 0.1 m/s, p_s, 1, omega_v);
    the inputs (normalised commands) use ``rel_step``. Returns A (10 x 10), B (10 x 2).
    """
    sc = _scales(p, sched)
    n = ix.N_STATE
    a_mat = np.zeros((n, n))
    b_mat = np.zeros((n, 2))
    q = np.zeros(4)
    fp = np.zeros(n)
    fm = np.zeros(n)
    s = np.asarray(s, dtype=float)
    u_t, u_l = u
    for j in range(n):
        h = rel_step * sc[j]
        sp_, sm_ = s.copy(), s.copy()
        sp_[j] += h
        sm_[j] -= h
        derivative(sp_, u_t, u_l, sched, p, fp, q)
        derivative(sm_, u_t, u_l, sched, p, fm, q)
        a_mat[:, j] = (fp - fm) / (2.0 * h)
    h = rel_step
    derivative(s, u_t + h, u_l, sched, p, fp, q)
    derivative(s, u_t - h, u_l, sched, p, fm, q)
    b_mat[:, 0] = (fp - fm) / (2.0 * h)
    derivative(s, u_t, u_l + h, sched, p, fp, q)
    derivative(s, u_t, u_l - h, sched, p, fm, q)
    b_mat[:, 1] = (fp - fm) / (2.0 * h)
    return a_mat, b_mat


def _output_matrix(s, p, outputs, rel_step=1e-6):
    """C of the force outputs by central differences of rig.test_force / rig.load_force,
    plus selector rows for v and x (A.12)."""
    sc = np.ones(ix.N_STATE)
    sc[[ix.P1, ix.P2, ix.P3, ix.P4]] = 1e7
    c = np.zeros((len(outputs), ix.N_STATE))
    fns = {"f_test": test_force, "f_load": load_force}
    for i, name in enumerate(outputs):
        if name in fns:
            for j in range(ix.N_STATE):
                h = rel_step * sc[j]
                sp_, sm_ = s.copy(), s.copy()
                sp_[j] += h
                sm_[j] -= h
                c[i, j] = (fns[name](sp_, p) - fns[name](sm_, p)) / (2.0 * h)
        elif name == "v":
            c[i, ix.X_VEL] = 1.0
        elif name == "x":
            c[i, ix.X_POS] = 1.0
    return c


def linearise(
    bench: Bench,
    x0: float = 0.025,
    v0: float = 0.03,
    model: str = "test",
    f_load: float = 0.0,
    f_ext: float = 0.0,
    coulomb: str = "model",
    op: OperatingPoint | None = None,
):
    """State-space model of the bench about a steady state, (A.6)-(A.12).

    Parameters
    ----------
    bench : Bench
    x0, v0 : float
        Operating position [m] and velocity [m/s]; thesis: 25 mm, 30 mm/s (A.7).
    model : {"test", "load", "coupled"}
        ``"test"``: 6 states (A.6) ``[p1, p2, v, x, xv_dot, xv]``, input ``u_t``, outputs
        ``[f_test, v, x]`` (A.12). ``"load"``: the same for the load cylinder alone,
        ``[p3, p4, v, x, xv_dot, xv]``, input ``u_l``, outputs ``[f_load, v, x]``.
        ``"coupled"``: 10 states, inputs ``[u_t, u_l]``, outputs ``[f_test, v, x, f_load]``.
    f_load, f_ext : float
        Load-cylinder force (coupled) and external force at the operating point [N].
    coulomb : {"model", "ignore"}
        ``"ignore"`` differentiates with F_c = 0 (see module notes); the operating point
        keeps the model's friction.
    op : OperatingPoint, optional
        Reuse a solved operating point (its model must match).

    Returns
    -------
    control.StateSpace
        Deviation model in SI with named states, inputs and outputs; the operating point
        is attached as ``sys.op`` (an :class:`OperatingPoint`).
    """
    import control

    if coulomb not in COULOMB_OPTIONS:
        raise ConfigError(f"coulomb must be one of {COULOMB_OPTIONS}, got {coulomb!r}")
    if op is None:
        op = operating_point(bench, x0, v0, model, f_load=f_load, f_ext=f_ext)
    elif op.model != model:
        raise ConfigError(f"operating point is for model {op.model!r}, not {model!r}")
    pj = op.p.copy()
    if coulomb == "ignore":
        pj[ix.F_COUL] = 0.0
    a_full, b_full = jacobian(op.s, op.u, op.sched, pj)
    if model == "test":
        keep, names = list(TEST_STATES), TEST_STATE_NAMES
        b_cols, inputs = [0], ["u_t"]
        outputs = ["f_test", "v", "x"]
    elif model == "load":
        keep, names = list(LOAD_STATES), LOAD_STATE_NAMES
        b_cols, inputs = [1], ["u_l"]
        outputs = ["f_load", "v", "x"]
    else:
        keep, names = list(COUPLED_STATES), COUPLED_STATE_NAMES
        b_cols, inputs = [0, 1], ["u_t", "u_l"]
        outputs = ["f_test", "v", "x", "f_load"]
    a_mat = a_full[np.ix_(keep, keep)]
    b_mat = b_full[np.ix_(keep, b_cols)]
    c_mat = _output_matrix(op.s, op.p, outputs)[:, keep]
    d_mat = np.zeros((len(outputs), len(inputs)))
    sys = control.ss(
        a_mat, b_mat, c_mat, d_mat, states=list(names), inputs=inputs, outputs=outputs,
        name=f"{model}_x{1e3 * op.s[ix.X_POS]:+.0f}mm",
    )
    sys.op = op
    return sys


def subsystem(sys, states: list[str], inputs: list[str], outputs: list[str]):
    """The realisation restricted to some states, inputs and outputs (same names).

    Exact for the transfer function when the dropped states are not driven by the kept
    inputs/states (uncontrollable) or do not drive the kept ones/outputs (unobservable),
    e.g. the position x (its column is zero at a steady state) or the test spool when only
    the load valve moves.
    """
    import control

    si = [sys.state_labels.index(s) for s in states]
    ii = [sys.input_labels.index(s) for s in inputs]
    oi = [sys.output_labels.index(s) for s in outputs]
    return control.ss(
        sys.A[np.ix_(si, si)], sys.B[np.ix_(si, ii)], sys.C[np.ix_(oi, si)],
        sys.D[np.ix_(oi, ii)], states=list(states), inputs=list(inputs),
        outputs=list(outputs), name=sys.name,
    )


def _hydraulic_states(sys) -> list[int]:
    return [i for i, s in enumerate(sys.state_labels) if s.startswith("p") or s in ("v", "x")]


def hydraulic_mode(sys) -> tuple[float, float]:
    """(|lambda| [rad/s], damping ratio [-]) of the oil-column resonance of a linear model.

    Eigenvalues of the block of pressures, velocity and position (the spools are cascaded in
    front of it, so their eigenvalues separate exactly); the complex pair with the largest
    imaginary part is the hydraulic-mechanical mode whose undamped frequency (5.22)
    approximates. ``(nan, nan)`` if the block is over-damped.
    """
    keep = _hydraulic_states(sys)
    lam = np.linalg.eigvals(sys.A[np.ix_(keep, keep)])
    lam = lam[lam.imag > 1e-6]
    if len(lam) == 0:
        return float("nan"), float("nan")
    e = lam[np.argmax(lam.imag)]
    return float(abs(e)), float(-e.real / abs(e))


def hydraulic_natural_frequency(sys) -> float:
    """|lambda| [rad/s] of the oil-column mode (:func:`hydraulic_mode`)."""
    return hydraulic_mode(sys)[0]


def spool_to_outputs(sys, spool: str = "xv"):
    """The hydraulic part alone: spool *position* (state ``spool``) as the input.

    The spool states are cascaded in front of the cylinder (nothing feeds back into them),
    so the column of ``spool`` in A is the input matrix of the rest — the model of (A.10)
    without the valve dynamics (5.21).
    """
    import control

    keep = _hydraulic_states(sys)
    j = sys.state_labels.index(spool)
    return control.ss(sys.A[np.ix_(keep, keep)], sys.A[np.ix_(keep, [j])],
                      sys.C[:, keep], np.zeros((sys.noutputs, 1)),
                      states=[sys.state_labels[i] for i in keep], inputs=[spool],
                      outputs=list(sys.output_labels))


# ---------------------------------------------------------------------------------------------
# natural frequencies (5.22)-(5.23), valve -> force responses
# ---------------------------------------------------------------------------------------------


def positions(bench: Bench, n: int = 81, margin: float = 2e-3) -> np.ndarray:
    """``n`` equally spaced rod positions over the travel, ``margin`` [m] inside the stops."""
    lo, hi = bench_travel(bench)
    return np.linspace(lo + margin, hi - margin, n)


def natural_frequency_curves(
    bench: Bench, x: np.ndarray | None = None, masses: tuple[float, ...] = ()
) -> dict[str, np.ndarray]:
    """omega_n(x) [rad/s] of (5.22)-(5.23) over the travel (figs 5.6, 5.7, A.1).

    Keys: ``x`` [m], ``test`` (test-cylinder chambers, moving mass), ``coupled`` (test and
    load chambers) and, per emulated mass M in ``masses`` [kg], ``test_M`` / ``coupled_M``.
    Uses :func:`hydraulic_ftc.config.derived.natural_frequency` (beta = beta_F).
    """
    x = positions(bench) if x is None else np.asarray(x, dtype=float)
    out = {"x": x}
    for key, inc in (("test", False), ("coupled", True)):
        out[key] = np.array([natural_frequency(bench, xi, include_load=inc) for xi in x])
        for m in masses:
            out[f"{key}_{m:g}"] = np.array(
                [natural_frequency(bench, xi, mass=m, include_load=inc) for xi in x]
            )
    return out


def frequency_response(sys, omega: np.ndarray, inp: str, out: str):
    """Magnitude [output unit per input unit] and phase [deg, unwrapped] from ``inp`` to ``out``."""
    import control

    i = sys.input_labels.index(inp)
    o = sys.output_labels.index(out)
    r = control.frequency_response(sys, omega)
    h = np.asarray(r.complex).reshape(sys.noutputs, sys.ninputs, len(omega))[o, i]
    return np.abs(h), np.degrees(np.unwrap(np.angle(h)))


def peak_frequency(mag: np.ndarray, omega: np.ndarray) -> float:
    """Frequency [rad/s] of the largest interior maximum of a magnitude curve (nan if none)."""
    k = np.where((mag[1:-1] > mag[:-2]) & (mag[1:-1] >= mag[2:]))[0] + 1
    if len(k) == 0:
        return float("nan")
    return float(omega[k[np.argmax(mag[k])]])


# ---------------------------------------------------------------------------------------------
# linear against nonlinear (fig. A.2)
# ---------------------------------------------------------------------------------------------


def step_comparison(
    bench: Bench,
    x0: float = 0.025,
    v0: float = 0.03,
    du: float = 0.01,
    duration: float = 0.05,
    model: str = "test",
    n: int = 501,
) -> dict[str, np.ndarray]:
    """Response of the linear and the nonlinear model to a test-valve step ``du`` [-].

    Both start at the operating point (A.7); the nonlinear model is the plant derivative
    integrated by scipy ``solve_ivp`` (LSODA, rtol 1e-9); the linear one is the
    :func:`linearise` model via ``control.forced_response``. Returns time ``t`` [s] and,
    for ``f_test`` [N], ``v`` [m/s], ``x`` [m], the deviations ``<name>_lin`` and
    ``<name>_nl`` from the operating point (for x: from the moving x0 + v0 t).
    """
    import control
    from scipy.integrate import solve_ivp

    sys = linearise(bench, x0, v0, model)
    op = sys.op
    t = np.linspace(0.0, duration, n)
    u = np.full((sys.ninputs, n), 0.0)
    u[0] = du
    lin = control.forced_response(sys, T=t, U=u)
    ds = np.zeros(ix.N_STATE)
    q = np.zeros(4)
    u_t, u_l = op.u[0] + du, op.u[1]

    def f(_t, y):
        derivative(y, u_t, u_l, op.sched, op.p, ds, q)
        return ds.copy()

    atol = np.array([1e-10, 1e-10, 1e-2, 1e-2, 1e-2, 1e-2, 1e-10, 1e-8, 1e-10, 1e-8,
                     1e-12, 1e-12, 1e-12, 1e-12])  # + the 4 cavitation voids [m3]
    sol = solve_ivp(f, (0.0, duration), op.s.copy(), method="LSODA", t_eval=t, rtol=1e-9,
                    atol=atol)
    if not sol.success:
        raise SimulationError(f"nonlinear step response failed: {sol.message}")
    out = {"t": t, "du": du}
    y0_ft = test_force(op.s, op.p)
    out["f_test_nl"] = np.array([test_force(sol.y[:, k], op.p) for k in range(n)]) - y0_ft
    out["v_nl"] = sol.y[ix.X_VEL] - op.s[ix.X_VEL]
    # the operating point moves: x0 + v0 t is the reference the deviation is taken from
    out["x_nl"] = sol.y[ix.X_POS] - (op.s[ix.X_POS] + op.s[ix.X_VEL] * t)
    yl = np.atleast_2d(lin.outputs)
    for name in ("f_test", "v", "x"):
        out[f"{name}_lin"] = yl[sys.output_labels.index(name)]
    return out
