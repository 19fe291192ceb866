"""How a configuration key is declared and checked: unit, meaning, allowed range, default.

Every section of the configuration is a frozen dataclass whose fields are declared with
:func:`q`; :func:`build` turns a TOML table into that dataclass, refusing an unknown key, a
missing key, a wrong type, not-a-number, a value out of range or text with control characters,
with a message that names the file that set the value, the key path, the value and the rule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, Field, field, fields, is_dataclass
from typing import Any, get_args, get_origin, get_type_hints

from rig.errors import ConfigError
from rig.inputs import printable, text_problem

MAX_ITEMS = 1000  # entries of any array in a configuration (limit detectors, states)
MAX_TEXT = 1000  # characters of any text value (names, channels, URLs)


def q(
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    default: Any = MISSING,
    key: str | None = None,
) -> Any:
    """Declare a key: unit, meaning, range [lo, hi] (lo excluded when lo_open), choices, default.

    ``key`` (for an array of tables) names the field that identifies an entry, so that an
    overlay can amend, replace or remove it (see rig.config.layers).
    """
    md = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "key": key}
    if default is MISSING:
        return field(metadata=md)
    return field(default=default, metadata=md)


POS: dict[str, Any] = dict(lo=0.0, lo_open=True)  # strictly positive


class Locator:
    """Where each value of a merged configuration came from: (source, key path in that source).

    Paths are the merged key paths (``can.channel``; an entry of an array of tables is
    ``limits.detector[<name>]``); a path not set by any layer is found at its nearest parent,
    else at ``fallback`` (the first layer).
    """

    def __init__(self, fallback: str, origins: Mapping[str, tuple[str, str]] | None = None) -> None:
        self.fallback = fallback
        self.origins: dict[str, tuple[str, str]] = dict(origins or {})

    def __call__(self, path: str) -> tuple[str, str]:
        p = path
        while p:
            hit = self.origins.get(p)
            if hit is not None:
                return hit
            cut = max(p.rfind("."), p.rfind("["))
            p = p[:cut] if cut > 0 else ""
        return self.fallback, path


def shown_key(key: str) -> str:
    """A key as TOML writes it in a dotted path: bare when it can be, quoted and escaped otherwise."""
    if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key):
        return key
    return '"' + printable(key).replace('"', '\\"') + '"'


def shown(value: Any, limit: int = 200) -> str:
    """``repr(value)`` cut to ``limit`` characters (a message must stay readable)."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"<{type(value).__name__} nested too deeply>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _num(x: float) -> str:
    """An integer bound exactly (2147483647), a float one short (1e+08)."""
    return str(x) if isinstance(x, int) else f"{x:g}"


def describe_range(md: Mapping[str, Any]) -> str:
    """'(0, 1e+04]', '[0, 5e+06]', 'rig|vehicle', 'finite' for the schema table."""
    if md.get("choices"):
        return "|".join(md["choices"])
    lo, hi = md.get("lo"), md.get("hi")
    if lo is None and hi is None:
        return "finite"
    return (
        ("(" if md.get("lo_open") else "[")
        + (_num(lo) if lo is not None else "-inf")
        + ", "
        + (_num(hi) if hi is not None else "inf")
        + "]"
    )


def _range_message(md: Mapping[str, Any]) -> str:
    unit = md.get("unit") or ""
    unit_s = f" {unit}" if unit else ""
    lo, hi = md.get("lo"), md.get("hi")
    parts = []
    if lo is not None:
        parts.append(f"{'>' if md.get('lo_open') else '>='} {_num(lo)}{unit_s}")
    if hi is not None:
        parts.append(f"<= {_num(hi)}{unit_s}")
    return "allowed " + " and ".join(parts)


def check_value(locate: Locator, path: str, value: Any, ftype: Any, md: Mapping[str, Any]) -> Any:
    """Check one value against its declared type and range; return it (ints as floats where floats are due)."""

    def refuse(reason: str) -> ConfigError:
        source, where = locate(path)
        return ConfigError(f"{source}: {where} = {shown(value)}: {reason}")

    origin = get_origin(ftype)
    if ftype is bool:
        if not isinstance(value, bool):
            raise refuse("expected true or false")
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise refuse("expected an integer")
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise refuse(f"expected a number ({md.get('unit') or 'no unit'})")
        try:
            value = float(value)
        except OverflowError:
            raise refuse("expected a finite number") from None
        if not math.isfinite(value):
            raise refuse("expected a finite number")
    elif ftype is str:
        if not isinstance(value, str):
            raise refuse("expected a string")
        problem = text_problem(value, max_chars=MAX_TEXT)
        if problem:
            raise refuse(problem)
        choices = md.get("choices")
        if choices and value not in choices:
            raise refuse(f"expected one of {', '.join(choices)}")
        return value
    elif origin is tuple or origin is list:
        if not isinstance(value, list | tuple):
            raise refuse("expected an array")
        if len(value) > MAX_ITEMS:
            raise refuse(f"{len(value)} entries: allowed <= {MAX_ITEMS}")
        (inner, *_) = get_args(ftype) or (Any,)
        if isinstance(inner, type) and is_dataclass(inner):
            name_key = md.get("key")
            items = []
            for i, v in enumerate(value):
                ident = v.get(name_key) if name_key and isinstance(v, dict) else None
                items.append(build(locate, f"{path}[{ident}]" if name_key else f"{path}[{i}]", v, inner))
            return tuple(items)
        return tuple(check_value(locate, f"{path}[{i}]", v, inner, md) for i, v in enumerate(value))
    else:  # pragma: no cover - a schema declaration error, not an input error
        raise TypeError(f"unsupported schema type {ftype!r} for {path}")
    lo, hi = md.get("lo"), md.get("hi")
    if (lo is not None and (value < lo or (md.get("lo_open") and value == lo))) or (hi is not None and value > hi):
        raise refuse(_range_message(md))
    return value


def input_fields(cls: type) -> list[Field[Any]]:
    return [f for f in fields(cls) if f.init]


def has_default(f: Field[Any]) -> bool:
    return f.default is not MISSING or f.default_factory is not MISSING


def build(locate: Locator, path: str, table: Any, cls: type) -> Any:
    """The dataclass ``cls`` from a TOML table at ``path``; every refusal names the file that set the value."""
    if not isinstance(table, dict):
        source, where = locate(path)
        raise ConfigError(f"{source}: {where} = {shown(table)}: expected a table")
    hints = get_type_hints(cls)
    known = {f.name: f for f in input_fields(cls)}
    for key, value in table.items():
        if key not in known:
            source, where = locate(f"{path}.{key}")
            raise ConfigError(f"{source}: {where} = {shown(value)}: unknown key (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, f in known.items():
        key_path = f"{path}.{name}" if path else name
        if name not in table:
            if has_default(f):
                continue
            source, where = locate(path)
            raise ConfigError(f"{source}: {where}.{name}: missing ({f.metadata.get('doc', '')})")
        kwargs[name] = check_value(locate, key_path, table[name], hints[name], f.metadata)
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a section's own cross-checks: make sure the message names the file
        msg = str(exc)
        named = [k for k in known if msg.startswith(f"{path}.{k} ")]  # "can.bitrate_bit_s = ...": its file
        source, _ = locate(f"{path}.{max(named, key=len)}" if named else path)
        if msg.startswith(f"{source}:"):
            raise
        raise ConfigError(f"{source}: {msg}") from exc
