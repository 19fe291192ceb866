"""The schema as a table: every key with its type, unit, allowed range, default and meaning.

Feeds ``rig config schema`` and docs/parameters.md; read from the field declarations, so it
cannot drift from what the loader checks.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass
from typing import Any, get_args, get_origin, get_type_hints

from rig.config.model import REQUIRED_SECTIONS, SECTIONS
from rig.config.schema import describe_range, input_fields
from rig.config.toml_text import toml_value


@dataclass(frozen=True)
class SchemaKey:
    path: str  # "can.channel"; an entry of an array of tables: "limits.detector[].high"
    type: str  # "float", "int", "bool", "text", "array of text", "array of tables"
    unit: str
    range: str  # "(0, 1e+04]", "rig|vehicle", "" for text
    default: str  # TOML form, or "required"
    doc: str


def _type_name(t: Any) -> str:
    if get_origin(t) in (tuple, list):
        (inner, *_) = get_args(t) or (Any,)
        return "array of tables" if hasattr(inner, "__dataclass_fields__") else f"array of {_type_name(inner)}"
    return {bool: "bool", int: "int", float: "float", str: "text"}.get(t, str(t))


def _default(f: Any, table_required: bool) -> str:
    if f.default is not MISSING:
        v = f.default
        if isinstance(v, float) and math.isinf(v):
            return "none (off)"
        return toml_value(v)
    if f.default_factory is not MISSING:
        return toml_value(f.default_factory())
    return "required" if table_required else "required in the entry"


def _keys(prefix: str, cls: type, required: bool) -> list[SchemaKey]:
    hints = get_type_hints(cls)
    out: list[SchemaKey] = []
    for f in input_fields(cls):
        md = f.metadata
        t = hints[f.name]
        path = f"{prefix}.{f.name}"
        if md.get("key"):
            (inner, *_) = get_args(t)
            out.append(SchemaKey(path, "array of tables", "", "", "[]", f"{md.get('doc', '')}; matched by {md['key']}"))
            out.extend(_keys(f"{path}[]", inner, False))
            continue
        is_text = t is str and not md.get("choices")
        is_bool = t is bool
        rng = "" if is_text or is_bool else describe_range(md)
        default = _default(f, required)
        out.append(SchemaKey(path, _type_name(t), md.get("unit", ""), rng, default, md.get("doc", "")))
    return out


def schema_keys() -> list[SchemaKey]:
    """Every key of every table, in file order."""
    out: list[SchemaKey] = []
    for name, cls in SECTIONS.items():
        out.extend(_keys(name, cls, name in REQUIRED_SECTIONS))
    return out


def schema_rows() -> list[tuple[str, str, str, str]]:
    """(key path, unit, allowed range, meaning) for every key."""
    return [(k.path, k.unit, k.range, k.doc) for k in schema_keys()]
