"""Typed configuration: frozen dataclasses filled from TOML tables, strictly.

Unknown or missing keys, wrong types and out-of-range values raise ConfigError with one line that
names the file, the dotted key and what was expected. Dataclass fields declare their check in
``metadata={"check": ...}``; nested dataclasses are nested TOML tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any


class UserError(ValueError):
    """Bad input from the user (a file, a flag, a packet): the CLI prints its one line and exits 2."""


class ConfigError(UserError):
    """A configuration value is missing, unknown, mistyped or out of range."""


FLOAT32_MAX, FLOAT32_TINY = 3.4028234e38, 1.1754944e-38


def real_number(v: Any, finite: bool = True) -> bool:
    """A real number as JSON, TOML or argparse gives one: int or float, not a bool (with ``finite``:
    not NaN or inf either)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and (not finite or math.isfinite(v))


def float32_safe(v: float) -> bool:
    """Finite and unchanged in kind on the device: no overflow to inf, no underflow to 0 (float32)."""
    return math.isfinite(v) and abs(v) <= FLOAT32_MAX and (v == 0 or abs(v) >= FLOAT32_TINY)


def finite_float(text: str) -> float:
    """argparse type of a float flag: a finite number ("nan" and "inf" parse as floats but set nothing)."""
    value = float(text)  # a ValueError: argparse's "invalid finite_float value"
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive(v: Any) -> str | None:
    return None if all(x > 0 for x in _flat(v)) else "a positive number"


def non_negative(v: Any) -> str | None:
    return None if all(x >= 0 for x in _flat(v)) else "a number >= 0"


def unit_interval(v: Any) -> str | None:
    return None if all(0 <= x <= 1 for x in _flat(v)) else "a number in [0, 1]"


def below_one(v: Any) -> str | None:
    return None if all(0 <= x < 1 for x in _flat(v)) else "a number in [0, 1), 1 excluded"


def open_unit_interval(v: Any) -> str | None:
    return None if all(0 < x < 1 for x in _flat(v)) else "a number in (0, 1), both ends excluded"


def discount_factor(v: Any) -> str | None:
    return None if all(0 < x <= 1 for x in _flat(v)) else "a number in (0, 1], 0 excluded"


def _flat(v: Any) -> tuple:
    return tuple(v) if isinstance(v, tuple) else (v,)


def check(fn, doc: str = "") -> dict:
    """Field metadata: ``field(metadata=check(positive))``."""
    return {"check": fn, "doc": doc}


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:  # checked by the dataclass itself (__post_init__)
        return value
    if origin is dict:
        key_type, value_type = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return {_convert(k, key_type, where): _convert(v, value_type, f"{where}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):  # already built (and checked) by its own loader
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return from_dict(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not float32_safe(value):
            raise ConfigError(
                f"{where}: expected a finite number that float32 holds (0 or 1.2e-38 to 3.4e38 in size), got {value!r}"
            )
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if not -(2**31) <= value < 2**31:
            raise ConfigError(f"{where}: expected an integer that int32 holds, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def from_dict(cls: type, data: dict, where: str) -> Any:
    """Build dataclass ``cls`` from ``data``; ``where`` prefixes every error (file: section)."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key; expected one of {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{where}.{name}"
        if name not in data:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise ConfigError(f"{key}: missing; expected {_describe(hints[name])}")
        value = _convert(data[name], hints[name], key)
        fn = f.metadata.get("check")
        problem = fn(value) if fn else None
        if problem:
            raise ConfigError(f"{key} = {data[name]!r}: expected {problem}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ValueError as err:  # cross-field checks in __post_init__ name their own keys
        raise ConfigError(f"{where}.{err}") from None


def _describe(tp: Any) -> str:
    if dataclasses.is_dataclass(tp):
        return "a table"
    if typing.get_origin(tp) is tuple:
        return "a list"
    if typing.get_origin(tp) is dict:
        return "a table"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(tp, str(tp))


def load_toml(path: Path, _seen: tuple = ()) -> dict:
    """A TOML file's tree. ``extends = "OTHER.toml"`` (a path beside it) takes that file's tree and
    lays this one's tables over it, key by key (a scene that differs from another in a few values)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from None
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base.endswith(".toml"):
        raise ConfigError(f"{path}: extends = {base!r}; expected the name of a .toml file beside it")
    if path.resolve() in _seen:
        raise ConfigError(f"{path}: extends itself through {', '.join(p.name for p in _seen)}; expected no cycle")
    return _merged(load_toml(path.parent / base, (*_seen, path.resolve())), data)


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b=value`` -> (["a", "b"], value) with the value parsed as a TOML value (bare words are strings)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key=value, e.g. simulation.substeps=20")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip().split("."), value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Return a copy of the TOML tree with ``key=value`` overrides applied (unknown keys are caught
    later by from_dict, with their full dotted name)."""
    import copy

    out = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {text!r}: {part} is not a table")
        node[path[-1]] = value
    return out
