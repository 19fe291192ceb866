"""``rig check FILE``: validate a procedure or campaign before anything moves.

Checks the file against the schema and the rig's envelope from the configuration (force,
stroke, velocity, valve flow, duration) and prints the plan as a table with the estimated
duration. On a refusal, prints the file, key path, value and allowed range, and exits 2.
"""

from __future__ import annotations

import argparse

from rig.cli import EXIT_OK
from rig.commands.config import add_config_options, add_procedure_dir_option
from rig.config import load_config
from rig.procedure import check, load
from rig.procedure.plan import CampaignPlan


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check",
        help="validate a procedure or campaign against the schema and the rig's envelope",
        description="Validate a procedure (.toml or .py) or a campaign against the schema and the rig's "
        "envelope (force, stroke, velocity, servovalve flow, duration) and print the plan. Nothing moves. "
        "Exit 0 if it may run, 2 if refused (the message names the file, key, value and allowed range).",
        epilog="example: rig check procedures/paper/campaign.toml --segments",
    )
    p.add_argument("file", help="procedure or campaign file (.toml, or .py defining procedure(config))")
    add_config_options(p)
    add_procedure_dir_option(p)
    p.add_argument("--segments", action="store_true", help="for a campaign, also print every test's segments")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    target = load(args.file, config, procedure_dirs=args.procedure_dir)
    plan = check(target, config)
    if isinstance(plan, CampaignPlan):
        print(plan.table(segments=args.segments))
    else:
        print(plan.table())
    return EXIT_OK
