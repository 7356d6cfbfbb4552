"""The 1 kHz loop: absolute deadlines, the compiled step, the error latch, the recording row.

Per sample k (deadline t0 + k * period):

1. wait: sleep, then spin for the last ``spin_us`` (:func:`hydraulic_ftc.rig.rt.sleep_until`);
2. apply an operator command, if one is queued (arm, start, stop, E-stop, reset, load);
3. ``backend.read``: the newest measurement (raw channel values, bench status);
4. :func:`rig_step` (compiled, no allocation, releases the GIL): channel map, the runtime's
   own latch causes (lost datagrams, lateness, inconsistent start) through
   ``supervisor.trip``, the controller API's ``control_step`` (controller + supervisor: the
   command and sensor checks, the one latch, the ±1 limit) through
   :mod:`hydraulic_ftc.rig.controller`, the voltages, and the whole recording row;
5. ``backend.write``: the two valve voltages and the enable;
6. timing of the sample into its row (compute time, finished-late flag), then the row is
   published to the recorder's writer.

The loop never branches on the kind of bench: a backend (UDP to the virtual bench or to an
I/O board, or :class:`SyncBackend` stepping a plant in-process for tests) is one object with
``read`` / ``write``. Late samples are not skipped: the loop runs behind, back to back, until it
has caught up, so every period has its sample and the recording has no gaps; while behind it
takes the queued measurements one per sample (each catch-up sample sees its own period's
measurement), on time the newest one. A period without a new measurement holds the last
command (the controller steps only on new data). A lateness over ``limits.late_trip_ms`` or
too many finished-late samples in the window trips the latch.

Modes: IDLE (0 V, checks off) -> arm -> ARMED (0 V, checks on) -> start -> RUNNING
(approach to the first point, dwell, trajectory) -> STOPPING (hold, then 0 V) -> ARMED. Any
trip -> FAULT (safe command in the same sample, loop keeps running, reason kept); only reset
leaves it (to IDLE).
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass

import numpy as np
from numba import njit

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.config.units import BAR, MM, PER_BAR
from hydraulic_ftc.control import supervisor as sv
from hydraulic_ftc.errors import ConfigError, HftcError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import checks as ck
from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig import protocol as pr
from hydraulic_ftc.rig.controller import RigController, pause_estimation, step, supervise
from hydraulic_ftc.rig.modes import MODE_NAMES, Mode
from hydraulic_ftc.rig.recorder import FAULT_TEXT
from hydraulic_ftc.rig.rt import GcPaused, monotonic_ns, request_realtime, sleep_until
from hydraulic_ftc.rig.settings import RigSettings

# plain ints for the compiled step (numba freezes them as constants); the numbering is Mode's
IDLE, ARMED, RUNNING, STOPPING, FAULT = (int(Mode.IDLE), int(Mode.ARMED), int(Mode.RUNNING),
                                         int(Mode.STOPPING), int(Mode.FAULT))

# ri (int64 runtime state)
RI_MODE = 0
RI_LATCH = 1
RI_KREF = 2
RI_NREF = 3
RI_ITRAJ0 = 4
RI_OVER = 5
RI_LATECNT = 6
RI_HOLD = 7
RI_NLATCH = 8
RI_GAP = 9  # consecutive periods without a new measurement
N_RI = 10
# rf (float64 runtime state)
RF_HOLD = 0  # 4: the reference held while stopping
RF_R = 4  # 4: the reference of this sample (scratch)
RF_U = 8  # 2: the last computed commands (held while no new measurement arrives)
N_RF = 10
# minfo (int64) / mf (float64): what the backend read
MI_SEQ = 0
MI_ECHO = 1
MI_STATUS = 2
MI_STALLS = 3
N_MI = 4
MF_BTIME = 0
N_MF = 1

H_NEW = 1  # health bits
H_WATCHDOG = 2
H_STALLED = 4
H_CLIPPED = 8

_STATE_INDEX = cl.STATE_INDEX


@njit(cache=True, error_model="numpy", nogil=True)
def rig_step(k, lateness_ns, prev_fl, meas_age_ns, n_new, raw, aux, minfo, mf, rp, ri, rf,
             late_ring, ctrl_id, cp, sp, sp_armed, cs, cw, ss, ref, csched, u_prof, dt, y, u,
             u_app, diag, volts, rec, row):
    """One sample of the runtime (see the module docstring); returns the valve enable (0/1).

    The latch is the supervisor state ``ss``: its checks run in ``control_step`` (RUNNING,
    STOPPING) or alone with zero commands (ARMED, ``sp_armed``: no frozen check), on new
    measurements only; the runtime's own causes latch through ``sv.trip``.
    """
    mode = ri[RI_MODE]
    for i in range(ix.N_MEAS):
        y[i] = rp[ck.RP_GAIN + i] * raw[i] + rp[ck.RP_OFFSET + i]
    w = int(rp[ck.RP_LATE_WINDOW])
    slot = k % w
    ri[RI_LATECNT] += prev_fl - late_ring[slot]
    late_ring[slot] = prev_fl
    active = mode == ARMED or mode == RUNNING or mode == STOPPING
    moving = mode == RUNNING or mode == STOPPING
    if active:
        if meas_age_ns > rp[ck.RP_LOST_NS]:
            sv.trip(ss, sv.COMM_LOST, -1)
        elif lateness_ns > rp[ck.RP_LATE_TRIP_NS] or ri[RI_LATECNT] > rp[ck.RP_LATE_MAX]:
            sv.trip(ss, sv.LATE, -1)
    kr = ri[RI_KREF]
    u[0] = 0.0
    u[1] = 0.0
    if active and ss[sv.SS_REASON] == sv.OK:
        if moving:
            r = rf[RF_R:RF_R + 4]
            for i in range(4):
                r[i] = ref[kr, i] if mode == RUNNING else rf[RF_HOLD + i]
            if (mode == RUNNING and kr == ri[RI_ITRAJ0]
                    and abs(y[ix.Y_POS] - r[0]) > rp[ck.RP_START_TOL]):
                sv.trip(ss, sv.INCONSISTENT_START, ix.Y_POS)
            elif n_new > 0:
                # the bench's watchdog shut the valves, the bench stalled, or measurements
                # were missing: the estimator holds its estimates while it lasts and
                # estimator_pause_s after (docs/rig.md "Estimator pause")
                if rp[ck.RP_PAUSE_S] > 0.0 and (
                        minfo[MI_STATUS] & (pr.ST_WATCHDOG | pr.ST_STALLED)
                        or ri[RI_GAP] >= rp[ck.RP_GAP_N]):
                    pause_estimation(ctrl_id, cs, rp[ck.RP_PAUSE_S])
                step(ctrl_id, cp, sp, cs, cw, ss, y, r, u_prof, csched[kr], dt, u, u_app, diag)
                rf[RF_U] = u_app[0]
                rf[RF_U + 1] = u_app[1]
            else:  # no new measurement this period: hold the command
                u[0] = rf[RF_U]
                u[1] = rf[RF_U + 1]
                u_app[0] = u[0]
                u_app[1] = u[1]
        elif n_new > 0:  # ARMED: the supervisor's measurement checks, valves closed
            supervise(sp_armed, ss, y, u, u_app)
    if ss[sv.SS_REASON] != sv.OK and mode != FAULT:
        mode = FAULT
        ri[RI_LATCH] = int(ss[sv.SS_REASON])
        ri[RI_NLATCH] += 1
    ri[RI_GAP] = 0 if n_new > 0 else ri[RI_GAP] + 1
    health = H_NEW if n_new > 0 else 0
    if minfo[MI_STATUS] & pr.ST_WATCHDOG:
        health |= H_WATCHDOG
    if minfo[MI_STATUS] & pr.ST_STALLED:
        health |= H_STALLED
    enable = 0
    ut = 0.0
    ul = 0.0
    if mode == RUNNING or mode == STOPPING:
        ut = u_app[0]  # limited to the valve range by the supervisor (5.21)
        ul = u_app[1]
        if abs(ut) >= 1.0 or abs(ul) >= 1.0:
            health |= H_CLIPPED
        volts[0] = ut * rp[ck.RP_OUT_SCALE] + rp[ck.RP_OUT_OFFSET]
        volts[1] = ul * rp[ck.RP_OUT_SCALE + 1] + rp[ck.RP_OUT_OFFSET + 1]
        enable = 1
    else:
        volts[0] = rp[ck.RP_SAFE_T]
        volts[1] = rp[ck.RP_SAFE_L]
    # ---- the recording row (before the reference index advances) ----
    rec[row, cl.C_SEQ] = k
    rec[row, cl.C_T] = k * dt
    rec[row, cl.C_LATENESS] = lateness_ns * 1e-9
    rec[row, cl.C_MODE] = mode
    rec[row, cl.C_LATCH] = ri[RI_LATCH]
    rec[row, cl.C_HEALTH] = health
    rec[row, cl.C_REFI] = kr
    rec[row, cl.C_TRAJT] = (kr - ri[RI_ITRAJ0]) * dt
    rec[row, cl.C_MSEQ] = minfo[MI_SEQ]
    rec[row, cl.C_MAGE] = meas_age_ns * 1e-9
    rec[row, cl.C_NEW] = n_new
    rec[row, cl.C_BTIME] = mf[MF_BTIME]
    rec[row, cl.C_BSTALLS] = minfo[MI_STALLS]
    rec[row, cl.C_ECHO] = minfo[MI_ECHO]
    for i in range(ix.N_MEAS):
        rec[row, cl.C_Y + i] = y[i]
        rec[row, cl.C_RAW + i] = raw[i]
    rec[row, cl.C_TRUE] = aux[0]
    rec[row, cl.C_TRUE + 1] = aux[1]
    rec[row, cl.C_UCMD] = u[0]
    rec[row, cl.C_UCMD + 1] = u[1]
    rec[row, cl.C_U] = ut
    rec[row, cl.C_U + 1] = ul
    rec[row, cl.C_UV] = volts[0]
    rec[row, cl.C_UV + 1] = volts[1]
    rec[row, cl.C_EN] = enable
    if mode == STOPPING:
        for i in range(4):
            rec[row, cl.C_REF + i] = rf[RF_HOLD + i]
    else:
        for i in range(4):
            rec[row, cl.C_REF + i] = ref[kr, i]
    for i in range(csched.shape[1]):
        rec[row, cl.C_CS + i] = csched[kr, i]
    for i in range(diag.shape[0]):
        rec[row, cl.C_DIAG + i] = diag[i]
    for i in range(len(_STATE_INDEX)):
        rec[row, cl.C_STATE + i] = cs[_STATE_INDEX[i]]
    # ---- advance the mode ----
    if mode == RUNNING:
        if kr + 1 >= ri[RI_NREF]:  # trajectory done: hold its last point, then 0 V
            mode = STOPPING
            rf[RF_HOLD] = ref[kr, 0]
            rf[RF_HOLD + 1] = 0.0
            rf[RF_HOLD + 2] = 0.0
            rf[RF_HOLD + 3] = 0.0
            ri[RI_HOLD] = 0
        else:
            ri[RI_KREF] = kr + 1
    elif mode == STOPPING:
        ri[RI_HOLD] += 1
        if ri[RI_HOLD] >= rp[ck.RP_HOLD_N]:
            mode = ARMED
    ri[RI_MODE] = mode
    return enable


def loop_params(bench, settings: RigSettings) -> np.ndarray:
    """The parameter vector ``rp`` of :func:`rig_step`: the runtime-level limits and the
    bench's channel map (the supervisor's parameters: :func:`supervisor_params`)."""
    from hydraulic_ftc.rig.virtual_bench import io_vectors

    lim, ss = settings.limits, settings.start_stop
    dt = 1.0 / bench.sensors.sample_rate_hz
    rp = np.zeros(ck.N_RP)
    rp[ck.RP_LATE_WINDOW] = lim.late_window_samples
    rp[ck.RP_LATE_MAX] = lim.late_window_max
    rp[ck.RP_LATE_TRIP_NS] = lim.late_trip_ms * 1e6
    rp[ck.RP_LOST_NS] = lim.lost_periods_max * dt * 1e9
    rp[ck.RP_START_TOL] = lim.start_tolerance_mm * MM
    rp[ck.RP_HOLD_N] = max(1, round(ss.stop_hold_s / dt))
    rp[ck.RP_SAFE_T], rp[ck.RP_SAFE_L] = ss.safe_command_v
    rp[ck.RP_MIN_PS] = lim.min_supply_bar * BAR
    rp[ck.RP_PAUSE_S] = settings.disturbance.estimator_pause_s
    rp[ck.RP_GAP_N] = settings.disturbance.gap_periods
    gain, offset, _, _, oscale, ooff = io_vectors(bench)
    rp[ck.RP_GAIN:ck.RP_GAIN + ix.N_MEAS] = gain
    rp[ck.RP_OFFSET:ck.RP_OFFSET + ix.N_MEAS] = offset
    rp[ck.RP_OUT_SCALE:ck.RP_OUT_SCALE + 2] = oscale
    rp[ck.RP_OUT_OFFSET:ck.RP_OUT_OFFSET + 2] = ooff
    return rp


def supervisor_params(bench, settings: RigSettings) -> tuple[np.ndarray, np.ndarray]:
    """(sp, sp_armed): the supervisor's parameters while moving and while armed."""
    return (ck.supervisor_settings(bench, settings.limits).params(),
            ck.supervisor_settings(bench, settings.limits, frozen=False).params())


# ---- clocks: real time, or free running (tests, replays) ------------------------------------


class RealClock:
    def __init__(self, spin_us: float):
        self.spin = int(spin_us * 1e3)

    now = staticmethod(monotonic_ns)

    def wait(self, deadline_ns: int) -> int:
        return sleep_until(deadline_ns, self.spin)


class FreeClock:
    """Virtual time: every deadline is met at once (no real-time waiting)."""

    def __init__(self):
        self.t = 0

    def now(self) -> int:
        return self.t

    def wait(self, deadline_ns: int) -> int:
        self.t = max(self.t, deadline_ns)
        return self.t


# ---- backends -----------------------------------------------------------------------------


class UdpBackend:
    """A bench speaking :mod:`hydraulic_ftc.rig.protocol` over UDP (virtual or an I/O board)."""

    def __init__(self, settings: RigSettings):
        import socket

        lk = settings.link
        self.bench_addr = (lk.bench_host, lk.bench_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((lk.listen_host, lk.listen_port))
        except OSError as e:
            self.sock.close()
            raise ConfigError(f"link.listen_port: cannot bind {lk.listen_host}:"
                              f"{lk.listen_port}: {e}") from None
        self.sock.setblocking(False)
        self.rx = pr.Buffers(pr.MEAS_SIZE + 64)
        self.tx = pr.Buffers(pr.CMD_SIZE)
        self.timeout_s = lk.first_measurement_timeout_s
        self.simulated = False

    def wait_first(self, clock) -> None:
        """Block until the first measurement arrives (the loop then sets its phase)."""
        import select

        end = monotonic_ns() + int(self.timeout_s * 1e9)
        while monotonic_ns() < end:  # drop the backlog, wait for a valid measurement
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if r:
                n = self.sock.recv_into(self.rx.raw)
                if pr.header_ok(n, pr.MEAS_SIZE, pr.KIND_MEAS, self.rx.u16, self.rx.u32):
                    break
        else:
            self._no_bench()
        while True:  # empty the queue, then wait for the next (fresh) one without taking it
            try:
                self.sock.recv_into(self.rx.raw)
            except (BlockingIOError, InterruptedError):
                break
        r, _, _ = select.select([self.sock], [], [], self.timeout_s)
        if not r:
            self._no_bench()

    def _no_bench(self):
        raise ConfigError(f"link: no measurement from the bench at {self.bench_addr[0]}:"
                          f"{self.bench_addr[1]} within {self.timeout_s} s (is it running "
                          "and sending to link.listen_port?)")

    def read(self, raw, aux, minfo, mf, newest=True) -> int:
        """Take the newest measurement (``newest``), or the next queued one (catching up)."""
        n_new = 0
        rx = self.rx
        while not (n_new and not newest):
            try:
                n = self.sock.recv_into(rx.raw)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if accept_meas(n, rx.u16, rx.u32, rx.u64, rx.f64, raw, aux, minfo, mf):
                n_new += 1
        return n_new

    def write(self, volts, enable, seq, t_ns) -> None:
        tx = self.tx
        pr.encode_cmd(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, seq, t_ns, enable, volts[0],
                      volts[1])
        try:
            self.sock.sendto(tx.raw, self.bench_addr)
        except OSError:
            pass  # the lost-datagram check of the bench (watchdog) handles it

    def close(self) -> None:
        self.sock.close()


@njit(cache=True, nogil=True)
def accept_meas(n, u16, u32, u64, f64, raw, aux, minfo, mf):
    """Copy a received MEAS into the loop's arrays when valid and newer; True if accepted."""
    if not pr.header_ok(n, pr.MEAS_SIZE, pr.KIND_MEAS, u16, u32):
        return False
    seq = u64[pr.W64_SEQ]
    if seq <= minfo[MI_SEQ]:
        return False
    minfo[MI_SEQ] = seq
    minfo[MI_ECHO] = u64[pr.W64_ECHO]
    minfo[MI_STATUS] = u32[pr.W32_STATUS]
    minfo[MI_STALLS] = u32[pr.W32_STALLS]
    mf[MF_BTIME] = f64[pr.W64_PLANT_T]
    for i in range(pr.N_CH):
        raw[i] = f64[pr.W64_CH + i]
    for i in range(pr.N_AUX):
        aux[i] = f64[pr.W64_AUX + i]
    return True


class SyncBackend:
    """A :class:`~hydraulic_ftc.rig.virtual_bench.VirtualPlant` stepped in-process, one
    period per ``read``, with the command of the previous ``write`` (one sample of delay, as
    over UDP). For tests; the channel map and the valve voltages are exercised all the same.
    """

    simulated = True

    def __init__(self, plant):
        self.plant = plant
        self.u = np.zeros(2)
        self.enabled = False
        self.seq = 0

    def wait_first(self, clock) -> None:
        return None

    def read(self, raw, aux, minfo, mf, newest=True) -> int:
        pl = self.plant
        aux[0], aux[1] = pl.s[ix.X_POS], pl.s[ix.X_VEL]
        t = pl.ticks * pl.dt
        if self.enabled:
            pl.tick(min(max(self.u[0], -1.0), 1.0), min(max(self.u[1], -1.0), 1.0))
        else:
            pl.tick(0.0, 0.0)
        raw[:] = pl.raw_from_si()
        self.seq += 1
        minfo[MI_SEQ] = self.seq
        minfo[MI_STATUS] = pr.ST_SIMULATED | (0 if self.enabled else pr.ST_WATCHDOG)
        mf[MF_BTIME] = t
        return 1

    def write(self, volts, enable, seq, t_ns) -> None:
        self.u[0], self.u[1] = self.plant.u_from_volts(volts)
        self.enabled = bool(enable)

    def close(self) -> None:
        pass


# ---- the loop -----------------------------------------------------------------------------


@dataclass
class LoopStats:
    samples: int = 0
    late_samples: int = 0
    finished_late: int = 0
    max_lateness_ns: int = 0
    latches: list | None = None


class RigLoop:
    """Owns the loop's arrays; ``run`` is the loop; operator commands are queued into it."""

    def __init__(self, bench, settings: RigSettings, backend, controller: RigController,
                 recorder, clock=None):
        self.bench = bench
        self.settings = settings
        self.backend = backend
        self.recorder = recorder
        self.dt = 1.0 / bench.sensors.sample_rate_hz
        self.period_ns = int(round(self.dt * 1e9))
        self.clock = clock or RealClock(settings.timing.spin_us)
        self.rp = loop_params(bench, settings)
        self.sp, self.sp_armed = supervisor_params(bench, settings)
        self.ss = sv.make_state(self.sp)  # the one error latch (supervisor state)
        self.ri = np.zeros(N_RI, dtype=np.int64)
        self.rf = np.zeros(N_RF)
        self.minfo = np.zeros(N_MI, dtype=np.int64)
        self.mf = np.zeros(N_MF)
        self.raw = np.zeros(ix.N_MEAS)
        self.aux = np.full(pr.N_AUX, np.nan)
        self.y = np.zeros(ix.N_MEAS)
        self.u = np.zeros(2)
        self.u_app = np.zeros(2)
        self.volts = np.zeros(2)
        self.u_prof = np.zeros(2)
        self.late_ring = np.zeros(settings.limits.late_window_samples, dtype=np.int64)
        self._pending: collections.deque = collections.deque()
        self._in_loop = False
        self._stop = False
        self.k = 0
        self.latches: list[dict] = []
        self.latch_text: str | None = None
        self.realtime: dict = {}
        self.stats = LoopStats(latches=self.latches)
        self.on_start = None  # callback(delay_s) after a start (e.g. scenario playback)
        self.load(controller)

    # ---- controller ----
    def load(self, controller: RigController) -> None:
        if abs(controller.dt - self.dt) > 1e-12:
            raise ConfigError("controller sample period differs from the bench's")
        self.ctrl = controller
        self.cp = controller.cp
        self.cs = controller.fresh_state()
        self.cw = controller.fresh_scratch()
        self.diag = np.zeros(controller.n_diag)
        self.ref = np.ascontiguousarray(controller.ref[:1])
        self.csched = np.ascontiguousarray(controller.csched[:1])
        self.ri[RI_KREF] = 0
        self.ri[RI_NREF] = 1
        self.ri[RI_ITRAJ0] = 0

    def warmup(self) -> None:
        """Compile and run the step on scratch copies (no effect on the loop's state)."""
        rec = np.zeros((2, cl.N_COLS))
        ri = self.ri.copy()
        ri[RI_MODE] = RUNNING
        ref = np.ascontiguousarray(self.ctrl.ref[:4])
        cs = np.ascontiguousarray(self.ctrl.csched[:4])
        raw = np.zeros(ix.N_MEAS)
        raw[ix.Y_PS] = 7.2
        ss = sv.make_state(self.sp)
        for k in range(3):
            rig_step(k, 0, 0, 0, 1, raw, self.aux.copy(), self.minfo.copy(), self.mf.copy(),
                     self.rp, ri, self.rf.copy(), self.late_ring.copy(), self.ctrl.ctrl_id,
                     self.cp, self.sp, self.sp_armed, self.ctrl.fresh_state(),
                     self.ctrl.fresh_scratch(), ss, ref, cs, self.u_prof, self.dt,
                     self.y.copy(), self.u.copy(), self.u_app.copy(), self.diag.copy(),
                     self.volts.copy(), rec, k % 2)
        sv.trip(ss, sv.ESTOP, -1)  # the latch paths too (on the scratch state)
        sv.reset(ss)
        b = pr.Buffers(pr.MEAS_SIZE)
        accept_meas(0, b.u16, b.u32, b.u64, b.f64, self.raw.copy(), self.aux.copy(),
                    self.minfo.copy(), self.mf.copy())
        pr.header_ok(0, pr.MEAS_SIZE, pr.KIND_MEAS, b.u16, b.u32)
        tx = pr.Buffers(pr.CMD_SIZE)
        pr.encode_cmd(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, 1, 0, 0, 0.0, 0.0)

    # ---- commands (any thread) ----
    @property
    def mode(self) -> str:
        return MODE_NAMES[int(self.ri[RI_MODE])]

    def submit(self, name: str, timeout_s: float = 5.0, **kw) -> dict:
        """Run command ``name`` between two samples; returns its result (raises HftcError)."""
        fn = getattr(self, f"_cmd_{name}", None)
        if fn is None:
            raise ConfigError(f"unknown command {name!r}")
        if not self._in_loop or threading.current_thread() is getattr(self, "_thread", None):
            return fn(**kw)
        box: dict = {}
        ev = threading.Event()
        self._pending.append((fn, kw, box, ev))
        if not ev.wait(timeout_s):
            raise HftcError(f"command {name!r}: the loop did not answer within {timeout_s} s")
        if "error" in box:
            raise box["error"]
        return box["result"]

    def _run_pending(self) -> None:
        while self._pending:
            fn, kw, box, ev = self._pending.popleft()
            try:
                box["result"] = fn(**kw)
            except HftcError as e:
                box["error"] = e
            ev.set()

    def _require(self, *modes) -> None:
        if int(self.ri[RI_MODE]) not in modes:
            raise ConfigError(f"not allowed in mode {self.mode} (needs "
                              f"{' or '.join(MODE_NAMES[m] for m in modes)})")

    def _measurements_ok(self) -> None:
        y = self.rp[ck.RP_GAIN:ck.RP_GAIN + 8] * self.raw + self.rp[ck.RP_OFFSET:ck.RP_OFFSET + 8]
        if self.minfo[MI_SEQ] == 0:
            raise ConfigError("no measurement received from the bench yet")
        checked = self.sp[sv.SP_CHECKED:sv.SP_CHECKED + 8] > 0.5  # v_meas: no sensor
        if not np.all(np.isfinite(y[checked])):
            raise ConfigError("a measurement is not finite")
        if y[ix.Y_PS] < self.rp[ck.RP_MIN_PS]:
            raise ConfigError(f"supply pressure {y[ix.Y_PS] * PER_BAR:.1f} bar is below "
                              f"limits.min_supply_bar")

    def _cmd_arm(self) -> dict:
        self._require(IDLE)
        self._measurements_ok()
        self.ri[RI_MODE] = ARMED
        return {"mode": self.mode}

    def _cmd_start(self, ref=None, csched=None, itraj0=0) -> dict:
        """Start from ARMED; ``ref``/``csched`` from :meth:`start_reference` (approach built)."""
        self._require(ARMED)
        self._measurements_ok()
        if ref is None:
            ref, csched, itraj0 = self.start_reference()
        self.ref, self.csched = ref, csched
        self.cs = self.ctrl.fresh_state()
        self.cw = self.ctrl.fresh_scratch()
        self.ri[RI_KREF] = 0
        self.ri[RI_NREF] = ref.shape[0]
        self.ri[RI_ITRAJ0] = itraj0
        sv.reset(self.ss)  # not latched (ARMED): clears the command and frozen counters
        self.ri[RI_MODE] = RUNNING
        delay = itraj0 * self.dt
        if self.on_start is not None:
            self.on_start(delay)
        return {"mode": self.mode, "approach_s": delay, "samples": int(ref.shape[0])}

    def _cmd_stop(self) -> dict:
        if int(self.ri[RI_MODE]) == RUNNING:
            kr = int(self.ri[RI_KREF])
            self.rf[RF_HOLD:RF_HOLD + 4] = (self.ref[kr, 0], 0.0, 0.0, 0.0)
            self.ri[RI_HOLD] = 0
            self.ri[RI_MODE] = STOPPING
        elif int(self.ri[RI_MODE]) == ARMED:
            self.ri[RI_MODE] = IDLE
        return {"mode": self.mode}

    def _cmd_estop(self) -> dict:
        self._latch(sv.ESTOP)
        return {"mode": self.mode}

    def _cmd_reset(self) -> dict:
        self._require(FAULT)
        self.ri[RI_LATCH] = 0
        self.ri[RI_LATECNT] = 0
        self.late_ring[:] = 0
        sv.reset(self.ss)  # the operator's explicit reset of the one latch
        self.latch_text = None
        self.ri[RI_MODE] = IDLE
        return {"mode": self.mode}

    def _cmd_load(self, controller: RigController) -> dict:
        self._require(IDLE, ARMED)
        self.load(controller)
        return {"mode": self.mode}

    def _cmd_status(self) -> dict:
        return self.status()

    def _latch(self, reason: int, text: str | None = None) -> None:
        """Latch from Python (E-stop, recorder): safe command from this very sample on.

        ``text``: the display text when it says more than the code's (the recorder's
        "disk space" / "recording limit" under the supervisor's code 12, external)."""
        if int(self.ri[RI_MODE]) != FAULT:
            sv.trip(self.ss, int(reason), -1)
            latched = int(self.ss[sv.SS_REASON])
            self.ri[RI_MODE] = FAULT
            self.ri[RI_LATCH] = latched
            self.ri[RI_NLATCH] += 1
            self.latch_text = text if (text and latched == int(reason)) else None
            self.latches.append({"sample": int(self.k), "t_s": self.k * self.dt,
                                 "reason": self.reason_text(latched),
                                 "supervisor": sv.status(self.ss)})

    def reason_text(self, code: int) -> str:
        """The display text of the latch reason ``code`` (this latch's own, if it has one)."""
        if self.latch_text and int(code) == int(self.ri[RI_LATCH]):
            return self.latch_text
        return ck.reason_text(code)

    def status(self) -> dict:
        reason = int(self.ri[RI_LATCH])
        y = self.rp[ck.RP_GAIN:ck.RP_GAIN + 8] * self.raw + self.rp[ck.RP_OFFSET:ck.RP_OFFSET + 8]
        return {"mode": self.mode, "sample": int(self.k), "latch_reason": self.reason_text(reason),
                "latch_code": reason, "latch_name": sv.REASON_NAMES.get(reason, "?"),
                "latches": int(self.ri[RI_NLATCH]),
                "ref_index": int(self.ri[RI_KREF]), "ref_samples": int(self.ri[RI_NREF]),
                "trajectory_time_s": (int(self.ri[RI_KREF]) - int(self.ri[RI_ITRAJ0])) * self.dt,
                "meas_seq": int(self.minfo[MI_SEQ]),
                "measurements": {n: float(v) for n, v in zip(ix.MEAS_NAMES, y, strict=True)},
                "volts": [float(self.volts[0]), float(self.volts[1])]}

    def start_reference(self):
        """Approach (septic rest-to-rest move from the measured position), dwell, trajectory."""
        ss = self.settings.start_stop
        x_now = float(self.rp[ck.RP_GAIN] * self.raw[0] + self.rp[ck.RP_OFFSET])
        c = self.ctrl
        x0 = float(c.ref[0, 0])
        dist = x0 - x_now
        # a septic move of length d over T peaks at 35/16 d / T
        t_move = max(ss.approach_min_s, 35.0 / 16.0 * abs(dist) / (ss.approach_speed_mm_s * MM))
        n_app = int(round((t_move + ss.dwell_s) / self.dt))
        t = np.arange(n_app) * self.dt
        sig = tr._move(t, 0.0, t_move, dist)
        app = np.column_stack([x_now + sig[0], sig[1], sig[2], sig[3]])
        ref = np.ascontiguousarray(np.vstack([app, c.ref]))
        csched = np.ascontiguousarray(np.vstack([np.repeat(c.csched[:1], n_app, axis=0),
                                                 c.csched]))
        return ref, csched, n_app

    def stop_loop(self) -> None:
        self._stop = True

    # ---- the loop ----
    def run(self, max_samples: int | None = None, until=None) -> LoopStats:
        """Run until :meth:`stop_loop`, ``max_samples`` or ``until(loop)`` is true."""
        tm = self.settings.timing
        if isinstance(self.clock, RealClock):
            self.realtime = request_realtime(tm.cpu, tm.fifo_priority)
        self.warmup()
        rec = self.recorder
        ring = rec.ring
        fault = getattr(rec, "fault", np.zeros(1, dtype=np.int64))
        cap = ring.shape[0]
        period = self.period_ns
        clock = self.clock
        backend = self.backend
        st = self.stats
        prev_fl = 0
        last_arrival = clock.now()
        self._thread = threading.current_thread()
        self._in_loop = True
        self._stop = False
        k = self.k
        late_ns = int(2 * period)
        half = period // 2
        try:
            with GcPaused(tm.gil_switch_interval_us * 1e-6):
                # phase: half a period after the newest measurement (the bench answers then)
                backend.wait_first(clock)
                last_arrival = clock.now()
                t0 = last_arrival + period // 2 - k * period
                while not self._stop:
                    if max_samples is not None and k >= max_samples:
                        break
                    deadline = t0 + k * period
                    wake = clock.wait(deadline)
                    if self._pending:
                        self._run_pending()
                    # on time: the newest measurement; behind: the next one queued, so
                    # each catch-up sample gets the measurement of its own period
                    n_new = backend.read(self.raw, self.aux, self.minfo, self.mf,
                                         wake - deadline < half)
                    if n_new:
                        last_arrival = wake
                    if k - rec.tail[0] >= cap - 1:
                        # the writer fell behind: never overwrite (supervisor code 12)
                        self._latch(ck.R_RECORDER)
                        k_row = -1
                    else:
                        k_row = k % cap
                    if fault[0] != 0 and self.ri[RI_MODE] != IDLE:
                        # the writer stopped (disk space, size limit, error): no run goes on
                        # unrecorded (code 12, the writer's reason as its text)
                        self._latch(ck.R_RECORDER, FAULT_TEXT.get(int(fault[0])))
                    lateness = wake - deadline
                    mode_before = int(self.ri[RI_MODE])
                    enable = rig_step(k, lateness, prev_fl, wake - last_arrival, n_new,
                                      self.raw, self.aux, self.minfo, self.mf, self.rp,
                                      self.ri, self.rf, self.late_ring, self.ctrl.ctrl_id,
                                      self.cp, self.sp, self.sp_armed, self.cs, self.cw,
                                      self.ss, self.ref, self.csched, self.u_prof, self.dt,
                                      self.y, self.u, self.u_app, self.diag, self.volts,
                                      ring if k_row >= 0 else rec.spare, max(k_row, 0))
                    backend.write(self.volts, enable, k + 1, wake)
                    end = clock.now()
                    fl = 1 if end > deadline + period else 0
                    if k_row >= 0:
                        ring[k_row, cl.C_COMPUTE] = (end - wake) * 1e-9
                        ring[k_row, cl.C_FLATE] = fl
                        rec.head[0] = k + 1
                    prev_fl = fl
                    st.finished_late += fl
                    if lateness > late_ns:
                        st.late_samples += 1
                    if lateness > st.max_lateness_ns:
                        st.max_lateness_ns = lateness
                    if int(self.ri[RI_MODE]) == FAULT and mode_before != FAULT:
                        self.latches.append({"sample": k, "t_s": k * self.dt,
                                             "reason": ck.reason_text(self.ri[RI_LATCH]),
                                             "supervisor": sv.status(self.ss)})
                    k += 1
                    self.k = k
                    if until is not None and until(self):
                        break
        finally:
            self._in_loop = False
            self._run_pending()  # answer anything queued while stopping
            st.samples = k
        return st
