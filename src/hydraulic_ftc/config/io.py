"""Channel map of the bench's I/O (optional ``[io]`` section of the bench file).

A raw channel value (a voltage at the I/O board, or the number an I/O gateway sends) becomes
an engineering value in SI by ``value = gain * raw + offset``; a valve command in [-1, 1]
becomes a voltage by ``raw = full_scale_v * u + offset_v``. The defaults describe ±10 V
inputs: position ±200 mm, velocity ±1 m/s, pressures 0-10 V for 0-250 bar (valid from
-0.5 V: noise around 0 bar gauge); valves ±10 V (the MOOG D633's command range, app. E.1.1).
The virtual bench uses its own bench file's map to turn its SI measurements into raw
values, the runtime its own to turn them back.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class InputChannel(_Strict):
    """One analogue input: engineering value [SI] = gain * raw [V] + offset."""

    gain: float = Field(description="SI units per raw unit (e.g. Pa/V)")
    offset: float = Field(default=0.0, description="SI value at raw = 0")
    raw_min_v: float = Field(default=-10.0, description="lowest valid raw value [V]")
    raw_max_v: float = Field(default=10.0, description="highest valid raw value [V]")

    @model_validator(mode="after")
    def _check(self) -> InputChannel:
        if self.gain == 0.0:
            raise ValueError("gain must not be zero")
        if self.raw_max_v <= self.raw_min_v:
            raise ValueError("raw_max_v must be above raw_min_v")
        return self


class ValveOutput(_Strict):
    """One analogue output: raw [V] = full_scale_v * u + offset_v, u in [-1, 1]."""

    full_scale_v: float = Field(default=10.0, gt=0, le=100, description="|u| = 1 [V]")
    offset_v: float = Field(default=0.0, description="null offset [V]")


_PRESSURE = {"gain": 25e5, "raw_min_v": -0.5, "raw_max_v": 10.0}  # 0-10 V = 0-250 bar


class IoMap(_Strict):
    """The eight sensor inputs (order of ``physics.indices.MEAS_NAMES``) and two outputs."""

    x_meas: InputChannel = InputChannel(gain=0.02)
    v_meas: InputChannel = InputChannel(gain=0.1)
    p1_meas: InputChannel = InputChannel(**_PRESSURE)
    p2_meas: InputChannel = InputChannel(**_PRESSURE)
    p3_meas: InputChannel = InputChannel(**_PRESSURE)
    p4_meas: InputChannel = InputChannel(**_PRESSURE)
    ps_meas: InputChannel = InputChannel(**_PRESSURE)
    pt_meas: InputChannel = InputChannel(**_PRESSURE)
    valve_test: ValveOutput = ValveOutput()
    valve_load: ValveOutput = ValveOutput()
