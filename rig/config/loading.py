"""Reading a configuration: the packaged default, overlay files and command-line options, merged.

``load_config()`` is the paper's demonstrator (``rig/data/demonstrator.toml``).
``load_config("lab.toml")`` (or several files, later ones winning) merges each file over it key
by key, so a file holding only ``[can]`` is a whole configuration. ``[[limits.detector]]``
entries are matched by ``name``: an entry of a known name amends that detector (the keys it
gives replace those keys), ``replace = true`` replaces it whole, ``remove = true`` removes it,
and a new name is appended. ``parse_config(text)`` reads one complete text on its own (a log's
stored configuration): nothing is filled in from the packaged default but the tables every key of
which has a default. Every refusal names the file that set the value, the key, the value and the
rule; an unknown table or key in any layer is refused.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_type_hints

from rig.config.model import DEFAULT, REQUIRED_SECTIONS, SECTIONS, ConfigLayer, RigConfig, check_consistency
from rig.config.schema import MAX_ITEMS, Locator, build, input_fields, shown, shown_key
from rig.config.toml_text import commented, render_data, render_entry, render_sections, toml_value
from rig.errors import ConfigError
from rig.inputs import MAX_FILE_BYTES, loads_toml, read_text_file, text_problem

DEFAULT_CONFIG_NAME = "demonstrator.toml"
DEFAULT_SOURCE = f"rig/data/{DEFAULT_CONFIG_NAME}"
CODE_SOURCE = "code (RigConfig.replace)"
REMOVE, REPLACE = "remove", "replace"  # overlay directives of an [[array of tables]] entry


def default_config_text() -> str:
    return resources.files("rig.data").joinpath(DEFAULT_CONFIG_NAME).read_text(encoding="utf-8")


@dataclass
class ConfigSelection:
    """What the command line asked for: configuration files, then options that override them."""

    paths: list[str] = field(default_factory=list)
    options: dict[str, dict[str, Any]] = field(default_factory=dict)  # table -> key -> value
    option_names: list[str] = field(default_factory=list)  # "--can-channel", in the order given

    def set_option(self, flag: str, table: str, key: str, value: Any) -> None:
        self.options.setdefault(table, {})[key] = value
        if flag not in self.option_names:
            self.option_names.append(flag)

    def option_layer(self) -> ConfigLayer | None:
        if not self.options:
            return None
        return ConfigLayer(f"command line ({', '.join(self.option_names)})", render_data(self.options))


ConfigRequest = str | Path | Sequence[str | Path] | ConfigSelection | None


# --- merging ------------------------------------------------------------------------------------


@dataclass
class _Merged:
    """Layers merged so far: plain values per table, and where each came from."""

    values: dict[str, dict[str, Any]] = field(default_factory=dict)  # keyed arrays: key -> {name: entry}
    origins: dict[str, tuple[str, str]] = field(default_factory=dict)  # merged path -> (source, path there)

    def forget(self, prefix: str) -> None:
        for p in [p for p in self.origins if p == prefix or p.startswith(prefix + ".")]:
            del self.origins[p]


def _parse_layer(layer: ConfigLayer) -> dict[str, Any]:
    try:
        return loads_toml(layer.text, lambda reason: ConfigError(f"{layer.source}: not valid TOML: {reason}"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{layer.source}: not valid TOML: {exc}") from exc


def _merge(m: _Merged, source: str, data: Mapping[str, Any]) -> None:
    for section, table in data.items():
        if section not in SECTIONS:
            raise ConfigError(
                f"{source}: {shown_key(section)} = {shown(table)}: unknown table (known: {', '.join(sorted(SECTIONS))})"
            )
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {section} = {shown(table)}: expected a table ([{section}])")
        flds = {f.name: f for f in input_fields(SECTIONS[section])}
        dest = m.values.setdefault(section, {})
        for key, value in table.items():
            path = f"{section}.{key}"
            f = flds.get(key)
            if f is None:
                raise ConfigError(
                    f"{source}: {section}.{shown_key(key)} = {shown(value)}: "
                    f"unknown key (known: {', '.join(sorted(flds))})"
                )
            if f.metadata.get("key"):
                _merge_entries(m, source, path, value, dest.setdefault(key, {}), f.metadata["key"])
            else:
                dest[key] = value
                m.origins[path] = (source, path)


def _entry_class(section_path: str) -> type:
    """The dataclass of an entry of the array of tables at ``section_path`` (``limits.detector``)."""
    section, key = section_path.split(".", 1)
    inner: type = get_args(get_type_hints(SECTIONS[section])[key])[0]
    return inner


def _merge_entries(
    m: _Merged, source: str, path: str, value: Any, entries: dict[str, dict[str, Any]], ident: str
) -> None:
    """An overlay's ``[[path]]`` entries into ``entries`` (name -> entry): amend, replace, remove or append."""
    if isinstance(value, dict):
        raise ConfigError(f"{source}: {path} = {shown(value)}: expected an array of tables: write [[{path}]] for each")
    if not isinstance(value, list):
        raise ConfigError(f"{source}: {path} = {shown(value)}: expected an array of tables ([[{path}]])")
    if len(value) > MAX_ITEMS:
        raise ConfigError(f"{source}: {path} = {len(value)} entries: allowed <= {MAX_ITEMS}")
    known = {f.name for f in input_fields(_entry_class(path))}
    seen: set[str] = set()
    for j, entry in enumerate(value):
        here = f"{path}[{j}]"
        if not isinstance(entry, dict):
            raise ConfigError(f"{source}: {here} = {shown(entry)}: expected a table ([[{path}]])")
        for k, v in entry.items():
            if k not in known and k not in (REMOVE, REPLACE):
                raise ConfigError(
                    f"{source}: {here}.{shown_key(k)} = {shown(v)}: unknown key "
                    f"(known: {', '.join(sorted(known | {REMOVE, REPLACE}))})"
                )
        if ident not in entry:
            raise ConfigError(f"{source}: {here}.{ident}: missing (an entry is matched by its {ident})")
        name = entry[ident]
        if not isinstance(name, str):
            raise ConfigError(f"{source}: {here}.{ident} = {shown(name)}: expected a string")
        problem = text_problem(name)
        if problem:
            raise ConfigError(f"{source}: {here}.{ident} = {shown(name)}: {problem}")
        if name in seen:
            raise ConfigError(
                f"{source}: {here}.{ident} = {name!r}: name used twice in this file (names must be unique)"
            )
        seen.add(name)
        flags = {}
        for flag in (REMOVE, REPLACE):
            v = entry.get(flag, False)
            if not isinstance(v, bool):
                raise ConfigError(f"{source}: {here}.{flag} = {shown(v)}: expected true or false")
            flags[flag] = v
        merged_path = f"{path}[{name}]"
        if flags[REMOVE]:
            others = sorted(set(entry) - {ident, REMOVE})
            if others:
                raise ConfigError(f"{source}: {here}.{others[0]}: remove = true takes only {ident}")
            if name not in entries:
                raise ConfigError(
                    f"{source}: {here}.{ident} = {name!r}: no entry of that name to remove "
                    f"(entries: {', '.join(entries) or 'none'})"
                )
            del entries[name]
            m.forget(merged_path)
            continue
        body = {k: v for k, v in entry.items() if k not in (REMOVE, REPLACE)}
        if flags[REPLACE]:
            if name not in entries:
                raise ConfigError(
                    f"{source}: {here}.{ident} = {name!r}: no entry of that name to replace "
                    f"(entries: {', '.join(entries) or 'none'}); leave replace out to add one"
                )
            m.forget(merged_path)
            entries[name] = body  # keeps its place in the order
        elif name in entries:
            entries[name].update(body)
        else:
            entries[name] = body
        m.origins[merged_path] = (source, here)
        for k in body:
            m.origins[f"{merged_path}.{k}"] = (source, f"{here}.{k}")


def _build(layers: Sequence[ConfigLayer], datas: Sequence[Mapping[str, Any]]) -> RigConfig:
    m = _Merged()
    for layer, data in zip(layers, datas, strict=True):
        _merge(m, layer.source, data)
    first = layers[0].source
    locate = Locator(first, m.origins)
    sections: dict[str, Any] = {}
    for name, cls in SECTIONS.items():
        table = m.values.get(name)
        if table is None:
            if name in REQUIRED_SECTIONS:
                raise ConfigError(f"{first}: [{name}]: missing table")
            table = {}
        keyed = {f.name for f in input_fields(cls) if f.metadata.get("key")}
        table = {k: list(v.values()) if k in keyed else v for k, v in table.items()}
        sections[name] = build(locate, name, table, cls)
    origins = {p: src for p, (src, _) in m.origins.items() if not p.endswith("]")}
    source = " + ".join(layer.source for layer in layers)
    cfg = RigConfig(**sections, source=source, layers=tuple(layers), origins=origins)
    check_consistency(cfg, lambda path: locate(path)[0])
    text = layers[0].text if len(layers) == 1 else merged_text(cfg)
    return dataclasses.replace(cfg, text=text)


def merged_text(cfg: RigConfig) -> str:
    """The configuration as one complete TOML text: its layers in a header, each value's source after
    it, and the overlays' own texts (every layer after the first) as comments at the end."""
    n = len(cfg.layers)
    lines = [
        f"# Rig configuration merged from {n} layer{'s' if n != 1 else ''}, in order, later ones winning "
        "(docs/parameters.md, 'Overlays'):",
    ]
    lines += [f"#   layer {i}: {layer.source}  sha256 {layer.sha256}" for i, layer in enumerate(cfg.layers, 1)]
    lines += ["# After each value: the layer that set it ('default': no layer did, the schema's default).", ""]
    lines += render_sections({name: getattr(cfg, name) for name in SECTIONS}, cfg.origin)
    for i, layer in enumerate(cfg.layers[1:], 2):
        lines += ["", f"# ---- layer {i}: {layer.source}, as read ----", *commented(layer.text)]
    return "\n".join(lines) + "\n"


# --- entry points -------------------------------------------------------------------------------


def parse_config(text: str, source: str = "<string>") -> RigConfig:
    """Parse and validate one complete configuration text; ``source`` names it in every error."""
    layer = ConfigLayer(source, text)
    return _build([layer], [_parse_layer(layer)])


def read_config_file(path: str | Path) -> ConfigLayer:
    """A configuration file as a layer: a regular file of at most 1 MB, UTF-8 (rig.inputs)."""
    p = str(path)
    text = read_text_file(path, lambda reason: ConfigError(f"{p}: configuration file {reason}"), MAX_FILE_BYTES)
    return ConfigLayer(p, text)


def default_layer() -> ConfigLayer:
    return ConfigLayer(DEFAULT_SOURCE, default_config_text())


def load_config(path: ConfigRequest = None, *, overlays: Sequence[ConfigLayer] = ()) -> RigConfig:
    """The demonstrator's configuration with the given files merged over it, in order, then ``overlays``.

    ``path`` is one file, a list of files, or a :class:`ConfigSelection` (files and the
    command line's options, which are applied last); None: the demonstrator alone.
    """
    extra: list[ConfigLayer] = []
    if path is None:
        paths: list[str | Path] = []
    elif isinstance(path, ConfigSelection):
        paths = list(path.paths)
        opt = path.option_layer()
        if opt is not None:
            extra.append(opt)
    elif isinstance(path, (str, Path)):
        paths = [path]
    else:
        paths = list(path)
    layers = [default_layer(), *(read_config_file(p) for p in paths), *extra, *overlays]
    return _build(layers, [_parse_layer(layer) for layer in layers])


def overlay_config(base: RigConfig, overlays: Sequence[ConfigLayer]) -> RigConfig:
    """``base`` (e.g. the configuration a log stores) with ``overlays`` merged over it, in order."""
    layers = [ConfigLayer(base.source, base.text), *overlays]
    return _build(layers, [_parse_layer(layer) for layer in layers])


def replaced(cfg: RigConfig, sections: Mapping[str, Any]) -> RigConfig:
    """``cfg`` with some sections changed in code, checked and recorded (see RigConfig.replace)."""
    new: dict[str, Any] = {}
    for name, values in sections.items():
        if name not in SECTIONS:
            raise ConfigError(f"{CODE_SOURCE}: {name}: unknown table (known: {', '.join(SECTIONS)})")
        current = getattr(cfg, name)
        new[name] = dataclasses.replace(current, **values) if isinstance(values, Mapping) else values
    changed = dataclasses.replace(cfg, **new)
    before, after = _flat(cfg), _flat(changed)
    origins = {p: s for p, s in cfg.origins.items() if p in after}
    diff: dict[str, dict[str, Any]] = {}
    for p, v in after.items():
        if p not in before or before[p] != v:
            origins[p] = CODE_SOURCE
            table, key = p.split(".", 1)
            diff.setdefault(table, {})[key] = v
    code = ConfigLayer(CODE_SOURCE, _diff_text(cfg, changed, diff))
    layers = (*(cfg.layers or (ConfigLayer(cfg.source, cfg.text),)), code)
    out = dataclasses.replace(changed, source=f"{cfg.source} + {CODE_SOURCE}", layers=layers, origins=origins)
    text = merged_text(out)
    checked = parse_config(text, source=CODE_SOURCE)  # the copy must be what a file could say
    return dataclasses.replace(checked, source=out.source, layers=layers, origins=origins)


def _flat(cfg: RigConfig) -> dict[str, Any]:
    """Every value of ``cfg`` by its merged key path (entries of arrays of tables by name)."""
    out: dict[str, Any] = {}
    for name in SECTIONS:
        section = getattr(cfg, name)
        for f in input_fields(type(section)):
            v = getattr(section, f.name)
            ident = f.metadata.get("key")
            if ident:
                for item in v:
                    base = f"{name}.{f.name}[{getattr(item, ident)}]"
                    for g in input_fields(type(item)):
                        out[f"{base}.{g.name}"] = getattr(item, g.name)
            else:
                out[f"{name}.{f.name}"] = v
    return out


def _diff_text(before: RigConfig, after: RigConfig, diff: Mapping[str, Mapping[str, Any]]) -> str:
    """The change made in code, written as the overlay that would make it."""
    plain = {t: {k: v for k, v in keys.items() if "[" not in k} for t, keys in diff.items()}
    plain = {t: keys for t, keys in plain.items() if keys}
    lines = render_data(plain).splitlines() if plain else []
    for name in SECTIONS:
        section_before, section_after = getattr(before, name), getattr(after, name)
        for f in input_fields(type(section_after)):
            ident = f.metadata.get("key")
            if not ident:
                continue
            table = f"{name}.{f.name}"
            old = {getattr(i, ident): i for i in getattr(section_before, f.name)}
            new = {getattr(i, ident): i for i in getattr(section_after, f.name)}
            for key in old:
                if key not in new:
                    lines += ["", f"[[{table}]]", f"{ident} = {toml_value(key)}", f"{REMOVE} = true"]
            for key, item in new.items():
                if old.get(key) != item:
                    lines += ["", *render_entry(table, item, ident)]
                    if key in old:
                        lines.append(f"{REPLACE} = true")
    return "\n".join(lines).strip("\n") + "\n"


__all__ = [
    "CODE_SOURCE",
    "DEFAULT",
    "DEFAULT_CONFIG_NAME",
    "DEFAULT_SOURCE",
    "ConfigRequest",
    "ConfigSelection",
    "default_config_text",
    "default_layer",
    "load_config",
    "merged_text",
    "parse_config",
    "read_config_file",
    "replaced",
]
