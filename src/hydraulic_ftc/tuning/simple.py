"""A simple Sobol search of the IARC gains on the nominal campaign runs (issue 3).

The thesis's gains (table 9.2) were tuned by a GA on its own Simulink model. On this model
they are re-tuned here with a plain quasi-random (scipy Sobol) search in log-space around
them, cost = mean RMS position error of the nominal runs (sensor noise, filters, force
controller, estimator all on). The genetic algorithm of ch. 8 / app. D is the tuning issue.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

# decision variables: (name, low, high) searched in log10 space; SI units
SPACE = (
    ("k1_1_s", 1.0, 12.5),  # table 8.2 bounds 1..250 x 0.05
    ("k2_ns_m", 1.0, 2000.0),
    ("k3_m2_sn", 1e-10, 1e-7),
    ("k_scale_1_m", 1.0, 2000.0),
    ("eps2", 50.0, 5000.0),
    ("eps3", 2.0, 200.0),
    ("pressure_filter_hz", 15.0, 150.0),
)


@dataclass(frozen=True)
class Candidate:
    values: dict

    def gains(self):
        from hydraulic_ftc.config.iarc import Gains

        return Gains(name="search", **self.values)


def _evaluate(args) -> float:
    values, cases = args
    import hydraulic_ftc as hf
    from hydraulic_ftc.control.setup import IarcOptions, iarc_settings
    from hydraulic_ftc.errors import SimulationError

    cand = Candidate(values)
    opt = IarcOptions(settings=iarc_settings(gains=cand.gains()))
    costs = []
    for scenario, traj in cases:
        try:
            r = hf.simulate(trajectory=traj, controller="iarc", scenario=scenario, iarc=opt,
                            record_every=5)
        except SimulationError:
            return math.inf
        e = r["x_ref"] - r["x"]
        costs.append(float(np.sqrt(np.mean(e * e))))
    return float(np.mean(costs))


def around(values: dict, factor: float = 2.0) -> tuple:
    """A search space spanning values / factor .. values * factor (inside SPACE)."""
    out = []
    for name, lo, hi in SPACE:
        v = values[name]
        out.append((name, max(lo, v / factor), min(hi, v * factor)))
    return tuple(out)


def search(n: int = 64, seed: int = 0, cases=(("nominal", "sine"), ("nominal", "pulse")),
           workers: int | None = None, start: dict | None = None, space=SPACE):
    """Evaluate ``n`` Sobol points of ``space`` (plus ``start``); [(cost, values)] sorted."""
    sampler = qmc.Sobol(d=len(space), scramble=True, seed=seed)
    pts = sampler.random(n)
    lo = np.log10([s[1] for s in space])
    hi = np.log10([s[2] for s in space])
    cands = [dict(zip([s[0] for s in space], 10 ** (lo + p * (hi - lo)), strict=True))
             for p in pts]
    if start is not None:
        cands.insert(0, dict(start))
    workers = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=workers) as ex:
        costs = list(ex.map(_evaluate, [(c, cases) for c in cands]))
    return sorted(zip(costs, cands, strict=True), key=lambda t: t[0])
