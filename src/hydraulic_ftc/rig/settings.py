"""Typed settings of the runtime (limits of the error latch, timing, start/stop, links).

Loaded from an optional TOML file (``hftc rig run --settings FILE``); every field has a
default, unknown keys are refused with the field's name. Engineering units in the names.
The thesis's settings (E.1.2) are the defaults where it gives them (trip at once above
10 V); the timing thresholds are set for a shared VM, whose scheduler stalls a process for
up to ~10 ms now and then (docs/rig.md, bench/results.json): on a real-time OS use e.g.
``late_window_max = 1``, ``lost_periods_max = 3``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hydraulic_ftc.config.loader import load_model


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Limits(_Strict):
    """Trip conditions of the error latch (E.1.2)."""

    command_limit_v: float = Field(10.0, gt=0, description="|computed command| limit [V]")
    command_limit_samples: int = Field(
        20, ge=1, description="consecutive samples beyond the limit before the latch trips "
                              "(the thesis: 1; a VM stall makes the IARC correct hard for a "
                              "few ms, the valve saturates meanwhile)")
    soft_stroke_mm: tuple[float, float] = Field(
        (-190.0, 190.0), description="measured position must stay inside [mm]")
    pressure_limit_bar: float = Field(230.0, gt=0, description="any measured pressure [bar]")
    frozen_samples: int = Field(
        250, ge=0, description="a sensor unchanged this many samples while running is frozen "
                               "(0: check off; off too when the virtual bench has no noise)")
    frozen_channels: tuple[str, ...] = Field(
        ("x_meas", "p1_meas", "p2_meas", "p3_meas", "p4_meas"),
        description="channels checked for freezing")
    late_window_samples: int = Field(1000, ge=1, description="window of the late count")
    late_window_max: int = Field(
        100, ge=0, description="finished-late samples allowed in the window")
    late_trip_ms: float = Field(
        100.0, gt=0, description="one sample starting this late trips at once [ms]")
    lost_periods_max: int = Field(
        20, ge=1, description="periods without a new measurement before the latch trips")
    min_supply_bar: float = Field(
        50.0, ge=0, description="measured supply pressure needed to arm / start [bar]")
    start_tolerance_mm: float = Field(
        5.0, gt=0, description="|x - first trajectory point| allowed when it begins [mm]")


class Timing(_Strict):
    spin_us: float = Field(150.0, ge=0, le=2000, description="busy-wait before each deadline")
    cpu: int | None = Field(None, ge=0, description="pin the loop to this CPU (if allowed)")
    fifo_priority: int | None = Field(
        50, ge=1, le=99, description="SCHED_FIFO priority, tried; refused -> SCHED_OTHER, "
                                     "reported (None: do not try)")
    gil_switch_interval_us: float = Field(200.0, gt=0, description="sys.setswitchinterval")


class StartStop(_Strict):
    approach_speed_mm_s: float = Field(
        10.0, gt=0, description="peak speed of the move to the first trajectory point")
    approach_min_s: float = Field(1.0, gt=0, description="shortest approach move [s]")
    dwell_s: float = Field(0.5, ge=0, description="hold at the first point before it starts")
    stop_hold_s: float = Field(1.0, ge=0, description="stop: hold position, then 0 V")
    safe_command_v: tuple[float, float] = Field(
        (0.0, 0.0), description="valve voltages in the fault and idle states [V]")


class Link(_Strict):
    bench_host: str = "127.0.0.1"
    bench_port: int = Field(47010, ge=1, le=65535)
    listen_host: str = "127.0.0.1"
    listen_port: int = Field(47011, ge=1, le=65535)
    first_measurement_timeout_s: float = Field(5.0, gt=0)


class Recording(_Strict):
    ring_seconds: float = Field(
        30.0, ge=2, le=300, allow_inf_nan=False,
        description="ring buffer length [s of samples] (shared memory, ~0.9 MB per s; the "
                    "writer drains it every flush_s, so a few seconds would do)")
    max_mb: float = Field(
        4000.0, gt=0, allow_inf_nan=False,
        description="recording.tdms + recording.parquet together at most [MB]; reaching it "
                    "latches (\"recording limit\") and stops writing")
    min_free_mb: float = Field(
        500.0, ge=0, allow_inf_nan=False,
        description="free space to keep on the recording's file system [MB]: checked at "
                    "start (error) and before each block (latches \"disk space\")")
    flush_s: float = Field(0.25, gt=0, description="writer wake-up period [s]")
    tdms: bool = True
    parquet: bool = True
    writer: Literal["process", "thread"] = Field(
        "process", description="where the ring is written to the files: a writer process "
                               "(never holds the loop's GIL) or a thread of the runtime")


class Disturbance(_Strict):
    """What the runtime does while the measurements do not describe the controlled plant
    (beyond the thesis; docs/rig.md "Estimator pause")."""

    estimator_pause_s: float = Field(
        0.5, ge=0, le=60, allow_inf_nan=False,
        description="the IARC's estimates are held while the bench reports its watchdog "
                    "(valves shut) or a stall, or after gap_periods without a measurement, "
                    "and for this long after [s]; 0: off (the estimator sees everything)")
    gap_periods: int = Field(
        3, ge=1, description="periods without a new measurement that count as a gap")


class RigSettings(_Strict):
    limits: Limits = Limits()
    disturbance: Disturbance = Disturbance()
    timing: Timing = Timing()
    start_stop: StartStop = StartStop()
    link: Link = Link()
    recording: Recording = Recording()

    @model_validator(mode="after")
    def _channels_known(self) -> RigSettings:
        from hydraulic_ftc.physics.indices import MEAS_NAMES

        bad = [c for c in self.limits.frozen_channels if c not in MEAS_NAMES]
        if bad:
            raise ValueError(f"limits.frozen_channels: unknown {bad}; known: {MEAS_NAMES}")
        lo, hi = self.limits.soft_stroke_mm
        if not lo < hi:
            raise ValueError("limits.soft_stroke_mm: lower limit must be below the upper")
        return self


def load_settings(path: str | Path | None = None) -> RigSettings:
    return RigSettings() if path is None else load_model(RigSettings, path)
