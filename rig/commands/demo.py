"""`rig demo`: the paper's campaign on the simulated rig, its logs, a report, and the paper table."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the paper's campaign on the simulated rig and report it",
        description="Runs procedures/paper/campaign.toml on the in-process digital twin (one HDF5 log per test in "
        "OUT/logs), writes the offline report to OUT/report, and prints the paper's figures (section 6) measured "
        "on the twin beside the paper's own values.",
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
    from rig.cli import EXIT_OK, main
    from rig.config import load_config
    from rig.paper import format_table, paper_table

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
    print("rig demo: the paper's figures measured on the digital twin (section 6):")
    figures, _extra = paper_table(load_config())
    table = format_table(figures)
    print(table)
    (out / "paper_table.txt").write_text(table + "\n", encoding="utf-8")
    print(f"rig demo: done. Open {report / 'report.html'} in a browser.")
    return EXIT_OK
