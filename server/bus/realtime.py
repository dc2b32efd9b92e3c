"""Scheduling of the cell's processes, their garbage collector and their allocator.

Each cell process raises its priority before it opens its Zenoh session, so that Zenoh's own
threads inherit it. The default is the highest CFS weight (nice -20, where the OS allows it):
on this 2-core machine it keeps the loops on time beside busy neighbours, and unlike
``SCHED_RR`` it is never throttled as a whole (a real-time class that uses 95 % of a CPU for a
second is stopped for 50 ms, which is exactly the stall we measured with every cell process
in ``SCHED_RR``). ``AGEBOT_SCHED=rr`` selects ``SCHED_RR`` anyway; ``AGEBOT_SCHED=normal``
leaves everything as it is.

Nice values only weigh threads against others of the same *autogroup* (one per session, on
kernels with ``sched_autogroup_enabled``): between sessions the CPU is shared per group, so a
browser or a build started from another terminal gets as much CPU as the whole cell, whatever
its nice. Measured here with four busy loops in other sessions: the controller woke up to
95 ms late (p99) and every drive tripped its setpoint watchdog within 10 s. So the cell's
processes also raise the weight of their autogroup (``/proc/self/autogroup``), which brings
that p99 under 1 ms.

The light threads on the critical path get a real-time class:

- the controller's loop thread (:func:`make_loop_thread_realtime`, ``SCHED_FIFO``): it
  sleeps most of each 4 ms period. Its wake-up lateness fell from p99 4-15 ms to 0.2-0.6 ms
  beside two busy processes;
- every cell process's Zenoh threads (:func:`realtime_zenoh_threads`, ``SCHED_RR``; in
  ``serve`` they are the router, about 20 % of a core): they forward every frame, and a Python
  callback of theirs that waits on the run queue while it holds the GIL holds up the loop.

Everything else (planning in the API threads, the HMI, recipe checks) stays in CFS, so the
real-time classes stay far below the kernel's budget of 95 % of each CPU second.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import queue
import struct
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any


def make_realtime(priority: int = 10, mode: str = "nice") -> str:
    """Raise the calling thread's priority (threads it starts later inherit it).

    Args:
        priority: ``SCHED_RR`` priority in mode ``rr``.
        mode: ``nice`` (back in CFS if the thread was real-time, nice -20 and its autogroup)
            or ``rr`` (``SCHED_RR``: threads and processes started from this thread inherit
            it, so call it again with ``nice`` before starting processes);
            ``AGEBOT_SCHED`` (``nice``, ``rr`` or ``normal``) overrides it.

    Returns:
        What was achieved, for the logs.
    """
    mode = os.environ.get("AGEBOT_SCHED", mode)
    if mode == "normal":
        return "normal (AGEBOT_SCHED=normal)"
    if mode == "rr":
        try:  # not SCHED_RESET_ON_FORK: that resets every new *thread* too (Zenoh's ran in CFS)
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
            return f"SCHED_RR {priority}"
        except (AttributeError, OSError):
            pass
    leave_realtime_class()  # a process started by a SCHED_RR thread inherits its class
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -20)
    except (AttributeError, OSError):
        return "normal"
    return "nice -20" + _set_autogroup_nice()


def make_loop_thread_realtime(priority: int) -> str:
    """Put the calling thread (a 2 kHz loop) in ``SCHED_FIFO`` at ``priority``.

    Only the loop thread: it sleeps most of each period, so it stays far below the kernel's
    real-time budget (95 % of each second), while Zenoh's and the API's threads stay in CFS.
    ``AGEBOT_LOOP_SCHED=normal`` (or no permission) leaves it as it is.
    """
    if os.environ.get("AGEBOT_LOOP_SCHED", "fifo") == "normal":
        return "normal (AGEBOT_LOOP_SCHED=normal)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        return f"normal ({exc})"
    return f"SCHED_FIFO {priority}"


_latency_fd: int | None = None


def hold_cpu_wakeup_latency(microseconds: int = 0) -> str:
    """Ask the kernel to keep CPU wake-ups within ``microseconds`` while this process lives.

    A PM QoS request on ``/dev/cpu_dma_latency`` (what ``cyclictest`` and real-time motion
    controllers do): idle CPUs then stay in shallow idle states (at 0: they poll) instead of
    halting. In this VM an idle vCPU took hundreds of microseconds to wake up, and a query
    of ``api/state`` wakes about seven threads: p50 2.0-3.1 ms on the idle machine, 0.7-0.9 ms
    with the request held. The cost is CPU time spent polling while idle. The request ends
    with the process. ``AGEBOT_CPU_LATENCY_US=off`` leaves the CPUs alone, another number
    sets the bound.

    Returns:
        What was achieved, for the logs.
    """
    global _latency_fd
    setting = os.environ.get("AGEBOT_CPU_LATENCY_US", str(microseconds))
    if setting == "off":
        return "CPU wake-up latency: not requested (AGEBOT_CPU_LATENCY_US=off)"
    if _latency_fd is not None:
        return "CPU wake-up latency: already requested"
    try:
        value = int(setting)
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
        os.write(fd, struct.pack("i", value))
    except (ValueError, OSError) as exc:
        return f"CPU wake-up latency: not requested ({exc})"
    _latency_fd = fd
    return f"CPU wake-up latency <= {value} us requested"


def _set_autogroup_nice(nice: int = -20) -> str:
    """Give this process's autogroup the weight of ``nice``; returns a note for the logs."""
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(nice))
    except OSError:  # no autogroups on this kernel, or not allowed
        return ""
    return f", autogroup nice {nice}"


def make_background(niceness: int = 0, own_session: bool = False) -> None:
    """Drop the loops' nice -20 that a child process of the cell inherited, down to ``niceness``.

    For the HMI server and the recipe-check worker. ``own_session`` also leaves the loops'
    autogroup (a new session is a new autogroup): inside it, a thread at normal nice gets only
    its small share of the group's weight on its CPU, and a recipe check beside a browser took
    minutes. Only for a process that dies with its parent anyway (a pool worker), since a new
    session no longer gets the terminal's Ctrl-C.
    """
    if own_session:
        with contextlib.suppress(OSError):
            os.setsid()
            _set_autogroup_nice(0)
    leave_realtime_class()
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, 0, niceness)


@contextlib.contextmanager
def realtime_zenoh_threads(priority: int, enabled: bool = True) -> Iterator[None]:
    """``SCHED_RR`` at ``priority`` for the threads started inside (Zenoh's, as a session
    opens); the calling thread is back at nice -20 in CFS afterwards. ``enabled=False``
    (virtual time) changes nothing.

    Zenoh's threads are light and carry every frame; in CFS beside seven drive processes
    they waited on the run queue (see the module docstring), and a Python callback of theirs
    that held the GIL then held up the controller's ``SCHED_FIFO`` loop thread too.
    """
    if not enabled:
        yield
        return
    make_realtime(priority, "rr")
    try:
        yield
    finally:
        make_realtime(mode="nice")


ONE_THREAD_RUNTIME = "(rx: (handover: app), tx: (handover: app), net: (handover: app), " \
    "acc: (handover: app))"
"""Zenoh's runtimes (``ZENOH_RUNTIME``) all handed over to one thread. Zenoh's default five
threads pass each message on from one to the next: a wake-up of each per message."""


@contextlib.contextmanager
def one_zenoh_thread(enabled: bool = True) -> Iterator[None]:
    """Zenoh's runtimes on one thread for this process (:data:`ONE_THREAD_RUNTIME`), if the
    sessions it opens are opened inside. Zenoh reads ``ZENOH_RUNTIME`` once, as the process's
    first session opens; an environment that sets it wins, and children started later do not
    inherit it. ``enabled=False`` changes nothing.

    Only for processes whose Zenoh callbacks are short and whose messages are small: a
    callback that blocks holds up every message of the process, and in a router on one
    thread (any ``worker_threads``) a 10 MB reply (``trace/last``) never arrived, see
    docs/controller.md.
    """
    own = enabled and "ZENOH_RUNTIME" not in os.environ
    if own:
        os.environ["ZENOH_RUNTIME"] = ONE_THREAD_RUNTIME
    try:
        yield
    finally:
        if own:
            del os.environ["ZENOH_RUNTIME"]


def leave_realtime_class() -> None:
    """Put the calling thread back in CFS (``SCHED_OTHER``) if it is in a real-time class.

    The initializer of worker threads that a Zenoh callback starts (they would inherit
    ``SCHED_RR``: planning must not run there).
    """
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) in (os.SCHED_RR, os.SCHED_FIFO):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def background_worker() -> None:
    """Initializer of the cell's worker processes: a session of its own at normal nice.

    Outside the cell's process group, a worker is not killed with it (kill -9 of the group):
    in the middle of a check it would compute on for minutes, so it exits once re-parented.
    """
    make_background(0, own_session=True)
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(0.2)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="agebot-worker-parent").start()


M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter: the size from which a block gets a mapping of its own."""
MMAP_THRESHOLD_BYTES = 128 * 1024
"""Blocks of this size or more are mapped on their own and unmapped when freed [bytes]
(glibc's initial value, kept instead of raised)."""


def fix_mmap_threshold(threshold: int = MMAP_THRESHOLD_BYTES) -> None:
    """Keep glibc's malloc from raising its mmap threshold, so that large freed blocks go back
    to the OS.

    By default glibc raises the threshold to the size of every mapped block freed (up to
    32 MiB). After the first recipe run's feed tables were freed, the next run's tables and
    trace came from the heap, where the small objects allocated between them pin the freed
    space: the controller grew 447, 664, 810, 815, 992 MB over five rinse-dry runs, and 415,
    446, 451, 483, 488 MB with the threshold held. Not glibc (or no ``mallopt``): no change.
    """
    with contextlib.suppress(OSError, AttributeError):
        mallopt = ctypes.CDLL(None).mallopt
        mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        mallopt(M_MMAP_THRESHOLD, threshold)


def release_free_memory() -> None:
    """Give the heap's free pages back to the OS (glibc ``malloc_trim``), after a recipe run.

    With the threshold of :func:`fix_mmap_threshold` held, the heap still kept about 30 MB
    every second run (415, 446, 451, 483, 488 MB); trimmed at the end of each run: 424, 430,
    435, 441, 446 MB. It costs ~15 ms for ~120 MB of freed heap blocks, while other threads'
    ``malloc`` may wait on an arena's lock: call it only when the cell stands (a run ended).
    Not glibc: nothing.
    """
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).malloc_trim(0)


def quiet_gc() -> None:
    """Keep the cyclic garbage collector out of the 2 kHz loops.

    Call once start-up is done: what exists then is frozen (never scanned again) and young
    collections become rare, so a collection costs well under a millisecond instead of the
    tens of milliseconds (and 185 ms once) measured with the defaults.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(200_000, 50, 100)


class Freer:
    """Frees what a 2 kHz loop lets go of, in a thread of its own, one item at a time.

    Dropping the last reference to a long CP block frees its feed tables, tens of MB of arrays
    at once (5-20 ms, all under the GIL). Here the items go one by one, with a pause between
    them in which the loop takes the GIL.
    """

    PAUSE_S = 0.002
    """Pause between two items [s]."""

    def __init__(self, name: str = "agebot-freer") -> None:
        self._queue: queue.SimpleQueue[list[Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def free(self, items: Sequence[Any]) -> None:
        """Take ``items`` (the caller keeps no reference to them) and free them later."""
        self._queue.put(list(items))

    def _run(self) -> None:
        while (items := self._queue.get()) is not None:
            while items:
                items.pop()
                time.sleep(self.PAUSE_S)

    def close(self) -> None:
        """Free what is queued, then end the thread."""
        self._queue.put(None)
        self._thread.join(timeout=5.0)
