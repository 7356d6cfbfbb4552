"""The recorded columns of the runtime: one row per sample, named, with unit and group.

Groups follow the thesis's FIFO (E.1.2: system information, measurements, ..., estimates);
they become the TDMS groups. All values float64, SI (voltages in V).
"""

from __future__ import annotations

from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig.controller import DIAG_COLUMNS, state_columns
from hydraulic_ftc.rig.modes import Mode

_SYSTEM = [
    ("seq", "-", "sample number k of the runtime (0, 1, 2, ... without gaps)"),
    ("t", "s", "k * period"),
    ("lateness", "s", "wake-up time - deadline of this sample"),
    ("compute", "s", "wake-up to command sent"),
    ("finished_late", "-", "1: the command left after the next deadline (E.1.2)"),
    ("mode", "-", ", ".join(f"{int(m)} {m.label}" for m in Mode)),  # 0 idle, 1 armed, ...
    ("latch_reason", "-", "supervisor reason code (control.supervisor.REASON_NAMES; 0: none)"),
    ("health", "-", "bit 0 new measurement, 1 bench watchdog, 2 bench stalled, 3 clipped"),
    ("ref_index", "-", "index into the reference (approach + trajectory)"),
    ("traj_t", "s", "time on the trajectory (negative during the approach)"),
    ("meas_seq", "-", "seq of the measurement datagram used"),
    ("meas_age", "s", "time since the last new measurement arrived"),
    ("new_meas", "-", "datagrams received this sample"),
    ("bench_time", "s", "bench / plant time of the measurement"),
    ("bench_stalls", "-", "stalls counted by the bench"),
    ("echo_seq", "-", "last command seq the bench applied"),
]
_MEAS = ([(n, "SI", f"measured {n[:-5]} (channel map applied)") for n in ix.MEAS_NAMES]
         + [(f"raw_{n[:-5]}", "V", f"raw channel {n[:-5]}") for n in ix.MEAS_NAMES]
         + [("x", "m", "true position (virtual bench only, NaN on hardware)"),
            ("v", "m/s", "true velocity (virtual bench only)")])
_CMD = [
    ("u_t_cmd", "-", "test valve command computed (normalised, before the limit)"),
    ("u_l_cmd", "-", "load valve command computed"),
    ("u_t", "-", "test valve command sent (normalised, limited to [-1, 1])"),
    ("u_l", "-", "load valve command sent"),
    ("u_t_v", "V", "test valve voltage sent"),
    ("u_l_v", "V", "load valve voltage sent"),
    ("enable", "-", "valve enable sent"),
] + [(n, "SI", "reference") for n in ix.REF_NAMES] + [
    ("m_emu", "kg", "emulated extra mass (load force reference, B.2)"),
    ("b_emu", "Ns/m", "emulated extra viscous friction"),
    ("fc_emu", "N", "emulated extra Coulomb friction"),
]
_EST = list((n, u, "controller diagnostic") for n, u in DIAG_COLUMNS) + [
    (n, u, "controller state") for n, _, u in state_columns()]

SPEC = ([(n, u, "system", d) for n, u, d in _SYSTEM]
        + [(n, u, "measurements", d) for n, u, d in _MEAS]
        + [(n, u, "commands", d) for n, u, d in _CMD]
        + [(n, u, "estimates", d) for n, u, d in _EST])
NAMES = tuple(s[0] for s in SPEC)
COL = {n: i for i, n in enumerate(NAMES)}
N_COLS = len(NAMES)
if len(COL) != N_COLS:  # pragma: no cover - layout error at import
    raise RuntimeError("duplicate recorded column names")

C_SEQ = COL["seq"]
C_T = COL["t"]
C_LATENESS = COL["lateness"]
C_COMPUTE = COL["compute"]
C_FLATE = COL["finished_late"]
C_MODE = COL["mode"]
C_LATCH = COL["latch_reason"]
C_HEALTH = COL["health"]
C_REFI = COL["ref_index"]
C_TRAJT = COL["traj_t"]
C_MSEQ = COL["meas_seq"]
C_MAGE = COL["meas_age"]
C_NEW = COL["new_meas"]
C_BTIME = COL["bench_time"]
C_BSTALLS = COL["bench_stalls"]
C_ECHO = COL["echo_seq"]
C_Y = COL["x_meas"]
C_RAW = COL["raw_x"]
C_TRUE = COL["x"]
C_UCMD = COL["u_t_cmd"]
C_U = COL["u_t"]
C_UV = COL["u_t_v"]
C_EN = COL["enable"]
C_REF = COL["x_ref"]
C_CS = COL["m_emu"]
C_DIAG = COL[DIAG_COLUMNS[0][0]]
C_STATE = C_DIAG + len(DIAG_COLUMNS)
STATE_INDEX = tuple(i for _, i, _ in state_columns())  # cs offsets, in column order
N_STATE_COLS = len(STATE_INDEX)

# The monitor streams' columns, one set for both: the runtime's ``WS /monitor`` (the newest
# sample, + ``mode_name`` and ``latch``) and the panel's ``WS /panel/monitor`` (every 10th
# sample in batches, + ``error``, ``latch`` and, on the virtual bench, ``theta_true``).
MONITOR_COLUMNS = (
    "seq", "t", "mode", "latch_reason", "traj_t", "x_meas", "v_meas", "x", "x_ref", "p1_meas",
    "p2_meas", "p3_meas", "p4_meas", "ps_meas", "pt_meas", "u_t_v", "u_l_v", "u_t", "u_l",
    "enable", "m_emu", "b_emu", "fc_emu", "theta1_hat", "theta2_hat", "theta3_hat",
    "theta4_hat", "theta5_hat", "theta6_hat", "theta7_hat", "lateness", "compute",
    "finished_late", "health",
)
MONITOR_INDEX = tuple(COL[c] for c in MONITOR_COLUMNS)
