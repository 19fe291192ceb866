"""What a run is, as its caller knows it: the part of a log's provenance the supervisor supplies.

The writer adds what it can find out itself (software version and commit, libraries, host,
start time); see :mod:`rig.logs.provenance`. Every field round-trips through the log unchanged:
the dicts are normalised to JSON values when a RunInfo is made (tuples become lists, numpy
scalars plain numbers), so what is stored is exactly what the caller's object holds.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.config import RigConfig


def to_json(value: Any) -> str:
    """JSON text for metadata and event data; numpy values become plain numbers and lists."""
    return json.dumps(value, default=_json_default, sort_keys=True, ensure_ascii=False)


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    return repr(obj)


def json_value(value: Any) -> Any:
    """``value`` as it comes back from JSON (the form a log stores and returns)."""
    return json.loads(to_json(value))


@dataclass(frozen=True, kw_only=True)
class RunInfo:
    """The caller's description of one test run."""

    test_name: str = ""
    campaign: str = ""
    procedure_name: str = ""
    procedure_text: str = ""  # the procedure file as run (TOML or Python source)
    config_text: str = ""  # the rig configuration file as loaded
    config_parsed: dict[str, Any] = field(default_factory=dict)
    operator: str = ""
    backend: str = ""  # name in rig.backend.BACKENDS, e.g. "sim", "can"
    seed: int | None = None  # noise seed (simulator), None when not applicable
    rate_Hz: float = 1000.0  # nominal control rate
    parameters: dict[str, Any] = field(default_factory=dict)  # procedure or campaign parameters
    notes: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "config_parsed", json_value(dict(self.config_parsed)))
        object.__setattr__(self, "parameters", json_value(dict(self.parameters)))

    @property
    def procedure_sha256(self) -> str:
        return hashlib.sha256(self.procedure_text.encode("utf-8")).hexdigest()

    @property
    def config_sha256(self) -> str:
        return hashlib.sha256(self.config_text.encode("utf-8")).hexdigest()

    @staticmethod
    def text_fields() -> tuple[str, ...]:
        """Fields stored as string attributes of the provenance group."""
        return ("test_name", "campaign", "procedure_name", "operator", "backend", "notes")


def config_as_dict(cfg: RigConfig) -> dict[str, Any]:
    """A loaded configuration as plain nested dicts (for ``RunInfo.config_parsed``)."""
    return json_value(cfg.as_dict())
