"""``[logging] bus_capture``: the raw CAN traffic of a CAN-backend run beside its log, written by the
recorder from the loop's frames ring, read back with python-can's own readers (issue 16)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from rig.cli import EXIT_OK, main
from rig.logs import open_log

DBC = Path(__file__).resolve().parents[1] / "drivers" / "rig.dbc"
PROC = (
    '[procedure]\nname = "p"\n[[segment]]\nkind = "ramp"\nforce_N = 2000\nduration_s = 0.3\n'
    '[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = 0.3\n'
)
READERS = {"blf": can.BLFReader, "asc": can.ASCReader}


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_every_cycle_of_a_can_run_is_in_its_bus_capture(tmp_path: Path, fmt: str) -> None:
    (tmp_path / "p.toml").write_text(PROC)
    (tmp_path / "capture.toml").write_text(f'[logging]\nbus_capture = "{fmt}"\n')
    out = tmp_path / "out"
    args = ["run", str(tmp_path / "p.toml"), "--backend", "can-virtual", "--config", str(tmp_path / "capture.toml")]
    assert main([*args, "--out", str(out), "--quiet"]) == EXIT_OK
    log = open_log(out / "p.h5")
    trace = out / f"p.h5.{fmt}"
    msgs = list(READERS[fmt](str(trace)))
    db = cantools.database.load_file(str(DBC))
    known = {m.frame_id for m in db.messages}
    assert msgs and {m.arbitration_id for m in msgs} <= known  # nothing but the rig's own messages
    by_id = Counter((m.arbitration_id, m.is_rx) for m in msgs)
    command = db.get_message_by_name("SV_COMMAND")
    pressures = db.get_message_by_name("IO_PRESSURES")
    rows = log.channels["time"].values.shape[0]
    # one command sent and one pressure frame received per cycle of the log (the capture begins as
    # the log opens and ends as it closes: a few cycles apart at either end)
    assert abs(by_id[(command.frame_id, False)] - rows) <= 5
    assert abs(by_id[(pressures.frame_id, True)] - rows) <= 5
    # the commands on the bus are the log's valve commands, cycle for cycle (16-bit on the bus)
    sent = np.array(
        [command.decode(bytes(m.data))["ValveCommand"] for m in msgs if m.arbitration_id == command.frame_id]
    )
    logged = log.channels["valve_command"].values
    n = min(sent.size, logged.size) - 10
    best = min(range(-5, 6), key=lambda k: float(np.max(np.abs(sent[5 + k : 5 + k + n] - logged[5 : 5 + n]))))
    assert np.max(np.abs(sent[5 + best : 5 + best + n] - logged[5 : 5 + n])) <= 3.1e-5
    note = [e for e in log.events if e.message.startswith("bus capture: ")]
    assert note and note[-1].data["frames"] == len(msgs) and note[-1].data["frames_lost"] == 0


def test_no_capture_unless_asked(tmp_path: Path) -> None:
    (tmp_path / "p.toml").write_text(PROC)
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "p.toml"), "--backend", "can-virtual", "--out", str(out), "--quiet"]) == EXIT_OK
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["p.h5"]
