"""Reference path: the same closed loop with the plant integrated by scipy ``solve_ivp``.

Same plant derivative (:func:`hydraulic_ftc.physics.rig.derivative`), same sensors and
controller and supervisor (:func:`hydraulic_ftc.sim.kernel.control_sample`), same delay
line; only the
integration differs: a stiff implicit solver (Radau by default) with tight tolerances over
each control period, restarted at every sample because the held command jumps there.
The pressure-sensor lag is advanced at the kernel's sub-step instants from the solver's
dense output, so the measurement algorithm is the kernel's too.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from hydraulic_ftc.control.supervisor import make_state, status
from hydraulic_ftc.errors import SimulationError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import clamp_state, derivative
from hydraulic_ftc.sensors import SP_ALPHA, lag_update
from hydraulic_ftc.sim import record as rc
from hydraulic_ftc.sim.kernel import control_sample, record_row
from hydraulic_ftc.sim.simulate import Prepared

# absolute tolerances per state: 1 nm, 1 nm/s, 1 Pa, spool 1e-9, cavitation voids 1e-12 m3
ATOL = np.array([1e-9, 1e-9, 1.0, 1.0, 1.0, 1.0, 1e-9, 1e-6, 1e-9, 1e-6,
                 1e-12, 1e-12, 1e-12, 1e-12])
assert ATOL.shape == (ix.N_STATE,)


def run_reference(prep: Prepared, method: str = "Radau", rtol: float = 1e-8,
                  n_samples: int | None = None):
    """Run ``prep`` (or its first ``n_samples``) with solve_ivp; returns a Result."""
    from hydraulic_ftc.sim.result import Result

    n = prep.ref.shape[0] if n_samples is None else min(n_samples, prep.ref.shape[0])
    dt, n_sub = prep.dt, prep.n_sub
    s = prep.s0.copy()
    lag = prep.lag0.copy()
    zv = prep.zv.copy()
    cs = prep.cs.copy()
    cw = prep.cw.copy()
    ss = make_state(prep.sup, prep.u0)
    y = np.zeros(ix.N_MEAS)
    u = np.zeros(2)
    u_app = np.zeros(2)
    q = np.empty(4)
    ds = np.empty(ix.N_STATE)
    diag = np.zeros(max(prep.n_diag, 1))
    rec = np.zeros((n, rc.N_COLS))
    alpha = prep.sp[SP_ALPHA]
    sub_t = np.arange(1, n_sub + 1) * (dt / n_sub)
    nfev = 0
    for k in range(n):
        reason = control_sample(k, s, lag, prep.noise, prep.sp, prep.vb, prep.va, zv,
                                prep.ctrl_id, prep.cp, prep.sup, cs, cw, ss, prep.ref,
                                prep.u_profile, prep.csched, dt, y, u, u_app, diag)
        if reason != 0:
            st = status(ss)
            raise SimulationError(f"supervisor latched ({st['reason_name']}) at sample {k}")
        sched_k = prep.sched[k]
        record_row(rec, k, k * dt, s, y, u_app, u, prep.ref[k], sched_k, prep.p, q)
        ut, ul = float(u_app[0]), float(u_app[1])

        def f(_t, x, ut=ut, ul=ul, sched_k=sched_k):
            derivative(x, ut, ul, sched_k, prep.p, ds, q)
            return ds.copy()

        sol = solve_ivp(f, (0.0, dt), s, method=method, rtol=rtol, atol=ATOL,
                        t_eval=sub_t)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at sample {k}: {sol.message}")
        nfev += sol.nfev
        for j in range(n_sub):
            lag_update(lag, sol.y[:, j], sched_k, alpha)
        s = np.ascontiguousarray(sol.y[:, -1])
        clamp_state(s, sched_k, prep.p)
    meta = dict(prep.meta, integrator=f"solve_ivp {method} rtol={rtol}", nfev=int(nfev))
    return Result(data=rec, meta=meta, bench=prep.bench)
