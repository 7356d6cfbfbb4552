"""Declarative layout of flat state / parameter / scratch arrays (ARCHITECTURE principle 11).

A :class:`Layout` is a table of :class:`Field` (name, size, unit, description, kind). From
it come the offsets the compiled code uses (module-level integer constants, which numba
folds), the total size, and named views of an array for recording, checkpoints and display::

    STATE = Layout("iarc_state", [Field("theta", 7, "SI", "theta_hat used by the law"), ...])
    S_THETA = STATE.offset("theta")           # in the compiled step: cs[S_THETA:S_THETA + 7]
    STATE.view(cs, "theta")                   # the same slice, by name (Python side)
    STATE.as_dict(cs)                         # {name: copy}, e.g. for a checkpoint
    STATE.column_names()                      # theta[0], ..., one per element

Fields of kind ``"int64"`` are declared integers stored in the float64 array through an
int64 view (``size`` counts float64 slots); :meth:`Layout.view` returns them as int64.
A nested layout (``Field(..., sub=OTHER)``) places a whole block, e.g. the estimator's state
inside the IARC's; :meth:`Layout.flat_fields` lists every leaf with its absolute offset.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hydraulic_ftc.errors import HftcError

KINDS = ("float64", "int64")


@dataclass(frozen=True)
class Field:
    """One named block of a flat array: ``size`` float64 slots with a unit."""

    name: str
    size: int
    unit: str
    description: str = ""
    kind: str = "float64"
    sub: Layout | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"field {self.name!r}: kind must be one of {KINDS}")
        if self.sub is not None and self.sub.size != self.size:
            raise ValueError(f"field {self.name!r}: size {self.size} != sub-layout "
                             f"size {self.sub.size}")
        if self.size < 0:
            raise ValueError(f"field {self.name!r}: size must be >= 0")


class Layout:
    """Offsets, sizes and named views of a flat float64 array, generated from its fields."""

    def __init__(self, name: str, fields: Iterable[Field]):
        self.name = name
        self.fields: tuple[Field, ...] = tuple(fields)
        self._off: dict[str, int] = {}
        o = 0
        for f in self.fields:
            if f.name in self._off:
                raise ValueError(f"layout {name!r}: duplicate field {f.name!r}")
            self._off[f.name] = o
            o += f.size
        self.size = o

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {len(self.fields)} fields, size {self.size})"

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"layout {self.name!r} has no field {name!r}; fields: "
                       f"{', '.join(self.names())}")

    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def offset(self, name: str) -> int:
        """Offset of field ``name``; ``"a.b"`` reaches into a nested layout."""
        head, _, rest = name.partition(".")
        if head not in self._off:
            self.field(head)  # raises with the list of names
        o = self._off[head]
        if rest:
            sub = self.field(head).sub
            if sub is None:
                raise KeyError(f"field {head!r} of {self.name!r} has no sub-fields")
            o += sub.offset(rest)
        return o

    def slice(self, name: str) -> slice:
        o = self.offset(name)
        return slice(o, o + self._leaf(name).size)

    def _leaf(self, name: str) -> Field:
        head, _, rest = name.partition(".")
        f = self.field(head)
        return f.sub._leaf(rest) if rest else f

    def zeros(self) -> np.ndarray:
        return np.zeros(self.size)

    def check(self, arr: np.ndarray, what: str | None = None) -> None:
        """Raise HftcError unless ``arr`` is a 1-D float64 array of this layout's size."""
        label = what or self.name
        if not isinstance(arr, np.ndarray) or arr.dtype != np.float64 or arr.ndim != 1:
            raise HftcError(f"{label}: expected a 1-D float64 array")
        if arr.shape[0] != self.size:
            raise HftcError(f"{label}: expected {self.size} values ({self.name}), "
                            f"got {arr.shape[0]}")

    def view(self, arr: np.ndarray, name: str) -> np.ndarray:
        """The slice of ``arr`` holding field ``name`` (a view; int64 fields as int64)."""
        v = arr[self.slice(name)]
        return v.view(np.int64) if self._leaf(name).kind == "int64" else v

    def flat_fields(self, prefix: str = "", base: int = 0) -> list[tuple[str, int, Field]]:
        """Every leaf field as (dotted name, absolute offset, field)."""
        out = []
        for f in self.fields:
            o = base + self._off[f.name]
            if f.sub is not None:
                out += f.sub.flat_fields(f"{prefix}{f.name}.", o)
            else:
                out.append((prefix + f.name, o, f))
        return out

    def as_dict(self, arr: np.ndarray) -> dict[str, np.ndarray]:
        """{dotted name: copy of the values} of every leaf field (a checkpoint)."""
        self.check(arr)
        out = {}
        for name, o, f in self.flat_fields():
            v = arr[o:o + f.size]
            out[name] = (v.view(np.int64) if f.kind == "int64" else v).copy()
        return out

    def from_dict(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """Inverse of :meth:`as_dict`: a new array from {dotted name: values}."""
        arr = self.zeros()
        known = {n for n, _, _ in self.flat_fields()}
        unknown = set(values) - known
        if unknown:
            raise HftcError(f"{self.name}: unknown fields {sorted(unknown)}")
        for name, o, f in self.flat_fields():
            if name not in values:
                raise HftcError(f"{self.name}: missing field {name!r}")
            target = arr[o:o + f.size]
            if f.kind == "int64":
                target = target.view(np.int64)
            v = np.asarray(values[name])
            if v.shape != target.shape:
                raise HftcError(f"{self.name}.{name}: expected shape {target.shape}, "
                                f"got {v.shape}")
            target[:] = v
        return arr

    def column_names(self) -> list[str]:
        """One name per float64 slot: ``field`` or ``field[i]`` (dotted for nested)."""
        out = []
        for name, _, f in self.flat_fields():
            out += [name] if f.size == 1 else [f"{name}[{i}]" for i in range(f.size)]
        return out

    def table(self) -> list[dict]:
        """Rows (name, offset, size, unit, kind, description) for docs and displays."""
        return [{"name": n, "offset": o, "size": f.size, "unit": f.unit, "kind": f.kind,
                 "description": f.description} for n, o, f in self.flat_fields()]

    def markdown(self) -> str:
        rows = ["| field | offset | size | unit | kind | description |",
                "|---|---|---|---|---|---|"]
        for r in self.table():
            rows.append(f"| `{r['name']}` | {r['offset']} | {r['size']} | {r['unit']} | "
                        f"{r['kind']} | {r['description']} |")
        return "\n".join(rows)
