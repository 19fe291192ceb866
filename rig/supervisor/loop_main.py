"""The control loop's process: ``python -m rig.supervisor.loop_main`` with its spec as JSON on stdin.

Started by the front end (rig.supervisor.frontend.Supervisor) in a session of its own, so a
terminal's Ctrl-C or hang-up reaches only the front end, which decides what they mean. The spec
names the channel set to attach, the configuration (its complete text), the backend (a name in the
registry, with JSON options), the pacing and the timing-limit rule. SIGTERM asks for a safe stop
and an end, as the front end's shutdown does; a dead front end is noticed through its heartbeat.
The process exits 0 after a clean end, 1 when the loop failed (the rig made safe first), 2 when the
spec or the backend could not be used (nothing was started), with the reason on stderr.
"""

from __future__ import annotations

import json
import signal
import sys
from typing import Any


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        spec: dict[str, Any] = json.loads(sys.stdin.read())
        from rig.backend import make_backend
        from rig.config import parse_config
        from rig.supervisor.channel_set import ChannelSet
        from rig.supervisor.control_loop import ControlLoop

        config = parse_config(spec["config_text"], source=str(spec.get("config_source", "<front end>")))
        channels = ChannelSet.attach(spec["channels"])
        backend = make_backend(str(spec["backend"]), config, **dict(spec.get("options") or {}))
        loop = ControlLoop(
            config,
            backend,
            channels,
            pacing=str(spec.get("pacing", "lockstep")),
            timing_limits=str(spec.get("timing_limits", "act")),
        )
    except Exception as exc:  # noqa: BLE001 - nothing started: say why and end
        print(f"rig loop: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 2

    def _term(signum: int, frame: object) -> None:
        loop.request_shutdown(f"{signal.Signals(signum).name} to the loop process")

    signal.signal(signal.SIGTERM, _term)
    try:
        loop.serve()
    except BaseException as exc:  # noqa: BLE001 - the loop made the rig safe before this reached here
        print(f"rig loop: ended: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        channels.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
