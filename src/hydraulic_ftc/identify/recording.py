"""Read bench recordings into one SI form: :class:`Recording`.

Sources
-------
* the simulator's ``timeseries.parquet`` and the runtime's Parquet (columns named as in
  :mod:`hydraulic_ftc.sim.record`; units from the field metadata ``unit``);
* the runtime's TDMS (groups ``system``, ``measurements``, ``commands``, ``estimates``;
  channels named as the Parquet columns; unit from the ``unit_string`` property);
* foreign files, LabVIEW TDMS or CSV, with a channel map (TOML, :class:`ChannelMap`) that
  says for each channel which signal it is, its unit, and its calibration
  ``engineering = gain * raw + offset``.

Every problem is refused with :class:`~hydraulic_ftc.errors.RecordingError` naming the
file and the channel (or the map field).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from hydraulic_ftc.config.loader import read_toml, validate_dict
from hydraulic_ftc.errors import ConfigError, HftcWarning

# --- signals ------------------------------------------------------------------------------

#: canonical signal -> (dimension, description). Values are SI after reading.
SIGNALS: dict[str, tuple[str, str]] = {
    "x": ("length", "rod position, 0 = mid-stroke, + extends the test cylinder"),
    "v": ("velocity", "rod velocity (measured or differentiated)"),
    "p1": ("pressure", "test cylinder piston side, gauge"),
    "p2": ("pressure", "test cylinder rod side, gauge"),
    "p3": ("pressure", "load cylinder piston side, gauge"),
    "p4": ("pressure", "load cylinder rod side, gauge"),
    "ps": ("pressure", "supply pressure, gauge"),
    "pt": ("pressure", "tank (return) pressure, gauge"),
    "u_t": ("command", "test valve command, normalised [-1, 1]"),
    "u_l": ("command", "load valve command, normalised [-1, 1]"),
    "f_ext": ("force", "external force on the rod, opposing +x"),
    "x_ref": ("length", "reference position"),
    "q1": ("flow", "measured flow into test chamber 1 (flow sensor, optional)"),
    "q2": ("flow", "measured flow into test chamber 2 (flow sensor, optional)"),
}

#: unit -> SI factor, per dimension. "V" on a valve command: +-10 V = +-1 (app. E.1).
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "mm": 1e-3, "cm": 1e-2},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "mbar": 1e2, "psi": 6894.757},
    "command": {"-": 1.0, "1": 1.0, "%": 1e-2, "V": 0.1},
    "force": {"N": 1.0, "kN": 1e3},
    "time": {"s": 1.0, "ms": 1e-3},
    "flow": {"m3/s": 1.0, "L/min": 1e-3 / 60.0},
}

#: signals every replay needs (verify, identify)
REPLAY_SIGNALS = ("x", "p1", "p2", "p3", "p4", "ps", "pt", "u_t", "u_l")

# names in the simulator's / runtime's own files, in order of preference: the measured
# value, and for commands the *computed* command (the bench applies its own delay)
_OWN_NAMES: dict[str, tuple[str, ...]] = {
    "x": ("x_meas",),
    "v": ("v_meas",),
    "p1": ("p1_meas",),
    "p2": ("p2_meas",),
    "p3": ("p3_meas",),
    "p4": ("p4_meas",),
    "ps": ("ps_meas", "ps"),
    "pt": ("pt_meas", "pt"),
    "u_t": ("u_t_cmd", "u_t"),
    "u_l": ("u_l_cmd", "u_l"),
    "f_ext": ("f_ext",),
    "x_ref": ("x_ref",),
}
_TIME_NAMES = ("t", "time", "time_s")
# the runtime (rig/, issue 9) records a sequence number; its u_t / u_l are the commands
# *sent* (limited to [-1, 1]; the safe command in a latch), u_t_cmd the controller's
# unlimited output. The simulator's u_t is the command *applied* after the control delay
# and its u_t_cmd the limited command of the sample, which the replay delays again.
_RUNTIME_COMMANDS = {"u_t": ("u_t", "u_t_cmd"), "u_l": ("u_l", "u_l_cmd")}


def _own_names(columns) -> dict[str, tuple[str, ...]]:
    names = dict(_OWN_NAMES)
    if "seq" in columns:
        names.update(_RUNTIME_COMMANDS)
    return names


class RecordingError(ConfigError):
    """A recording or its channel map is malformed (subclass of ConfigError: exit code 2)."""


@dataclass
class Recording:
    """A recording on a uniform time grid, SI.

    ``signals`` maps canonical names (:data:`SIGNALS`) to arrays of the length of ``t``;
    ``t`` starts at 0. ``meta`` keeps the source and anything the file said about itself
    (for the simulator's files: the run settings and the bench).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    source: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.signals:
            raise RecordingError(
                f"{self.source}: no signal {name!r} in this recording "
                f"(has: {', '.join(sorted(self.signals))})")
        return self.signals[name]

    def has(self, *names: str) -> bool:
        return all(n in self.signals for n in names)

    def require(self, names, what: str) -> None:
        missing = [n for n in names if n not in self.signals]
        if missing:
            raise RecordingError(
                f"{self.source}: {what} needs signal(s) {', '.join(missing)} "
                f"(recording has: {', '.join(sorted(self.signals))})")

    def slice(self, i0: int, i1: int) -> Recording:
        sig = {k: v[i0:i1] for k, v in self.signals.items()}
        return Recording(self.t[i0:i1] - self.t[i0], sig, f"{self.source}[{i0}:{i1}]",
                         dict(self.meta))


# --- channel map ----------------------------------------------------------------------------

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ChannelSpec(_Strict):
    """One channel of a foreign file: ``signal_SI = unit_factor * (gain * raw + offset)``."""

    signal: str = Field(description="canonical signal name (x, p1, u_t, ...)")
    unit: str = Field(description="unit of gain * raw + offset (mm, bar, V, ...)")
    gain: float = Field(default=1.0, description="calibration gain, raw -> unit")
    offset: float = Field(default=0.0, description="calibration offset [unit]")
    group: str | None = Field(default=None, description="TDMS group (default: map's group)")

    @model_validator(mode="after")
    def _known(self) -> ChannelSpec:
        if self.signal not in SIGNALS:
            raise ValueError(f"unknown signal {self.signal!r}; known: {', '.join(SIGNALS)}")
        dim = SIGNALS[self.signal][0]
        if self.unit not in UNITS[dim]:
            raise ValueError(f"unit {self.unit!r} is not a {dim} unit of signal "
                             f"{self.signal!r}; allowed: {', '.join(UNITS[dim])}")
        if not (math.isfinite(self.gain) and self.gain != 0.0):
            raise ValueError("gain must be finite and non-zero")
        if not math.isfinite(self.offset):
            raise ValueError("offset must be finite")
        return self


class TimeSpec(_Strict):
    channel: str | None = Field(default=None, description="time channel / column")
    unit: Literal["s", "ms"] = "s"
    sample_rate_hz: float | None = Field(default=None, gt=0,
                                         description="if the file has no time channel")
    group: str | None = None

    @model_validator(mode="after")
    def _one(self) -> TimeSpec:
        if (self.channel is None) == (self.sample_rate_hz is None):
            raise ValueError("give exactly one of channel or sample_rate_hz")
        return self


class ChannelMap(_Strict):
    """Channel map of a foreign recording (TOML)::

        group = "Data"                       # TDMS group (not used for CSV)
        [time]
        channel = "Time"                     # or: sample_rate_hz = 1000
        unit = "s"
        [channels."Pos [mm]"]
        signal = "x"
        unit = "mm"
        gain = 1.0
        offset = 0.0
    """

    group: str | None = None
    time: TimeSpec
    channels: dict[str, ChannelSpec]

    @model_validator(mode="after")
    def _unique(self) -> ChannelMap:
        seen: dict[str, str] = {}
        for ch, spec in self.channels.items():
            if spec.signal in seen:
                raise ValueError(f"signal {spec.signal!r} mapped twice: channels "
                                 f"{seen[spec.signal]!r} and {ch!r}")
            seen[spec.signal] = ch
        if not self.channels:
            raise ValueError("no channels mapped")
        return self


def load_channel_map(path: str | Path) -> ChannelMap:
    try:
        return validate_dict(ChannelMap, read_toml(path), source=str(path))
    except ConfigError as e:
        raise RecordingError(str(e)) from None


# --- checks and assembly ------------------------------------------------------------------

def _finite(src: str, channel: str, arr: np.ndarray) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 1:
        raise RecordingError(f"{src}: channel {channel!r} is not one-dimensional")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise RecordingError(f"{src}: channel {channel!r}: NaN or infinity at sample "
                             f"{int(np.argmax(bad))}")
    return arr


def _time_grid(src: str, channel: str, t: np.ndarray) -> np.ndarray:
    if t.size < 10:
        raise RecordingError(f"{src}: channel {channel!r}: fewer than 10 samples")
    d = np.diff(t)
    if np.any(d <= 0):
        raise RecordingError(f"{src}: channel {channel!r}: time not strictly increasing "
                             f"at sample {int(np.argmax(d <= 0)) + 1}")
    dt = float(np.median(d))
    if np.max(np.abs(d - dt)) > 0.05 * dt:
        raise RecordingError(f"{src}: channel {channel!r}: sampling not uniform "
                             f"(period {dt:g} s, jitter up to {np.max(np.abs(d - dt)):g} s)")
    return t - t[0]


def _assemble(src: str, t: np.ndarray, raw: dict[str, tuple[str, np.ndarray]],
              meta: dict | None = None) -> Recording:
    """raw: signal -> (channel name, SI values); checks lengths, ranges of commands."""
    sig = {}
    for name, (channel, arr) in raw.items():
        arr = _finite(src, channel, arr)
        if arr.shape != t.shape:
            raise RecordingError(f"{src}: channel {channel!r} has {arr.size} samples, "
                                 f"time has {t.size}")
        if SIGNALS[name][0] == "command" and np.max(np.abs(arr)) > 1.0 + 1e-9:
            raise RecordingError(f"{src}: channel {channel!r} ({name}): valve command "
                                 f"outside [-1, 1] after conversion (max |u| = "
                                 f"{np.max(np.abs(arr)):.3g}); check unit/gain")
        sig[name] = arr
    if not sig:
        raise RecordingError(f"{src}: no known signal found")
    return Recording(np.asarray(t, dtype=float), sig, src, meta or {})


def _unit_factor(src: str, channel: str, name: str, unit: str | None) -> float:
    dim = SIGNALS[name][0]
    if unit is None or unit in ("", "SI"):
        return 1.0  # the project's own files are SI
    if unit not in UNITS[dim]:
        raise RecordingError(f"{src}: channel {channel!r}: unit {unit!r} is not a {dim} "
                             f"unit; allowed: {', '.join(UNITS[dim])}")
    return UNITS[dim][unit]


# --- readers --------------------------------------------------------------------------------

def tdms_complete_size(path: str | Path) -> int:
    """Bytes of ``path`` up to the end of its last complete TDMS segment.

    Walks the segments' 28-byte lead-ins ("TDSm", ToC mask, version, next-segment offset,
    raw-data offset; NI's TDMS file format) without reading any data. A file cut mid-write
    (a killed runtime, a copy of a file being written) ends in an incomplete segment.
    """
    import struct

    size = Path(path).stat().st_size
    pos = 0
    with open(path, "rb") as fh:
        while pos + 28 <= size:
            fh.seek(pos)
            lead = fh.read(28)
            if lead[:4] != b"TDSm":
                break
            toc = struct.unpack("<I", lead[4:8])[0]
            fmt = ">Q" if toc & (1 << 6) else "<Q"  # kTocBigEndian
            nxt = struct.unpack(fmt, lead[12:20])[0]
            end = pos + 28 + nxt
            if nxt == 0xFFFFFFFFFFFFFFFF or end > size:  # being written
                break
            pos = end
    return pos


class TruncatedRecordingWarning(HftcWarning):
    """A TDMS recording cut mid-write was read up to its last complete segment."""


def read_recording(path: str | Path, channel_map: str | Path | ChannelMap | None = None,
                   allow_truncated: bool = False) -> Recording:
    """Read a recording (Parquet, TDMS, or CSV with a channel map) into SI signals.

    A TDMS file cut mid-write is refused unless ``allow_truncated`` (then its complete
    segments are read and a :class:`TruncatedRecordingWarning` says how much was dropped).
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: recording not found")
    cmap = channel_map
    if cmap is not None and not isinstance(cmap, ChannelMap):
        cmap = load_channel_map(cmap)
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        if cmap is not None:
            return _read_table_mapped(path, _parquet_columns(path), cmap)
        return _read_parquet_own(path)
    if suffix == ".tdms":
        return _read_tdms(path, cmap, allow_truncated)
    if suffix in (".csv", ".txt"):
        if cmap is None:
            raise RecordingError(f"{path}: a CSV recording needs a channel map (--channel-map)")
        return _read_table_mapped(path, _csv_columns(path), cmap)
    raise RecordingError(f"{path}: unknown recording type {suffix!r} (.parquet, .tdms, .csv)")


def _parquet_columns(path: Path) -> dict[str, tuple[np.ndarray, str | None]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as e:  # pyarrow raises several types for a broken file
        raise RecordingError(f"{path}: not a readable Parquet file: {e}") from None
    out = {}
    for f in table.schema:
        unit = None
        if f.metadata and b"unit" in f.metadata:
            unit = f.metadata[b"unit"].decode()
        try:
            out[f.name] = (table.column(f.name).to_numpy().astype(float), unit)
        except (TypeError, ValueError):
            continue  # text columns are not signals
    return out


def _read_parquet_own(path: Path) -> Recording:
    import pyarrow.parquet as pq

    cols = _parquet_columns(path)
    meta = {}
    md = pq.read_schema(path).metadata or {}
    if b"hydraulic_ftc" in md:
        try:
            meta = json.loads(md[b"hydraulic_ftc"])
        except json.JSONDecodeError:
            meta = {}
    summary = path.parent / "summary.json"
    if summary.is_file():  # the simulator writes the bench it ran next to the series
        try:
            meta["bench"] = json.loads(summary.read_text()).get("bench")
        except (json.JSONDecodeError, OSError):
            pass
    tname = next((n for n in _TIME_NAMES if n in cols), None)
    if tname is None:
        raise RecordingError(f"{path}: no time column (one of {', '.join(_TIME_NAMES)})")
    t_arr, t_unit = cols[tname]
    t = _finite(str(path), tname, t_arr) * UNITS["time"].get(t_unit or "s", 1.0)
    t = _time_grid(str(path), tname, t)
    raw = {}
    for name, options in _own_names(cols).items():
        col = next((c for c in options if c in cols), None)
        if col is None:
            continue
        arr, unit = cols[col]
        raw[name] = (col, np.asarray(arr) * _unit_factor(str(path), col, name, unit))
    return _assemble(str(path), t, raw, meta)


def _csv_columns(path: Path) -> dict[str, tuple[np.ndarray, None]]:
    with path.open(newline="") as fh:
        sample = fh.read(4096)
        fh.seek(0)
        try:
            dialect = csv.Sniffer().sniff(sample, delimiters=",;\t")
        except csv.Error:
            dialect = csv.excel
        rows = list(csv.reader(fh, dialect))
    if len(rows) < 2:
        raise RecordingError(f"{path}: needs a header row and data rows")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise RecordingError(f"{path}: duplicate column names in the header")
    data = {h: [] for h in header}
    for r_i, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise RecordingError(f"{path}: row {r_i} has {len(row)} fields, "
                                 f"expected {len(header)}")
        for h, v in zip(header, row, strict=True):
            data[h].append(v)
    out = {}
    for h, vals in data.items():
        try:
            out[h] = (np.array([float(v) for v in vals]), None)
        except ValueError:
            bad = next(i for i, v in enumerate(vals) if not _is_float(v))
            out[h] = (None, f"column {h!r}, row {bad + 2}: not a number: {vals[bad]!r}")
    return out


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def _read_table_mapped(path: Path, cols: dict, cmap: ChannelMap) -> Recording:
    src = str(path)

    def get(channel: str):
        if channel not in cols:
            raise RecordingError(f"{src}: channel {channel!r} of the channel map not in the "
                                 f"file (columns: {', '.join(cols)})")
        arr, info = cols[channel]
        if arr is None:  # CSV: non-numeric column, info is the message
            raise RecordingError(f"{src}: {info}")
        return arr

    t = _mapped_time(src, cmap, get, n=None)
    raw = {}
    for ch, spec in cmap.channels.items():
        raw[spec.signal] = (ch, _convert(src, ch, get(ch), spec))
    if t is None:
        n = len(next(iter(raw.values()))[1])
        t = np.arange(n) / cmap.time.sample_rate_hz
    return _assemble(src, t, raw, {"channel_map": cmap.model_dump()})


def _mapped_time(src, cmap: ChannelMap, get, n):
    if cmap.time.channel is None:
        return None
    t = _finite(src, cmap.time.channel, get(cmap.time.channel)) * UNITS["time"][cmap.time.unit]
    return _time_grid(src, cmap.time.channel, t)


def _convert(src: str, ch: str, arr: np.ndarray, spec: ChannelSpec) -> np.ndarray:
    arr = _finite(src, ch, arr)
    return (spec.gain * arr + spec.offset) * UNITS[SIGNALS[spec.signal][0]][spec.unit]


def _read_tdms(path: Path, cmap: ChannelMap | None, allow_truncated: bool = False
               ) -> Recording:
    import io
    import warnings

    from nptdms import TdmsFile

    src = str(path)
    with path.open("rb") as fh:  # every TDMS segment starts with the tag "TDSm"
        if fh.read(4) != b"TDSm":
            raise RecordingError(f"{path}: not a readable TDMS file (no TDSm lead-in)")
    size, complete = path.stat().st_size, tdms_complete_size(path)
    source = path
    if complete < size:
        if complete == 0 or not allow_truncated:
            raise RecordingError(
                f"{path}: cut mid-write: its last segment is incomplete ({size - complete} "
                f"of {size} bytes)" + ("; no complete segment to read" if complete == 0 else
                                       "; to use the complete segments, pass "
                                       "--allow-truncated"))
        with path.open("rb") as fh:
            source = io.BytesIO(fh.read(complete))
        warnings.warn(f"{path}: cut mid-write; read its complete segments ({complete} of "
                      f"{size} bytes), the incomplete last segment is dropped",
                      TruncatedRecordingWarning, stacklevel=3)
    try:
        with warnings.catch_warnings():  # npTDMS's own note on a short file: said above
            warnings.simplefilter("ignore")
            f = TdmsFile.read(source)
    except Exception as e:  # npTDMS raises ValueError/struct.error/... on a broken file
        raise RecordingError(f"{path}: not a readable TDMS file: {e}") from None
    groups = {g.name: g for g in f.groups()}

    def channel(group: str | None, name: str):
        cand = [groups[group]] if group is not None and group in groups else (
            [] if group is not None else list(groups.values()))
        if group is not None and group not in groups:
            raise RecordingError(f"{src}: channel {name!r}: group {group!r} not in the file "
                                 f"(groups: {', '.join(groups)})")
        hits = [g[name] for g in cand if name in [c.name for c in g.channels()]]
        if not hits:
            raise RecordingError(f"{src}: channel {name!r} not found"
                                 + (f" in group {group!r}" if group else ""))
        if len(hits) > 1:
            raise RecordingError(f"{src}: channel {name!r} is in several groups; "
                                 "give its group in the channel map")
        return hits[0]

    if cmap is not None:
        first = None
        raw = {}
        for ch, spec in cmap.channels.items():
            c = channel(spec.group or cmap.group, ch)
            first = first or c
            raw[spec.signal] = (ch, _convert(src, ch, c[:], spec))
        if cmap.time.channel is not None:
            tc = channel(cmap.time.group or cmap.group, cmap.time.channel)
            t = _time_grid(src, cmap.time.channel,
                           _finite(src, cmap.time.channel, tc[:])
                           * UNITS["time"][cmap.time.unit])
        else:
            t = np.arange(len(first)) / cmap.time.sample_rate_hz
        return _assemble(src, t, raw, {"channel_map": cmap.model_dump()})

    # the runtime's own layout: groups system / measurements / commands / estimates
    if "measurements" not in groups or "commands" not in groups:
        raise RecordingError(f"{src}: not a hydraulic_ftc runtime recording (needs groups "
                             f"'measurements' and 'commands'; has {', '.join(groups)}); "
                             "for a foreign file give a channel map")
    by_name = {}
    for g in ("system", "measurements", "commands"):
        if g in groups:
            for c in groups[g].channels():
                by_name.setdefault(c.name, c)
    tname = next((n for n in _TIME_NAMES if n in by_name), None)
    if tname is not None:
        t = _time_grid(src, tname, _finite(src, tname, by_name[tname][:])
                       * UNITS["time"][by_name[tname].properties.get("unit_string", "s")
                                       or "s"])
    else:
        c0 = next(iter(groups["measurements"].channels()), None)
        inc = c0.properties.get("wf_increment") if c0 is not None else None
        if not inc:
            raise RecordingError(f"{src}: no time channel ('t' in group system) and no "
                                 "wf_increment property")
        t = np.arange(len(c0)) * float(inc)
    raw = {}
    for name, options in _own_names(by_name).items():
        col = next((c for c in options if c in by_name), None)
        if col is None:
            continue
        c = by_name[col]
        unit = c.properties.get("unit_string")
        raw[name] = (col, _finite(src, col, c[:]) * _unit_factor(src, col, name, unit))
    meta = {k: v for k, v in f.properties.items() if isinstance(v, (str, int, float))}
    return _assemble(src, t, raw, meta)
