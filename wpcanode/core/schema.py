"""Fields of JSON documents read back from files (dataset manifests, resume states): each field's
type and range checked before anything uses it, and a mismatch answered with one line that names
the file, the field and what was expected. A field is a pair (predicate, what was expected)."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from .config import real_number

Field = tuple[Callable[[Any], bool], str]
MISSING = object()


def is_int(v: Any) -> bool:
    """An integer as JSON gives one (not a bool)."""
    return isinstance(v, int) and not isinstance(v, bool)


def integer(lo: int | None = None, hi: int | None = None) -> Field:
    """An integer in [lo, hi] (either end open when None)."""
    ok = lambda v: is_int(v) and (lo is None or v >= lo) and (hi is None or v <= hi)  # noqa: E731
    if lo is not None and hi is not None:
        return ok, f"an integer in [{lo}, {hi}]"
    return ok, "an integer" + (f" >= {lo}" if lo is not None else f" <= {hi}" if hi is not None else "")


def number(lo: float | None = None) -> Field:
    """A finite number (>= lo when given)."""
    return (lambda v: real_number(v) and (lo is None or v >= lo)), "a finite number" + (
        f" >= {lo:g}" if lo is not None else ""
    )


BOOLEAN: Field = (lambda v: isinstance(v, bool), "true or false")
SHA256: Field = (
    lambda v: isinstance(v, str) and re.fullmatch("[0-9a-f]{64}", v) is not None,
    "64 lowercase hex digits",
)
TABLE: Field = (lambda v: isinstance(v, dict), "a table")


def exactly(value: Any) -> Field:
    return (lambda v: v == value and type(v) is type(value)), repr(value)


def optional(field: Field) -> Field:
    """``field`` or null."""
    return (lambda v: v is None or field[0](v)), f"null or {field[1]}"


def list_of(field: Field, length: int | None = None) -> Field:
    """A list whose every item is ``field`` (of ``length`` items when given)."""
    ok = lambda v: isinstance(v, list) and (length is None or len(v) == length) and all(map(field[0], v))  # noqa: E731
    return ok, (f"a list of {length}" if length is not None else "a list of") + f" items, each {field[1]}"


def short(v: Any, limit: int = 60) -> str:
    """A value's repr, cut to ``limit`` characters (a line, not a dump of a whole list)."""
    text = "missing" if v is MISSING else repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_fields(doc: Any, spec: dict[str, Field], where: str, error: type[Exception], advice: str = "") -> None:
    """``error`` naming the first field of ``doc`` (a JSON object) that is not what ``spec`` says."""
    if not isinstance(doc, dict):
        raise error(f"{where} = {short(doc)}; expected a table{advice}")
    for key, (ok, what) in spec.items():
        value = doc.get(key, MISSING)
        if value is MISSING or not ok(value):
            raise error(f"{where}: {key} = {short(value)}; expected {what}{advice}")
