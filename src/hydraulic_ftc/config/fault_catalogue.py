"""The fault catalogue: every fault class the toolkit can inject, once (issue 21).

Each :class:`FaultClass` says what a fault is (name, unit, the one allowed range, its factor
to SI), where it acts, which column of the plant schedule it drives, which estimates θ of the
IARC it moves (thesis ch. 7) and how reports label it. Everything else reads this table:

* scenarios (:mod:`hydraulic_ftc.config.scenario`): the ``[signals]`` keys, their defaults
  and the range check of every sampled value;
* the simulator (:func:`hydraulic_ftc.sim.simulate.scenario_inputs`): signal -> schedule
  column x SI factor, or the controller's emulation column in ``load_mode = "force_controller"``;
* the virtual bench (:class:`hydraulic_ftc.rig.virtual_bench.FaultSet`, ``validate_faults``):
  the live fault fields, their ranges and columns;
* the operator panel (``GET /panel/api/faults/catalogue``, its fault table);
* the campaign report (which faults move which estimate; the "Faults injected" section);
* ``hftc faults`` prints it.

A new fault class is one more entry in :data:`CATALOGUE` (plus, if it needs a new plant
input, a schedule column in :mod:`hydraulic_ftc.physics.indices`).

θ numbering is the thesis's (7.1)-(7.3), 1-based: θ1 mass M, θ2 viscous friction B,
θ3 Coulomb friction F_c, θ4 the lumped force disturbance D1n, θ5 1/β_e (bulk modulus),
θ6 / θ7 the lumped flow disturbances D21n / D22n of chambers 1 / 2 (leakage).

This module imports nothing beyond the standard library and ``physics.indices`` (names only),
so anything may read it, the CLI included.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from hydraulic_ftc.config.units import BAR, MM2

# where a fault acts
PLANT = "plant"  # a physical change of the plant model (the schedule column)
LOAD = "load"  # emulated by the load cylinder's force controller (app. B); on the plant
#                 directly with load_mode = "ideal" and on the virtual bench
VALVE = "valve"  # the test valve (issue 22)
SENSOR = "sensor"  # a measured channel (issue 22)
WHERE = (PLANT, LOAD, VALVE, SENSOR)

THETA_LABELS = ("θ1 mass M", "θ2 viscous B", "θ3 Coulomb F_c", "θ4 force disturbance D1n",
                "θ5 1/β_e", "θ6 flow disturbance D21n (chamber 1)",
                "θ7 flow disturbance D22n (chamber 2)")


@dataclass(frozen=True)
class FaultClass:
    """One fault class. Values are in ``unit``; ``value * si_factor`` is the SI value the
    schedule column ``column`` holds (the factors are :mod:`config.units`' literals: ``MM2 = 1e-6``,
    not ``MM**2``, so that the schedules stay bit for bit what they were)."""

    name: str  # catalogue name (the diagnosis's alarms, issue 22, use it)
    signal: str  # scenario ``[signals]`` key
    bench_field: str  # fault field of the virtual bench / panel (``hftc rig`` fault injection)
    unit: str
    si_factor: float
    lo: float  # the one range, closed: lo <= value <= hi (scenario, bench, panel)
    hi: float
    where: str  # one of WHERE
    column: str  # plant schedule column (physics.indices.SCHED_NAMES)
    emulated_column: str | None  # controller schedule column when the load cylinder emulates it
    thetas: tuple[int, ...]  # the estimates θ (1-based) the fault moves
    default: float | None  # scenario value when the signal is absent (None: the bench file's)
    label: str  # how reports and the panel name it
    description: str

    @property
    def range_text(self) -> str:
        unit = "" if self.unit == "-" else f" {self.unit}"
        return f"[{self.lo:g}, {self.hi:g}]{unit}"

    def out_of_range(self, lo: float, hi: float) -> str | None:
        """The one message for values (min ``lo``, max ``hi``) outside the range, or None."""
        if math.isfinite(lo) and math.isfinite(hi) and self.lo <= lo and hi <= self.hi:
            return None
        return f"values must lie in {self.range_text}"

    @property
    def schedule_index(self) -> int:
        from hydraulic_ftc.physics.indices import SCHED_NAMES

        return SCHED_NAMES.index(self.column)


CATALOGUE: tuple[FaultClass, ...] = (
    FaultClass(
        name="mass", signal="emulated_mass_kg", bench_field="added_mass_kg", unit="kg",
        si_factor=1.0, lo=-20.0, hi=2e4, where=LOAD, column="mass_add",
        emulated_column="m_emu", thetas=(1,), default=6500.0,
        label="extra mass M_eq",
        description="mass added to the bench's own moving mass (the thesis's 6.5 t load, "
                    "table 11.1, when absent from a scenario)"),
    FaultClass(
        name="viscous_friction", signal="emulated_viscous_ns_m",
        bench_field="added_viscous_ns_m", unit="Ns/m", si_factor=1.0, lo=-1.8e4, hi=1e5,
        where=LOAD, column="viscous_add", emulated_column="b_emu", thetas=(2,), default=0.0,
        label="extra viscous friction B",
        description="viscous friction added to the bench's B (negative down to -18 kNs/m: "
                    "less damping than the bench's own)"),
    FaultClass(
        name="coulomb_friction", signal="emulated_coulomb_n", bench_field="added_coulomb_n",
        unit="N", si_factor=1.0, lo=-200.0, hi=1e4, where=LOAD, column="coulomb_add",
        emulated_column="fc_emu", thetas=(3,), default=0.0,
        label="extra Coulomb friction F_c",
        description="Coulomb friction added to the bench's F_c"),
    FaultClass(
        name="disturbance_force", signal="disturbance_force_n",
        bench_field="disturbance_force_n", unit="N", si_factor=1.0, lo=-5e4, hi=5e4,
        where=PLANT, column="f_ext", emulated_column=None, thetas=(4,), default=0.0,
        label="disturbance force",
        description="external force on the rod, opposing +x (5.1)"),
    FaultClass(
        name="air", signal="air_ratio", bench_field="air_ratio", unit="-", si_factor=1.0,
        lo=0.0, hi=0.05, where=PLANT, column="air_ratio", emulated_column=None, thetas=(5,),
        default=0.0, label="air ratio ε_A0 (β^-1)",
        description="entrained air at atmospheric pressure, eps_A0 of (5.15): lowers the "
                    "effective bulk modulus"),
    FaultClass(
        name="internal_leakage", signal="internal_leak_mm2", bench_field="internal_leak_mm2",
        unit="mm2", si_factor=MM2, lo=0.0, hi=100.0, where=PLANT, column="a_leak_int",
        emulated_column=None, thetas=(6, 7), default=0.0,
        label="internal leakage (chamber 1 -> 2)",
        description="orifice area across the piston, A_LeakInt of (5.9)"),
    FaultClass(
        name="external_leakage_1", signal="external_leak_1_mm2",
        bench_field="external_leak_1_mm2", unit="mm2", si_factor=MM2, lo=0.0, hi=100.0,
        where=PLANT, column="a_leak_ext1", emulated_column=None, thetas=(6,), default=0.0,
        label="external leakage, chamber 1",
        description="orifice area from chamber 1 to tank, A_LeakExt1 of (5.10)"),
    FaultClass(
        name="external_leakage_2", signal="external_leak_2_mm2",
        bench_field="external_leak_2_mm2", unit="mm2", si_factor=MM2, lo=0.0, hi=100.0,
        where=PLANT, column="a_leak_ext2", emulated_column=None, thetas=(7,), default=0.0,
        label="external leakage, chamber 2",
        description="orifice area from chamber 2 to tank, A_LeakExt2 of (5.11)"),
    FaultClass(
        name="supply_pressure", signal="supply_pressure_bar",
        bench_field="supply_pressure_bar", unit="bar", si_factor=BAR, lo=0.0, hi=400.0,
        where=PLANT, column="ps", emulated_column=None, thetas=(), default=None,
        label="supply pressure",
        description="gauge supply pressure; down to the tank pressure is a lost pump (never "
                    "below it). Moves no θ of (7.1)-(7.3): it changes the valve flow the "
                    "law computes from the measured supply pressure"),
)

BY_NAME = {f.name: f for f in CATALOGUE}
BY_SIGNAL = {f.signal: f for f in CATALOGUE}
BY_BENCH_FIELD = {f.bench_field: f for f in CATALOGUE}
SIGNALS = tuple(f.signal for f in CATALOGUE)
BENCH_FIELDS = tuple(f.bench_field for f in CATALOGUE)


def signals_by_theta(exclude: tuple[int, ...] = ()) -> dict[int, tuple[str, ...]]:
    """0-based θ index -> the scenario signals whose changes move it (catalogue order)."""
    out: dict[int, tuple[str, ...]] = {}
    for th in range(1, len(THETA_LABELS) + 1):
        if th in exclude:
            continue
        sig = tuple(f.signal for f in CATALOGUE if th in f.thetas)
        if sig:
            out[th - 1] = sig
    return out


def as_records() -> list[dict]:
    """The catalogue as plain dicts (``hftc faults --json``, the panel)."""
    out = []
    for f in CATALOGUE:
        d = asdict(f)
        d["thetas"] = list(f.thetas)
        d["theta_labels"] = [THETA_LABELS[i - 1] for i in f.thetas]
        d["range"] = [f.lo, f.hi]
        out.append(d)
    return out
