"""``rig sim serve``: run the virtual rig as a separate process behind the rig's protocols.

Opens a pseudo-terminal with an SLCAN adapter emulation for CAN and one for the serial link,
prints their paths, and serves until interrupted (Ctrl-C or SIGTERM). Connect a supervisor
with ``[can] interface = "slcan"``, ``channel = <path>`` or ``[serial] url = <path>``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from rig.cli import EXIT_OK
from rig.config import load_config


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sim",
        help="the virtual rig (simulated demonstrator) behind the CAN and serial protocols",
        description="The simulated demonstrator as a rig you connect to.",
    )
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    s = sub.add_parser(
        "serve",
        help="serve the virtual rig on pseudo-terminals (SLCAN for CAN, serial)",
        description="Run the virtual rig in this process until interrupted. It opens one pseudo-terminal "
        "that behaves as an SLCAN USB-CAN adapter and one for the serial link, and prints their paths. "
        "In lockstep (the default) the rig advances one control period per SYNC frame, so a test over "
        "these links is as repeatable as one in-process; --realtime runs it on its own 1 kHz clock.",
        epilog="example: rig sim serve --realtime   then   rig run --backend can "
        '(with [can] interface = "slcan", channel = the printed path)',
    )
    mode = s.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="advance one period per SYNC frame (default)",
    )
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="run on the rig's own clock")
    s.add_argument("--config", metavar="FILE", help="rig configuration (default: the paper's demonstrator)")
    s.add_argument("--seed", type=int, default=None, help="noise seed (default: [simulation] seed)")
    s.add_argument(
        "--watchdog-ms",
        type=float,
        default=None,
        help="de-energise the shutoff valve after this long without commands (default: [can])",
    )
    s.add_argument(
        "--vcan", metavar="IFACE", default=None, help="also serve on a SocketCAN interface, e.g. vcan0 (Linux)"
    )
    s.add_argument("--no-serial", action="store_true", help="do not open the serial pseudo-terminal")
    s.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run(args: argparse.Namespace) -> int:
    from sim_backend.server import VirtualRigServer

    config = load_config(args.config)
    stop = threading.Event()

    def _stop(*_: object) -> None:
        stop.set()

    previous = signal.signal(signal.SIGTERM, _stop)
    server = VirtualRigServer(
        config,
        lockstep=args.lockstep,
        seed=args.seed,
        watchdog_ms=args.watchdog_ms,
        vcan=args.vcan,
        serial=not args.no_serial,
    )
    try:
        server.start()
        mode = "lockstep (one period per SYNC)" if args.lockstep else "real time"
        print(f"virtual rig: {config.rig.name}, {mode}")
        print(f"can: {server.slcan_path}   (python-can interface=slcan channel={server.slcan_path})")
        if server.serial_path:
            print(f"serial: {server.serial_path}")
        if args.vcan:
            print(f"socketcan: {args.vcan}")
        sys.stdout.flush()
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
    finally:
        server.stop()
        signal.signal(signal.SIGTERM, previous)
    return EXIT_OK
