"""``rig tui`` as a real process on a pseudo-terminal: losing its terminal or a stop signal mid-run
stops the rig, closes the test's log as aborted and ends the process within 5 s, every time.

The UI runs as ``rig tui FILE`` does, on the simulated rig at real time, with the pseudo-terminal
as its controlling terminal (as in an SSH session or a tmux pane), or, for one case, without it
(then no SIGHUP comes and the UI must notice the terminal itself). The test reads the screen's
bytes and waits for what it shows (the state word, the segment), never for a time; the timeouts
only guard against a hang. The 5 s is the issue's requirement of the process (issue 14).
"""

from __future__ import annotations

import fcntl
import os
import select
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest

from rig.logs import open_log

ROOT = Path(__file__).resolve().parents[1]
EXIT_WITHIN_S = 5.0

PROCEDURE = """
[procedure]
name = "tui-hangup"
[[segment]]
kind = "ramp"
name = "up"
force_N = 10000.0
duration_s = 0.3
[[segment]]
kind = "hold"
name = "hold 10 kN"
duration_s = 600.0
"""

# the child takes the pseudo-terminal as its controlling terminal, then runs 'rig' as the command does
WITH_CTTY = (
    "import fcntl, os, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
    "os.execv(sys.executable, [sys.executable, '-m', 'rig.cli', *sys.argv[1:]])"
)
WITHOUT_CTTY = "import os, sys; os.execv(sys.executable, [sys.executable, '-m', 'rig.cli', *sys.argv[1:]])"


class Screen:
    """Reads everything the child writes to the terminal (so it never blocks on a full terminal)."""

    def __init__(self, master: int) -> None:
        self.master = master
        self.data = bytearray()
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self.eof = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self.master, 65536)
            except OSError:
                chunk = b""
            with self._cv:
                if not chunk:
                    self.eof = True
                    self._cv.notify_all()
                    return
                self.data += chunk
                self._cv.notify_all()

    def wait_for(self, marker: bytes, what: str, timeout_s: float = 120.0) -> None:
        start = len(self.data)
        with self._cv:
            ok = self._cv.wait_for(lambda: marker in self.data[start:] or self.eof, timeout_s)
        if not ok or marker not in self.data[start:]:
            tail = bytes(self.data[-2000:]).decode(errors="replace")
            raise AssertionError(f"{what}: {marker!r} not shown (eof {self.eof}); last output:\n{tail}")

    def stop_reading(self) -> None:
        self._stop.set()
        self._thread.join()


def start(tmp_path: Path, ctty: bool) -> tuple[subprocess.Popen, Screen, Path]:
    proc = tmp_path / "hangup.toml"
    proc.write_text(PROCEDURE)
    out = tmp_path / "logs"
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="80", LINES="24")
    child = subprocess.Popen(
        [sys.executable, "-c", WITH_CTTY if ctty else WITHOUT_CTTY, "tui", str(proc), "--out", str(out)],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=ROOT,
        env=env,
        start_new_session=True,  # its own session, as a login or a tmux pane gives
    )
    os.close(slave)
    return child, Screen(master), out / "tui-hangup.h5"


def run_to_mid_test(child: subprocess.Popen, screen: Screen) -> None:
    screen.wait_for(b"R E A D Y", "the rig ready")
    os.write(screen.master, b"a")
    screen.wait_for(b"A R M E D", "armed")
    os.write(screen.master, b"r")
    screen.wait_for(b"seg 2/2 hold 10 kN", "the hold segment running")
    assert child.poll() is None


@pytest.mark.parametrize(
    "how",
    ["terminal closed", "terminal closed, not its controlling terminal", "SIGTERM", "SIGHUP", "SIGQUIT"],
)
def test_rig_tui_stops_the_rig_and_exits_when_its_terminal_goes_or_it_is_signalled(tmp_path, how):
    child, screen, log_path = start(tmp_path, ctty="not its controlling" not in how)
    try:
        run_to_mid_test(child, screen)
        if how.startswith("terminal closed"):
            screen.stop_reading()
            t0 = time.monotonic()
            os.close(screen.master)  # the terminal goes away: SIGHUP (if controlling), EOF, EIO
        else:
            t0 = time.monotonic()
            child.send_signal(getattr(signal, how))
        code = child.wait(timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if not how.startswith("terminal closed"):
            screen.stop_reading()
            os.close(screen.master)
    assert code == 4, f"exit status {code} (4: aborted)"
    assert elapsed < EXIT_WITHIN_S, f"the process took {elapsed:.1f} s to end after: {how}"
    log = open_log(log_path)
    assert log.complete and log.status == "aborted", (log.status, log.reason)
    prefix = "rig tui closed during the run"
    if how == "terminal closed":  # the kernel's hang-up reaches the session's leader first
        assert log.reason == f"{prefix} (signal SIGHUP): stopped safely (supervisor shutting down)"
    elif how.startswith("SIG"):
        assert log.reason == f"{prefix} (signal {how}): stopped safely (supervisor shutting down)"
    else:  # no signal: the UI saw its terminal gone (input hung up, or a write failed)
        assert log.reason.startswith(f"{prefix} (terminal "), log.reason
    assert log.events[-1].data["verdict"] == "ABORTED"


# -- the exit watchdog, on a real supervisor thread ----------------------------------------------------------
class Exits:
    """Stands in for os._exit: records the code, so that the test process lives on."""

    def __init__(self) -> None:
        self.code: int | None = None
        self.called = threading.Event()

    def __call__(self, code: int) -> None:
        self.code = code
        self.called.set()


def running_bridge(config, tmp_path: Path):
    from rig.supervisor.lifecycle import State
    from rig.tui.bridge import LiveBridge
    from rig.tui.stepping import SteppedClock
    from sim_backend.backend import SimBackend

    clock = SteppedClock(config.control.rate_Hz)
    bridge = LiveBridge(config, SimBackend(config), backend_name="sim", clock=clock)
    bridge.start()
    proc = tmp_path / "long.toml"
    proc.write_text(PROCEDURE)  # 600 s: released to run free, the loop cannot finish it meanwhile
    bridge.load(str(proc))
    clock.step(10)
    bridge.command("arm")
    clock.step(400)
    assert bridge.supervisor.state is State.ARMED
    bridge.command("run")
    clock.step(1500)  # holding 10 kN
    assert bridge.supervisor.state is State.RUNNING
    return bridge, clock


def test_the_watchdog_makes_a_hung_exit_safe_with_an_emergency_stop_then_ends_it(cfg, tmp_path):
    from rig.supervisor.lifecycle import State
    from rig.tui.shutdown import ExitWatchdog

    bridge, clock = running_bridge(cfg, tmp_path)
    exits = Exits()
    try:
        clock.release()  # the loop runs on; the UI thread "hangs": nothing closes the bridge
        dog = ExitWatchdog(lambda: bridge, budget_s=20.0, safe_by_s=0.2, exit_process=exits, report=lambda _: None)
        dog.arm("signal SIGTERM", 4)
        assert exits.called.wait(30.0), "the watchdog never ended the process"
        assert exits.code == 4 and dog.estop_sent
        assert bridge.supervisor.state is State.ESTOPPED  # safe before the exit
        assert not bridge.shut_down.is_set()
    finally:
        bridge.close()


def test_the_watchdog_waits_for_a_clean_shutdown_and_sends_nothing(cfg, tmp_path):
    from rig.tui.shutdown import ExitWatchdog

    bridge, clock = running_bridge(cfg, tmp_path)
    exits = Exits()
    dog = ExitWatchdog(lambda: bridge, budget_s=20.0, safe_by_s=15.0, linger_s=0.1, exit_process=exits)
    dog.arm("signal SIGHUP", 4)
    bridge.close("signal SIGHUP")  # the clean path: the loop's own shutdown, a stop ramp
    assert bridge.shut_down.is_set()
    assert exits.called.wait(30.0) and exits.code == 4
    assert not dog.estop_sent
    result = bridge.supervisor.last_result
    assert result is not None and result.status == "stopped" and result.reason == "supervisor shutting down"
