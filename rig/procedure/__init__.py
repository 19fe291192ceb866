"""Test procedures: segments, the file formats, and the check against the rig's envelope.

    from rig.procedure import load, check
    plan = check(load("procedures/paper/fig13_33kN_0p5Hz.toml", cfg), cfg)
    print(plan.table())

A procedure is a sequence of segments (:mod:`rig.procedure.segments`), read from TOML or made
by a Python generator (:mod:`rig.procedure.loader`); a campaign is a list of such tests.
:mod:`rig.procedure.envelope` refuses anything beyond the rig's force, stroke, velocity,
valve flow or duration, and :mod:`rig.procedure.plan` is what it returns. docs/procedures.md
is the format reference.
"""

from rig.procedure.acceptance import Criterion, Verdict, evaluate
from rig.procedure.envelope import Envelope, check, check_procedure, check_segment
from rig.procedure.loader import Campaign, Procedure, Test, load, load_procedure, loads
from rig.procedure.plan import CampaignPlan, Plan, SegmentPlan
from rig.procedure.segments import KINDS, Curve, Hold, Ramp, SineDisturbance, SineForce, Sweep

__all__ = [
    "KINDS",
    "Campaign",
    "CampaignPlan",
    "Criterion",
    "Curve",
    "Envelope",
    "Hold",
    "Plan",
    "Procedure",
    "Ramp",
    "SegmentPlan",
    "SineDisturbance",
    "SineForce",
    "Sweep",
    "Test",
    "Verdict",
    "check",
    "check_procedure",
    "check_segment",
    "evaluate",
    "load",
    "load_procedure",
    "loads",
]
