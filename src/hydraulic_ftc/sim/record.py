"""Recorded columns: names and units, shared by the kernel, the result object and the docs."""

from hydraulic_ftc.physics import indices as ix

# (name, unit in the stored file, SI->file factor, description)
COLUMN_SPEC = (
    [("t", "s", 1.0, "time")]
    + [
        ("x", "m", 1.0, "rod position (0 = mid-stroke, + extends the test cylinder)"),
        ("v", "m/s", 1.0, "rod velocity"),
        ("p1", "Pa", 1.0, "test cylinder piston-side pressure, gauge"),
        ("p2", "Pa", 1.0, "test cylinder rod-side pressure, gauge"),
        ("p3", "Pa", 1.0, "load cylinder piston-side pressure, gauge"),
        ("p4", "Pa", 1.0, "load cylinder rod-side pressure, gauge"),
        ("xv_t", "-", 1.0, "test valve spool position, normalised"),
        ("xvd_t", "1/s", 1.0, "test valve spool velocity"),
        ("xv_l", "-", 1.0, "load valve spool position, normalised"),
        ("xvd_l", "1/s", 1.0, "load valve spool velocity"),
        ("void1", "m3", 1.0, "cavitation void volume, chamber 1"),
        ("void2", "m3", 1.0, "cavitation void volume, chamber 2"),
        ("void3", "m3", 1.0, "cavitation void volume, chamber 3"),
        ("void4", "m3", 1.0, "cavitation void volume, chamber 4"),
    ]
    + [
        ("x_meas", "m", 1.0, "measured position"),
        ("v_meas", "m/s", 1.0, "measured (or differentiated) velocity"),
        ("p1_meas", "Pa", 1.0, "measured p1"),
        ("p2_meas", "Pa", 1.0, "measured p2"),
        ("p3_meas", "Pa", 1.0, "measured p3"),
        ("p4_meas", "Pa", 1.0, "measured p4"),
        ("ps_meas", "Pa", 1.0, "measured supply pressure"),
        ("pt_meas", "Pa", 1.0, "measured tank pressure"),
    ]
    + [
        ("u_t", "-", 1.0, "test valve command applied (after the control delay)"),
        ("u_l", "-", 1.0, "load valve command applied"),
        ("u_t_cmd", "-", 1.0, "test valve command computed at this sample"),
        ("u_l_cmd", "-", 1.0, "load valve command computed at this sample"),
        ("x_ref", "m", 1.0, "reference position"),
        ("v_ref", "m/s", 1.0, "reference velocity"),
        ("a_ref", "m/s2", 1.0, "reference acceleration"),
        ("j_ref", "m/s3", 1.0, "reference jerk"),
        ("q_leak_int", "m3/s", 1.0, "internal leakage flow, chamber 1 -> 2 (5.9)"),
        ("q_leak_ext1", "m3/s", 1.0, "external leakage from chamber 1 (5.10)"),
        ("q_leak_ext2", "m3/s", 1.0, "external leakage from chamber 2 (5.11)"),
        ("ps", "Pa", 1.0, "supply pressure, gauge"),
        ("pt", "Pa", 1.0, "tank pressure, gauge"),
        ("f_ext", "N", 1.0, "external force on the rod (opposes +x)"),
    ]
)
COLUMNS = tuple(c[0] for c in COLUMN_SPEC)
COL = {name: i for i, name in enumerate(COLUMNS)}
N_COLS = len(COLUMNS)

C_T = COL["t"]
C_STATE = COL["x"]  # first of N_STATE state columns
C_MEAS = COL["x_meas"]  # first of N_MEAS measurement columns
C_U = COL["u_t"]
C_UCMD = COL["u_t_cmd"]
C_REF = COL["x_ref"]
C_QLEAK = COL["q_leak_int"]
C_SCHED = COL["ps"]

assert C_MEAS == C_STATE + ix.N_STATE  # layout check at import, not validation
assert C_U == C_MEAS + ix.N_MEAS
assert C_QLEAK == C_REF + ix.N_REF
