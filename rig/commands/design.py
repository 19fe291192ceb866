"""`rig design`: margins of the three nested force loops over the load range, and section 5's gain design."""

from __future__ import annotations

import argparse
import math


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "design",
        help="print loop margins over the load range; --tune re-derives the gains",
        description="Linearise the digital twin at each operating force (default -70 to +70 kN) with the servovalve "
        "open to each side (metering into the loaded line, and letting it out), with the speed compensation off "
        "and on, and print the gain and phase margins of the derivative, proportional and external loops "
        "(Figure 6), the closed-loop bandwidth and the phase at 10 Hz; then the worst margin of each loop and "
        "where it occurs. With --tune, apply section 5's procedure (60 deg phase margin and at least 8 dB at zero "
        "force, at least 8 dB and 50 deg everywhere else, inner loop first) and print the gains as TOML to paste "
        "into a configuration.",
    )
    p.add_argument("--config", help="rig configuration file (default: the paper's demonstrator)")
    p.add_argument(
        "--force",
        type=float,
        action="append",
        default=None,
        help="operating force in N (repeatable; default: 0, +/-5, 20, 33, 45, 55 and 70 kN)",
    )
    p.add_argument(
        "--compensation",
        choices=("both", "on", "off"),
        default="both",
        help="speed compensation in the analysed loops (default: both)",
    )
    p.add_argument("--tune", action="store_true", help="design the gains, then analyse them")
    p.set_defaults(func=run)


def _m(m) -> str:
    gm = "   inf" if m.gain_margin_dB == math.inf else f"{m.gain_margin_dB:6.1f}"
    pm = "   inf" if m.phase_margin_deg == math.inf else f"{m.phase_margin_deg:6.1f}"
    return f"{gm} {pm}"


def _located(loc, unit: str) -> str:
    return f"{loc.value:6.1f} {unit} ({loc.where})"


def run(args: argparse.Namespace) -> int:
    from rig.config import load_config
    from rig.control.design import LOOPS, RANGE_FORCES_N, design_gains, range_report
    from rig.control.law import LawParams

    cfg = load_config(args.config)
    lp = LawParams.from_config(cfg)
    forces = tuple(args.force) if args.force else RANGE_FORCES_N
    comp = {"both": (False, True), "on": (True,), "off": (False,)}[args.compensation]
    if args.tune:
        lp, steps = design_gains(cfg)
        print("# section 5 design, inner loop first: 60 deg and 8 dB at 0 N, 8 dB and 50 deg from -70 to +70 kN,")
        print("# both metering sides, speed compensation off and on")
        for st in steps:
            print(f"#   {st.loop:12s} {st.parameter} = {st.value:.4g}  (limited by {st.limited_by})")
        print("[control]  # each rounded down to 3 figures before the next loop was designed")
        print(f"derivative_gain_s_N = {lp.derivative_gain_s_N:.3g}")
        print(f"proportional_gain_1_N = {lp.proportional_gain_1_N:.3g}")
        print(f"integrator_gain_1_N_s = {lp.integrator_gain_1_N_s:.3g}")
    rep = range_report(cfg, lp, forces, comp)
    print(
        "force kN  valve side  law      sigma  comp | derivative GM dB  PM deg | proportional GM  PM |"
        " external GM  PM | bandwidth Hz  phase 10 Hz deg"
    )
    for r in rep.reports:
        bw = "   -" if r.bandwidth_Hz is None else f"{r.bandwidth_Hz:5.1f}"
        comp_on = "on " if r.compensation else "off"
        print(
            f"{r.operating_force_N / 1000:8g}  {r.side:10s} {r.law_state:8s} {r.direction:+5.2f}  {comp_on}  |"
            f"        {_m(r.derivative)} |        {_m(r.proportional)} |    {_m(r.external)} |"
            f"        {bw}  {r.phase_10Hz_deg:7.1f}"
        )
    for name in LOOPS:
        w = rep.worst((name,))
        print(f"worst {name:12s} gain margin {_located(w.gain_margin, 'dB')}")
        print(f"      {'':12s} phase margin {_located(w.phase_margin, 'deg')}")
    return 0
