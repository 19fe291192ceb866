"""`rig design`: margins of the three nested force loops, and section 5's gain design."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "design",
        help="print loop margins for a parameter set; --tune re-derives the gains",
        description="Linearise the digital twin about an operating point and print the gain and phase margins "
        "of the derivative, proportional and external loops (Figure 6), the closed-loop bandwidth and the phase "
        "at 10 Hz. With --tune, apply section 5's procedure (60 deg phase margin, at least 8 dB gain margin, "
        "inner loop first) and print the gains as TOML to paste into a configuration.",
    )
    p.add_argument("--config", help="rig configuration file (default: the paper's demonstrator)")
    p.add_argument(
        "--force",
        type=float,
        action="append",
        default=None,
        help="operating force in N (repeatable; default: 0, 5000, 33000 and 55000 N, the range the "
        "gains are designed for)",
    )
    p.add_argument("--no-compensation", action="store_true", help="analyse with speed compensation off")
    p.add_argument("--tune", action="store_true", help="design the gains, then analyse them")
    p.set_defaults(func=run)


def _fmt(m) -> str:
    gm = "inf" if m.gain_margin_dB == float("inf") else f"{m.gain_margin_dB:6.1f} dB"
    pc = "" if m.phase_crossover_Hz is None else f" at {m.phase_crossover_Hz:5.1f} Hz"
    pm = "inf (no 0 dB crossing)" if m.phase_margin_deg == float("inf") else f"{m.phase_margin_deg:6.1f} deg"
    gc = "" if m.gain_crossover_Hz is None else f" at {m.gain_crossover_Hz:5.1f} Hz"
    return f"gain margin {gm}{pc:12s}  phase margin {pm}{gc}"


def run(args: argparse.Namespace) -> int:

    from rig.config import load_config
    from rig.control.design import DESIGN_FORCES_N, analyse, design_gains, worst
    from rig.control.law import LawParams

    cfg = load_config(args.config)
    lp = LawParams.from_config(cfg)
    if args.tune:
        lp, steps = design_gains(cfg)
        print("# section 5 design, inner loop first, margins held at 0, 5, 33 and 55 kN")
        for st in steps:
            print(f"#   {st.loop:12s} {st.parameter} = {st.value:.4g}  (limited by {st.limited_by})")
        print("[control]")
        print(f"derivative_gain_s_N = {lp.derivative_gain_s_N:.3g}")
        print(f"proportional_gain_1_N = {lp.proportional_gain_1_N:.3g}")
        print(f"integrator_gain_1_N_s = {lp.integrator_gain_1_N_s:.3g}")
    forces = tuple(args.force) if args.force else DESIGN_FORCES_N
    reps = [analyse(cfg, lp, force_N=f, compensation=not args.no_compensation) for f in forces]
    for rep in reps:
        print(
            f"operating point {rep.operating_force_N:g} N, speed compensation {'off' if args.no_compensation else 'on'}"
        )
        print(f"  derivative loop    {_fmt(rep.derivative)}")
        print(f"  proportional loop  {_fmt(rep.proportional)}")
        print(f"  external loop      {_fmt(rep.external)}")
        bw = "not reached" if rep.bandwidth_Hz is None else f"{rep.bandwidth_Hz:.1f} Hz"
        print(f"  closed loop: -3 dB bandwidth {bw}, phase at 10 Hz {rep.phase_10Hz_deg:.1f} deg")
    if len(reps) > 1:
        for name in ("derivative", "proportional", "external"):
            m = worst([getattr(r, name) for r in reps])
            print(f"worst {name:12s} {_fmt(m)}")
    return 0
