"""Quantities derived from the bench configuration, in SI.

This is where the bench's engineering units (bar, L/min, mm) become SI, with the factors of
:mod:`hydraulic_ftc.config.units`. Areas, volumes and gains are computed here from the typed
bench, never stored as defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hydraulic_ftc.config.bench import Bench, Cylinder, Valve
from hydraulic_ftc.config.units import BAR, L_MIN, LITRE, MM, MS
from hydraulic_ftc.physics import indices as ix

# the integrator treats F_c (tanh(v/k_c) - tanh(v/(10 k_c))) implicitly (physics.rig)
COULOMB_SPLIT_FACTOR = 10.0


def areas(cyl: Cylinder) -> tuple[float, float]:
    """Piston-side and rod-side (annulus) areas [m2]."""
    a_p = math.pi / 4 * (cyl.piston_diameter_mm * MM) ** 2
    a_r = a_p - math.pi / 4 * (cyl.rod_diameter_mm * MM) ** 2
    return a_p, a_r


def flow_gain(v: Valve) -> float:
    """k_q = Q_N / sqrt(p_N) [m3/s/sqrt(Pa)], (5.18)."""
    return v.rated_flow_l_min * L_MIN / math.sqrt(v.rated_pressure_drop_bar * BAR)


def valve_leak_coefficient(v: Valve) -> float:
    """Laminar leakage per metering land [m3/s/Pa] (C.2.1: 'linear in pressure').

    At null each chamber port is fed by one land from supply and drained by one to tank:
    Q_in = K (p_s - p) - K (p - p_t). With both ports at mid pressure the supply-to-tank
    flow is K (p_s - p_t), so the rating (Q at p_ref) gives K = Q / p_ref.
    """
    return v.leakage_l_min * L_MIN / (v.leakage_ref_bar * BAR)


def bench_travel(bench: Bench) -> tuple[float, float]:
    """Usable rod travel [m]: both cylinders centred, the shorter stroke limits."""
    half = 0.5 * min(bench.test_cylinder.stroke_mm, bench.load_cylinder.stroke_mm) * MM
    return -half, half


def chamber_volumes_at_zero(bench: Bench) -> tuple[float, float, float, float]:
    """V_0,i of (5.6)-(5.7): half stroke plus dead volume, for chambers 1-4 [m3]."""
    t, lc = bench.test_cylinder, bench.load_cylinder
    a1, a2 = areas(t)
    a3, a4 = areas(lc)
    return (
        a1 * 0.5 * t.stroke_mm * MM + t.dead_volume_piston_l * LITRE,
        a2 * 0.5 * t.stroke_mm * MM + t.dead_volume_rod_l * LITRE,
        a3 * 0.5 * lc.stroke_mm * MM + lc.dead_volume_piston_l * LITRE,
        a4 * 0.5 * lc.stroke_mm * MM + lc.dead_volume_rod_l * LITRE,
    )


def plant_params(bench: Bench) -> np.ndarray:
    """The SI parameter vector ``p`` used by :func:`hydraulic_ftc.physics.rig.derivative`."""
    p = np.zeros(ix.N_PARAM)
    a1, a2 = areas(bench.test_cylinder)
    a3, a4 = areas(bench.load_cylinder)
    p[ix.A1], p[ix.A2], p[ix.A3], p[ix.A4] = a1, a2, a3, a4
    p[ix.V01], p[ix.V02], p[ix.V03], p[ix.V04] = chamber_volumes_at_zero(bench)
    p[ix.KQ_T] = flow_gain(bench.test_valve)
    p[ix.KQ_L] = flow_gain(bench.load_valve)
    p[ix.WN_T] = bench.test_valve.natural_frequency_rad_s
    p[ix.ZETA_T] = bench.test_valve.damping
    p[ix.WN_L] = bench.load_valve.natural_frequency_rad_s
    p[ix.ZETA_L] = bench.load_valve.damping
    p[ix.KLEAK_T] = valve_leak_coefficient(bench.test_valve)
    p[ix.KLEAK_L] = valve_leak_coefficient(bench.load_valve)
    f = bench.fluid
    p[ix.BETA_F] = f.bulk_modulus_bar * BAR
    p[ix.CAD] = f.adiabatic_constant
    p[ix.P_ATM] = f.atmospheric_pressure_bar * BAR
    p[ix.EPS_FLOOR] = f.cavitation_air_floor
    p[ix.DP_TR] = f.laminar_transition_bar * BAR
    p[ix.CD_ORIF] = f.discharge_coefficient * math.sqrt(2.0 / f.density_kg_m3)
    m = bench.mechanics
    p[ix.MASS] = m.moving_mass_kg
    p[ix.B_VISC] = m.viscous_friction_ns_m
    p[ix.F_COUL] = m.coulomb_friction_n
    p[ix.K_C] = m.coulomb_velocity_mm_s * MM
    p[ix.X_MIN], p[ix.X_MAX] = bench_travel(bench)
    p[ix.K_STOP] = m.end_stop_stiffness_n_m
    p[ix.D_STOP] = m.end_stop_damping_ns_m
    p[ix.V_MIN] = 1e-3 * min(p[ix.V01], p[ix.V02], p[ix.V03], p[ix.V04])
    p[ix.K_SPLIT] = COULOMB_SPLIT_FACTOR * p[ix.K_C]
    p[ix.P_CAV] = (f.cavitation_pressure_bar - f.atmospheric_pressure_bar) * BAR
    p[ix.RELIEF_CRACK_T], p[ix.RELIEF_K_T] = relief_characteristic(bench.test_cylinder)
    p[ix.RELIEF_CRACK_L], p[ix.RELIEF_K_L] = relief_characteristic(bench.load_cylinder)
    return p


def relief_characteristic(cyl: Cylinder) -> tuple[float, float]:
    """Port relief valve: (cracking drop [Pa], override slope [m3/s/Pa]).

    Q = K (p - p_t - p_crack) for p - p_t > p_crack, else 0; K from the full-flow point.
    """
    crack = cyl.relief_cracking_bar * BAR
    k = cyl.relief_full_flow_l_min * L_MIN / ((cyl.relief_full_flow_bar - cyl.relief_cracking_bar)
                                              * BAR)
    return crack, k


def constant_schedule_row(bench: Bench) -> np.ndarray:
    """Schedule row (supply, tank, force, leak areas, air ratio) of the bench file, SI."""
    row = np.zeros(ix.N_SCHED)
    row[ix.S_PS] = bench.supply.supply_pressure_bar * BAR
    row[ix.S_PT] = bench.supply.tank_pressure_bar * BAR
    row[ix.S_FEXT] = 0.0
    row[ix.S_ALI] = bench.leakage.internal_area_mm2 * MM**2
    row[ix.S_ALE1] = bench.leakage.external_1_area_mm2 * MM**2
    row[ix.S_ALE2] = bench.leakage.external_2_area_mm2 * MM**2
    row[ix.S_EPS] = bench.fluid.air_ratio
    return row


@dataclass(frozen=True)
class SensorParams:
    """Measurement model in SI (ch. 10, 11 intro, E.2.1)."""

    dt: float  # sample period [s]
    sigma: np.ndarray  # noise std per measurement channel (indices Y_*), SI
    pressure_tau: float  # first-order lag time constant [s]; 0 = no lag
    delay_samples: int
    velocity_from_position: bool
    velocity_sensor: bool
    velocity_filter_b: np.ndarray  # discrete differentiating filter x -> v
    velocity_filter_a: np.ndarray


def pressure_time_constant(rise_time_s: float) -> float:
    """First-order lag with the given 10-90 % rise time: t_r = ln(9) tau."""
    return rise_time_s / math.log(9.0)


def sensor_params(bench: Bench) -> SensorParams:
    from hydraulic_ftc.sensors import velocity_differentiator

    s = bench.sensors
    dt = 1.0 / s.sample_rate_hz
    sigma = np.zeros(ix.N_MEAS)
    sigma[ix.Y_POS] = s.position_sigma_mm * MM
    sigma[ix.Y_VEL] = s.velocity_sigma_mm_s * MM
    sigma[ix.Y_P1] = sigma[ix.Y_P2] = s.test_pressure_sigma_bar * BAR
    sigma[ix.Y_P3] = sigma[ix.Y_P4] = s.load_pressure_sigma_bar * BAR
    # supply and return are measured by the test-cylinder transmitters (ch. 10)
    sigma[ix.Y_PS] = sigma[ix.Y_PT] = s.test_pressure_sigma_bar * BAR
    b, a = velocity_differentiator(s.velocity_filter_hz, dt)
    return SensorParams(
        dt=dt,
        sigma=sigma,
        pressure_tau=pressure_time_constant(s.pressure_rise_time_ms * MS),
        delay_samples=s.control_delay_samples,
        velocity_from_position=s.velocity_from_position,
        velocity_sensor=s.velocity_sensor,
        velocity_filter_b=b,
        velocity_filter_a=a,
    )


def stiffness(bench: Bench, x: float, include_load: bool = True, beta: float | None = None):
    """Hydraulic stiffness K_h(x) of (5.23) [N/m], with beta = beta_F unless given."""
    p = plant_params(bench)
    beta = p[ix.BETA_F] if beta is None else beta
    v1 = p[ix.V01] + p[ix.A1] * x
    v2 = p[ix.V02] - p[ix.A2] * x
    k = p[ix.A1] ** 2 / v1 + p[ix.A2] ** 2 / v2
    if include_load:
        v3 = p[ix.V03] - p[ix.A3] * x
        v4 = p[ix.V04] + p[ix.A4] * x
        k += p[ix.A3] ** 2 / v3 + p[ix.A4] ** 2 / v4
    return beta * k


def natural_frequency(
    bench: Bench,
    x: float,
    mass: float | None = None,
    include_load: bool = False,
    beta: float | None = None,
) -> float:
    """omega_n,cyl(x) = sqrt(K_h(x) / M_eq) [rad/s], (5.22)-(5.23).

    ``include_load=False`` keeps only the test-cylinder terms (the 640 rad/s of 5.1.3);
    ``True`` adds the load-cylinder chambers 3 and 4 of (5.23).
    """
    m = bench.mechanics.moving_mass_kg if mass is None else mass
    return math.sqrt(stiffness(bench, x, include_load, beta) / m)


# |h lambda| kept below this for the explicit RK4 part (its stability boundary is 2.6-2.8)
RK4_STABLE_HLAMBDA = 2.0
# the automatic sub-step choice refuses a bench that needs more than this per sample
# (64 sub-steps of the 1 ms period: a 50 s run takes seconds instead of a fraction of one)
MAX_AUTO_SUBSTEPS = 64


def explicit_rates(bench: Bench, sched: np.ndarray | None = None) -> dict[str, float]:
    """|eigenvalue| estimates [1/s] of the explicitly integrated modes, by what causes them.

    Keys name the bench field (or schedule input) that sets each rate:

    * hydraulic stiffness over the whole travel, (5.22)-(5.23), pure oil;
    * the pressure dynamics of each chamber through its orifices: beta_F / V_i times the
      sum of the largest conductances of the paths out of it. The regularised orifice
      ``C A dp / (dp^2 + dp_tr^2)^(1/4)`` has its steepest slope ``C A / sqrt(dp_tr)`` at
      dp = 0; the valve edges (full opening), the laminar valve leakage (C.2.1), the
      fault leak orifices (5.9)-(5.11, largest area in the schedule) and the port relief
      valves count. The internal leak couples chambers 1 and 2: its eigenvalue is
      ``beta G (1/V1 + 1/V2)``;
    * the two spools (5.21), the end stop (spring and damper on the moving mass) and the
      viscous + wide-tanh Coulomb friction. The Coulomb-friction stiffness near v = 0 is
      excluded (the split integrator treats it implicitly).
    """
    lo, hi = bench_travel(bench)
    mech = bench.mechanics
    m = mech.moving_mass_kg
    b, fc = mech.viscous_friction_ns_m, mech.coulomb_friction_n
    p = plant_params(bench)
    row = constant_schedule_row(bench)
    a_li, a_le1, a_le2 = row[ix.S_ALI], row[ix.S_ALE1], row[ix.S_ALE2]
    if sched is not None:  # ideal load emulation adds mass and friction over time
        m_t = m + sched[:, ix.S_M_ADD]
        m = float(np.min(m_t))
        b = float(np.max((b + sched[:, ix.S_B_ADD]) / m_t)) * m
        fc = float(np.max((fc + sched[:, ix.S_FC_ADD]) / m_t)) * m
        a_li = float(np.max(sched[:, ix.S_ALI]))
        a_le1 = float(np.max(sched[:, ix.S_ALE1]))
        a_le2 = float(np.max(sched[:, ix.S_ALE2]))
    rates: dict[str, float] = {}
    fields = ("test_cylinder.dead_volume_piston_l", "test_cylinder.dead_volume_rod_l",
              "load_cylinder.dead_volume_piston_l", "load_cylinder.dead_volume_rod_l")
    area = (p[ix.A1], p[ix.A2], p[ix.A3], p[ix.A4])

    def vols(x):
        return (p[ix.V01] + p[ix.A1] * x, p[ix.V02] - p[ix.A2] * x,
                p[ix.V03] - p[ix.A3] * x, p[ix.V04] + p[ix.A4] * x)

    # oil columns (5.22)-(5.23); named after the chamber that stiffens it most
    w_hyd, j_hyd = 0.0, 0
    for x in (lo, 0.0, hi):
        v = vols(x)
        k_i = [a * a / vi for a, vi in zip(area, v, strict=True)]
        w = math.sqrt(p[ix.BETA_F] * sum(k_i) / m)
        if w > w_hyd:
            w_hyd, j_hyd = w, int(np.argmax(k_i))
    rates[f"hydraulic stiffness ({fields[j_hyd]}, fluid.bulk_modulus_bar)"] = w_hyd
    # orifice paths out of each chamber, conductances at dp -> 0 [m3/s/Pa]
    slope = 1.0 / math.sqrt(p[ix.DP_TR])
    c = p[ix.CD_ORIF]
    beta = p[ix.BETA_F]
    g_int = c * a_li * slope
    paths = []  # per chamber: [(name, conductance)]
    for j, (kq, kl, kr, valve, cyl) in enumerate((
        (p[ix.KQ_T], p[ix.KLEAK_T], p[ix.RELIEF_K_T], "test_valve", "test_cylinder"),
        (p[ix.KQ_T], p[ix.KLEAK_T], p[ix.RELIEF_K_T], "test_valve", "test_cylinder"),
        (p[ix.KQ_L], p[ix.KLEAK_L], p[ix.RELIEF_K_L], "load_valve", "load_cylinder"),
        (p[ix.KQ_L], p[ix.KLEAK_L], p[ix.RELIEF_K_L], "load_valve", "load_cylinder"),
    )):
        ch = [(f"valve orifice ({valve}.rated_flow_l_min)", kq * slope + 2.0 * kl),
              (f"relief valve ({cyl}.relief_full_flow_l_min)", kr)]
        if j == 0:
            ch.append(("external leak (leakage.external_1_area_mm2 / input a_leak_ext1)",
                       c * a_le1 * slope))
        if j == 1:
            ch.append(("external leak (leakage.external_2_area_mm2 / input a_leak_ext2)",
                       c * a_le2 * slope))
        paths.append(ch)
    r_orif, key_orif = 0.0, ""
    for x in (lo, 0.0, hi):
        v = vols(x)
        for j in range(4):
            r = beta / v[j] * sum(g for _, g in paths[j])
            name, g_big = max(paths[j], key=lambda e: e[1])
            big = beta / v[j] * g_big
            if j < 2 and g_int > 0.0:  # the internal leak's mode, beta G (1/V1 + 1/V2)
                r_int = beta * g_int * (1.0 / v[0] + 1.0 / v[1])
                r += r_int
                if r_int > big:
                    name = "internal leak (leakage.internal_area_mm2 / input a_leak_int)"
                    big = r_int
            if r > r_orif:
                r_orif, key_orif = r, f"chamber {j + 1} orifices: {name}, {fields[j]}"
    rates[key_orif] = r_orif
    k_split = COULOMB_SPLIT_FACTOR * mech.coulomb_velocity_mm_s * MM
    rates["friction (mechanics.viscous_friction_ns_m, coulomb_friction_n)"] = (b + fc / k_split) / m
    for name, v in (("test_valve", bench.test_valve), ("load_valve", bench.load_valve)):
        z, w = v.damping, v.natural_frequency_rad_s
        rates[f"spool ({name}.natural_frequency_rad_s, damping)"] = (
            w * (z + math.sqrt(z * z - 1)) if z > 1 else w)
    k, d = mech.end_stop_stiffness_n_m, mech.end_stop_damping_ns_m
    zs = d / (2 * math.sqrt(k * m))
    ws = math.sqrt(k / m)
    rates["end stop (mechanics.end_stop_stiffness_n_m, end_stop_damping_ns_m)"] = (
        ws * (zs + math.sqrt(zs * zs - 1)) if zs > 1 else ws)
    return rates


def fastest_explicit_rate(bench: Bench, sched: np.ndarray | None = None) -> float:
    """Largest |eigenvalue| [1/s] of the part of the model integrated explicitly
    (the largest of :func:`explicit_rates`)."""
    return max(explicit_rates(bench, sched).values())


def required_substeps(bench: Bench, sched: np.ndarray | None = None,
                      at_least: int = 1) -> int:
    """Fewest RK4 sub-steps per sample that keep the explicit part stable, >= ``at_least``.

    Raises :class:`~hydraulic_ftc.errors.ConfigError` naming the field that makes the
    bench that stiff when more than :data:`MAX_AUTO_SUBSTEPS` would be needed and
    ``at_least`` (``simulation.plant_substeps``) does not already ask for that many.
    """
    from hydraulic_ftc.errors import ConfigError

    dt = 1.0 / bench.sensors.sample_rate_hz
    rates = explicit_rates(bench, sched)
    need = max(1, math.ceil(dt * max(rates.values()) / RK4_STABLE_HLAMBDA))
    if need > MAX_AUTO_SUBSTEPS and at_least < need:
        what = max(rates, key=rates.get)
        raise ConfigError(
            f"the bench is too stiff for the fixed-step plant: its fastest mode, {what}, has "
            f"an eigenvalue of {rates[what]:.3g} 1/s and needs {need} RK4 sub-steps per "
            f"{dt * 1e3:g} ms sample "
            f"(automatic limit {MAX_AUTO_SUBSTEPS}); change that field, or set "
            f"simulation.plant_substeps >= {need} to accept the run time"
        )
    return max(need, at_least)
