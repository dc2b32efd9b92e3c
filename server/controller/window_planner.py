"""The controller's look-ahead planner: a running program's CP windows, planned ahead of the
2 kHz loop in a thread of its own.

A CP block comes to the loop with its window 0 (``agebot_core.planning.lookahead``); this
thread plans the block's later windows in order, at most :data:`AHEAD` past the one the feed
runs in, so the loop's process holds O(window) of plan whatever the program's length. The
interpolator asks for a window at its handover (:meth:`WindowPlanner.window`, its
``WindowSource``): in real time it takes what is there and never waits (a window not planned
yet lets the feed go on in the one it has and come to rest at its end: a controlled stop on
the path, which the interpolator reports); in virtual time it waits for the window, so that
a run does not depend on the planner's speed.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable, Sequence
from typing import Any

from agebot_core.errors import PlanningError
from agebot_core.planning.interpolator import _CpBlock
from agebot_core.planning.lookahead import Window

log = logging.getLogger(__name__)

AHEAD = 2
"""Windows planned past the one a block's feed runs in [-]; at most ``AHEAD + 1`` wait
planned (the next blocks' first windows among them)."""

_Planned = Window | PlanningError


class WindowPlanner:
    """Plans the CP windows of the program :meth:`start` was given, ahead of its feed."""

    def __init__(self, wait: bool, free: Callable[[Sequence[object]], None] | None = None,
                 name: str = "agebot-window-planner") -> None:
        """``wait``: :meth:`window` waits for a window not planned yet (virtual time);
        ``free`` takes the windows a new program drops (a thread of its own frees them)."""
        self._wait = wait
        self._free = free
        self._lock = threading.Condition()
        self._blocks: list[_CpBlock] = []
        self._ready: dict[tuple[int, int], _Planned] = {}
        self._taken: dict[int, int] = {}
        """Per block (by id): the index of the last window the feed took (-1: none)."""
        self._first: dict[int, Window] = {}
        """Per block (by id): its window 0, which its later windows are planned with (until
        its last one is planned)."""
        self._generation = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def start(self, blocks: Sequence[Any]) -> None:
        """Plan the windows of these blocks (a program just loaded), dropping what was
        planned for the one before."""
        with self._lock:
            dropped: list[object] = [*self._ready.values(), *self._first.values()]
            self._generation += 1
            self._blocks = [b for b in blocks if isinstance(b, _CpBlock)
                            and (b.first is None or b.plan.count > 1)]
            self._ready = {}
            self._taken = {id(b): -1 if b.first is None else 0 for b in self._blocks}
            self._first = {id(b): b.first for b in self._blocks if b.first is not None}
            self._lock.notify_all()
        if dropped and self._free is not None:
            self._free(dropped)

    def cancel(self) -> None:
        """Drop the program's windows (its motion ended)."""
        self.start([])

    def close(self) -> None:
        """Stop the thread."""
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        self._thread.join(timeout=5.0)

    def window(self, blk: _CpBlock, k: int) -> Window | None:
        """Window ``k`` of ``blk`` when planned (the interpolator's ``WindowSource``); None
        while it is not (in real time).

        Raises:
            PlanningError: the window could not be planned (the message says where).
        """
        with self._lock:
            key = (id(blk), k)
            while (key not in self._ready and self._wait and not self._closed
                   and id(blk) in self._taken):
                self._lock.wait(0.5)
            planned = self._ready.pop(key, None)
            if planned is not None:
                self._taken[id(blk)] = k
                self._lock.notify_all()
        if isinstance(planned, PlanningError):
            raise planned
        return planned

    def _next_job(self) -> tuple[int, _CpBlock, int] | None:
        """The next window to plan ``(generation, block, k)``; None when there is none now
        (all planned, or AHEAD of the feed)."""
        if len(self._ready) > AHEAD:
            return None  # as many windows wait as the feed may need next
        for blk in self._blocks:
            taken = self._taken[id(blk)]
            mine = [(k, w) for (b, k), w in self._ready.items() if b == id(blk)]
            if any(isinstance(w, PlanningError) for _, w in mine):
                continue  # the feed stops on its path at the window before the failed one
            done = max([k for k, _ in mine], default=taken)
            if done + 1 >= blk.plan.count:
                continue  # this block is planned to its end
            if done + 1 > taken + AHEAD:
                return None  # far enough ahead of the feed
            return self._generation, blk, done + 1
        return None

    def _run(self) -> None:
        # the lowest CPU priority: the drives, the loop and Zenoh's threads come first, and
        # the windows still come well ahead of the feed (planning runs 20-30 times faster)
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        while True:
            with self._lock:
                job = self._next_job()
                while not self._closed and job is None:
                    self._lock.wait()
                    job = self._next_job()
                if self._closed or job is None:
                    return
            generation, blk, k = job
            planned: _Planned
            try:
                planned = blk.plan.window(k, self._first.get(id(blk)))
            except PlanningError as exc:
                planned = exc
            except Exception as exc:  # a defect: the motion stops on its path with it
                log.exception("planning window %d of a CP block failed", k)
                planned = PlanningError(f"{type(exc).__name__}: {exc}")
            with self._lock:
                if generation == self._generation:
                    self._ready[(id(blk), k)] = planned
                    if k == 0 and isinstance(planned, Window) and blk.plan.count > 1:
                        self._first[id(blk)] = planned
                    if k == blk.plan.count - 1:
                        self._first.pop(id(blk), None)
                    self._lock.notify_all()
