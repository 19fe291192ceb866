"""Read procedure and campaign files (TOML, or Python for what a file cannot say).

A procedure file has an optional ``[procedure]`` table (name, description, defaults,
parameters), ``[[segment]]`` tables and optional ``[[acceptance]]`` tables. A campaign file
has a ``[campaign]`` table (name, operator) and ``[[test]]`` tables, each naming a procedure
file or holding its segments inline, optionally with a ``grid`` of parameter values that
expands it into one test per combination. A ``.py`` file defines ``procedure(config, ...)``
returning or yielding segments. docs/procedures.md is the reference.

Everything is checked against the schema here; whether it fits the rig is
:mod:`rig.procedure.envelope`'s job. Files are read only when they are regular files of at most
1 MB (rig.inputs), TOML nested at most 16 deep; names and descriptions may not hold control
characters; a campaign names procedure files inside its own folder (or a folder given with
``procedure_dirs``, ``--procedure-dir`` on the command line), never elsewhere.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import itertools
import json
import re
import sys
import tomllib
import traceback
from collections.abc import Callable, Generator, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.config import RigConfig, load_config
from rig.config.site import META_KEYS
from rig.errors import ProcedureError
from rig.inputs import loads_toml, read_text_file
from rig.procedure import schema
from rig.procedure.acceptance import Criterion
from rig.procedure.protocol import Segment, SegmentResult, raised_by_procedure
from rig.procedure.schema import MISSING_VALUE, fail
from rig.procedure.segments import KINDS, Curve

MAX_TESTS = 10_000  # a campaign (after grid expansion) beyond this is a mistake
MAX_SEGMENTS = 100_000  # a procedure, TOML or a Python dry run
PROCEDURE_KEYS = ("name", "description", "acquisition_rate_Hz", "speed_compensation", "parameters")
SEGMENT_DEFAULT_KEYS = ("acquisition_rate_Hz", "speed_compensation")
_PARAM_RE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")

SegmentSource = Callable[..., Iterable[Segment]]


@dataclass(frozen=True)
class Procedure:
    """A validated procedure: its segments (or the Python function that makes them) and limits."""

    name: str
    description: str
    segments: tuple[Segment, ...]
    acceptance: tuple[Criterion, ...]
    source: str  # file it came from ("<string>" for text)
    text: str = field(repr=False)  # the file's text, stored in the log
    sha256: str = ""  # of text (and parameters): the identity of this test
    parameters: Mapping[str, Any] = field(default_factory=dict)
    acquisition_rate_Hz: float | None = None
    speed_compensation: bool | None = None
    function: SegmentSource | None = field(default=None, repr=False, compare=False)

    @property
    def is_python(self) -> bool:
        return self.function is not None

    def open(self, config: RigConfig) -> Generator[Segment, SegmentResult | None, None]:
        """A fresh plan: yields segments, takes each segment's result through ``send``."""
        if self.function is None:
            for seg in self.segments:  # results sent back are not needed by a fixed list
                _ = yield seg
            return
        made = self.function(config, **self.parameters)
        if inspect.isgenerator(made):
            yield from made
        else:
            for seg in made:  # a list or other iterator: results sent back are not wanted
                _ = yield seg


@dataclass(frozen=True)
class Test:
    """One test of a campaign: a procedure, where it came from, and its grid values."""

    name: str
    procedure: Procedure
    origin: str  # procedure file, or "inline"
    key_path: str  # "test[3]" in the campaign file
    parameters: Mapping[str, Any] = field(default_factory=dict)

    @property
    def sha256(self) -> str:
        return self.procedure.sha256


@dataclass(frozen=True)
class Campaign:
    name: str
    operator: str
    description: str
    tests: tuple[Test, ...]
    source: str
    text: str = field(repr=False)
    sha256: str = ""
    meta: Mapping[str, str] = field(default_factory=dict)  # [meta]: the test metadata of every run (rig.config.site)


def sha256_text(text: str, parameters: Mapping[str, Any] | None = None) -> str:
    h = hashlib.sha256(text.encode("utf-8"))
    if parameters:
        h.update(b"\0" + json.dumps(dict(parameters), sort_keys=True, default=repr).encode("utf-8"))
    return h.hexdigest()


# --- entry points ----------------------------------------------------------------------------


def load(
    path: str | Path, config: RigConfig | None = None, procedure_dirs: Sequence[str | Path] = ()
) -> Procedure | Campaign:
    """Load a procedure or campaign file (``.toml`` or ``.py``).

    A campaign's procedure files must lie in its folder (or below), or in one of ``procedure_dirs``.
    """
    config = config if config is not None else load_config()
    p = Path(path)
    if p.suffix == ".py":
        return load_python(p, config)
    text = _read(p)
    return loads(text, source=str(p), config=config, base_dir=p.parent, procedure_dirs=procedure_dirs)


def load_procedure(
    path: str | Path, config: RigConfig | None = None, parameters: Mapping[str, Any] | None = None
) -> Procedure:
    """Load a file that must be a procedure (not a campaign)."""
    config = config if config is not None else load_config()
    p = Path(path)
    if p.suffix == ".py":
        return load_python(p, config, parameters)
    text = _read(p)
    data = _parse_toml(text, str(p))
    if "campaign" in data or "test" in data:
        key = "campaign" if "campaign" in data else "test"
        raise fail(str(p), key, "...", "a campaign, where a procedure file was expected")
    return procedure_from_data(data, str(p), text, config, parameters=parameters)


def loads(
    text: str,
    source: str = "<string>",
    config: RigConfig | None = None,
    base_dir: str | Path = ".",
    procedure_dirs: Sequence[str | Path] = (),
) -> Procedure | Campaign:
    """Parse procedure or campaign text; ``source`` names it in every error."""
    config = config if config is not None else load_config()
    data = _parse_toml(text, source)
    if "campaign" in data or "test" in data:
        return campaign_from_data(data, source, text, config, Path(base_dir), procedure_dirs)
    return procedure_from_data(data, source, text, config)


def _read(p: Path) -> str:
    """A procedure or campaign file's text: a regular file of at most 1 MB, never a FIFO or device."""
    return read_text_file(p, lambda reason: fail(str(p), "file", str(p), reason))


def _cut(line: str, limit: int = 200) -> str:
    """A line of the file as a message quotes it: at most ``limit`` characters."""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _parse_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return loads_toml(text, lambda reason: fail(source, "file", "...", f"not valid TOML: {reason}"))
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column \d+\)", msg)
        if m:
            n = int(m.group(1))
            lines = text.splitlines()
            line = _cut(lines[n - 1]) if 0 < n <= len(lines) else ""
            raise fail(source, f"line {n}", line, f"not valid TOML: {msg}") from exc
        raise fail(source, "file", "...", f"not valid TOML: {msg}") from exc
    except ProcedureError:
        raise
    except ValueError as exc:  # tomllib's own limits (a huge number, a bad date)
        raise fail(source, "file", "...", f"not valid TOML: {type(exc).__name__}: {exc}") from exc


# --- procedures ------------------------------------------------------------------------------


def _array_of_tables(source: str, key: str, value: Any, hint: str) -> list[dict[str, Any]]:
    if isinstance(value, dict):
        raise fail(source, key, value, f"expected an array of tables: write [[{hint}]] for each")
    if not isinstance(value, list):
        raise fail(source, key, value, f"expected an array of tables ([[{hint}]])")
    for i, item in enumerate(value):
        if not isinstance(item, dict):
            raise fail(source, f"{key}[{i}]", item, f"expected a table ([[{hint}]])")
    return value


def _check_parameter_values(source: str, path: str, table: Any) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise fail(source, path, table, "expected a table of parameter = value")
    for k, v in table.items():
        if not _PARAM_RE.fullmatch("$" + k):
            raise fail(source, f"{path}.{schema.key_part(k)}", v, "a parameter name is letters, digits and _")
        if isinstance(v, (dict, list)) or not isinstance(v, (bool, int, float, str)):
            raise fail(source, f"{path}.{k}", v, "expected a number, true/false or a string")
        if isinstance(v, str):
            schema.check_value(source, f"{path}.{k}", v, str, schema.MULTILINE)
    return dict(table)


def _substitute(source: str, path: str, value: Any, params: Mapping[str, Any], used: set[str]) -> Any:
    """Replace every string value "$name" by the parameter ``name`` (its own type kept)."""
    if isinstance(value, str):
        m = _PARAM_RE.fullmatch(value)
        if m:
            name = m.group(1)
            if name not in params:
                known = ", ".join(sorted(params)) or "none declared"
                raise fail(source, path, value, f"unknown parameter (parameters: {known})")
            used.add(name)
            return params[name]
        return value
    if isinstance(value, dict):
        return {k: _substitute(source, f"{path}.{schema.key_part(k)}", v, params, used) for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(source, f"{path}[{i}]", v, params, used) for i, v in enumerate(value)]
    return value


def procedure_from_data(
    data: Mapping[str, Any],
    source: str,
    text: str,
    config: RigConfig,
    parameters: Mapping[str, Any] | None = None,
    prefix: str = "",
    default_name: str | None = None,
    params_path: str = "",
    sha256: str | None = None,
) -> Procedure:
    """Validate a parsed procedure (a whole file, or a campaign's inline test at ``prefix``).

    ``parameters`` override the ``[procedure.parameters]`` defaults (a campaign grid); each must
    be declared there, unless the procedure is inline (then the grid declares them).
    """
    top_keys = (
        ("procedure", "segment", "acceptance")
        if not prefix
        else ("segment", "acceptance", "description", "acquisition_rate_Hz", "speed_compensation")
    )
    if not prefix:
        schema.check_keys(source, "", {k: v for k, v in data.items()}, top_keys, "a procedure file")
        head = data.get("procedure", {})
        if not isinstance(head, dict):
            raise fail(source, "procedure", head, "expected a table ([procedure])")
        schema.check_keys(source, "procedure", head, PROCEDURE_KEYS, "[procedure]")
        head_path = "procedure"
    else:
        head = data
        head_path = prefix.rstrip(".")

    def hp(key: str) -> str:
        return f"{head_path}.{key}"

    declared = _check_parameter_values(source, hp("parameters"), head.get("parameters", {}))
    params = dict(declared)
    if parameters:
        for k, v in parameters.items():
            if not prefix and k not in declared:
                known = ", ".join(sorted(declared)) or "none declared in [procedure.parameters]"
                raise fail(source, f"parameters.{k}", v, f"not a parameter of {source} (parameters: {known})")
            params[k] = v

    used: set[str] = set()
    head = {
        k: _substitute(source, hp(k), v, params, used) if k in SEGMENT_DEFAULT_KEYS + ("description",) else v
        for k, v in head.items()
    }
    name = head.get("name", default_name or Path(source).stem)
    description = head.get("description", "")
    schema.check_value(source, hp("name"), name, str, {})
    schema.check_value(source, hp("description"), description, str, schema.MULTILINE)
    rate = head.get("acquisition_rate_Hz")
    schema.check_value(
        source, hp("acquisition_rate_Hz"), rate, float | None, {"unit": "Hz", "lo": 0.0, "lo_open": True}
    )
    comp = head.get("speed_compensation")
    schema.check_value(source, hp("speed_compensation"), comp, bool | None, {})

    raw_segments = data.get("segment", MISSING_VALUE)
    if raw_segments is MISSING_VALUE:
        raise fail(source, f"{prefix}segment", MISSING_VALUE, "a procedure needs at least one [[segment]]")
    raw_segments = _array_of_tables(source, f"{prefix}segment", raw_segments, f"{prefix}segment")
    if not raw_segments:
        raise fail(source, f"{prefix}segment", [], "a procedure needs at least one [[segment]]")
    if len(raw_segments) > MAX_SEGMENTS:
        raise fail(source, f"{prefix}segment", f"{len(raw_segments)} segments", f"allowed <= {MAX_SEGMENTS}")
    segments = []
    for i, table in enumerate(raw_segments):
        path = f"{prefix}segment[{i}]"
        table = _substitute(source, path, table, params, used)
        segments.append(_segment_from_table(source, path, table, config, rate, comp))

    criteria = []
    raw_acc = data.get("acceptance", [])
    for i, table in enumerate(_array_of_tables(source, f"{prefix}acceptance", raw_acc, f"{prefix}acceptance")):
        path = f"{prefix}acceptance[{i}]"
        table = _substitute(source, path, table, params, used)
        crit = schema.build(Criterion, source, path, table, "[[acceptance]]")
        names = [s.name for s in segments]
        if crit.segment is not None and crit.segment not in names:
            raise fail(
                source,
                f"{path}.segment",
                crit.segment,
                f"no segment of that name (segments: {', '.join(repr(n) for n in names)})",
            )
        criteria.append(crit)

    if prefix and parameters:
        unused = [k for k in parameters if k not in used]
        if unused:
            k = unused[0]
            raise fail(
                source,
                f"{params_path or prefix + 'grid'}.{k}",
                parameters[k],
                f'grid parameter used nowhere in the test: write "${k}" where its value goes',
            )
    return Procedure(
        name=name,
        description=description,
        segments=tuple(segments),
        acceptance=tuple(criteria),
        source=source,
        text=text,
        sha256=sha256 or sha256_text(text, params if parameters else None),
        parameters=params,
        acquisition_rate_Hz=rate,
        speed_compensation=comp,
    )


def _segment_from_table(
    source: str, path: str, table: Any, config: RigConfig, rate: float | None, comp: bool | None
) -> Segment:
    if not isinstance(table, dict):
        raise fail(source, path, table, "expected a table")
    kind = table.get("kind", MISSING_VALUE)
    if kind is MISSING_VALUE:
        raise fail(source, f"{path}.kind", MISSING_VALUE, "required: one of " + ", ".join(KINDS))
    if not isinstance(kind, str) or kind not in KINDS:
        raise fail(source, f"{path}.kind", kind, "expected one of " + ", ".join(KINDS))
    cls = KINDS[kind]
    extra: dict[str, Any] = {}
    if rate is not None:
        extra["acquisition_rate_Hz"] = rate
    if comp is not None:
        extra["speed_compensation"] = comp
    if cls is Curve:
        extra["car_body_mass_kg"] = config.vehicle.car_body_mass_kg
        extra["bogies_per_car"] = config.vehicle.bogies_per_car
    return schema.build(cls, source, path, table, f"kind = {kind!r}", extra=extra, ignore=("kind",))


# --- Python procedures -----------------------------------------------------------------------


def load_python(path: Path, config: RigConfig, parameters: Mapping[str, Any] | None = None) -> Procedure:
    """Import a ``.py`` procedure file: it defines ``procedure(config, **parameters)``.

    Optional module attributes: ``NAME`` (default: the file name), ``DESCRIPTION`` (default:
    the module docstring's first paragraph), ``ACCEPTANCE`` (a list of dicts like
    ``[[acceptance]]`` tables). Importing the file runs it: it is code, like any test script.
    """
    source = str(path)
    text = _read(path)
    sha = sha256_text(text, parameters)
    module_name = f"rig_procedure_{sha[:16]}"
    try:
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise fail(source, "file", source, "cannot be imported as Python")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    except ProcedureError:
        raise
    except BaseException as exc:  # noqa: BLE001 - any failure of user code is a bad procedure
        if not raised_by_procedure(exc):
            raise
        sys.modules.pop(module_name, None)
        raise _python_error(source, text, exc, "cannot load the procedure") from exc
    fn = getattr(module, "procedure", None)
    if fn is None or not callable(fn):
        raise fail(
            source,
            "procedure",
            MISSING_VALUE if fn is None else fn,
            "define procedure(config) returning or yielding segments (docs/procedures.md)",
        )
    if parameters:
        sig = inspect.signature(fn)
        takes_any = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
        names = [n for n in list(sig.parameters)[1:]]
        for k, v in parameters.items():
            if not takes_any and k not in names:
                raise fail(
                    source,
                    f"parameters.{k}",
                    v,
                    f"not a parameter of procedure() (parameters: {', '.join(names) or 'none'})",
                )
    name = getattr(module, "NAME", path.stem)
    doc_line = (module.__doc__ or "").strip().split("\n\n")[0]
    description = getattr(module, "DESCRIPTION", " ".join(doc_line.split()))
    schema.check_value(source, "NAME", name, str, {})
    schema.check_value(source, "DESCRIPTION", description, str, schema.MULTILINE)
    raw_acc = getattr(module, "ACCEPTANCE", [])
    criteria = tuple(
        schema.build(Criterion, source, f"ACCEPTANCE[{i}]", t, "ACCEPTANCE entries")
        for i, t in enumerate(_array_of_tables(source, "ACCEPTANCE", raw_acc, "acceptance"))
    )
    return Procedure(
        name=name,
        description=description,
        segments=(),
        acceptance=criteria,
        source=source,
        text=text,
        sha256=sha,
        parameters=dict(parameters or {}),
        function=fn,
    )


def _python_error(source: str, text: str, exc: BaseException, what: str) -> ProcedureError:
    """Name the line of the procedure file where user code failed."""
    lineno = getattr(exc, "lineno", None) if isinstance(exc, SyntaxError) else None
    if lineno is None:
        here = _resolved(source)
        for frame in reversed(traceback.extract_tb(exc.__traceback__)):
            if _resolved(frame.filename) == here:
                lineno = frame.lineno
                break
    lines = text.splitlines()
    detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if isinstance(exc, SystemExit | KeyboardInterrupt):
        detail += " (a procedure may not end the program: the run stops safely as a procedure error)"
    if lineno and 0 < lineno <= len(lines):
        return fail(source, f"line {lineno}", _cut(lines[lineno - 1].strip()), f"{what}: {detail}")
    return fail(source, "procedure", "...", f"{what}: {detail}")


def _resolved(name: str) -> Path:
    try:
        return Path(name).resolve()
    except (OSError, RuntimeError):
        return Path(name)


# --- campaigns -------------------------------------------------------------------------------

CAMPAIGN_KEYS = ("name", "operator", "description")
TEST_KEYS = (
    "name",
    "procedure",
    "description",
    "acquisition_rate_Hz",
    "speed_compensation",
    "segment",
    "acceptance",
    "grid",
    "exclude",
)


def campaign_from_data(
    data: Mapping[str, Any],
    source: str,
    text: str,
    config: RigConfig,
    base_dir: Path,
    procedure_dirs: Sequence[str | Path] = (),
) -> Campaign:
    schema.check_keys(source, "", dict(data), ("campaign", "meta", "test"), "a campaign file")
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise fail(source, "meta", meta, "expected a table ([meta])")
    schema.check_keys(source, "meta", meta, META_KEYS, "[meta]")
    for key, value in meta.items():
        schema.check_value(source, f"meta.{key}", value, str, {})
    head = data.get("campaign", {})
    if not isinstance(head, dict):
        raise fail(source, "campaign", head, "expected a table ([campaign])")
    schema.check_keys(source, "campaign", head, CAMPAIGN_KEYS, "[campaign]")
    name = head.get("name", Path(source).stem)
    operator = head.get("operator", "")
    description = head.get("description", "")
    for key, value in (("name", name), ("operator", operator), ("description", description)):
        schema.check_value(source, f"campaign.{key}", value, str, schema.MULTILINE if key == "description" else {})
    raw_tests = data.get("test", MISSING_VALUE)
    if raw_tests is MISSING_VALUE:
        raise fail(source, "test", MISSING_VALUE, "a campaign needs at least one [[test]]")
    raw_tests = _array_of_tables(source, "test", raw_tests, "test")
    if not raw_tests:
        raise fail(source, "test", [], "a campaign needs at least one [[test]]")
    cache: dict[Path, tuple[str, dict[str, Any]]] = {}
    roots = Folders(base_dir, procedure_dirs)
    tests: list[Test] = []
    seen: dict[str, str] = {}
    for i, table in enumerate(raw_tests):
        for test in _tests_from_table(source, f"test[{i}]", table, config, roots, cache):
            if test.name in seen:
                raise fail(
                    source,
                    f"{test.key_path}.name",
                    test.name,
                    f"duplicate test name (also {seen[test.name]}): a campaign resumes by name",
                )
            seen[test.name] = test.key_path
            tests.append(test)
            if len(tests) > MAX_TESTS:
                raise fail(source, "test", f"{len(tests)} tests", f"allowed <= {MAX_TESTS} tests after grids")
    return Campaign(
        name=name,
        operator=operator,
        description=description,
        tests=tuple(tests),
        source=source,
        text=text,
        sha256=sha256_text(text),
        meta=dict(meta),
    )


def _grid(source: str, path: str, table: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The combinations of a test's ``grid`` (in key order) less its ``exclude`` entries."""
    grid = table.get("grid")
    if grid is None:
        if "exclude" in table:
            raise fail(source, f"{path}.exclude", table["exclude"], "only with a grid")
        return [{}]
    if not isinstance(grid, dict) or not grid:
        raise fail(source, f"{path}.grid", grid, "expected a table of parameter = [values]")
    axes: dict[str, list[Any]] = {}
    for k, values in grid.items():
        kp = f"{path}.grid.{schema.key_part(k)}"
        if not _PARAM_RE.fullmatch("$" + k):
            raise fail(source, kp, values, "a parameter name is letters, digits and _")
        if not isinstance(values, list) or not values:
            raise fail(source, kp, values, "expected a non-empty array of values")
        for j, v in enumerate(values):
            if isinstance(v, (dict, list)) or not isinstance(v, (bool, int, float, str)):
                raise fail(source, f"{kp}[{j}]", v, "expected a number, true/false or a string")
            if isinstance(v, str):
                schema.check_value(source, f"{kp}[{j}]", v, str, schema.MULTILINE)
        axes[k] = values
    size = 1
    for values in axes.values():
        size *= len(values)
        if size > MAX_TESTS:
            raise fail(source, f"{path}.grid", f"{size}+ combinations", f"allowed <= {MAX_TESTS}")
    excludes = _array_of_tables(source, f"{path}.exclude", table.get("exclude", []), f"{path}.exclude")
    for j, ex in enumerate(excludes):
        for k, v in ex.items():
            if k not in axes:
                raise fail(
                    source,
                    f"{path}.exclude[{j}].{schema.key_part(k)}",
                    v,
                    f"not a grid parameter (grid: {', '.join(axes)})",
                )
            if not any(_same(v, a) for a in axes[k]):
                raise fail(source, f"{path}.exclude[{j}].{k}", v, f"not among the grid's values {axes[k]!r}")
    combos = []
    for values in itertools.product(*axes.values()):
        combo = dict(zip(axes, values, strict=True))
        if any(all(_same(combo[k], v) for k, v in ex.items()) for ex in excludes):
            continue
        combos.append(combo)
    if not combos:
        raise fail(source, f"{path}.exclude", excludes, "excludes every combination of the grid")
    return combos


def _same(a: Any, b: Any) -> bool:
    """Grid value equality that keeps true apart from 1."""
    return (
        type(a) is type(b) and a == b or (not isinstance(a, (bool, str)) and not isinstance(b, (bool, str)) and a == b)
    )


def _test_name(source: str, path: str, template: str, combo: Mapping[str, Any]) -> str:
    if not combo:
        return template
    shown = {k: ("on" if v else "off") if isinstance(v, bool) else v for k, v in combo.items()}
    if "{" not in template:
        return template + "-" + "-".join(f"{k}={v}" for k, v in shown.items())
    try:
        return template.format(**shown)
    except (KeyError, IndexError, ValueError, AttributeError, TypeError) as exc:
        raise fail(
            source,
            f"{path}.name",
            template,
            f"cannot fill in the grid values {dict(shown)!r}: {type(exc).__name__}: {exc}",
        ) from exc


def _tests_from_table(
    source: str,
    path: str,
    table: dict[str, Any],
    config: RigConfig,
    roots: Folders,
    cache: dict[Path, tuple[str, dict[str, Any]]],
) -> list[Test]:
    schema.check_keys(source, path, table, TEST_KEYS, "[[test]]")
    ref = table.get("procedure")
    inline = "segment" in table
    if ref is not None and inline:
        raise fail(source, f"{path}.segment", "...", "a test names a procedure file or has segments, not both")
    if ref is None and not inline:
        raise fail(
            source,
            f"{path}.procedure",
            MISSING_VALUE,
            'a test names a procedure file (procedure = "file.toml") or has [[test.segment]]s',
        )
    if ref is not None:
        schema.check_value(source, f"{path}.procedure", ref, str, {})
        for key in ("description", "acquisition_rate_Hz", "speed_compensation", "acceptance"):
            if key in table:
                raise fail(source, f"{path}.{key}", table[key], "only for inline tests: set it in " + ref)
    name_template = table.get("name")
    if name_template is not None:
        schema.check_value(source, f"{path}.name", name_template, str, {})
    combos = _grid(source, path, table)
    tests = []
    for combo in combos:
        try:
            if ref is not None:
                proc = _referenced(roots, ref, config, combo, cache, source, path)
                origin = ref
                default = proc.name
            else:
                inline_data = {k: v for k, v in table.items() if k not in ("name", "grid", "exclude")}
                blob = json.dumps(inline_data, sort_keys=True, default=repr)
                default = name_template or f"test-{path[5:-1]}"
                proc = procedure_from_data(
                    inline_data,
                    source,
                    blob,
                    config,
                    parameters=combo,
                    prefix=f"{path}.",
                    default_name=default,
                    params_path=f"{path}.grid",
                    sha256=sha256_text(blob, combo),
                )
                origin = "inline"
        except ProcedureError as exc:
            if not combo or str(exc).startswith(f"{source}: {path}"):
                raise
            raise ProcedureError(f"{exc} (in {path} of {source}, grid values {combo!r})") from exc
        name = _test_name(source, path, name_template if name_template is not None else default, combo)
        if combo:  # a name filled in from grid values: checked as a name the file gave would be
            schema.check_value(source, f"{path}.name", name, str, {})
        if combo and proc.name != name:
            proc = _renamed(proc, name)
        tests.append(Test(name=name, procedure=proc, origin=origin, key_path=path, parameters=combo))
    return tests


def _renamed(proc: Procedure, name: str) -> Procedure:
    import dataclasses

    return dataclasses.replace(proc, name=name)


@dataclass(frozen=True)
class Folders:
    """Where a campaign's procedure files may be: its own folder (and below), and the folders given."""

    base: Path
    extra: Sequence[str | Path] = ()

    def allows(self, file: Path) -> bool:
        try:
            real = file.resolve()
            roots = [Path(d).resolve() for d in (self.base, *self.extra)]
        except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL in the path
            return False
        return any(real.is_relative_to(r) for r in roots)

    def describe(self) -> str:
        shown = [str(self.base), *(str(d) for d in self.extra)]
        return " or ".join(shown)


def _referenced(
    roots: Folders,
    ref: str,
    config: RigConfig,
    combo: Mapping[str, Any],
    cache: dict[Path, tuple[str, dict[str, Any]]],
    source: str,
    path: str,
) -> Procedure:
    """The procedure file a test names (relative to the campaign file), with grid values.

    A file outside the campaign's folder (after symbolic links) is refused before it is read,
    so the message says nothing of what it holds."""
    file = roots.base / ref
    if not roots.allows(file):
        raise fail(
            source,
            f"{path}.procedure",
            ref,
            f"outside the campaign's folder ({roots.describe()}): a campaign names procedure files in its own "
            "folder or below it (rig check/run --procedure-dir DIR allows another)",
        )
    if not file.is_file():
        raise fail(
            source,
            f"{path}.procedure",
            ref,
            f"procedure file {file} not found" if not file.exists() else f"{file} is not a file",
        )
    if file.suffix == ".py":
        return load_python(file, config, combo or None)
    key = file.resolve()
    if key not in cache:
        text = _read(file)
        cache[key] = (text, _parse_toml(text, str(file)))
    text, data = cache[key]
    if "campaign" in data or "test" in data:
        raise fail(source, f"{path}.procedure", ref, "names a campaign, not a procedure")
    head = data.get("procedure", {})
    declared = head.get("parameters", {}) if isinstance(head, dict) else {}
    declared = declared if isinstance(declared, dict) else {}
    for k, v in combo.items():
        if k not in declared:
            known = ", ".join(sorted(declared)) or "none"
            raise fail(source, f"{path}.grid.{k}", v, f"not a parameter of {ref} (its [procedure.parameters]: {known})")
    return procedure_from_data(data, str(file), text, config, parameters=combo or None, params_path=f"{path}.grid")
