"""TOML loading with errors that name the offending field."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from hydraulic_ftc.config.bench import Bench
from hydraulic_ftc.errors import ConfigError

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
DEFAULT_BENCH = DATA_DIR / "aau_bench.toml"

M = TypeVar("M", bound=BaseModel)


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: ``source: field.path: message``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "missing":
            msg = "required field is missing"
        elif e["type"] == "extra_forbidden":
            msg = "unknown field (not part of the schema)"
        lines.append(f"{source}: {loc}: {msg}")
    return "\n".join(lines)


def validate_dict(model: type[M], data: dict, source: str = "<dict>") -> M:
    """Validate ``data`` against ``model``; raise :class:`ConfigError` naming each field."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def is_path(name_or_path: str | Path) -> bool:
    """The rule for preset / scenario arguments: a *path* has a suffix (``x.toml``) or a
    folder separator (``./x``, ``dir/x``); anything else is the *name* of a shipped preset,
    even if a file or folder of that name exists in the working directory."""
    if isinstance(name_or_path, Path):
        return True
    s = str(name_or_path)
    return "/" in s or "\\" in s or Path(s).suffix != ""


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: file not found" + (" (it is a folder)" if path.is_dir()
                                                       else ""))
    try:
        with path.open("rb") as fh:
            data = fh.read()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start}): TOML files must be "
                          "UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def load_model(model: type[M], path: str | Path) -> M:
    return validate_dict(model, read_toml(path), source=str(path))


def load_bench(path: str | Path | None = None) -> Bench:
    """Load a bench file (default: the AAU bench shipped with the package)."""
    return load_model(Bench, DEFAULT_BENCH if path is None else path)


def bench_with(bench: Bench, **sections: dict) -> Bench:
    """A copy of ``bench`` with some fields of its sections replaced, re-validated.

    ``bench_with(b, leakage={"internal_area_mm2": 1.0})``
    """
    data = bench.model_dump()
    for section, values in sections.items():
        if section not in data:
            raise ConfigError(f"unknown bench section {section!r}")
        if isinstance(data[section], dict):
            data[section].update(values)
        else:
            data[section] = values
    return validate_dict(Bench, data, source="bench override")
