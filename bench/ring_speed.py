"""Speed of the shared-memory transport the loop process stands on (rig.supervisor.rings and friends).

    python bench/ring_speed.py [--quick] [--json]

Measures, in one run: ns per compiled ``ring_push`` of a 26-value cycle row (called from compiled
code, as the cycle will), ns per compiled ``ring_pop`` of a setpoint row and per ``ring_room`` check
over 8 reader slots; the same push from Python for comparison; rows/s a reader in another process
copies out of a filled ring; rows/s of a lockstep stream (writer waits for a blocking reader in
another process, small ring); the cost of the loop's empty command check (``pending`` and
``drain``) and of an event put and a heartbeat beat from Python. Prints one JSON object last.
Times are noisy on a shared machine: compare figures of one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from rig.channels import CONTROL_CHANNELS  # noqa: E402
from rig.stream import Event  # noqa: E402
from rig.supervisor.command_channel import CommandChannel  # noqa: E402
from rig.supervisor.event_ring import EventRing  # noqa: E402
from rig.supervisor.heartbeats import Heartbeats  # noqa: E402
from rig.supervisor.ring_kernels import ring_pop, ring_push, ring_room  # noqa: E402
from rig.supervisor.rings import RowRing  # noqa: E402

WIDTH = len(CONTROL_CHANNELS)

READER_CHILD = """
import sys, time
from rig.supervisor.rings import RowRing
ring = RowRing.attach(sys.argv[1])
rd = ring.reader("bench", start="oldest")
rd.read(0)  # load the compiled kernel outside the timing
n = 0
t0 = time.perf_counter()
while rd.available:
    rows, lost = rd.read(4096)
    n += rows.shape[0]
dt = time.perf_counter() - t0
print(n, dt, rd.lost)
"""

STREAM_CHILD = """
import sys, time
from rig.supervisor.rings import RowRing
ring = RowRing.attach(sys.argv[1])
rd = ring.reader("recorder", blocking=True)
print("ready", flush=True)
n = 0
while True:
    closed = ring.writer_closed
    rows, lost = rd.read(4096)
    n += rows.shape[0]
    if closed and rd.available == 0:
        break
    if not rows.shape[0]:
        rd.wait_readable(1.0, poll_s=0.0001)
print(n, rd.lost)
"""


@njit(cache=True)
def _push_many(hdr: np.ndarray, data: np.ndarray, n: int) -> int:
    row = np.zeros(data.shape[1])
    k = 0
    for i in range(n):
        row[0] = i
        k = ring_push(hdr, data, row)
    return k


@njit(cache=True)
def _pop_many(hdr: np.ndarray, data: np.ndarray, slot: int, n: int) -> int:
    out = np.zeros(data.shape[1])
    got = 0
    for _ in range(n):
        got += ring_pop(hdr, data, slot, out, 0)
    return got


@njit(cache=True)
def _room_many(hdr: np.ndarray, n: int) -> int:
    s = 0
    for i in range(n):
        s += ring_room(hdr, i, 0)
    return s


def per_call_ns(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t0) / n


def bench_compiled(n: int) -> dict[str, float]:
    ring = RowRing.create(WIDTH, 65536, slots=8)
    sp = RowRing.create(4, n, slots=1)
    try:
        for k in range(8):
            ring.reader(f"r{k}", blocking=k % 2 == 0)
        _push_many(ring.header, ring.data, 10)  # compile / load from cache outside the timing
        push = per_call_ns(lambda: _push_many(ring.header, ring.data, n), n)
        _room_many(ring.header, 1)
        room = per_call_ns(lambda: _room_many(ring.header, n), n)
        sp.writer().write_rows(np.zeros((n, 4)))
        slot = sp.reader("cycle", blocking=True, start="oldest").slot
        assert slot is not None
        _pop_many(sp.header, sp.data, slot, 0)
        pop = per_call_ns(lambda: _pop_many(sp.header, sp.data, slot, n), n)
        w = ring.writer()
        row = np.zeros(WIDTH)
        m = max(1000, n // 50)
        py_push = timeit.timeit("w.push(row)", globals={"w": w, "row": row}, number=m) / m * 1e9
        return {"push_ns": push, "pop_ns": pop, "room_8_slots_ns": room, "python_push_ns": py_push}
    finally:
        for r in (ring, sp):
            r.close()
            r.unlink()


def bench_reader_process(rows: int) -> dict[str, float]:
    ring = RowRing.create(WIDTH, rows, slots=2)
    try:
        ring.writer().write_rows(np.random.default_rng(0).random((rows, WIDTH)))
        out = subprocess.run(
            [sys.executable, "-c", READER_CHILD, ring.name], capture_output=True, text=True, check=True
        ).stdout.split()
        n, dt, lost = int(out[0]), float(out[1]), int(out[2])
        assert n == rows and lost == 0, out
        return {"reader_process_rows_per_s": n / dt, "reader_process_MB_per_s": n * WIDTH * 8 / dt / 1e6}
    finally:
        ring.close()
        ring.unlink()


def bench_lockstep_stream(rows: int) -> dict[str, float]:
    ring = RowRing.create(WIDTH, 4096, slots=2)
    try:
        p = subprocess.Popen(
            [sys.executable, "-c", STREAM_CHILD, ring.name], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        w = ring.writer()
        h, d = ring.header, ring.data
        row = np.zeros(WIDTH)
        waits = 0
        t0 = time.perf_counter()
        for i in range(rows):
            while ring_room(h, 0, 0) < 1:  # lockstep: wait for the recorder, as the sim loop will
                waits += 1
                time.sleep(0)
            row[0] = i
            ring_push(h, d, row)
        w.close()
        out, err = p.communicate(timeout=300)
        dt = time.perf_counter() - t0
        n, lost = (int(v) for v in out.split())
        assert p.returncode == 0 and n == rows and lost == 0, (out, err)
        return {"lockstep_stream_rows_per_s": rows / dt, "lockstep_writer_waits": waits}
    finally:
        ring.close()
        ring.unlink()


def bench_python_calls(n: int) -> dict[str, float]:
    ch = CommandChannel.create()
    ev = EventRing.create()
    hb = Heartbeats.create()
    try:
        server = ch.server()
        w = ev.writer()
        e = Event(1.0, "limit", "running", "force limit indicate: 80 kN > 78 kN", {"value_N": 80e3, "limit_N": 78e3})
        hb.join("loop")
        g = {"server": server, "w": w, "e": e, "hb": hb}

        def ns(stmt: str, number: int) -> float:
            return timeit.timeit(stmt, globals=g, number=number) / number * 1e9

        pending, drain = ns("server.pending", n), ns("server.drain()", n)
        put, beat = ns("w.put(e)", max(1000, n // 20)), ns("hb.beat('loop')", n)
        client = ch.client()

        def round_trips(k: int) -> None:
            for _ in range(k):
                f = client.send("arm")
                (req,) = server.drain()
                server.reply(req.id, True, "armed")
                client.poll()
                f.result(0)

        round_trips(10)  # load the record kernels outside the timing
        rtt = per_call_ns(lambda: round_trips(2000), 2000)
        return {
            "command_pending_empty_ns": pending,
            "command_drain_empty_ns": drain,
            "event_put_ns": put,
            "heartbeat_beat_ns": beat,
            "command_round_trip_in_process_ns": rtt,
        }
    finally:
        for x in (ch, ev, hb):
            x.close()
            x.unlink()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a run of a few seconds")
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    args = ap.parse_args(argv)
    n = 200_000 if args.quick else 2_000_000
    out: dict[str, float | int | str | bool] = {"bench": "ring_speed", "quick": args.quick, "row_width": WIDTH}
    out.update(bench_compiled(n))
    out.update(bench_reader_process(32_768 if args.quick else 262_144))
    out.update(bench_lockstep_stream(50_000 if args.quick else 500_000))
    out.update(bench_python_calls(100_000 if args.quick else 1_000_000))
    out["push_fraction_of_1ms_cycle"] = out["push_ns"] / 1e6  # type: ignore[operator]
    out["python_over_compiled_push"] = out["python_push_ns"] / out["push_ns"]  # type: ignore[operator]
    if not args.json:
        print(f"compiled push of a {WIDTH}-value row  {out['push_ns']:8.1f} ns")
        print(f"the same push from Python            {out['python_push_ns']:8.1f} ns")
        print(f"compiled pop of a setpoint row       {out['pop_ns']:8.1f} ns")
        print(f"compiled room check, 8 slots         {out['room_8_slots_ns']:8.1f} ns")
        print(f"reader in another process            {out['reader_process_rows_per_s']:8.3g} rows/s")
        print(f"lockstep stream to another process   {out['lockstep_stream_rows_per_s']:8.3g} rows/s")
        print(f"empty command check: pending         {out['command_pending_empty_ns']:8.1f} ns")
        print(f"empty command check: drain()         {out['command_drain_empty_ns']:8.1f} ns")
        print(f"event put (Python)                   {out['event_put_ns'] / 1e3:8.2f} us")
        print(f"heartbeat beat (Python)              {out['heartbeat_beat_ns']:8.1f} ns")
        print(f"command round trip, one process      {out['command_round_trip_in_process_ns'] / 1e3:8.2f} us")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
