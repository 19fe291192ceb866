"""``rig tui [FILE]``: the terminal UI: watch the rig, check and run procedures, stop at once.

Live (default): opens the backend, runs the supervisor on its own thread and shows it; closing
the UI during a run (q; SIGHUP, SIGTERM, SIGQUIT, SIGINT; its terminal gone) stops the rig safely,
and the process then ends within 5 s (rig.tui.shutdown). Every test it runs is logged as
``rig run`` logs it: one HDF5 log per test in ``--out`` (default out/tui).
``--watch LOG``: shows a run that ``rig run`` is logging in another terminal, by reading its log
live; closing leaves that run alone.
"""

from __future__ import annotations

import argparse

from rig.backend import backend_names
from rig.cli import EXIT_ABORTED, EXIT_OK
from rig.commands.config import add_config_options, operator_name
from rig.config import load_config


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tui",
        help="terminal UI: state, live values and plots, limits, events; arm, run, hold, stop",
        description="The terminal UI for test engineers. Shows the supervisor state (large, coloured), live "
        "readouts and plots, limit detectors, events, the procedure or campaign queue and loop health; checks "
        "a procedure or campaign as 'rig check' does and runs it. Keys: a arm, r run, h hold, c resume, "
        "s stop, d disarm, k acknowledge a trip and reset, SPACE emergency stop (every screen, every state), "
        "1/2/3 screens, q quit (stops a live run safely first). Every test it runs leaves an HDF5 log in --out, "
        "named and closed as 'rig run' does. Works in an 80x24 terminal and over SSH.",
        epilog="examples: rig tui procedures/paper/fig08_ramp.toml --backend sim    "
        "rig tui --watch out/run.h5   (while 'rig run' writes out/run.h5 in another terminal)",
    )
    p.add_argument("file", nargs="?", help="procedure or campaign file to load and check at start")
    p.add_argument(
        "--backend",
        default="sim",
        choices=backend_names(),
        help="backend to open (default: sim, the in-process simulated demonstrator)",
    )
    add_config_options(p)
    p.add_argument("--watch", metavar="LOG", help="watch the run logging to LOG (read-only; commands refused)")
    p.add_argument(
        "--out",
        metavar="DIR",
        default="out/tui",
        help="live: directory for the logs, one per test run (default: out/tui)",
    )
    p.add_argument(
        "--operator",
        metavar="NAME",
        type=operator_name,
        help="live: operator recorded in the logs (default: the campaign's operator, else $USER)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="sim only: run the simulated rig as fast as it computes instead of at real time",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rig.tui.app import RigApp
    from rig.tui.bridge import Bridge, LiveBridge, WatchBridge
    from rig.tui.shutdown import ExitWatchdog, StopSignals
    from rig.tui.terminal import RigDriver

    app: RigApp | None = None
    watchdog = ExitWatchdog(lambda: app.bridge if app is not None else None)
    early: list[str] = []  # a stop signal before the app existed

    def aborted(reason: str) -> None:  # the UI is going (a signal, its terminal lost): the exit must end
        watchdog.arm(reason, EXIT_ABORTED)

    def stop_signal(reason: str) -> None:  # on the signal thread
        aborted(reason)
        if app is None:
            early.append(reason)
        else:
            app.abort_from_thread(reason)

    StopSignals(stop_signal).install()  # before any thread starts (loop, UI): they inherit the mask

    config = load_config(args.config) if args.config or not args.watch else None
    bridge: Bridge
    if args.watch:
        bridge = WatchBridge(args.watch, config)
        factory = None
    else:
        assert config is not None
        realtime = False if args.lockstep else True

        def factory(name: str) -> LiveBridge:
            return LiveBridge.create(config, name, realtime=realtime, log_dir=args.out, operator=args.operator or "")

        bridge = factory(args.backend)
    app = RigApp(bridge, file=args.file, bridge_factory=factory, driver_class=RigDriver, on_abort=aborted)
    if early:
        app.abort_from_thread(early[0])  # the UI starts only to leave: the rig is never started
    code: int | None = None
    try:
        code = app.run()
    finally:
        try:
            app.bridge.close(app.abort_reason)  # also after a crash of the UI: a live rig is stopped safely
        finally:
            # from here the process only has to end; if something holds it (a thread that does not
            # finish, a write to a terminal that is gone), the watchdog ends it
            watchdog.arm(app.abort_reason or "exiting", EXIT_ABORTED if app.abort_reason else EXIT_OK)
    if app.abort_reason:
        return EXIT_ABORTED
    return EXIT_OK if code is None else int(code)
