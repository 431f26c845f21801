"""The strict typed config loader (core/config.py): tables of any key (dict fields), values checked
by the dataclass itself (Any), already-built nested configs, overrides, and one-line errors."""

from dataclasses import dataclass, field
from typing import Any

import pytest

from wpcanode.core.config import ConfigError, UserError, apply_overrides, check, from_dict, positive


@dataclass(frozen=True)
class Inner:
    gain: float = field(metadata=check(positive))


@dataclass(frozen=True)
class Outer:
    inner: Inner
    weights: dict[str, float] = field(default_factory=dict)
    free: dict[str, Any] = field(default_factory=dict)
    pairs: tuple[tuple[float, float], ...] = ()


def test_tables_nested_configs_and_free_values():
    cfg = from_dict(
        Outer,
        {"inner": {"gain": 2}, "weights": {"a": 1, "b": 0.5}, "free": {"x": [1, 2]}, "pairs": [[0, 1], [2, 3]]},
        "f.toml",
    )
    assert (
        cfg.inner.gain == 2.0
        and cfg.weights == {"a": 1.0, "b": 0.5}
        and cfg.free == {"x": [1, 2]}
        and cfg.pairs == ((0.0, 1.0), (2.0, 3.0))
    )
    assert from_dict(Outer, {"inner": Inner(3.0)}, "f.toml").inner == Inner(
        3.0
    )  # built by its own loader: taken as it is


@pytest.mark.parametrize(
    "data, match",
    [
        ({"inner": {"gain": -1}}, r"f.toml.inner.gain = -1: expected a positive number"),
        ({"inner": {"gain": 1}, "weights": {"a": "x"}}, r"f.toml.weights.a: expected a number, got 'x'"),
        ({"inner": {"gain": 1}, "weights": [1, 2]}, r"f.toml.weights: expected a table"),
        ({"inner": {"gain": 1}, "pairs": [[0, 1, 2]]}, r"f.toml.pairs\[0\]: expected a list of 2 values, got 3"),
        ({"inner": {"gain": 1}, "extra": 1}, r"f.toml.extra: unknown key; expected one of inner, weights, free, pairs"),
        ({}, r"f.toml.inner: missing; expected a table"),
    ],
)
def test_bad_values_are_one_line(data, match):
    with pytest.raises(ConfigError, match=match) as err:
        from_dict(Outer, data, "f.toml")
    assert "\n" not in str(err.value) and isinstance(err.value, UserError)


def test_overrides_reach_nested_tables():
    data = apply_overrides({"inner": {"gain": 1}}, ["inner.gain=4", "weights.c=2.5", "free.mode=fast"])
    cfg = from_dict(Outer, data, "f.toml")
    assert cfg.inner.gain == 4.0 and cfg.weights == {"c": 2.5} and cfg.free == {"mode": "fast"}
    with pytest.raises(ConfigError, match="expected key=value"):
        apply_overrides({}, ["inner.gain"])


def test_a_toml_file_extends_another(tmp_path):
    """extends = "base.toml": the base's tree with this file's tables laid over it, key by key; a
    cycle is one line."""
    from wpcanode.core.config import load_toml

    (tmp_path / "base.toml").write_text("a = 1\n[t]\nx = 1\ny = 2\n[u]\nz = 3\n")
    (tmp_path / "child.toml").write_text('extends = "base.toml"\n[t]\ny = 20\nw = 4\n')
    assert load_toml(tmp_path / "child.toml") == {"a": 1, "t": {"x": 1, "y": 20, "w": 4}, "u": {"z": 3}}
    (tmp_path / "loop.toml").write_text('extends = "loop.toml"\n')
    with pytest.raises(ConfigError, match="extends itself"):
        load_toml(tmp_path / "loop.toml")
    (tmp_path / "bad.toml").write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="expected the name of a .toml file beside it"):
        load_toml(tmp_path / "bad.toml")
