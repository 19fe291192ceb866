"""The paper's results (section 6) measured on the digital twin, each beside the paper's value.

    python bench/paper_table.py [--json] [--quick] [--substep-factor 2] [--seed N] [--config FILE]

Runs every case on the simulator (nothing is hard-coded) and prints a table, then one JSON object
on the last line: the figures under their keys (forces N, pressures MPa, flow l/min), plus
"paper" (the paper's values where it gives one) and "extra" (figures the bands are checked with).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config  # noqa: E402
from rig.paper import PAPER, format_table, paper_table  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print only the JSON object (still on the last line)")
    ap.add_argument("--quick", action="store_true", help="the same cases (they take a few seconds already)")
    ap.add_argument("--substep-factor", type=int, default=1, help="integrate with this many times more substeps")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--config", default=None)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    figures, extra = paper_table(
        cfg,
        seed=args.seed,
        substep_factor=args.substep_factor,
        progress=None if args.json else (lambda m: print(f"  running {m}", flush=True)),
    )
    extra["wall_s"] = time.perf_counter() - t0
    if not args.json:
        print(format_table(figures))
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else round(float(v), 6)) for k, v in figures.items()}
    clean["paper"] = {k: p.value for k, p in PAPER.items() if p.value is not None}
    clean["extra"] = {k: round(float(v), 6) for k, v in extra.items()}
    print(json.dumps(clean))
    return 0


if __name__ == "__main__":
    sys.exit(main())
