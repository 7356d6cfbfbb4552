"""The virtual bench: the simulator's own plant and sensor functions behind the UDP protocol.

No second model: one bench period is :func:`bench_tick`, which calls the kernel's
:func:`hydraulic_ftc.sensors.measure`, :func:`hydraulic_ftc.physics.rig.rk4_step` and
:func:`hydraulic_ftc.sensors.lag_update` in the kernel's order (sample the sensors, then
advance the plant ``n_sub`` sub-steps with the applied command held). The transport itself
supplies one period of command delay (the runtime answers half a period after each
measurement and the bench applies the answer from its next period), which is the kernel's
``control_delay_samples = 1``; a bench file asking for more adds the rest here.

Two ways to drive it:

* :class:`VirtualPlant` stepped synchronously (``measure`` / ``advance``), no clock: used by
  tests (bit-identical to the kernel for the same inputs) and by :class:`SyncBackend`;
* :func:`serve` (``hftc rig virtual-bench``): a process on its own 1 kHz clock with absolute
  deadlines, which sends a MEAS datagram every period, applies the latest CMD, closes the
  valves when no command came for ``watchdog_periods`` periods (a valve amplifier's enable),
  and takes CONTROL datagrams (status, fault injection, scenario playback, shutdown). When it
  wakes up late it advances the plant through the missed periods (the plant time stays equal
  to the wall time since the start), counts the stall and sends the newest measurement only.
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
from numba import njit
from pydantic import AfterValidator, ConfigDict, Field, create_model
from pydantic_core import PydanticCustomError

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.config import fault_catalogue as fc
from hydraulic_ftc.config.derived import (
    constant_schedule_row,
    plant_params,
    required_substeps,
    sensor_params,
)
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.physics.rig import rk4_step
from hydraulic_ftc.rig import protocol as pr
from hydraulic_ftc.rig.rt import GcPaused, monotonic_ns, request_realtime, sleep_until
from hydraulic_ftc.sensors import SP_ALPHA, lag_init, lag_update, measure, sensor_vector

DEFAULT_BENCH_PORT = 47010
DEFAULT_RUNTIME_PORT = 47011


@njit(cache=True, error_model="numpy")
def bench_tick(s, lag, zv, noise_k, u_t, u_l, sched, p, sp, vb, va, h, n_sub, k1, k2, k3, k4,
               tmp, q, y):
    """One bench period: sensors from the state (writes ``y``), then the plant advanced."""
    measure(s, lag, noise_k, sp, vb, va, zv, y)
    alpha = sp[SP_ALPHA]
    for _ in range(n_sub):
        rk4_step(s, u_t, u_l, sched, p, h, k1, k2, k3, k4, tmp, q)
        lag_update(lag, s, sched, alpha)


@njit(cache=True, error_model="numpy")
def si_to_raw(y, gain, offset, raw):
    for i in range(y.shape[0]):
        raw[i] = (y[i] - offset[i]) / gain[i]


def io_vectors(bench: Bench):
    """(gain, offset) of the 8 inputs and (full scale, offset) of the 2 outputs, SI / V."""
    io = bench.io
    chans = [getattr(io, n) for n in ix.MEAS_NAMES]
    gain = np.array([c.gain for c in chans])
    offset = np.array([c.offset for c in chans])
    raw_lo = np.array([c.raw_min_v for c in chans])
    raw_hi = np.array([c.raw_max_v for c in chans])
    out_scale = np.array([io.valve_test.full_scale_v, io.valve_load.full_scale_v])
    out_offset = np.array([io.valve_test.offset_v, io.valve_load.offset_v])
    return gain, offset, raw_lo, raw_hi, out_scale, out_offset


def _fault_field(f: fc.FaultClass):
    """An optional float checked against the catalogue's range, with the scenario's message."""

    def check(v: float | None) -> float | None:
        if v is not None and (bad := f.out_of_range(v, v)):
            raise PydanticCustomError("fault_range", bad)
        return v

    return (Annotated[float | None, AfterValidator(check)],
            Field(None, description=f"{f.label} [{f.unit}]",
                  json_schema_extra={"minimum": f.lo, "maximum": f.hi}))


# Fault injection on the virtual plant: one field per class of the fault catalogue
# (config/fault_catalogue.py; engineering units in the names); None = keep
FaultSet = create_model(
    "FaultSet",
    __config__=ConfigDict(extra="forbid", frozen=True),
    __doc__="Fault injection on the virtual plant (engineering units in the names); "
            "None = keep. Fields, ranges and columns: config/fault_catalogue.py.",
    __module__=__name__,
    **{f.bench_field: _fault_field(f) for f in fc.CATALOGUE},
)

# fault name -> (schedule column, factor to SI): the virtual bench acts on the plant, so an
# emulated (load-cylinder) fault drives its plant column here, as load_mode = "ideal" does
FAULT_COLUMNS = {f.bench_field: (f.schedule_index, f.si_factor) for f in fc.CATALOGUE}


def validate_faults(values: dict) -> dict[int, float]:
    """Checked fault values -> {schedule column: SI value}; ConfigError names the field."""
    from hydraulic_ftc.config.loader import validate_dict

    fs = validate_dict(FaultSet, values, source="fault")
    return {FAULT_COLUMNS[k][0]: v * FAULT_COLUMNS[k][1]
            for k, v in fs.model_dump().items() if v is not None}


@dataclass
class VirtualPlant:
    """The plant + sensors of one bench file, stepped one period at a time."""

    bench: Bench
    seed: int | None = 0
    noise: bool = True
    x0: float = 0.0
    noise_block: int = 4096
    p: np.ndarray = field(init=False)
    sched: np.ndarray = field(init=False)

    def __post_init__(self):
        sens = sensor_params(self.bench)
        self.dt = sens.dt
        self.p = plant_params(self.bench)
        self.base_sched = constant_schedule_row(self.bench)
        self.sched = self.base_sched.copy()
        self.n_sub = max(self.bench.simulation.plant_substeps,
                         required_substeps(self.bench, self.sched[None, :]))
        self.h = self.dt / self.n_sub
        self.sp = sensor_vector(sens, self.h)
        self.vb = np.ascontiguousarray(sens.velocity_filter_b, dtype=float)
        self.va = np.ascontiguousarray(sens.velocity_filter_a, dtype=float)
        self.sigma = sens.sigma
        self.extra_delay = max(sens.delay_samples - 1, 0)
        self.gain, self.offset, _, _, self.out_scale, self.out_offset = io_vectors(self.bench)
        self._work = [np.empty(ix.N_STATE) for _ in range(5)] + [np.empty(4)]
        self.y = np.zeros(ix.N_MEAS)
        self.raw = np.zeros(ix.N_MEAS)
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.zeros((self.noise_block, ix.N_MEAS))
        self._noise_i = self.noise_block
        self._dline = np.zeros((self.extra_delay + 1, 2))
        self.reset(self.x0)

    def reset(self, x0: float | None = None) -> None:
        """Rod at rest at x0, chambers force-free (the simulator's initial state)."""
        from hydraulic_ftc.dsp import initial_state_for_constant
        from hydraulic_ftc.sim.simulate import initial_state

        x0 = self.x0 if x0 is None else float(x0)
        self.s = initial_state(self.p, self.sched, x0)
        self.lag = np.zeros(6)
        lag_init(self.lag, self.s, self.sched)
        self.zv = np.ascontiguousarray(initial_state_for_constant(self.vb, self.va, x0),
                                       dtype=float)
        self.ticks = 0
        self._dline[:] = 0.0

    def next_noise(self) -> np.ndarray:
        """Noise of the next period: the stream of ``sensors.make_noise`` with this seed."""
        if self._noise_i >= self.noise_block:
            if self.noise:
                self._rng.standard_normal(out=self._noise)
                self._noise *= self.sigma[None, :]
            self._noise_i = 0
        row = self._noise[self._noise_i]
        self._noise_i += 1
        return row

    def tick(self, u_t: float, u_l: float, noise_k: np.ndarray | None = None) -> np.ndarray:
        """Measure (returns y, SI), then advance one period with the command (normalised).

        The command passes the extra delay line when the bench file asks for more than the
        one sample the transport gives.
        """
        if noise_k is None:
            noise_k = self.next_noise()
        if self.extra_delay:
            i = self.ticks % (self.extra_delay + 1)
            self._dline[i, 0], self._dline[i, 1] = u_t, u_l
            j = (self.ticks + 1) % (self.extra_delay + 1)
            u_t, u_l = self._dline[j, 0], self._dline[j, 1]
        k1, k2, k3, k4, tmp, q = self._work
        bench_tick(self.s, self.lag, self.zv, noise_k, u_t, u_l, self.sched, self.p, self.sp,
                   self.vb, self.va, self.h, self.n_sub, k1, k2, k3, k4, tmp, q, self.y)
        self.ticks += 1
        return self.y

    def raw_from_si(self) -> np.ndarray:
        si_to_raw(self.y, self.gain, self.offset, self.raw)
        return self.raw

    def u_from_volts(self, volts: np.ndarray) -> tuple[float, float]:
        return ((volts[0] - self.out_offset[0]) / self.out_scale[0],
                (volts[1] - self.out_offset[1]) / self.out_scale[1])

    def apply_faults(self, cols: dict[int, float]) -> None:
        ps, pt = cols.get(ix.S_PS, self.sched[ix.S_PS]), self.sched[ix.S_PT]
        if pt > ps:  # as the simulator's build_schedule: down to tank pressure (a lost pump)
            raise ConfigError("supply_pressure_bar: must not fall below the tank pressure "
                              f"({pt / 1e5:g} bar)")  # checked first: nothing is applied
        for c, v in cols.items():
            self.sched[c] = v

    def faults_now(self) -> dict[str, float]:
        return {k: float(self.sched[c] / f) for k, (c, f) in FAULT_COLUMNS.items()}


def scenario_plant_schedule(bench: Bench, scenario: str, duration_s: float | None,
                            dt: float, load_mode: str | None = None) -> np.ndarray:
    """The plant-side time profiles of a scenario (as the simulator builds them), (n, N_SCHED)."""
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.control import iarc_controller as ic
    from hydraulic_ftc.sim.simulate import build_schedule, scenario_inputs

    sc = load_scenario(scenario)
    if load_mode is not None:
        sc = sc.model_copy(update={"load_mode": load_mode})
    d = sc.duration_s if duration_s is None else float(duration_s)
    t = np.arange(int(round(d / dt)) + 1) * dt
    csched = np.zeros((len(t), ic.N_CSCHED))
    inputs = scenario_inputs(sc, t, {}, csched)
    return np.ascontiguousarray(build_schedule(bench, t, inputs))


# ---- the process -------------------------------------------------------------------------


@dataclass
class BenchServer:
    """State of the bench process (see :func:`serve`)."""

    plant: VirtualPlant
    sock: socket.socket
    peer: tuple[str, int]
    watchdog_periods: int = 3
    spin_us: float = 150.0
    period_ns: int = 1_000_000
    stalls: int = 0
    skipped: int = 0
    watchdog_trips: int = 0
    running: bool = True
    last_cmd_seq: int = 0
    last_cmd_tick: int = -(10**9)
    volts: np.ndarray = field(default_factory=lambda: np.zeros(2))
    enabled: bool = False
    play: np.ndarray | None = None
    play_start_tick: int = 0
    overrides: dict = field(default_factory=dict)
    realtime: dict = field(default_factory=dict)
    play_error: str | None = None
    _play_gen: int = 0

    def handle_control(self, msg: pr.Message, addr) -> None:
        req = msg.fields["payload"]
        op = req.get("op")
        try:
            reply = self._op(op, req)
            reply["ok"] = True
        except (ConfigError, ValueError, KeyError, TypeError) as e:
            reply = {"ok": False, "error": str(e)}
        reply["op"] = op
        self.sock.sendto(pr.pack(pr.KIND_REPLY, msg.seq, monotonic_ns(), payload=reply), addr)

    def _op(self, op, req) -> dict:
        pl = self.plant
        if op == "status":
            return {"pid": os.getpid(), "plant_time_s": pl.ticks * pl.dt, "ticks": pl.ticks,
                    "stalls": self.stalls,
                    "skipped_periods": self.skipped, "watchdog_trips": self.watchdog_trips,
                    "watchdog_active": not self._cmd_alive(), "last_cmd_seq": self.last_cmd_seq,
                    "faults": pl.faults_now(), "playing": self.play is not None,
                    "play_error": self.play_error,
                    "x_m": float(pl.s[ix.X_POS]), "realtime": self.realtime}
        if op == "fault":
            cols = validate_faults(req.get("set", {}))
            pl.apply_faults(cols)
            self.overrides.update(cols)
            return {"faults": pl.faults_now()}
        if op == "clear":
            self.overrides.clear()
            self._play_gen += 1
            self.play = None
            pl.sched[:] = pl.base_sched
            return {"faults": pl.faults_now()}
        if op == "play":
            # built in a thread: building a 60 s schedule takes 30-40 ms, which in this
            # loop was a bench stall right at the start, and the runtime latched on "lost
            # datagrams" (issue 20: the README's first `rig run` did at 0.244 s)
            scenario = str(req["scenario"])
            start = pl.ticks + int(round(float(req.get("delay_s", 0.0)) / pl.dt))
            self._play_gen += 1
            gen = self._play_gen

            def build():
                try:
                    sched = scenario_plant_schedule(pl.bench, scenario, req.get("duration_s"),
                                                    pl.dt, req.get("load_mode"))
                except Exception as e:  # noqa: BLE001 - reported by status
                    self.play_error = f"{type(e).__name__}: {e}"
                    return
                if gen == self._play_gen:  # not cleared meanwhile
                    self.play_start_tick = start
                    self.play = sched
                    self.play_error = None

            threading.Thread(target=build, daemon=True, name="hftc-bench-play").start()
            return {"accepted": True, "start_tick": start}
        if op == "reset_plant":
            pl.reset(req.get("x0_m"))
            return {}
        if op == "shutdown":
            self.running = False
            return {}
        raise ValueError(f"op: unknown operation {op!r} (status, fault, clear, play, "
                         "reset_plant, shutdown)")

    def _cmd_alive(self) -> bool:
        return self.plant.ticks - self.last_cmd_tick <= self.watchdog_periods

    def _schedule_row(self) -> None:
        pl = self.plant
        if self.play is None:
            return
        i = pl.ticks - self.play_start_tick
        if i < 0:
            return
        pl.sched[:] = self.play[min(i, self.play.shape[0] - 1)]
        for c, v in self.overrides.items():
            pl.sched[c] = v

    def _advance(self, send: bool, stalled: bool, rx: pr.Buffers, tx: pr.Buffers) -> None:
        pl = self.plant
        self._schedule_row()
        alive = self._cmd_alive() and self.enabled
        if not alive and pl.ticks - self.last_cmd_tick == self.watchdog_periods + 1:
            self.watchdog_trips += 1
        if alive:
            u_t, u_l = pl.u_from_volts(self.volts)
            u_t = min(max(u_t, -1.0), 1.0)  # the valve's range (5.21), as the kernel limits
            u_l = min(max(u_l, -1.0), 1.0)
        else:
            u_t = u_l = 0.0
        seq = pl.ticks + 1
        pl.tick(u_t, u_l)
        if send:
            status = pr.ST_SIMULATED | (0 if alive else pr.ST_WATCHDOG)
            status |= pr.ST_STALLED if stalled else 0
            pl.raw_from_si()
            # the measurement is of the state before this period's advance (kernel order)
            pr.encode_meas(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, seq, monotonic_ns(),
                           self.last_cmd_seq, (pl.ticks - 1) * pl.dt, status, self.stalls,
                           pl.raw, self._aux)
            try:
                self.sock.sendto(tx.mv[:pr.MEAS_SIZE], self.peer)
            except OSError:
                pass

    def run(self) -> None:
        rx = pr.Buffers(pr.HEADER_SIZE + pr.MAX_CONTROL_BYTES)
        tx = pr.Buffers(pr.MEAS_SIZE)
        self._aux = np.zeros(pr.N_AUX)
        pl = self.plant
        # compile the codecs for these buffers before the clock starts
        pr.header_ok(0, pr.CMD_SIZE, pr.KIND_CMD, rx.u16, rx.u32)
        pr.encode_meas(tx.u16, tx.u32, tx.u64, tx.i64, tx.f64, 0, 0, 0, 0.0, 0, 0, pl.raw,
                       self._aux)
        si_to_raw(pl.y, pl.gain, pl.offset, pl.raw)
        spin = int(self.spin_us * 1e3)
        period = self.period_ns
        with GcPaused():
            t0 = monotonic_ns()
            while self.running:
                deadline = t0 + pl.ticks * period
                now = sleep_until(deadline, spin)
                behind = (now - deadline) // period  # whole periods missed
                if behind >= 1:
                    self.stalls += 1
                    self.skipped += int(behind)
                    for _ in range(int(behind)):  # the plant does not wait: catch up
                        self._drain(rx)
                        self._aux[0], self._aux[1] = pl.s[ix.X_POS], pl.s[ix.X_VEL]
                        self._advance(False, True, rx, tx)
                self._drain(rx)
                self._aux[0], self._aux[1] = pl.s[ix.X_POS], pl.s[ix.X_VEL]
                self._advance(True, behind >= 1, rx, tx)

    def _drain(self, rx: pr.Buffers) -> None:
        while True:
            try:
                n, addr = self.sock.recvfrom_into(rx.raw)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if pr.header_ok(n, pr.CMD_SIZE, pr.KIND_CMD, rx.u16, rx.u32):
                seq = int(rx.u64[pr.W64_SEQ])
                if seq > self.last_cmd_seq or seq < self.last_cmd_seq - 10_000_000:
                    self.last_cmd_seq = seq  # (a restarted runtime starts again at 1)
                    self.last_cmd_tick = self.plant.ticks
                    self.enabled = bool(rx.u32[pr.W32_FLAGS] & pr.FLAG_ENABLE)
                    self.volts[0] = rx.f64[pr.W64_VOLTS]
                    self.volts[1] = rx.f64[pr.W64_VOLTS + 1]
            elif n >= pr.HEADER_SIZE and rx.u16[pr.W16_KIND] == pr.KIND_CONTROL:
                try:
                    msg = pr.unpack(bytes(rx.raw[:n]))
                except pr.ProtocolError:
                    continue
                self.handle_control(msg, addr)


def serve(bench: Bench | str | Path | None = None, host: str = "127.0.0.1",
          port: int = DEFAULT_BENCH_PORT, peer: tuple[str, int] = ("127.0.0.1",
                                                                    DEFAULT_RUNTIME_PORT),
          seed: int | None = 0, noise: bool = True, x0: float = 0.0, watchdog_periods: int = 3,
          cpu: int | None = None, fifo_priority: int | None = None, spin_us: float = 150.0,
          ready=None) -> BenchServer:
    """Run the virtual bench until a ``shutdown`` control message (or SIGINT/SIGTERM)."""
    import signal

    if not isinstance(bench, Bench):
        bench = load_bench(bench)
    if watchdog_periods < 1:
        raise ConfigError("watchdog_periods must be >= 1")
    plant = VirtualPlant(bench, seed=seed, noise=noise, x0=x0)
    if not math.isclose(plant.dt * 1e9, round(plant.dt * 1e9)):
        raise ConfigError("sensors.sample_rate_hz: the period must be a whole number of ns")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    try:
        sock.bind((host, port))
    except OSError as e:
        raise ConfigError(f"port: cannot bind the virtual bench to {host}:{port}: {e}") from None
    sock.setblocking(False)
    srv = BenchServer(plant, sock, peer, watchdog_periods=watchdog_periods, spin_us=spin_us,
                      period_ns=int(round(plant.dt * 1e9)))
    srv.realtime = request_realtime(cpu, fifo_priority)

    def _stop(signum, frame):
        srv.running = False

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    # compile before the clock starts
    bench_tick(plant.s.copy(), plant.lag.copy(), plant.zv.copy(), np.zeros(ix.N_MEAS), 0.0, 0.0,
               plant.sched, plant.p, plant.sp, plant.vb, plant.va, plant.h, plant.n_sub,
               *[np.empty(ix.N_STATE) for _ in range(5)], np.empty(4), np.zeros(ix.N_MEAS))
    try:  # load what a "play" request uses now, not in the 1 kHz loop
        scenario_plant_schedule(bench, "nominal", 10 * plant.dt, plant.dt)
    except Exception:  # noqa: BLE001, S110 - a warm-up only; a real request reports
        pass
    if ready is not None:
        ready(srv)
    try:
        srv.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        sock.close()
    return srv


def control(request: dict, bench_addr=("127.0.0.1", DEFAULT_BENCH_PORT), timeout_s=2.0) -> dict:
    """Send one CONTROL datagram to a running bench and wait for its REPLY (a tool, not RT)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.settimeout(timeout_s)
        s.bind(("127.0.0.1", 0))
        seq = int(time.monotonic_ns() & 0x7FFFFFFF)
        s.sendto(pr.pack(pr.KIND_CONTROL, seq, monotonic_ns(), payload=request), bench_addr)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, _ = s.recvfrom(pr.HEADER_SIZE + pr.MAX_CONTROL_BYTES)
            except TimeoutError:
                break
            msg = pr.unpack(data)
            if msg.kind == pr.KIND_REPLY and msg.seq == seq:
                return msg.fields["payload"]
        raise ConfigError(f"no reply from the virtual bench at {bench_addr[0]}:{bench_addr[1]} "
                          f"within {timeout_s} s (is `hftc rig virtual-bench` running?)")
    finally:
        s.close()


def json_dumps(d: dict) -> str:  # for the CLI
    return json.dumps(d, indent=2)
