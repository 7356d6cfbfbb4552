"""UDP datagrams between the runtime and a bench (virtual or an I/O board): the hardware boundary.

Every datagram starts with the same 24-byte header; all fields are little-endian, floats are
IEEE-754 float64. Three kinds:

``MEAS`` (bench -> runtime, 128 bytes, once per bench period)::

    off size type  field
      0   4  u32   magic = 0x43544648 (the bytes "HFTC")
      4   2  u16   version = 1
      6   2  u16   kind = 1
      8   8  u64   seq: the bench's period counter (+1 per period, gaps = skipped periods)
     16   8  i64   t_send_ns: the sender's monotonic clock [ns] at sending
     24   8  u64   echo_seq: seq of the last command the bench applied (0: none yet)
     32   8  f64   plant_time_s: bench time [s] (virtual bench: the plant's own time)
     40   4  u32   status: bit 0 valves at 0 V (not enabled, or the watchdog: no command
                   for N periods), bit 1 the bench stalled
                   before this period, bit 2 simulated bench
     44   4  u32   stalls: number of stalls the bench counted since it started
     48  64  f64×8 raw channel values [V] in the order x, v, p1, p2, p3, p4, ps, pt
    112  16  f64×2 aux: true position [m] and velocity [m/s] (virtual bench only; NaN else)

``CMD`` (runtime -> bench, 48 bytes, once per runtime period)::

      0  24        header, kind = 2, seq = the runtime's sample number
     24   4  u32   flags: bit 0 enable (0: the bench must output 0 V)
     28   4  u32   reserved (0)
     32  16  f64×2 valve voltages [V]: test valve, load valve

``CONTROL`` (kind 3, any -> bench) and ``REPLY`` (kind 4, bench -> sender): the header
followed by a UTF-8 JSON object (at most 8 kB), e.g. ``{"op": "status"}``,
``{"op": "fault", "set": {"internal_leak_mm2": 1.0}}``. They are for the virtual bench
(fault injection, scenario playback); an I/O board only needs MEAS and CMD.

A receiver drops any datagram whose size, magic, version or kind is wrong, and any MEAS or
CMD whose seq is not newer than the last one it accepted.

The hot path does not parse with Python objects: :class:`Buffers` keeps one byte array per
datagram with NumPy views of it (u16/u32/u64/i64/f64 words), and the compiled functions below
read and write those words. :data:`MEAS_DTYPE` / :data:`CMD_DTYPE` state the same layout as
structured dtypes (tests check both agree); :func:`pack` and :func:`unpack` are for tests and
tools.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from numba import njit

from hydraulic_ftc.errors import HftcError

MAGIC = 0x43544648  # b"HFTC" read as a little-endian u32
VERSION = 1
KIND_MEAS = 1
KIND_CMD = 2
KIND_CONTROL = 3
KIND_REPLY = 4
N_CH = 8  # x, v, p1, p2, p3, p4, ps, pt (physics.indices.MEAS_NAMES)
N_AUX = 2
MAX_CONTROL_BYTES = 8192

ST_WATCHDOG = 1  # status bits of MEAS
ST_STALLED = 2
ST_SIMULATED = 4
FLAG_ENABLE = 1  # flags of CMD

HEADER_DTYPE = np.dtype([
    ("magic", "<u4"), ("version", "<u2"), ("kind", "<u2"), ("seq", "<u8"), ("t_send_ns", "<i8"),
])
MEAS_DTYPE = np.dtype(HEADER_DTYPE.descr + [
    ("echo_seq", "<u8"), ("plant_time_s", "<f8"), ("status", "<u4"), ("stalls", "<u4"),
    ("ch", "<f8", (N_CH,)), ("aux", "<f8", (N_AUX,)),
])
CMD_DTYPE = np.dtype(HEADER_DTYPE.descr + [
    ("flags", "<u4"), ("reserved", "<u4"), ("volts", "<f8", (2,)),
])
HEADER_SIZE = HEADER_DTYPE.itemsize  # 24
MEAS_SIZE = MEAS_DTYPE.itemsize  # 128
CMD_SIZE = CMD_DTYPE.itemsize  # 48

# word indices used by the compiled code (checked against the dtypes in the tests)
W16_VERSION = 2  # u16 words
W16_KIND = 3
W32_MAGIC = 0  # u32 words
W32_STATUS = 10
W32_STALLS = 11
W32_FLAGS = 6
W64_SEQ = 1  # 64-bit words
W64_TSEND = 2
W64_ECHO = 3
W64_PLANT_T = 4
W64_CH = 6
W64_AUX = 14
W64_VOLTS = 4


class ProtocolError(HftcError):
    """A datagram that does not follow the layout above."""


class Buffers:
    """A datagram buffer with NumPy views of its 16/32/64-bit words (no per-sample objects)."""

    def __init__(self, size: int):
        size = -(-size // 8) * 8
        self.raw = np.zeros(size, dtype=np.uint8)  # aligned: one compiled type for all views
        self.mv = memoryview(self.raw)
        self.u16 = self.raw.view("<u2")
        self.u32 = self.raw.view("<u4")
        self.u64 = self.raw.view("<u8")
        self.i64 = self.raw.view("<i8")
        self.f64 = self.raw.view("<f8")


@njit(cache=True)
def write_header(u16, u32, u64, i64, kind, seq, t_ns):
    u32[W32_MAGIC] = MAGIC
    u16[W16_VERSION] = VERSION
    u16[W16_KIND] = kind
    u64[W64_SEQ] = seq
    i64[W64_TSEND] = t_ns


@njit(cache=True)
def header_ok(nbytes, size, kind, u16, u32):
    """True when a received datagram has the right size, magic, version and kind."""
    return (nbytes == size and u32[W32_MAGIC] == MAGIC and u16[W16_VERSION] == VERSION
            and u16[W16_KIND] == kind)


@njit(cache=True)
def encode_cmd(u16, u32, u64, i64, f64, seq, t_ns, enable, v_test, v_load):
    write_header(u16, u32, u64, i64, KIND_CMD, seq, t_ns)
    u32[W32_FLAGS] = FLAG_ENABLE if enable else 0
    u32[W32_FLAGS + 1] = 0
    f64[W64_VOLTS] = v_test
    f64[W64_VOLTS + 1] = v_load


@njit(cache=True)
def encode_meas(u16, u32, u64, i64, f64, seq, t_ns, echo_seq, plant_time, status, stalls, ch,
                aux):
    write_header(u16, u32, u64, i64, KIND_MEAS, seq, t_ns)
    u64[W64_ECHO] = echo_seq
    f64[W64_PLANT_T] = plant_time
    u32[W32_STATUS] = status
    u32[W32_STALLS] = stalls
    for i in range(N_CH):
        f64[W64_CH + i] = ch[i]
    for i in range(N_AUX):
        f64[W64_AUX + i] = aux[i]


# ---- tools / tests: Python objects ---------------------------------------------------------


@dataclass
class Message:
    kind: int
    seq: int
    t_send_ns: int
    fields: dict


def pack(kind: int, seq: int, t_send_ns: int = 0, **fields) -> bytes:
    """One datagram as bytes (MEAS / CMD fields by name; CONTROL / REPLY: ``payload`` dict)."""
    if kind in (KIND_CONTROL, KIND_REPLY):
        hdr = np.zeros(1, HEADER_DTYPE)
        hdr["magic"], hdr["version"], hdr["kind"] = MAGIC, VERSION, kind
        hdr["seq"], hdr["t_send_ns"] = seq, t_send_ns
        body = json.dumps(fields.get("payload", {})).encode()
        if len(body) > MAX_CONTROL_BYTES:
            raise ProtocolError(f"control payload of {len(body)} bytes > {MAX_CONTROL_BYTES}")
        return hdr.tobytes() + body
    dtype = {KIND_MEAS: MEAS_DTYPE, KIND_CMD: CMD_DTYPE}.get(kind)
    if dtype is None:
        raise ProtocolError(f"unknown datagram kind {kind}")
    rec = np.zeros(1, dtype)
    rec["magic"], rec["version"], rec["kind"] = MAGIC, VERSION, kind
    rec["seq"], rec["t_send_ns"] = seq, t_send_ns
    for name, value in fields.items():
        if name not in dtype.names or name in HEADER_DTYPE.names:
            raise ProtocolError(f"field {name!r} is not part of kind {kind}")
        rec[name] = value
    return rec.tobytes()


def unpack(data: bytes) -> Message:
    """Parse and check one datagram; raises :class:`ProtocolError` naming what is wrong."""
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"datagram of {len(data)} bytes is shorter than the header")
    hdr = np.frombuffer(data[:HEADER_SIZE], HEADER_DTYPE)[0]
    if int(hdr["magic"]) != MAGIC:
        raise ProtocolError(f"magic: 0x{int(hdr['magic']):08x} is not 0x{MAGIC:08x}")
    if int(hdr["version"]) != VERSION:
        raise ProtocolError(f"version: {int(hdr['version'])} is not {VERSION}")
    kind = int(hdr["kind"])
    seq, t_ns = int(hdr["seq"]), int(hdr["t_send_ns"])
    if kind in (KIND_CONTROL, KIND_REPLY):
        try:
            payload = json.loads(data[HEADER_SIZE:].decode() or "{}")
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ProtocolError(f"control payload is not JSON: {e}") from None
        if not isinstance(payload, dict):
            raise ProtocolError("control payload must be a JSON object")
        return Message(kind, seq, t_ns, {"payload": payload})
    dtype = {KIND_MEAS: MEAS_DTYPE, KIND_CMD: CMD_DTYPE}.get(kind)
    if dtype is None:
        raise ProtocolError(f"kind: unknown datagram kind {kind}")
    if len(data) != dtype.itemsize:
        raise ProtocolError(f"size: kind {kind} has {dtype.itemsize} bytes, got {len(data)}")
    rec = np.frombuffer(data, dtype)[0]
    fields = {}
    for name in dtype.names:
        if name in HEADER_DTYPE.names:
            continue
        v = rec[name]
        fields[name] = v.copy() if isinstance(v, np.ndarray) else v.item()
    return Message(kind, seq, t_ns, fields)
