"""Named positions in the state, parameter, schedule and record arrays.

The same names label the recorded columns (see :mod:`hydraulic_ftc.sim.record`).
All values are SI.
"""

# --- plant state x (14) -------------------------------------------------------------
X_POS = 0  # rod position, 0 at mid-stroke, + extends the test cylinder [m]
X_VEL = 1  # rod velocity [m/s]
P1 = 2  # test cylinder, piston side, gauge [Pa]
P2 = 3  # test cylinder, rod side, gauge [Pa]
P3 = 4  # load cylinder, piston side, gauge [Pa]
P4 = 5  # load cylinder, rod side, gauge [Pa]
XV_T = 6  # test valve normalised spool position [-]
XVD_T = 7  # test valve spool velocity [1/s]
XV_L = 8  # load valve normalised spool position [-]
XVD_L = 9  # load valve spool velocity [1/s]
# cavitation void (vapour + released gas) per chamber 1-4 [m3]; 0 while the chamber is full of
# oil. A chamber with a void sits at the cavitation pressure P_CAV (rig.derivative).
VOID1 = 10
VOID2 = 11
VOID3 = 12
VOID4 = 13
N_STATE = 14
STATE_NAMES = (
    "x", "v", "p1", "p2", "p3", "p4", "xv_t", "xvd_t", "xv_l", "xvd_l",
    "void1", "void2", "void3", "void4",
)
PRESSURE_STATES = (P1, P2, P3, P4)
VOID_STATES = (VOID1, VOID2, VOID3, VOID4)

# --- plant parameters p -----------------------------------------------------------------
A1 = 0  # test piston area [m2]
A2 = 1  # test annulus area [m2]
A3 = 2  # load piston area [m2]
A4 = 3  # load annulus area [m2]
V01 = 4  # chamber volumes at x = 0, dead volume included [m3]  (5.6)-(5.7)
V02 = 5
V03 = 6
V04 = 7
KQ_T = 8  # valve flow gain Q_N / sqrt(p_N) [m3/s/sqrt(Pa)]  (5.18)
KQ_L = 9
WN_T = 10  # spool natural frequency [rad/s]  (5.21)
ZETA_T = 11  # spool damping [-]
WN_L = 12
ZETA_L = 13
KLEAK_T = 14  # laminar valve leakage per land [m3/s/Pa]  (C.2.1)
KLEAK_L = 15
BETA_F = 16  # pure oil bulk modulus [Pa]  (5.12)
CAD = 17  # adiabatic constant of air [-]  (5.13)
P_ATM = 18  # atmospheric pressure [Pa]  (5.14)
EPS_FLOOR = 19  # minimum air ratio (cavitation / gas release) [-]
DP_TR = 20  # orifice regularisation pressure drop [Pa]
CD_ORIF = 21  # C_d * sqrt(2 / rho) of the leak orifices [m^1.5/kg^0.5]  (5.9)
MASS = 22  # moving mass [kg]  (5.1)
B_VISC = 23  # viscous friction [Ns/m]  (5.3)
F_COUL = 24  # Coulomb friction [N]  (5.3)
K_C = 25  # tanh velocity scale [m/s]  (5.3)
X_MIN = 26  # end stops [m]
X_MAX = 27
K_STOP = 28  # end-stop stiffness [N/m]
D_STOP = 29  # end-stop damping [Ns/m]
V_MIN = 30  # smallest chamber volume allowed in the continuity equation [m3]
K_SPLIT = 31  # numerical: tanh scale of the non-stiff Coulomb part [m/s] (rig.split_step)
P_CAV = 32  # cavitation pressure, gauge [Pa] (fluid.cavitation_pressure_bar is absolute)
RELIEF_CRACK_T = 33  # port relief valves of the test cylinder: cracking drop to tank [Pa]
RELIEF_K_T = 34  # their pressure-override slope above cracking [m3/s/Pa]
RELIEF_CRACK_L = 35  # load cylinder
RELIEF_K_L = 36
N_PARAM = 37

# --- schedule: time-varying plant inputs, one row per control sample -------------------------
S_PS = 0  # supply pressure, gauge [Pa]
S_PT = 1  # tank pressure, gauge [Pa]
S_FEXT = 2  # external force on the rod, opposing +x as in (5.1) [N]
S_ALI = 3  # internal leakage area [m2]  (5.9)
S_ALE1 = 4  # external leakage area, chamber 1 [m2]  (5.10)
S_ALE2 = 5  # external leakage area, chamber 2 [m2]  (5.11)
S_EPS = 6  # air ratio eps_A0 [-]  (5.15)
S_M_ADD = 7  # mass added to the rod (ideal load emulation) [kg]
S_B_ADD = 8  # viscous friction added (ideal load emulation) [Ns/m]
S_FC_ADD = 9  # Coulomb friction added (ideal load emulation) [N]
N_SCHED = 10
SCHED_NAMES = (
    "ps", "pt", "f_ext", "a_leak_int", "a_leak_ext1", "a_leak_ext2", "air_ratio",
    "mass_add", "viscous_add", "coulomb_add",
)

# --- measurement vector y (what the controller sees) --------------------------------------
Y_POS = 0
Y_VEL = 1
Y_P1 = 2
Y_P2 = 3
Y_P3 = 4
Y_P4 = 5
Y_PS = 6
Y_PT = 7
N_MEAS = 8
MEAS_NAMES = ("x_meas", "v_meas", "p1_meas", "p2_meas", "p3_meas", "p4_meas", "ps_meas", "pt_meas")

# --- reference vector r -------------------------------------------------------------------------
R_POS = 0
R_VEL = 1
R_ACC = 2
R_JERK = 3
N_REF = 4
REF_NAMES = ("x_ref", "v_ref", "a_ref", "j_ref")
