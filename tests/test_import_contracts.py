"""The import contracts in pyproject.toml ([tool.importlinter], checked by ``lint-imports``) name rig's
rooms one by one where import-linter has no "everything but" form: a room added later must be named
there too, or the seam it should keep goes unchecked."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _contracts() -> dict[str, dict]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return {c["id"]: c for c in data["tool"]["importlinter"]["contracts"]}


def _rooms(package: str) -> set[str]:
    """Direct submodules and subpackages of ``package`` (a folder under the source tree)."""
    folder = ROOT.joinpath(*package.split("."))
    names = {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}
    names |= {p.name for p in folder.iterdir() if (p / "__init__.py").is_file()}
    return {f"{package}.{n}" for n in names}


def test_the_product_outside_its_command_layer_is_named_room_by_room():
    named = set(_contracts()["product-knows-no-backend"]["source_modules"])
    assert named == _rooms("rig") - {"rig.commands", "rig.cli"}


def test_analysis_is_forbidden_every_room_but_errors():
    forbidden = set(_contracts()["analysis-is-pure"]["forbidden_modules"])
    assert _rooms("rig") - {"rig.analysis", "rig.errors"} <= forbidden
    assert {"sim_backend", "drivers"} <= forbidden


def test_the_supervisor_may_import_only_the_protocol_of_procedures():
    c = _contracts()["supervisor-knows-segments-only"]
    assert c["as_packages"] is False  # so rig.procedure (its __init__) can be forbidden without its protocol
    forbidden = set(c["forbidden_modules"])
    assert _rooms("rig.procedure") - {"rig.procedure.protocol"} <= forbidden
    assert "rig.procedure" in forbidden and "rig.procedure.protocol" not in forbidden
    for room in ("rig.session", "rig.logs", "rig.report", "rig.tui"):
        assert {room, f"{room}.**"} <= forbidden, room


def test_every_ignored_import_says_why_it_may_stay_for_now():
    """An ignored import is a known break of a seam, kept only while its module is being removed."""
    lines = (ROOT / "pyproject.toml").read_text(encoding="utf-8").splitlines()
    for c in _contracts().values():
        for ignored in c.get("ignore_imports", []):
            at = next(i for i, line in enumerate(lines) if line.strip().startswith(f'"{ignored}"'))
            comment = []
            while lines[at - 1].strip().startswith("#"):
                at -= 1
                comment.insert(0, lines[at].strip("# "))
            assert "being removed:" in " ".join(comment), (c["id"], ignored)
