"""A configuration written back as TOML: complete, parseable, each value followed by its source.

This is what ``rig config show`` prints and what a log stores as the configuration when it was
merged from several layers, so the log says exactly what ran and where each value came from.
Floats are written with ``repr``, so parsing the text gives back the same values bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from rig.config.schema import has_default, input_fields
from rig.inputs import printable

COMMENT_COLUMN = 42


def toml_string(s: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = ['"']
    for c in s:
        if c == '"' or c == "\\":
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04X}")
        else:
            out.append(c)
    out.append('"')
    return "".join(out)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__} {v!r}")


def toml_key(key: str) -> str:
    if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key):
        return key
    return toml_string(key)


def _line(key: str, value: Any, comment: str | None) -> str:
    text = f"{toml_key(key)} = {toml_value(value)}"
    if comment is None:
        return text
    return f"{text.ljust(COMMENT_COLUMN - 1)} # {printable(comment)}"


def render_sections(
    sections: Mapping[str, Any],
    origin: Callable[[str], str] | None = None,
) -> list[str]:
    """TOML lines for ``{table name: section dataclass}``; ``origin(path)`` gives each value's comment.

    Every key of a table is written; an entry of an array of tables (``[[limits.detector]]``)
    is written with its key field and the values that differ from the schema's defaults.
    """
    lines: list[str] = []
    for name, section in sections.items():
        flds = input_fields(type(section))
        keyed = [f for f in flds if f.metadata.get("key")]
        plain = [f for f in flds if not f.metadata.get("key")]
        if plain:
            if lines:
                lines.append("")
            lines.append(f"[{name}]")
            for f in plain:
                path = f"{name}.{f.name}"
                lines.append(_line(f.name, getattr(section, f.name), origin(path) if origin else None))
        for f in keyed:
            for item in getattr(section, f.name):
                lines.append("")
                lines.extend(render_entry(f"{name}.{f.name}", item, f.metadata["key"], origin))
    return lines


def render_entry(table: str, item: Any, ident: str, origin: Callable[[str], str] | None = None) -> list[str]:
    """``[[table]]`` and the entry's key field and values that differ from the schema's defaults."""
    item_path = f"{table}[{getattr(item, ident)}]"
    lines = [f"[[{table}]]"]
    for g in input_fields(type(item)):
        v = getattr(item, g.name)
        if g.name != ident and has_default(g) and _same(v, g.default):
            continue
        lines.append(_line(g.name, v, origin(f"{item_path}.{g.name}") if origin else None))
    return lines


def render_data(data: Mapping[str, Mapping[str, Any]]) -> str:
    """TOML text for plain ``{table: {key: value}}`` data (an overlay built from command-line options)."""
    lines: list[str] = []
    for name, table in data.items():
        if lines:
            lines.append("")
        lines.append(f"[{name}]")
        lines.extend(_line(k, v, None) for k, v in table.items())
    return "\n".join(lines) + "\n"


def commented(text: str) -> Iterable[str]:
    """``text`` as TOML comment lines (control characters escaped)."""
    for line in text.splitlines():
        yield ("# " + printable(line)).rstrip()


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)))
