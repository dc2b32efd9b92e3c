"""Children of ``agebot serve`` stop when their supervisor is gone (kill -9 included).

``serve`` passes its pid in ``AGEBOT_SUPERVISOR_PID``. A controller or HMI left behind by a
killed supervisor would keep the store open and reconnect to the next cell's router as a
second controller; instead it notices that it was re-parented and stops as on SIGTERM. The
drives need none of this: they see the controller's liveliness token vanish, fault, and exit.
"""

from __future__ import annotations

import os
import sys
import threading

SUPERVISOR_ENV = "AGEBOT_SUPERVISOR_PID"
POLL_S = 0.2
"""How often the parent is checked [s]."""


def watch_supervisor(stop: threading.Event, name: str) -> None:
    """Set ``stop`` once the supervisor that started this process is gone.

    Does nothing when the process was not started by ``agebot serve``.
    """
    value = os.environ.get(SUPERVISOR_ENV)
    if not value:
        return
    supervisor = int(value)

    def watch() -> None:
        while not stop.wait(POLL_S):
            if os.getppid() != supervisor:
                print(f"agebot {name}: supervisor (pid {supervisor}) is gone: stopping",
                      file=sys.stderr, flush=True)
                stop.set()
                return

    threading.Thread(target=watch, daemon=True, name=f"agebot-{name}-supervisor").start()
