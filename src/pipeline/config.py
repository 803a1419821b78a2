"""Loading params.yaml sections into frozen dataclasses, with one-line errors.

Each stage declares a frozen dataclass whose fields are its params keys, each documented by
a docstring under it (as cleanrl's ``Args``). :func:`load_section` reads the section, rejects
unknown keys, fills defaults, coerces YAML scalars to the field types and runs the class's
``validate`` method; any problem becomes an :class:`~pipeline.errors.InputError` naming
``params.yaml`` and the key. No config object builds runtime objects.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.errors import InputError

T = TypeVar("T")


def read_params(path: str | Path) -> dict[str, Any]:
    """The whole params file as a dict; a missing or unparsable file is an InputError."""
    p = Path(path)
    if not p.is_file():
        raise InputError("params file not found", p)
    try:
        data = yaml.load(p.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise InputError(f"not valid YAML ({str(exc).splitlines()[0]})", p) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError("top level must be a mapping of sections", p)
    return data


def _coerce(value: Any, kind: Any, where: str) -> Any:
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], where)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"{where} must be finite, got {value!r}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is dict:
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be a mapping, got {value!r}")
        return {
            _coerce(k, args[0], f"{where} key"): _coerce(v, args[1], f"{where}.{k}") for k, v in value.items()
        }
    if kind is Any:
        return value
    raise TypeError(f"unsupported config field type {kind!r} at {where}")


def from_mapping(cls: type[T], section: dict[str, Any] | None, name: str, source: str | Path) -> T:
    """Build and validate the dataclass ``cls`` from a params section."""
    section = {} if section is None else section
    if not isinstance(section, dict):
        raise InputError(f"section '{name}' must be a mapping", source)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise InputError(f"unknown key '{name}.{unknown[0]}' (known: {', '.join(fields)})", source)
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    try:
        for key, field in fields.items():
            if key in section:
                kwargs[key] = _coerce(section[key], hints[key], f"{name}.{key}")
            elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
                raise ValueError(f"{name}.{key} is required")
        obj = cls(**kwargs)
        validate = getattr(obj, "validate", None)
        if validate is not None:
            validate()
    except ValueError as exc:
        raise InputError(str(exc), source) from None
    return obj


def load_section(params_path: str | Path, name: str, cls: type[T]) -> T:
    """Read section ``name`` of the params file into the frozen dataclass ``cls``."""
    return from_mapping(cls, read_params(params_path).get(name), name, params_path)


def check_range(where: str, value: float, lo: float | None = None, hi: float | None = None) -> None:
    """Raise ValueError unless ``lo <= value <= hi`` (either bound may be open)."""
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        span = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise ValueError(f"{where} = {value} is out of range {span}")


def as_dict(config: Any) -> dict[str, Any]:
    """The config as a plain dict (for MLflow params and metadata files)."""
    return dataclasses.asdict(config)
