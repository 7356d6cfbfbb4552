"""Time profiles of faults and emulated parameters, compiled to arrays for the kernel.

A profile is data (TOML)::

    {kind = "constant", value = 6500}
    {kind = "step", times = [10, 30], values = [6500, 8000, 6500]}   # piecewise constant
    {kind = "ramp", t0 = 10, t1 = 20, v0 = 0, v1 = 9}                  # held outside [t0, t1]
    {kind = "piecewise", times = [0, 10, 20], values = [0, 5, 0]}    # linear, held at ends
    {kind = "sine", offset = 0.01, amplitude = 0.005, frequency_hz = 0.1, phase_deg = 0}
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class _P(BaseModel):
    # strict: no string conversion, no NaN / infinity (a NaN step time never happens)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class Constant(_P):
    kind: Literal["constant"]
    value: float

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.full_like(t, self.value, dtype=float)


class Step(_P):
    kind: Literal["step"]
    times: list[float] = Field(min_length=1)
    values: list[float] = Field(min_length=2)

    @model_validator(mode="after")
    def _check(self) -> Step:
        if len(self.values) != len(self.times) + 1:
            raise ValueError("step: values needs one more entry than times")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("step: times must be strictly increasing")
        return self

    def sample(self, t: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(np.asarray(self.times), t, side="right")
        return np.asarray(self.values, dtype=float)[idx]


class Ramp(_P):
    kind: Literal["ramp"]
    t0: float
    t1: float
    v0: float
    v1: float

    @model_validator(mode="after")
    def _check(self) -> Ramp:
        if not self.t1 > self.t0:
            raise ValueError("ramp: t1 must be after t0")
        return self

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, [self.t0, self.t1], [self.v0, self.v1])


class Piecewise(_P):
    kind: Literal["piecewise"]
    times: list[float] = Field(min_length=2)
    values: list[float] = Field(min_length=2)

    @model_validator(mode="after")
    def _check(self) -> Piecewise:
        if len(self.values) != len(self.times):
            raise ValueError("piecewise: times and values must have the same length")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("piecewise: times must be strictly increasing")
        return self

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.times, self.values)


class Sine(_P):
    kind: Literal["sine"]
    offset: float = 0.0
    amplitude: float
    frequency_hz: float = Field(gt=0)
    phase_deg: float = 0.0
    t0: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        arg = 2 * math.pi * self.frequency_hz * (t - self.t0) + math.radians(self.phase_deg)
        out = self.offset + self.amplitude * np.sin(arg)
        return np.where(t >= self.t0, out, self.offset + self.amplitude
                        * math.sin(math.radians(self.phase_deg)))


Profile = Annotated[Constant | Step | Ramp | Piecewise | Sine, Field(discriminator="kind")]


def sample(profile: Constant | Step | Ramp | Piecewise | Sine | float | None, t: np.ndarray,
           default: float = 0.0) -> np.ndarray:
    """Array of the profile on the time grid ``t`` (a plain number is a constant)."""
    if profile is None:
        return np.full_like(t, default, dtype=float)
    if isinstance(profile, (int, float)):
        return np.full_like(t, float(profile), dtype=float)
    return profile.sample(t)
