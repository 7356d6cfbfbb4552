"""True theta_1..7 on the virtual bench, for the panel's estimate plots.

The definitions are the campaign's (:func:`hydraulic_ftc.analysis.campaign.true_parameters`,
(7.1)-(7.3)); this module only feeds it what the runtime sees live instead of a simulation
result: the measured pressures, the emulated load (columns ``m_emu``, ``b_emu``, ``fc_emu``
of the recording) and the virtual bench's current faults (its ``status`` reply). Added
mass / friction injected into the plant count like emulated ones (the rod carries them).
The leakage flows come from :func:`hydraulic_ftc.physics.rig.chamber_flows` at the measured
pressures, so the truth is as noisy as the pressure sensors.
"""

from __future__ import annotations

import numpy as np

from hydraulic_ftc.config import Bench, fault_catalogue
from hydraulic_ftc.config.derived import constant_schedule_row, plant_params
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import chamber_flows


class _Signals:
    """The part of a Scenario that ``true_parameters`` uses (``sampled``)."""

    def __init__(self, sig: dict[str, np.ndarray]):
        self.sig = sig

    def sampled(self, t):
        return self.sig


class _Result:
    """The part of a SimResult that ``true_parameters`` uses (``bench``, columns)."""

    def __init__(self, bench: Bench, cols: dict[str, np.ndarray]):
        self.bench = bench
        self.cols = cols

    def __getitem__(self, k):
        return self.cols[k]


class Truth:
    """theta_1..7 of the plant from live rows and the bench's fault values."""

    def __init__(self, plant_bench: Bench):
        from hydraulic_ftc.rig.virtual_bench import FAULT_COLUMNS

        self.bench = plant_bench
        self.p = plant_params(plant_bench)
        self.base = constant_schedule_row(plant_bench)
        self.fault_columns = FAULT_COLUMNS
        self.q = np.zeros(4)
        self.s = np.zeros(ix.N_STATE)

    def schedule(self, faults: dict[str, float] | None) -> np.ndarray:
        sched = self.base.copy()
        for k, v in (faults or {}).items():
            if k in self.fault_columns and v is not None:
                c, f = self.fault_columns[k]
                sched[c] = v * f
        return sched

    def theta(self, rows: dict[str, np.ndarray], faults: dict[str, float] | None) -> np.ndarray:
        """(n, 7) true theta for the rows (keys p1_meas, p2_meas, ps_meas, pt_meas, m_emu,
        b_emu, fc_emu)."""
        from hydraulic_ftc.analysis.campaign import true_parameters

        sched = self.schedule(faults)
        p1, p2 = rows["p1_meas"], rows["p2_meas"]
        n = len(p1)
        ql = np.zeros((n, 3))
        for i in range(n):
            self.s[ix.P1], self.s[ix.P2] = p1[i], p2[i]
            ql[i] = chamber_flows(self.s, sched, self.p, self.q)
        cols = {"t": np.arange(n, dtype=float), "p1": p1, "p2": p2, "ps": rows["ps_meas"],
                "pt": rows["pt_meas"], "q_leak_int": ql[:, 0], "q_leak_ext1": ql[:, 1],
                "q_leak_ext2": ql[:, 2]}
        # a load-emulated fault: what the force controller emulates + what the bench adds
        sig = {f.signal: rows[f.emulated_column] + sched[f.schedule_index]
               for f in fault_catalogue.CATALOGUE if f.emulated_column is not None}
        sig["air_ratio"] = np.full(n, sched[ix.S_EPS])
        return true_parameters(_Result(self.bench, cols), _Signals(sig))
