"""The paper's results (section 6) measured on the digital twin, each beside the paper's value.

    python bench/paper_table.py [--json] [--quick] [--substep-factor 2] [--seed N] [--config FILE] [--out DIR]

Runs the paper's campaign (procedures/paper/campaign.toml) through the run engine on the simulated
rig, one log per test, and reads every figure from those logs with the report's analysis
(rig.report.paper), as `rig demo` and `rig report` do: nothing is hard-coded and there is no second
loop. The loop margins come from the linearised loop (rig.control.design). Prints a table, then one
JSON object on the last line: the figures under their keys (forces N, pressures MPa, flow l/min; null
when not measured), "paper" (the paper's values where it gives one) and "extra" (the other figures
the logs give, the margins per force level, the wall time). ``realtime_factor`` is the simulated
time of the tests over the wall time of the campaign (arming, stops and logging included).
``--quick`` runs only Figure 8's ramp and Figure 12's pair (a few seconds on an idle machine).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rig.api  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.report.paper import PAPER, design_figures, figures_from_logs, format_table  # noqa: E402
from rig.session.status import RunStatus  # noqa: E402

PAPER_DIR = Path(__file__).resolve().parents[1] / "procedures" / "paper"
QUICK = ("fig08_ramp.toml", "fig12_0N_2Hz.toml")


def run_tests(out: Path, args: argparse.Namespace) -> tuple[float, float]:
    """Run the campaign (or the quick tests) into ``out``; (simulated seconds, wall seconds)."""
    options: dict[str, object] = {"substep_factor": args.substep_factor}
    if args.seed is not None:
        options["seed"] = args.seed

    def show(p: rig.api.Progress) -> None:
        if not args.json and p.kind == "test":
            print(f"  running test {p.test}/{p.total} {p.name}", flush=True)

    common = dict(backend="sim", backend_options=options, config=args.config, out=out, operator="paper-table")
    t0 = time.perf_counter()
    if args.quick:
        results = [rig.api.run(PAPER_DIR / name, progress=show, **common) for name in QUICK]
    else:
        results = list(rig.api.run_campaign(PAPER_DIR / "campaign.toml", progress=show, resume=False, **common).results)
    wall = time.perf_counter() - t0
    bad = [r for r in results if r.status is not RunStatus.COMPLETED]
    if bad:
        raise SystemExit(f"paper_table: {bad[0].name} ended {bad[0].status.value}: {bad[0].reason}")
    return sum(r.duration_s for r in results), wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print only the JSON object (still on the last line)")
    ap.add_argument("--quick", action="store_true", help="only Figure 8's ramp and Figure 12's pair")
    ap.add_argument("--substep-factor", type=int, default=1, help="integrate with this many times more substeps")
    ap.add_argument("--seed", type=int, default=None, help="the simulator's seed (default: the configuration's)")
    ap.add_argument("--config", default=None, help="configuration file over the demonstrator")
    ap.add_argument("--out", default=None, help="keep the logs in this directory (default: a temporary one)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="paper-table-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        sim_s, run_wall_s = run_tests(out, args)
        figures, extra = figures_from_logs([out])
    t_design = time.perf_counter()
    margins, margin_extra = design_figures(cfg)
    extra["design_s"] = time.perf_counter() - t_design
    figures.update(margins)
    figures["realtime_factor"] = sim_s / run_wall_s
    extra.update(margin_extra)
    extra["campaign_wall_s"] = run_wall_s
    extra["wall_s"] = time.perf_counter() - t0
    if not args.json:
        print(format_table(figures))
    clean: dict[str, object] = {
        k: (None if isinstance(v, float) and math.isnan(v) else round(float(v), 6)) for k, v in figures.items()
    }
    clean["paper"] = {k: p.value for k, p in PAPER.items() if p.value is not None}
    clean["extra"] = {k: None if math.isnan(v) else round(float(v), 6) for k, v in sorted(extra.items())}
    print(json.dumps(clean))
    return 0


if __name__ == "__main__":
    sys.exit(main())
