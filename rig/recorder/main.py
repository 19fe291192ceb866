"""The recorder's process: ``python -m rig.recorder.main`` with its spec as JSON on stdin.

Started by the front end (rig.recorder.client.RecorderClient) in a session of its own, so a
terminal's Ctrl-C or hang-up reaches only the front end. The spec names the channel set to attach,
whether the loop runs in lockstep (the recorder's slot is then one the loop waits for) and the
front end's grace. SIGTERM closes an open log as aborted and ends. Exit 0 after a clean end, 1 when
the recorder failed, 2 when the spec or the channel set could not be used (with the reason on stderr).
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
        from rig.recorder.core import Recorder
        from rig.supervisor.channel_set import ChannelSet

        channels = ChannelSet.attach(spec["channels"])
        recorder = Recorder(
            channels, lockstep=bool(spec.get("lockstep", True)), front_grace_s=float(spec.get("front_grace_s", 1.0))
        )
    except Exception as exc:  # noqa: BLE001 - nothing started: say why and end
        print(f"rig recorder: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 2

    def _term(signum: int, frame: object) -> None:
        recorder.ended = True

    signal.signal(signal.SIGTERM, _term)
    try:
        recorder.serve()
    except BaseException as exc:  # noqa: BLE001 - the open log was closed as aborted on the way out
        print(f"rig recorder: ended: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        channels.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
