"""The ``rig`` command: one entry point, one module per subcommand under ``rig.commands``.

Exit status (scripts rely on it; see ``docs/cli.md``):
  0 success, 1 test failed or report found failures, 2 invalid input (usage, procedure, config),
  3 the rig tripped, 4 operator abort (Ctrl-C or stop), 5 backend or transport error,
  6 log error.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from typing import Any

from rig.errors import BackendError, ConfigError, LogError, OperatorInterrupt, ProcedureError, RigError, UsageError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INVALID = 2
EXIT_TRIPPED = 3
EXIT_ABORTED = 4
EXIT_BACKEND = 5
EXIT_LOG = 6

# subcommand -> module under rig.commands; each has register(subparsers) and run(args) -> int
COMMANDS: dict[str, str] = {
    "check": "check",
    "run": "run",
    "log": "log",
    "report": "report",
    "design": "design",
    "config": "config",
    "sim": "sim",
    "tui": "tui",
    "demo": "demo",
    "twin": "twin",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rig",
        description="Run, protect and record tests on the hydraulic active lateral suspension rig.",
        epilog="Exit status: 0 ok, 1 failed, 2 invalid input, 3 tripped, 4 aborted, 5 backend error, "
        "6 log error. 'rig COMMAND --help' explains each command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMANDS.values():
        try:
            mod = importlib.import_module(f"rig.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"rig.commands.{module}":
                continue
            raise
        mod.register(sub)
    return parser


def _operator_interrupt(signum: int, frame: Any) -> None:
    raise OperatorInterrupt()


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; its exit status. Ctrl-C anywhere (while modules load, configs are read, the
    loop process starts) ends with a message and exit 4, never a traceback."""
    previous = None
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is (
        signal.default_int_handler
    ):
        # the operator's Ctrl-C, told apart from a KeyboardInterrupt a user's procedure raises itself
        previous = signal.signal(signal.SIGINT, _operator_interrupt)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return EXIT_ABORTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _main(argv: list[str] | None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_INVALID
        return int(args.func(args))
    except (ConfigError, ProcedureError, UsageError) as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    except LogError as exc:
        print(f"rig: log error: {exc}", file=sys.stderr)
        return EXIT_LOG
    except BackendError as exc:
        print(f"rig: backend error: {exc}", file=sys.stderr)
        return EXIT_BACKEND
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return EXIT_ABORTED


if __name__ == "__main__":
    sys.exit(main())
