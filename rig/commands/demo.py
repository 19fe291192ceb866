"""`rig demo`: the paper's campaign on the simulated rig, its logs, a report, and the paper table.

The paper table is read from the report (its ``paper`` rows: the figures the report's analysis found
in the campaign's logs), with the loop margins of the linearised loop beside them: the same figures
as bench/paper_table.py, from the same runs through the run engine."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the paper's campaign on the simulated rig and report it",
        description="Runs procedures/paper/campaign.toml on the in-process digital twin (one HDF5 log per test in "
        "OUT/logs), writes the offline report to OUT/report, and prints the paper's figures (section 6) measured "
        "in those logs beside the paper's own values (also in OUT/paper_table.txt).",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--campaign", default=None, help="campaign file (default procedures/paper/campaign.toml)")
    p.set_defaults(func=run)


def _campaign_path(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    here = Path(__file__).resolve().parents[2] / "procedures" / "paper" / "campaign.toml"
    return here if here.exists() else Path("procedures/paper/campaign.toml")


def run(args: argparse.Namespace) -> int:
    import json

    from rig.cli import EXIT_OK, main
    from rig.config import load_config
    from rig.report.paper import design_figures, format_table, measured

    out = Path(args.out)
    logs, report = out / "logs", out / "report"
    print(f"rig demo: running the paper's campaign on the simulated rig -> {logs}")
    status = main(
        ["run", str(_campaign_path(args.campaign)), "--backend", "sim", "--out", str(logs), "--operator", "demo"]
    )
    if status != EXIT_OK:
        print(f"rig demo: campaign ended with status {status}")
        return status
    print(f"rig demo: report -> {report}")
    status = main(["report", str(logs), "--out", str(report)])
    if status != EXIT_OK:
        print(f"rig demo: report ended with status {status}")
        return status
    print("rig demo: the paper's figures measured in the campaign's logs on the digital twin (section 6):")
    rows = json.loads((report / "summary.json").read_text(encoding="utf-8"))["paper"]
    figures, _extra = measured(rows)
    margins, _per_force = design_figures(load_config())
    figures.update(margins)
    del figures["realtime_factor"]  # bench/paper_table.py measures it; a demo's wall time says little
    table = format_table(figures)
    print(table)
    (out / "paper_table.txt").write_text(table + "\n", encoding="utf-8")
    print(f"rig demo: done. Open {report / 'report.html'} in a browser.")
    return EXIT_OK
