"""The procedure schema: field declarations, type and range checks, and the one error format.

Every segment and acceptance field is declared with :func:`spec` (unit, meaning, range), and
every check raises :class:`~rig.errors.ProcedureError` built by
:func:`rig.errors.field_error`: ``<file>: <key path> = <value>: <allowed range or reason>``.
Bad values are refused, never clipped.

Segments validate themselves when they are built, whether a TOML file or Python code builds
them; the file and key path that name the culprit come from :func:`location`, a context the
loader (and the plan checker, for Python procedures) sets around construction.
"""

from __future__ import annotations

import math
import types
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import MISSING, Field, field, fields
from typing import Any, Union, get_args, get_origin, get_type_hints

from rig.errors import ProcedureError, field_error
from rig.inputs import printable, text_problem


class _Missing:
    """Stands for a required key that is absent, in error messages: ``key = (missing)``."""

    def __repr__(self) -> str:
        return "(missing)"


MISSING_VALUE = _Missing()

# Metadata for a text value that may run over several lines (a description): tabs and line breaks
# allowed, other control characters still refused. Any other text is one line (a name).
MULTILINE: Mapping[str, Any] = {"multiline": True}


def spec(
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    default: Any = MISSING,
) -> Any:
    """Declare a procedure field: unit, meaning and allowed range [lo, hi] (lo excluded if lo_open)."""
    md = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    if default is MISSING:
        return field(metadata=md)
    return field(default=default, metadata=md)


def derived(doc: str) -> Any:
    """A field computed from the others (e.g. a sine's duration from cycles and frequency)."""
    return field(init=False, default=0.0, metadata={"doc": doc, "derived": True})


def fail(source: str, key: str, value: object, reason: str) -> ProcedureError:
    """The uniform procedure error (see :func:`rig.errors.field_error`)."""
    return field_error(ProcedureError, source, key, value, reason)  # type: ignore[return-value]


# --- where the object being built comes from -------------------------------------------------

_LOCATION: ContextVar[tuple[str, str] | None] = ContextVar("procedure_location", default=None)


@contextmanager
def location(source: str, prefix: str) -> Iterator[None]:
    """Name the file and key path (``segment[3]``) of the segments built inside this block."""
    token = _LOCATION.set((source, prefix))
    try:
        yield
    finally:
        _LOCATION.reset(token)


def current_location(default_prefix: str) -> tuple[str, str]:
    """(source, key prefix) for errors: set by :func:`location`, else ``<python>`` and the kind."""
    loc = _LOCATION.get()
    return loc if loc is not None else ("<python>", default_prefix)


# --- value checks ------------------------------------------------------------------------------


def _unwrap_optional(ftype: Any) -> tuple[Any, bool]:
    origin = get_origin(ftype)
    if origin is Union or origin is types.UnionType:
        args = [a for a in get_args(ftype) if a is not type(None)]
        if len(args) == 1 and len(get_args(ftype)) == 2:
            return args[0], True
    return ftype, False


def describe_range(md: Mapping[str, Any]) -> str:
    """'> 0 Hz', '>= 0 and <= 0.2 m', 'one of log, linear' ... for docs and messages."""
    unit = md.get("unit") or ""
    u = f" {unit}" if unit else ""
    if md.get("choices"):
        return "one of " + ", ".join(md["choices"])
    lo, hi = md.get("lo"), md.get("hi")
    parts = []
    if lo is not None:
        parts.append(f"{'>' if md.get('lo_open') else '>='} {lo:g}{u}")
    if hi is not None:
        parts.append(f"<= {hi:g}{u}")
    return " and ".join(parts) if parts else "any finite number" + u


def check_value(source: str, key: str, value: Any, ftype: Any, md: Mapping[str, Any]) -> Any:
    """Check one value against its declared type and range; return it (ints kept as given)."""
    inner, optional = _unwrap_optional(ftype)
    if value is None:
        if optional:
            return None
        raise fail(source, key, value, "required")
    if inner is bool:
        if not isinstance(value, bool):
            raise fail(source, key, value, "expected true or false")
        return value
    if inner is str:
        if not isinstance(value, str):
            raise fail(source, key, value, "expected a string")
        problem = text_problem(value, multiline=bool(md.get("multiline")))
        if problem:  # NUL breaks the HDF5 log, an escape sequence the operator's terminal
            raise fail(source, key, value, problem)
        choices = md.get("choices")
        if choices and value not in choices:
            raise fail(source, key, value, "expected one of " + ", ".join(choices))
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail(source, key, value, f"expected an integer ({describe_range(md)})")
    elif inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            unit = md.get("unit") or "no unit"
            raise fail(source, key, value, f"expected a number ({unit})")
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an integer too large for a float
            finite = False
        if not finite:
            raise fail(source, key, value, f"expected a finite number ({describe_range(md)})")
    elif get_origin(inner) is tuple:
        if not isinstance(value, (tuple, list)):
            raise fail(source, key, value, "expected an array")
        (item_type, *_) = get_args(inner) or (Any,)
        return tuple(check_value(source, f"{key}[{i}]", v, item_type, md) for i, v in enumerate(value))
    else:  # pragma: no cover - a schema declaration error, not an input error
        raise TypeError(f"unsupported schema type {ftype!r} for {key}")
    lo, hi = md.get("lo"), md.get("hi")
    if lo is not None and (value < lo or (md.get("lo_open") and value == lo)):
        raise fail(source, key, value, f"allowed {describe_range(md)}")
    if hi is not None and value > hi:
        raise fail(source, key, value, f"allowed {describe_range(md)}")
    return value


def input_fields(cls: type) -> list[Field]:
    """The fields a file may set (not the derived ones)."""
    return [f for f in fields(cls) if f.init]


def required(f: Field) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def validate_fields(obj: Any, source: str, prefix: str) -> None:
    """Check every input field of a dataclass instance against its declaration."""
    hints = get_type_hints(type(obj))
    for f in input_fields(type(obj)):
        check_value(source, f"{prefix}.{f.name}", getattr(obj, f.name), hints[f.name], f.metadata)


def key_part(key: str) -> str:
    """A key as TOML writes it in a dotted path: bare when it can be, quoted otherwise."""
    if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key):
        return key
    return '"' + printable(key.replace("\\", "\\\\")).replace('"', '\\"') + '"'


def check_keys(
    source: str,
    path: str,
    table: Mapping[str, Any],
    known: list[str] | tuple[str, ...],
    what: str,
    derived_keys: Mapping[str, str] | None = None,
) -> None:
    """Refuse keys a table may not hold, naming the ones it may."""
    for key, value in table.items():
        if key in known:
            continue
        key_path = f"{path}.{key_part(key)}" if path else key_part(key)
        if derived_keys and key in derived_keys:
            raise fail(source, key_path, value, f"not settable for {what}: {derived_keys[key]}")
        raise fail(source, key_path, value, f"unknown key for {what} (known: {', '.join(sorted(known))})")


def build(
    cls: type,
    source: str,
    path: str,
    table: Any,
    what: str,
    extra: Mapping[str, Any] | None = None,
    ignore: tuple[str, ...] = (),
) -> Any:
    """Build a dataclass from a TOML table: unknown keys and missing required keys refused.

    ``extra`` supplies values the table may leave out (config-derived defaults); ``ignore``
    names keys consumed elsewhere (``kind``).
    """
    if not isinstance(table, dict):
        raise fail(source, path, table, "expected a table")
    flds = input_fields(cls)
    known = [f.name for f in flds]
    derived_keys = {f.name: f.metadata.get("doc", "derived") for f in fields(cls) if not f.init}
    check_keys(source, path, {k: v for k, v in table.items() if k not in ignore}, known, what, derived_keys)
    kwargs: dict[str, Any] = {}
    for f in flds:
        if f.name in table:
            kwargs[f.name] = table[f.name]
        elif extra and f.name in extra:
            kwargs[f.name] = extra[f.name]
        elif required(f):
            doc = f.metadata.get("doc", "")
            rng = describe_range(f.metadata)
            raise fail(source, f"{path}.{f.name}", MISSING_VALUE, f"required: {doc} ({rng})")
    with location(source, path):
        return cls(**kwargs)


def schema_rows(cls: type) -> list[tuple[str, str, str, str]]:
    """(key, unit, allowed range, meaning) for a segment kind: feeds docs/procedures.md."""
    hints = get_type_hints(cls)
    rows = []
    for f in input_fields(cls):
        md = f.metadata
        inner, optional = _unwrap_optional(hints[f.name])
        rng = (
            "true or false"
            if inner is bool
            else ("text" if inner is str and not md.get("choices") else describe_range(md))
        )
        if inner is int:
            rng = "integer " + rng
        default = "" if required(f) else f" (default {f.default!r})"
        rows.append((f.name, md.get("unit", ""), rng + default, md.get("doc", "")))
    return rows
