"""``rig config show|schema``: the merged configuration with each value's source, and every key's rules.

Also the configuration options the other commands share (:func:`add_config_options`):
``--config FILE`` (repeatable: each file is merged over the packaged default in the order given,
later ones winning) and ``--can-interface``, ``--can-channel``, ``--can-bitrate``, which override
[can] after every file and are recorded as a layer of their own ("command line (...)") in the
configuration's provenance, so a log says they were given.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from typing import Any

from rig.cli import EXIT_INVALID, EXIT_OK
from rig.config import CAN_INTERFACES, SECTIONS, ConfigSelection, load_config, merged_text, schema_keys
from rig.config.links import bitrate_rule
from rig.inputs import text_problem

# command-line flag -> ([table], key)
CAN_OPTIONS: dict[str, tuple[str, str]] = {
    "--can-interface": ("can", "interface"),
    "--can-channel": ("can", "channel"),
    "--can-bitrate": ("can", "bitrate_bit_s"),
}


def _selection(namespace: argparse.Namespace) -> ConfigSelection:
    sel = getattr(namespace, "config", None)
    if not isinstance(sel, ConfigSelection):
        sel = ConfigSelection()
        namespace.config = sel
    return sel


class _ConfigFile(argparse.Action):
    """``--config FILE``: one more file, merged after the ones before it."""

    def __call__(self, parser: Any, namespace: argparse.Namespace, values: Any, option_string: Any = None) -> None:
        _selection(namespace).paths.append(str(values))


class _ConfigOption(argparse.Action):
    """``--can-channel X``: an override of one key, applied after every file."""

    def __call__(self, parser: Any, namespace: argparse.Namespace, values: Any, option_string: Any = None) -> None:
        flag = str(option_string)
        table, key = CAN_OPTIONS[flag]
        _selection(namespace).set_option(flag, table, key, values)


def add_config_options(parser: argparse.ArgumentParser, *, can: bool = True) -> None:
    """Add ``--config`` (repeatable) and, with ``can``, the CAN link options; they land in ``args.config``
    (None, or a ConfigSelection that ``load_config`` takes as it is)."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        action=_ConfigFile,
        default=None,
        help="configuration file merged over the paper's demonstrator; repeat it to merge several, later "
        "ones winning (rig config show prints the result)",
    )
    if not can:
        return
    g = parser.add_argument_group("CAN link", "override [can] after every --config file (docs/hardware.md)")
    g.add_argument(
        "--can-interface",
        metavar="NAME",
        choices=CAN_INTERFACES,
        action=_ConfigOption,
        dest="config",
        default=None,
        help="python-can interface: " + ", ".join(CAN_INTERFACES),
    )
    g.add_argument(
        "--can-channel",
        metavar="CHANNEL",
        action=_ConfigOption,
        dest="config",
        default=None,
        help="python-can channel: can0, vcan0, PCAN_USBBUS1, /dev/ttyACM0 (slcan), ...",
    )
    g.add_argument(
        "--can-bitrate",
        metavar="BIT_S",
        type=int,
        action=_ConfigOption,
        dest="config",
        default=None,
        help="CAN bit rate in bit/s (socketcan: set with ip link and checked at open; see docs/hardware.md)",
    )


def add_procedure_dir_option(parser: argparse.ArgumentParser) -> None:
    """``--procedure-dir DIR`` (repeatable): where else a campaign may name procedure files."""
    parser.add_argument(
        "--procedure-dir",
        metavar="DIR",
        action="append",
        default=[],
        help="a campaign may also name procedure files in DIR (or below it); by default only in the "
        "campaign's own folder (repeatable)",
    )


def operator_name(value: str) -> str:
    """argparse type of ``--operator``: a name the log and the terminal can hold (rig.inputs)."""
    problem = text_problem(value)
    if problem:
        raise argparse.ArgumentTypeError(f"--operator = {value!r}: {problem}")
    return value


# --- rig config ---------------------------------------------------------------------------------


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "config",
        help="show the merged configuration with each value's source, or the schema of every key",
        description="A configuration file is an overlay: it sets only what differs from the paper's "
        "demonstrator (rig/data/demonstrator.toml), and several are merged in the order given. 'show' prints "
        "the result as TOML with the layer that set each value; 'schema' prints every key with its type, unit, "
        "allowed range, default and meaning. docs/parameters.md explains the values and the merging rules.",
        epilog="examples: rig config show --config lab.toml --can-channel can1    rig config schema --json",
    )
    sub = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    show = sub.add_parser(
        "show",
        help="the merged configuration, each value followed by its source",
        description="Print the configuration the other commands would use with the same --config and --can-* "
        "options: complete TOML (it loads as a configuration on its own), each value followed by the layer that "
        "set it, the overlays' own texts at the end. --json: {layers, values, sources}.",
    )
    add_config_options(show)
    show.add_argument("--json", action="store_true", help="print JSON: layers, values and each key's source")
    show.set_defaults(func=run_show)
    schema = sub.add_parser(
        "schema",
        help="every key with its type, unit, allowed range, default and meaning",
        description="Every key of every table, from the schema the loader checks: type, unit, allowed range "
        "('(0, 1e+04]': above 0, at most 10000), default ('required': a complete file must set it; the "
        "packaged default does) and meaning.",
    )
    schema.add_argument("--json", action="store_true", help="print a JSON list of keys")
    schema.set_defaults(func=run_schema)

    def usage(args: argparse.Namespace) -> int:
        p.print_help()
        return EXIT_INVALID

    p.set_defaults(func=usage)


def _json_safe(value: Any) -> Any:
    """Values for JSON: tuples as lists, an infinite threshold (off) as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _all_paths(values: dict[str, Any]) -> list[str]:
    from rig.config.schema import input_fields

    paths: list[str] = []
    for name, cls in SECTIONS.items():
        for f in input_fields(cls):
            ident = f.metadata.get("key")
            if ident:
                for item in values[name][f.name]:
                    paths.extend(f"{name}.{f.name}[{item[ident]}].{k}" for k in item)
            else:
                paths.append(f"{name}.{f.name}")
    return paths


def run_show(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.json:
        values = cfg.as_dict()
        doc = {
            "source": cfg.source,
            "layers": [{"source": layer.source, "sha256": layer.sha256} for layer in cfg.layers],
            "values": _json_safe(values),
            "sources": {p: cfg.origin(p) for p in _all_paths(values)},
            "can_bitrate_rule": bitrate_rule(cfg.can.interface),
        }
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(merged_text(cfg), end="")
        print(f"# [can] bitrate_bit_s on {cfg.can.interface}: {bitrate_rule(cfg.can.interface)}")
    return EXIT_OK


def _table(rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    return ["  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1] for r in rows]


def run_schema(args: argparse.Namespace) -> int:
    keys = schema_keys()
    if args.json:
        print(json.dumps([k.__dict__ for k in keys], indent=2))
        return EXIT_OK
    rows = [("key", "type", "unit", "range", "default", "meaning")]
    for k in keys:
        rng, doc = k.range or "-", k.doc
        if len(rng) > 24:  # a long list of choices goes with the meaning, to keep the columns narrow
            rng, doc = "see meaning", f"{doc}; one of: {rng.replace('|', ', ')}"
        rows.append((k.path, k.type, k.unit or "-", rng, k.default, doc))
    print("\n".join(line.rstrip() for line in _table(rows)))
    return EXIT_OK
