"""Checksums in the log: a damaged file is reported, never called complete, never a traceback (issue 14).

The damaged files are real logs written by LogWriter with bits flipped, bytes replaced and 4 KB blocks
zeroed. ``rig log info`` runs on them in a worker process with a time limit (a crash or a hang in HDF5
fails the test instead of taking pytest with it); the same worker reads every object and attribute of
the file with plain h5py, which is the judge of whether the data still reads back as written.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.cli import EXIT_FAILED, EXIT_LOG, EXIT_OK, main
from rig.errors import LogFormatError
from rig.logs import LoggingSettings, LogWriter, RunInfo, open_log, recover_log
from rig.logs import format as fmt
from rig.logs.integrity import fletcher32
from rig.stream import Event, SampleBlock

REPO = Path(__file__).resolve().parents[1]
NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
FAST = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=64)
BLOCK = 4096


def info_of_run() -> RunInfo:
    return RunInfo(
        test_name="step 10 kN",
        campaign="commissioning",
        procedure_name="step",
        procedure_text='[[segment]]\nkind = "ramp"\nforce_N = 1e4\nduration_s = 0.2\n',
        config_text="[actuator]\nmax_force_N = 78000.0\n",
        config_parsed={"actuator": {"max_force_N": 78000.0, "area_m2": 2.8e-3}, "limits": {"states": ["armed"]}},
        operator="A. Operator",
        backend="sim",
        seed=7,
        parameters={"amplitude_N": 1.0e4, "label": "é"},
        notes="integrity test",
    )


def write_small_log(path: Path, info: RunInfo | None = None, status: str = "completed") -> None:
    """A small real log: 300 rows of control and truth in 5 chunks, provenance, a few events."""
    w = LogWriter(path, info or info_of_run(), truth_channels=TRUTH_CHANNELS, settings=FAST)
    w.start()
    rng = np.random.default_rng(3)
    for b in range(6):
        rows = rng.normal(size=(50, NC)) * 1e4
        rows[:, 0] = np.arange(50 * b, 50 * (b + 1)) / 1000.0
        w.submit(SampleBlock(rows, rows[:, :NT] * 0.5))
        w.submit(Event(rows[0, 0], "state", "running", f"block {b}", {"b": b}))
    w.close(status, "procedure completed")


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("integrity") / "good.h5"
    write_small_log(path)
    return path


def info(path: Path, *extra: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["log", "info", *extra, str(path)])
    return code, out.getvalue(), err.getvalue()


def damaged_copy(src: Path, dst: Path, offset: int, data: bytes) -> Path:
    raw = bytearray(src.read_bytes())
    raw[offset : offset + len(data)] = data
    dst.write_bytes(bytes(raw))
    return dst


# --- the checksum itself ----------------------------------------------------------------------------------
@settings(max_examples=60)
@given(st.binary(min_size=1, max_size=20000), st.sampled_from(["as is", "zeros", "ones", "odd tail"]))
def test_fletcher32_is_exactly_hdf5s(tmp_path_factory: pytest.TempPathFactory, data: bytes, shape: str) -> None:
    """The writer's Fletcher-32 is the one HDF5's fletcher32 filter stores (compared on HDF5's own chunk)."""
    if shape == "zeros":
        data = bytes(len(data))
    elif shape == "ones":
        data = b"\xff" * len(data)
    elif shape == "odd tail":
        data = data + b"\x01" if len(data) % 2 == 0 else data
    path = tmp_path_factory.mktemp("f32") / "c.h5"
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("x", data=np.frombuffer(data, np.uint8), chunks=(len(data),), fletcher32=True)
        _, stored = ds.id.read_direct_chunk((0,))
    assert stored[:-4] == data and fletcher32(data) == int.from_bytes(stored[-4:], "little")


def test_a_large_chunk_of_every_byte_value_checks_like_hdf5(tmp_path: Path) -> None:
    data = np.tile(np.arange(256, dtype=np.uint8), 40_000)[:-1]  # 10 MB, odd: many blocks and the tail
    with h5py.File(tmp_path / "big.h5", "w") as f:
        ds = f.create_dataset("x", data=data, chunks=(data.size,), fletcher32=True)
        _, stored = ds.id.read_direct_chunk((0,))
    assert fletcher32(data.tobytes()) == int.from_bytes(stored[-4:], "little")


# --- a good log and a damaged one ---------------------------------------------------------------------------
def test_a_good_log_checks_and_hdf5_itself_checks_every_chunk(good: Path) -> None:
    with open_log(good) as log:
        assert log.complete and log.verified and log.metadata_checked and log.problems == []
        assert log.condition == "complete"
    code, out, _ = info(good)
    assert code == EXIT_OK and "integrity  checked: every chunk's Fletcher-32 and the metadata checksums match" in out
    with h5py.File(good, "r") as f:  # plain h5py: the filter pipeline shuffle, deflate, fletcher32
        ds = f["control/data"]
        assert ds.fletcher32 and ds.compression == "gzip" and f["events"].fletcher32
        assert len(fmt.attr_text(f["status"][0][fmt.DIGEST_FIELD])) == 64


def test_a_damaged_chunk_is_named_by_its_rows_and_hdf5_refuses_it(good: Path, tmp_path: Path) -> None:
    with h5py.File(good, "r") as f:
        chunk = f["control/data"].id.get_chunk_info(2)
    bad = damaged_copy(
        good, tmp_path / "chunk.h5", chunk.byte_offset + 17, bytes([good.read_bytes()[chunk.byte_offset + 17] ^ 4])
    )
    with open_log(bad) as log:
        assert not log.complete and log.condition == "damaged"
        assert [str(p) for p in log.problems] == [
            "/control/data rows 128 to 191: chunk checksum (Fletcher-32) does not match: these rows are damaged"
        ]
        with pytest.raises(LogFormatError, match="cannot read"):
            log.channels["force"]
    with h5py.File(bad, "r") as f, pytest.raises(OSError):
        f["control/data"][128:192]  # any HDF5 reader refuses the chunk: its Fletcher-32 fails
    code, out, _ = info(bad)
    assert code == EXIT_LOG and "DAMAGED" in out and "rows 128 to 191" in out and "status     completed" not in out


def test_rig_report_names_a_damaged_log_and_exits_6(good: Path, tmp_path: Path) -> None:
    bad = damaged_copy(good, tmp_path / "bad.h5", good.read_bytes().index(b"A. Operator"), b"B")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["report", str(bad), str(good), "--out", str(tmp_path / "report"), "--quiet"])
    assert code == EXIT_LOG
    assert f"rig report: {bad}: damaged: the file is damaged: /provenance" in err.getvalue()
    assert str(good) not in err.getvalue().replace(str(bad), "")


def flip(path: Path, dst: Path, needle: bytes, at: int = 0, bit: int = 0) -> Path:
    raw = path.read_bytes()
    i = raw.index(needle) + at
    return damaged_copy(path, dst, i, bytes([raw[i] ^ (1 << bit)]))


@pytest.mark.parametrize(
    ("needle", "part"),
    [
        (b"max_force_N = 78000.0", "/provenance: checksum does not match"),  # the configuration as run
        (b'{"actuator"', "/provenance: checksum does not match"),  # config_parsed: no JSONDecodeError
        (b"procedure completed", "/status: checksum does not match"),  # the reason of the final status
        (b"Time since the start", "/control, /truth: checksum does not match"),  # a channel description
    ],
)
def test_damaged_metadata_names_its_part(good: Path, tmp_path: Path, needle: bytes, part: str) -> None:
    bad = flip(good, tmp_path / "meta.h5", needle, at=3, bit=1)
    code, out, err = info(bad)
    assert code == EXIT_LOG and part in out and "DAMAGED" in out, out + err
    code, out, _ = info(bad, "--json")
    md = json.loads(out)
    assert code == EXIT_LOG and md["complete"] is False and md["condition"] == "damaged"
    assert any(p.startswith(part) for p in md["problems"])


def test_a_value_changed_after_close_is_damage(good: Path, tmp_path: Path) -> None:
    """A log edited after its writer closed it (the operator renamed) no longer matches its checksums."""
    bad = tmp_path / "edited.h5"
    shutil.copy(good, bad)
    with h5py.File(bad, "r+") as f:
        f["provenance"].attrs["operator"] = np.bytes_(b"Someone Else")
    with open_log(bad) as log:
        assert not log.complete and log.run_info.operator == "Someone Else"
        assert [p.part for p in log.problems] == ["/provenance"]


def test_a_flipped_status_word_is_damage_not_incomplete(good: Path, tmp_path: Path) -> None:
    bad = flip(good, tmp_path / "status.h5", b"completed\x00", at=5, bit=2)  # 'completed' -> 'compleued'...
    with open_log(bad) as log:
        assert log.status not in fmt.FINAL_STATUSES and log.condition == "damaged"
    assert info(bad)[0] == EXIT_LOG


def test_json_exits_as_plain_info_does(good: Path, tmp_path: Path) -> None:
    running = tmp_path / "running.h5"
    shutil.copy(good, running)
    with h5py.File(running, "r+") as f:
        f[fmt.STATUS][0:1] = fmt.status_record(status=fmt.STATUS_RUNNING)  # as a killed writer leaves it
    junk = tmp_path / "junk.h5"
    junk.write_bytes(good.read_bytes()[: 3 * BLOCK])  # truncated
    zeroed = damaged_copy(good, tmp_path / "zeroed.h5", 2 * BLOCK, bytes(BLOCK))
    for path, code in ((good, EXIT_OK), (running, EXIT_FAILED), (junk, EXIT_LOG), (zeroed, EXIT_LOG)):
        plain, as_json = info(path)[0], info(path, "--json")
        assert plain == as_json[0] == code, path
        json.loads(as_json[1])  # JSON even for a file that is no readable log


def test_names_from_the_log_are_printed_escaped(tmp_path: Path) -> None:
    path = tmp_path / "ansi.h5"
    write_small_log(
        path,
        RunInfo(test_name="line\nbreak", operator="\x1b[31mred\x1b[0m", procedure_name="bidi\u202eevil", backend="sim"),
    )
    code, out, _ = info(path)
    assert code == EXIT_OK
    assert "\x1b" not in out and "\u202e" not in out and "line\nbreak" not in out
    assert "\\x1b[31mred\\x1b[0m" in out and "line\\nbreak" in out and "\\u202e" in out


def test_an_old_log_without_checksums_says_it_is_not_checked(good: Path, tmp_path: Path) -> None:
    old = tmp_path / "v1.h5"
    shutil.copy(good, old)
    with h5py.File(old, "r+") as f:
        f.attrs["format_version"] = 1
    with open_log(old) as log:
        assert not log.verified and log.problems == [] and log.complete
    code, out, _ = info(old)
    assert code == EXIT_OK and "not checked: format version 1 logs carry no checksums" in out


def test_a_recovered_copy_checks_and_is_still_incomplete(good: Path, tmp_path: Path) -> None:
    crashed = tmp_path / "crashed.h5"
    shutil.copy(good, crashed)
    with h5py.File(crashed, "r+") as f:
        f[fmt.STATUS][0:1] = fmt.status_record(status=fmt.STATUS_RUNNING, rows=300, events=6)
    copy = recover_log(crashed).path
    with open_log(copy) as log:
        assert log.recovered and log.verified and log.problems == [] and not log.complete
        assert log.condition == "incomplete"


# --- random damage: never called complete unless everything reads back -------------------------------------
WORKER = r"""
import contextlib, io, json, sys, traceback
import h5py, numpy as np
from rig.cli import main

def snapshot(path):
    out = {}
    with h5py.File(path, "r") as f:
        names = []
        f.visit(names.append)
        for name in [""] + sorted(names):
            obj = f[name] if name else f
            for key in sorted(obj.attrs.keys()):
                value = obj.attrs[key]
                out[name + "@" + key] = repr(value.tolist() if isinstance(value, np.ndarray) else value)
            if isinstance(obj, h5py.Dataset):
                value = obj[()]
                data = value.tobytes() if isinstance(value, np.ndarray) else value
                out[name] = repr((str(obj.dtype), obj.shape, data))
    return out

reference = snapshot(sys.argv[1])
print("ready", flush=True)
for line in sys.stdin:
    path = line.strip()
    try:
        same = snapshot(path) == reference
    except Exception:
        same = False
    result = {"same": same}
    for key, extra in (("plain", []), ("json", ["--json"])):
        out, err = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                result[key] = main(["log", "info", *extra, path])
        except BaseException:
            result[key] = None
            result["traceback"] = traceback.format_exc()[-3000:]
        result[key + "_out"] = out.getvalue()[-1500:] + err.getvalue()[-500:]
    print(json.dumps(result), flush=True)
"""


class InfoWorker:
    """``rig log info`` and the plain-h5py judge in a process of their own, one damaged file at a time."""

    def __init__(self, reference: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", WORKER, str(reference)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        assert self._line(120.0) == "ready"

    def _line(self, timeout_s: float) -> str:
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)  # type: ignore[arg-type]
        if not sel.select(timeout_s):  # a generous bound: only a hang or a crash gets near it
            self.proc.kill()
            pytest.fail("rig log info hung on a damaged log (no answer in 120 s)")
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
        if not line:
            pytest.fail(f"rig log info crashed on a damaged log: exit {self.proc.wait()}: {self.proc.stderr.read()}")  # type: ignore[union-attr]
        return line.strip()

    def check(self, path: Path) -> dict:
        self.proc.stdin.write(f"{path}\n")  # type: ignore[union-attr]
        self.proc.stdin.flush()  # type: ignore[union-attr]
        return json.loads(self._line(120.0))

    def close(self) -> None:
        self.proc.stdin.close()  # type: ignore[union-attr]
        self.proc.wait(timeout=60)
        self.proc.stdout.close()  # type: ignore[union-attr]
        self.proc.stderr.close()  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def worker(good: Path) -> Iterator[InfoWorker]:
    w = InfoWorker(good)
    yield w
    w.close()


def assert_never_called_complete_when_damaged(result: dict, what: str) -> None:
    assert "traceback" not in result, f"{what}: {result['traceback']}"
    assert result["plain"] == result["json"], f"{what}: plain exits {result['plain']}, --json {result['json']}"
    if result["same"]:
        assert result["plain"] in (EXIT_OK, EXIT_LOG), f"{what}: {result['plain_out']}"
    else:  # something no longer reads back exactly as written
        assert result["plain"] == EXIT_LOG, f"{what}: exit {result['plain']}: {result['plain_out']}"
        assert "completed: procedure completed\n" not in result["plain_out"].split("status     ", 1)[-1][:40]


DAMAGE = st.lists(
    st.one_of(
        st.tuples(st.just("bit"), st.integers(0, 2**31), st.integers(0, 7)),
        st.tuples(st.just("byte"), st.integers(0, 2**31), st.integers(0, 255)),
        st.tuples(st.just("zero 4 KB"), st.integers(0, 2**31), st.just(0)),
    ),
    min_size=1,
    max_size=3,
)


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=DAMAGE)
def test_random_damage_is_never_called_complete(good: Path, worker: InfoWorker, tmp_path: Path, damage: list) -> None:
    raw = bytearray(good.read_bytes())
    done = []
    for kind, where, value in damage:
        if kind == "bit":
            i = where % len(raw)
            raw[i] ^= 1 << value
        elif kind == "byte":
            i = where % len(raw)
            raw[i] = value
        else:
            i = (where % (len(raw) // BLOCK + 1)) * BLOCK
            raw[i : i + BLOCK] = bytes(len(raw[i : i + BLOCK]))
        done.append(f"{kind} at {i}")
    path = tmp_path / f"damaged-{os.getpid()}-{abs(hash(tuple(damage)))}.h5"  # a new file (inode) each time
    path.write_bytes(bytes(raw))
    result = worker.check(path)
    event(f"exit {result['plain']}, {'reads back as written' if result['same'] else 'damaged'}")
    assert_never_called_complete_when_damaged(result, ", ".join(done))


def test_every_zeroed_4kb_block_is_reported(good: Path, worker: InfoWorker, tmp_path: Path) -> None:
    size = good.stat().st_size
    for k in range(-(-size // BLOCK)):
        bad = damaged_copy(good, tmp_path / f"zero{k}.h5", k * BLOCK, bytes(min(BLOCK, size - k * BLOCK)))
        result = worker.check(bad)
        assert_never_called_complete_when_damaged(result, f"block {k} zeroed")
        assert not result["same"] and result["plain"] == EXIT_LOG  # every block of this log holds something
