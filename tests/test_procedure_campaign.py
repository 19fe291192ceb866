"""Campaigns: tests from files, inline tests, grids over parameters, and what they refuse."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure import Campaign, check, load, loads

CFG = load_config()
PAPER = Path("procedures/paper")


def campaign(text: str, tmp_path: Path) -> Campaign:
    c = loads(text, str(tmp_path / "c.toml"), CFG, base_dir=tmp_path)
    assert isinstance(c, Campaign)
    return c


def refusal(text: str, tmp_path: Path) -> str:
    with pytest.raises(ProcedureError) as info:
        check(campaign(text, tmp_path), CFG)
    return str(info.value).replace(str(tmp_path) + "/", "")


TEMPLATE = """
[procedure]
name = "tmpl"
[procedure.parameters]
force_N = 1000.0
comp = true
[[segment]]
kind = "ramp"
force_N = "$force_N"
duration_s = 1
[[segment]]
kind = "sine_disturbance"
amplitude_m = 0.005
frequency_Hz = 1
cycles = 3
speed_compensation = "$comp"
"""


def test_paper_campaign_runs_every_paper_test() -> None:
    camp = load(PAPER / "campaign.toml", CFG)
    assert isinstance(camp, Campaign)
    names = [t.name for t in camp.tests]
    assert names[:7] == [
        "fig08-ramp-55kN",
        "fig09-frequency-response",
        "fig11-0N-0.5Hz",
        "fig12-0N-2Hz",
        "fig13-33kN-0.5Hz",
        "fig14-33kN-1Hz",
        "flow-20mm-0.5Hz",
    ]
    # the grid adds the matrix cells the figures do not show, with and without compensation
    assert names[7:] == [
        "disturbance-0N-1Hz-comp-off",
        "disturbance-0N-1Hz-comp-on",
        "disturbance-33000N-2Hz-comp-off",
        "disturbance-33000N-2Hz-comp-on",
    ]
    grid = camp.tests[9]
    assert grid.parameters == {"force_N": 33000.0, "frequency_Hz": 2.0, "speed_compensation": False}
    sine = grid.procedure.segments[2]
    assert (sine.frequency_Hz, sine.speed_compensation, grid.procedure.segments[0].force_N) == (2.0, False, 33000.0)
    assert len({t.sha256 for t in camp.tests}) == len(camp.tests)
    assert camp.name == "paper"


def test_every_paper_file_checks_on_its_own() -> None:
    for path in sorted(PAPER.glob("*.toml")):
        check(load(path, CFG), CFG)


def test_inline_grid_with_name_template_and_exclude(tmp_path: Path) -> None:
    c = campaign(
        """
[campaign]
name = "g"
operator = "ana"
[[test]]
name = "d-{F:g}-{f:g}Hz-{comp}"
[test.grid]
F = [0, 20000]
f = [0.5, 1.0]
comp = [false, true]
[[test.exclude]]
F = 0
f = 1.0
[[test.segment]]
kind = "ramp"
force_N = "$F"
duration_s = 1
[[test.segment]]
kind = "sine_disturbance"
amplitude_m = 0.01
frequency_Hz = "$f"
cycles = 3
speed_compensation = "$comp"
""",
        tmp_path,
    )
    assert c.operator == "ana"
    assert [t.name for t in c.tests] == [
        "d-0-0.5Hz-off",
        "d-0-0.5Hz-on",
        "d-20000-0.5Hz-off",
        "d-20000-0.5Hz-on",
        "d-20000-1Hz-off",
        "d-20000-1Hz-on",
    ]
    assert all(t.origin == "inline" for t in c.tests)
    plan = check(c, CFG)
    assert len(plan.tests) == 6
    assert "campaign g (operator ana)" in plan.table().splitlines()[0]


def test_file_template_grid_and_python_grid(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(TEMPLATE)
    (tmp_path / "p.py").write_text(
        "from rig.procedure import Ramp\n"
        "def procedure(config, level=1.0):\n"
        "    yield Ramp(force_N=level, duration_s=1)\n"
    )
    c = campaign(
        """
[[test]]
procedure = "t.toml"
[test.grid]
force_N = [500.0, 1500.0]
[[test]]
name = "py"
procedure = "p.py"
[test.grid]
level = [10.0, 20.0]
""",
        tmp_path,
    )
    assert [t.name for t in c.tests] == ["tmpl-force_N=500.0", "tmpl-force_N=1500.0", "py-level=10.0", "py-level=20.0"]
    assert c.tests[1].procedure.segments[0].force_N == 1500.0
    assert c.tests[1].procedure.segments[1].speed_compensation is True  # the template's default
    plan = check(c, CFG)
    assert plan.tests[3][1].segments[0].peak_force_N == 20.0
    assert c.tests[0].sha256 != c.tests[1].sha256


def test_campaign_refusals(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(TEMPLATE)
    assert refusal('[[test]]\nprocedure = "t.toml"\n[test.grid]\nforce = [1.0]\n', tmp_path) == (
        "c.toml: test[0].grid.force = 1.0: not a parameter of t.toml (its [procedure.parameters]: comp, force_N)"
    )
    assert refusal('[[test]]\nprocedure = "missing.toml"\n', tmp_path) == (
        "c.toml: test[0].procedure = 'missing.toml': procedure file missing.toml not found"
    )
    assert refusal('[[test]]\nprocedure = "t.toml"\n[[test]]\nprocedure = "t.toml"\n', tmp_path) == (
        "c.toml: test[1].name = 'tmpl': duplicate test name (also test[0]): a campaign resumes by name"
    )
    assert refusal('[[test]]\nprocedure = "t.toml"\n[[test.segment]]\nkind = "hold"\nduration_s = 1\n', tmp_path) == (
        "c.toml: test[0].segment = '...': a test names a procedure file or has segments, not both"
    )
    assert refusal('[[test]]\nname = "x"\n', tmp_path) == (
        'c.toml: test[0].procedure = (missing): a test names a procedure file (procedure = "file.toml") or has '
        "[[test.segment]]s"
    )
    assert refusal('[[test]]\n[test.grid]\nf = [1.0]\n[[test.segment]]\nkind = "hold"\nduration_s = 1\n', tmp_path) == (
        'c.toml: test[0].grid.f = 1.0: grid parameter used nowhere in the test: write "$f" where its value goes'
    )
    assert refusal(
        '[[test]]\nprocedure = "t.toml"\n[test.grid]\nforce_N = [1.0]\n[[test.exclude]]\nforce_N = 2.0\n', tmp_path
    ) == ("c.toml: test[0].exclude[0].force_N = 2.0: not among the grid's values [1.0]")
    assert refusal(
        '[[test]]\nprocedure = "t.toml"\n[test.grid]\nforce_N = [1.0]\n[[test.exclude]]\nforce_N = 1.0\n', tmp_path
    ) == ("c.toml: test[0].exclude = [{'force_N': 1.0}]: excludes every combination of the grid")
    assert refusal('[[test]]\nprocedure = "t.toml"\n[test.grid]\nforce_N = []\n', tmp_path) == (
        "c.toml: test[0].grid.force_N = []: expected a non-empty array of values"
    )
    assert refusal('[campaign]\nname = "c"\nowner = "x"\n[[test]]\nprocedure = "t.toml"\n', tmp_path) == (
        "c.toml: campaign.owner = 'x': unknown key for [campaign] (known: description, name, operator)"
    )
    assert refusal('[campaign]\nname = "c"\n', tmp_path) == (
        "c.toml: test = (missing): a campaign needs at least one [[test]]"
    )


def test_error_inside_a_grid_test_says_which_combination(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(TEMPLATE)
    msg = refusal('[[test]]\nprocedure = "t.toml"\n[test.grid]\nforce_N = [1000.0, 90000.0]\n', tmp_path)
    assert msg == (
        "t.toml: segment[0].force_N = 90000.0: force command reaches 90000 N: allowed |force| <= "
        "78000 N (actuator.max_force_N) (test 'tmpl-force_N=90000.0', test[0] of c.toml)"
    )
    msg = refusal('[[test]]\nprocedure = "t.toml"\n[test.grid]\ncomp = [true, "maybe"]\n', tmp_path)
    assert msg == (
        "t.toml: segment[1].speed_compensation = 'maybe': expected true or false (in test[0] of c.toml, "
        "grid values {'comp': 'maybe'})"
    )


def test_grid_keeps_true_apart_from_one(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(TEMPLATE)
    c = campaign(
        '[[test]]\nname = "x-{force_N}"\nprocedure = "t.toml"\n[test.grid]\nforce_N = [1, 1.0, 2]\n'
        "[[test.exclude]]\nforce_N = 2\n",
        tmp_path,
    )
    assert [t.name for t in c.tests] == ["x-1", "x-1.0"]
