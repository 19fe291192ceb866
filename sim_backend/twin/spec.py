"""A sweep specification file: which twin parameters to vary, how, over which procedures.

    [sweep]
    name = "spread"                        # default: the file's stem
    procedures = ["../procedures/paper/fig12_0N_2Hz.toml"]   # paths relative to this file
    config = ["lab.toml"]                  # overlays on the demonstrator (optional)
    method = "grid"                        # grid: every combination; monte_carlo: draws
    draws = 200                            # monte_carlo: how many parameter sets
    seed = 1                               # the draws and every case's noise seed derive from it
    noise = true                           # transducer noise on the twin
    integrator = "split"                   # the twin's period step (simulation.integrator)
    substeps = 2                           # its least substeps per period (split: 2, rk4: the config's)
    batch_cases = 32                       # cases per batch sent to a worker
    oscillation_trip_N = 1000.0            # a case whose running HF rms of F - F_c passes this trips
    logs = [0, 7]                          # case numbers written as rig logs (HDF5)

    [[parameter]]
    name = "bulk_modulus"                  # a short name (sim_backend.twin.params.ALIASES) or key path
    values = [0.8e9, 1.2e9, 1.6e9]         # grid: the values; or low, high, steps, spacing = "linear"|"log"
    # monte_carlo: distribution = "uniform" (low, high) | "loguniform" (low, high) |
    #              "normal" (mean, std) | "lognormal" (median, sigma: of the log)
    relative = false                       # true: the numbers are factors of the base configuration's value

Cases are every parameter set times every procedure, numbered parameter set first (case = set x
procedures + procedure). Everything is checked here, every drawn value against its key's range,
before anything runs; an error names the file, the key and the value.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.config import RigConfig, load_config
from rig.errors import ConfigError
from rig.inputs import loads_toml, read_text_file
from rig.procedure import Procedure, check, load_procedure
from sim_backend.twin.params import Parameter, parameter, with_values
from sim_backend.twin.program import Program, program

SWEEP_KEYS = (
    "name",
    "procedures",
    "config",
    "method",
    "draws",
    "seed",
    "noise",
    "integrator",
    "substeps",
    "batch_cases",
    "oscillation_trip_N",
    "logs",
)
PARAMETER_KEYS = (
    "name",
    "values",
    "low",
    "high",
    "steps",
    "spacing",
    "distribution",
    "mean",
    "std",
    "median",
    "sigma",
    "relative",
)
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "lognormal")
MAX_CASES = 1_000_000
MAX_VALUES = 10_000


@dataclass(frozen=True)
class SweepParameter:
    """One varied parameter and the values of each parameter set (after ``relative`` is applied)."""

    parameter: Parameter
    rule: str  # how the values were made, for the summary


@dataclass(frozen=True)
class SweepSpec:
    name: str
    source: str
    text: str
    base: RigConfig
    procedures: tuple[Procedure, ...]
    programs: tuple[Program, ...]
    parameters: tuple[SweepParameter, ...]
    sets: np.ndarray  # (parameter sets, parameters): the values of each set
    method: str
    seed: int
    noise: bool
    integrator: str
    batch_cases: int
    oscillation_trip_N: float
    logs: tuple[int, ...]

    @property
    def cases(self) -> int:
        return self.sets.shape[0] * len(self.programs)

    def case(self, i: int) -> tuple[int, int]:
        """(parameter set, procedure) of case ``i``."""
        return divmod(i, len(self.programs))

    def case_seed(self, i: int) -> int:
        """The noise seed of case ``i``: its own stream, from the sweep's seed."""
        return int(np.random.SeedSequence([self.seed, i]).generate_state(1, np.uint64)[0] >> np.uint64(1))

    @property
    def sha256(self) -> str:
        """Identity of what the sweep computes: its file, its procedures and its configuration."""
        h = hashlib.sha256(self.text.encode("utf-8"))
        for p in self.procedures:
            h.update(b"\0" + p.text.encode("utf-8"))
        h.update(b"\0" + self.base.text.encode("utf-8"))
        return h.hexdigest()


def _fail(source: str, key: str, value: Any, reason: str) -> ConfigError:
    return ConfigError(f"{source}: {key} = {value!r}: {reason}")


def _number(source: str, key: str, v: Any, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise _fail(source, key, v, "expected a finite number")
    if positive and v <= 0:
        raise _fail(source, key, v, "expected a number > 0")
    return float(v)


def _integer(source: str, key: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _fail(source, key, v, f"expected a whole number in [{lo}, {hi}]")
    return v


def _grid_values(source: str, key: str, t: Mapping[str, Any]) -> tuple[np.ndarray, str]:
    if "values" in t:
        for k in ("low", "high", "steps", "spacing"):
            if k in t:
                raise _fail(source, f"{key}.{k}", t[k], "give values, or low, high and steps, not both")
        vals = t["values"]
        if not isinstance(vals, list) or not vals or len(vals) > MAX_VALUES:
            raise _fail(source, f"{key}.values", vals, f"expected a list of 1 to {MAX_VALUES} numbers")
        return np.array([_number(source, f"{key}.values[{i}]", v) for i, v in enumerate(vals)]), "values"
    for k in ("low", "high", "steps"):
        if k not in t:
            raise _fail(source, f"{key}.{k}", "(missing)", "a grid parameter needs values, or low, high and steps")
    lo, hi = _number(source, f"{key}.low", t["low"]), _number(source, f"{key}.high", t["high"])
    steps = _integer(source, f"{key}.steps", t["steps"], 1, MAX_VALUES)
    spacing = t.get("spacing", "linear")
    if spacing not in ("linear", "log"):
        raise _fail(source, f"{key}.spacing", spacing, "expected linear or log")
    if spacing == "log":
        if lo <= 0 or hi <= 0:
            raise _fail(source, f"{key}.low", lo, "log spacing needs low and high > 0")
        return np.geomspace(lo, hi, steps), f"{steps} log steps {lo:g}..{hi:g}"
    return np.linspace(lo, hi, steps), f"{steps} steps {lo:g}..{hi:g}"


def _draws(source: str, key: str, t: Mapping[str, Any], n: int, rng: np.random.Generator) -> tuple[np.ndarray, str]:
    dist = t.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise _fail(source, f"{key}.distribution", dist, f"expected one of {', '.join(DISTRIBUTIONS)}")
    need = {"uniform": ("low", "high"), "loguniform": ("low", "high"), "normal": ("mean", "std")}
    need["lognormal"] = ("median", "sigma")
    args = []
    for k in need[dist]:
        if k not in t:
            raise _fail(source, f"{key}.{k}", "(missing)", f"distribution {dist} needs {' and '.join(need[dist])}")
        args.append(_number(source, f"{key}.{k}", t[k]))
    for k in set(PARAMETER_KEYS) - set(need[dist]) - {"name", "distribution", "relative"}:
        if k in t:
            raise _fail(source, f"{key}.{k}", t[k], f"not used by distribution {dist}")
    a, b = args
    if dist in ("uniform", "loguniform") and not a < b:
        raise _fail(source, f"{key}.high", b, f"must be above low = {a!r}")
    if dist in ("normal", "lognormal") and b <= 0:
        raise _fail(source, f"{key}.{need[dist][1]}", b, "must be > 0")
    if dist == "uniform":
        return rng.uniform(a, b, n), f"uniform {a:g}..{b:g}"
    if dist == "loguniform":
        if a <= 0:
            raise _fail(source, f"{key}.low", a, "loguniform needs low > 0")
        return np.exp(rng.uniform(math.log(a), math.log(b), n)), f"loguniform {a:g}..{b:g}"
    if dist == "normal":
        return rng.normal(a, b, n), f"normal {a:g} +/- {b:g}"
    if a <= 0:
        raise _fail(source, f"{key}.median", a, "lognormal needs median > 0")
    return a * np.exp(rng.normal(0.0, b, n)), f"lognormal median {a:g}, sigma {b:g}"


def _paths(source: str, key: str, v: Any, base: Path) -> list[Path]:
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not all(isinstance(i, str) and i for i in items):
        raise _fail(source, key, v, "expected a path or a list of paths")
    return [(base / i) if not Path(i).is_absolute() else Path(i) for i in items]


def parse_spec(text: str, source: str = "<string>", base_dir: str | Path = ".") -> SweepSpec:
    """The checked sweep of a specification's text (see the module docstring)."""
    data = loads_toml(text, lambda reason: _fail(source, "file", "...", reason))
    base = Path(base_dir)
    for k in data:
        if k not in ("sweep", "parameter"):
            raise _fail(source, k, "...", "unknown table (known: sweep, parameter)")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise _fail(source, "sweep", sw, "a [sweep] table is required")
    for k in sw:
        if k not in SWEEP_KEYS:
            raise _fail(source, f"sweep.{k}", sw[k], f"unknown key (known: {', '.join(SWEEP_KEYS)})")
    name = sw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or len(name) > 200 or not name.isprintable():
        raise _fail(source, "sweep.name", name, "expected a printable name of 1 to 200 characters")
    cfg_paths = _paths(source, "sweep.config", sw["config"], base) if "config" in sw else []
    base_cfg = load_config(cfg_paths)
    integrator = sw.get("integrator", "split")
    if integrator not in ("rk4", "split"):
        raise _fail(source, "sweep.integrator", integrator, "expected rk4 or split")
    default_sub = 2 if integrator == "split" else base_cfg.simulation.substeps
    substeps = _integer(source, "sweep.substeps", sw.get("substeps", default_sub), 1, 1000)
    base_cfg = base_cfg.replace(simulation={"integrator": integrator, "substeps": substeps})
    if "procedures" not in sw:
        raise _fail(source, "sweep.procedures", "(missing)", "name at least one procedure file")
    procs = []
    for i, p in enumerate(_paths(source, "sweep.procedures", sw["procedures"], base)):
        proc = load_procedure(p, base_cfg)
        check(proc, base_cfg)  # nothing beyond the rig's envelope is run, on the twin either
        procs.append(proc)
        if i > 1000:
            raise _fail(source, "sweep.procedures", "...", "more than 1000 procedures")
    programs = tuple(program(p, base_cfg) for p in procs)
    method = sw.get("method", "grid")
    if method not in ("grid", "monte_carlo"):
        raise _fail(source, "sweep.method", method, "expected grid or monte_carlo")
    seed = _integer(source, "sweep.seed", sw.get("seed", 1), 0, 2**63 - 1)
    noise = sw.get("noise", True)
    if not isinstance(noise, bool):
        raise _fail(source, "sweep.noise", noise, "expected true or false")
    batch_cases = _integer(source, "sweep.batch_cases", sw.get("batch_cases", 32), 1, 4096)
    osc = _number(source, "sweep.oscillation_trip_N", sw.get("oscillation_trip_N", 1000.0), positive=True)
    tables = data.get("parameter", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise _fail(source, "parameter", tables, "expected [[parameter]] tables")
    rng = np.random.default_rng(seed)
    params: list[SweepParameter] = []
    columns: list[np.ndarray] = []
    draws = None
    if method == "monte_carlo":
        draws = _integer(source, "sweep.draws", sw.get("draws", 100), 1, MAX_CASES)
    elif "draws" in sw:
        raise _fail(source, "sweep.draws", sw["draws"], "only for method = monte_carlo")
    for i, t in enumerate(tables):
        key = f"parameter[{i}]"
        for k in t:
            if k not in PARAMETER_KEYS:
                raise _fail(source, f"{key}.{k}", t[k], f"unknown key (known: {', '.join(PARAMETER_KEYS)})")
        if not isinstance(t.get("name"), str):
            raise _fail(source, f"{key}.name", t.get("name"), "expected a parameter name")
        try:
            prm = parameter(t["name"])
        except ConfigError as exc:
            raise ConfigError(f"{source}: {key}.name: {exc}") from exc
        relative = t.get("relative", False)
        if not isinstance(relative, bool):
            raise _fail(source, f"{key}.relative", relative, "expected true or false")
        if method == "grid":
            if "distribution" in t:
                raise _fail(source, f"{key}.distribution", t["distribution"], "only for method = monte_carlo")
            vals, rule = _grid_values(source, key, t)
        else:
            assert draws is not None
            vals, rule = _draws(source, key, t, draws, rng)
        if relative:
            vals = vals * prm.value(base_cfg)
            rule += f" x {prm.value(base_cfg):g}"
        params.append(SweepParameter(prm, rule))
        columns.append(vals)
    paths = [p.parameter.path for p in params]
    dup = sorted({p for p in paths if paths.count(p) > 1})
    if dup:
        raise _fail(source, "parameter", dup, "a parameter appears more than once")
    if not columns:
        sets = np.zeros((1, 0))
    elif method == "grid":
        count = math.prod(len(c) for c in columns)
        if count * len(programs) > MAX_CASES:
            raise _fail(source, "parameter", count, f"{count * len(programs)} cases: allowed <= {MAX_CASES}")
        sets = np.array(list(itertools.product(*columns)), dtype=float)
    else:
        sets = np.stack(columns, axis=1)
    for j, vals in enumerate(sets):  # every value checked against its key's range before anything runs
        try:
            with_values(base_cfg, {sp.parameter: float(v) for sp, v in zip(params, vals, strict=True)}, checked=False)
        except ConfigError as exc:
            raise ConfigError(f"{source}: parameter set {j}: {exc}") from exc
    n_cases = sets.shape[0] * len(programs)
    logs_v = sw.get("logs", [])
    if not isinstance(logs_v, list):
        raise _fail(source, "sweep.logs", logs_v, "expected a list of case numbers")
    logs = tuple(_integer(source, f"sweep.logs[{i}]", v, 0, n_cases - 1) for i, v in enumerate(logs_v))
    return SweepSpec(
        name=name,
        source=source,
        text=text,
        base=base_cfg,
        procedures=tuple(procs),
        programs=programs,
        parameters=tuple(params),
        sets=sets,
        method=method,
        seed=seed,
        noise=noise,
        integrator=integrator,
        batch_cases=batch_cases,
        oscillation_trip_N=osc,
        logs=tuple(sorted(set(logs))),
    )


def load_spec(path: str | Path) -> SweepSpec:
    p = Path(path)
    text = read_text_file(p, lambda reason: _fail(str(p), "file", str(p), reason))
    return parse_spec(text, str(p), p.parent)


def case_parameters(spec: SweepSpec, case: int) -> dict[Parameter, float]:
    s, _ = spec.case(case)
    return {sp.parameter: float(v) for sp, v in zip(spec.parameters, spec.sets[s], strict=True)}


def parameter_names(spec: SweepSpec) -> Sequence[str]:
    return [sp.parameter.path for sp in spec.parameters]
