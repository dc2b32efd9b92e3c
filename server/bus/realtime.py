"""Scheduling of the cell's processes, and the garbage collector, for the 2 kHz loops.

Each cell process raises its priority before it opens its Zenoh session, so that Zenoh's own
threads inherit it. The default is the highest CFS weight (nice -20, where the OS allows it):
on this 2-core machine it keeps the loops on time beside busy neighbours, and unlike
``SCHED_RR`` it is never throttled as a whole (a real-time class that uses 95 % of a CPU for a
second is stopped for 50 ms, which is exactly the stall we measured with every cell process
in ``SCHED_RR``). ``AGEBOT_SCHED=rr`` selects ``SCHED_RR`` anyway; ``AGEBOT_SCHED=normal``
leaves everything as it is.
"""

from __future__ import annotations

import gc
import os


def make_realtime(priority: int = 10) -> str:
    """Raise the calling thread's priority (threads it starts later inherit it).

    Args:
        priority: ``SCHED_RR`` priority when ``AGEBOT_SCHED=rr``.

    Returns:
        What was achieved, for the logs.
    """
    mode = os.environ.get("AGEBOT_SCHED", "nice")
    if mode == "normal":
        return "normal (AGEBOT_SCHED=normal)"
    if mode == "rr":
        try:
            policy = os.SCHED_RR | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(priority))
            return f"SCHED_RR {priority}"
        except (AttributeError, OSError):
            pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -20)
        return "nice -20"
    except (AttributeError, OSError):
        return "normal"


def quiet_gc() -> None:
    """Keep the cyclic garbage collector out of the 2 kHz loops.

    Call once start-up is done: what exists then is frozen (never scanned again) and young
    collections become rare, so a collection costs well under a millisecond instead of the
    tens of milliseconds (and 185 ms once) measured with the defaults.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(200_000, 50, 100)
