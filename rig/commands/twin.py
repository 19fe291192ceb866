"""``rig twin sweep|fit``: thousands of what-if runs of the batched twin, and the twin fitted to a log.

The work is sim_backend.twin's (the batched twin, sweeps, fits); this module parses the command
line, draws the progress bar and prints. docs/twin.md is the guide.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from rig.cli import EXIT_FAILED, EXIT_OK
from rig.commands.config import add_config_options
from rig.config import load_config
from rig.errors import UsageError

BAR_WIDTH = 24


class _Bar:
    """Cases done of the total on stderr: redrawn on a terminal, a line per tenth elsewhere."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        elapsed = time.monotonic() - self.t0
        left = elapsed / frac * (1.0 - frac) if frac > 0 else math.nan
        eta = f", about {left:.0f} s left" if math.isfinite(left) and done < total else ""
        if self.tty:
            fill = int(round(BAR_WIDTH * frac))
            bar = "#" * fill + "-" * (BAR_WIDTH - fill)
            end = "\n" if done >= total else ""
            sys.stderr.write(f"\r{self.label} [{bar}] {done}/{total} cases{eta}   {end}")
            sys.stderr.flush()
        else:
            tenth = int(frac * 10)
            if tenth != self._last:
                self._last = tenth
                print(f"{self.label}: {done}/{total} cases{eta}", file=sys.stderr, flush=True)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "twin",
        help="the batched digital twin: parameter sweeps, and fits to a rig's logs",
        description="Run many cases of the digital twin at once (a grid or Monte Carlo draw of its "
        "parameters times procedures), or identify the twin's parameters from a measured log.",
    )
    sub = p.add_subparsers(dest="twin_command", metavar="SUBCOMMAND")
    s = sub.add_parser(
        "sweep",
        help="run a sweep specification: a table of per-segment figures for every case",
        description="Run every case of SPEC.toml (docs/twin.md: [sweep] and [[parameter]] tables) on the "
        "batched twin, in batches on local processes (one per core) or on a Dask cluster, and write "
        "results.parquet and results.csv (one row per case and segment: the report's figures, trip flags "
        "and envelope) into --out. Run it again to resume: finished batches are kept.",
        epilog="example: rig twin sweep spread.toml --out out/spread --scheduler tcp://10.0.0.5:8786",
    )
    s.add_argument("spec", metavar="SPEC.toml", help="the sweep specification")
    s.add_argument("--out", metavar="DIR", default=None, help="output directory (default: out/sweeps/<name>)")
    s.add_argument(
        "--workers", type=int, default=None, help="local processes (default: one per core; 0: in this process)"
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="run on Dask: tcp://HOST:PORT of a running scheduler, or local:N for a cluster of N workers here",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run_sweep)
    f = sub.add_parser(
        "fit",
        help="identify twin parameters from a measured log",
        description="Replay LOG.h5's position setpoints and force commands through the twin and fit the named "
        "parameters to the measured pressures, velocity, force and valve command (scipy least_squares). "
        "Prints each fitted value with its 95 %% interval, or says it is not identifiable from this log, "
        "and the residual per channel; --overlay writes a configuration overlay with the fitted keys only. "
        "Exit status 1 when no parameter is identifiable from the log.",
        epilog="example: rig twin fit runs/identification.h5 --params bulk_modulus,valve_flow_gain,leakage "
        "--overlay fitted.toml   (procedures/identification/ holds the tests that make them identifiable)",
    )
    f.add_argument("log", metavar="LOG.h5", help="a rig log that starts before arming")
    f.add_argument(
        "--params",
        required=True,
        metavar="NAME,...",
        help="parameters: short names (bulk_modulus, valve_flow_gain, valve_bandwidth, leakage, "
        "coulomb_friction, viscous_friction, io_delay, ...) or key paths (hydraulics.bulk_modulus_Pa)",
    )
    f.add_argument("--start", default="", metavar="NAME=VALUE,...", help="start values (default: the configuration's)")
    f.add_argument("--overlay", metavar="FILE", default=None, help="write the fitted keys as a configuration overlay")
    f.add_argument("--max-evaluations", type=int, default=400, help="least-squares evaluations at most")
    f.add_argument("--quiet", action="store_true", help="print only the result")
    add_config_options(f, can=False)
    f.set_defaults(func=run_fit)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_sweep(args: argparse.Namespace) -> int:
    from sim_backend.twin.spec import load_spec
    from sim_backend.twin.sweep import run_sweep as sweep

    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("out") / "sweeps" / spec.name
    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers {args.workers}: must be >= 0")
    progress = None if args.quiet else _Bar(f"sweep {spec.name}")
    outcome = sweep(spec, out, workers=args.workers, scheduler=args.scheduler, progress=progress)
    rate = outcome.simulated_s / outcome.wall_s if outcome.wall_s > 0 else math.nan
    print(
        f"{outcome.cases} cases ({outcome.batches_run} batches run, {outcome.batches_resumed} kept), "
        f"{outcome.tripped} tripped; {outcome.simulated_s:.0f} s simulated in {outcome.wall_s:.1f} s "
        f"({rate:.0f} x real time); results in {outcome.results} and results.csv"
    )
    return EXIT_OK


def _starts(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--start {item!r}: expected NAME=VALUE (a number)") from None
    return out


def run_fit(args: argparse.Namespace) -> int:
    from sim_backend.twin.fit import fit_log

    config = load_config(args.config) if args.config is not None else None
    say = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    res = fit_log(
        args.log, args.params, config, _starts(args.start), max_evaluations=args.max_evaluations, progress=say
    )
    print(f"fit of {res.log} ({res.rows} rows, {res.evaluations} replays): {res.message}")
    for pf in res.fits:
        p = pf.parameter
        unit = f" {p.unit}" if p.unit else ""
        if pf.value is None:
            print(f"  {p.name:20s} not identifiable from this log: {pf.note} (start {pf.start:.6g}{unit})")
        else:
            lo, hi = pf.ci95 or (math.nan, math.nan)
            change = 100.0 * (pf.value / pf.start - 1.0)
            print(
                f"  {p.name:20s} {pf.value:.6g}{unit}  95 % {lo:.6g} .. {hi:.6g}  ({change:+.1f} % from {pf.start:.6g})"
            )
    print("  residual rms (twin - log):")
    for c, v in res.residual_rms.items():
        print(f"    {c:14s} {v:.4g} (start {res.residual_rms_start[c]:.4g}; noise {res.noise[c]:.3g})")
    if args.overlay:
        Path(args.overlay).write_text(res.overlay(), encoding="utf-8")
        print(f"overlay with the fitted keys: {args.overlay}")
    return EXIT_OK if any(pf.value is not None for pf in res.fits) else EXIT_FAILED
