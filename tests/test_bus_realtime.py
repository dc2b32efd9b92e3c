"""The cell processes' allocator settings and freeing (server.bus.realtime)."""

from __future__ import annotations

import subprocess
import sys
import threading
import weakref

import pytest

from server.bus.realtime import Freer

# Frees a 32 MB array (glibc would raise its mmap threshold to that), then allocates 160 MB in
# 800 kB arrays with small objects between them and frees the arrays ("trimmed": then trims
# the heap): prints RSS [MB] before the arrays and after they are freed.
PROBE = """
import sys
import numpy as np
from server.bus.realtime import fix_mmap_threshold, release_free_memory
if sys.argv[1] == "fixed":
    fix_mmap_threshold()
def rss():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS"))
before = rss()
big = np.ones(4_000_000)
del big
arrays, small = [], []
for i in range(200):
    arrays.append(np.ones(100_000))
    small.append([i] * 10)
del arrays
if sys.argv[1] == "trimmed":
    release_free_memory()
print(before, rss())
"""


def _growth(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True,
                         check=True)
    before, after = (float(v) for v in out.stdout.split())
    return after - before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc, /proc")
def test_freed_large_arrays_go_back_to_the_os_with_the_threshold_held() -> None:
    default, fixed = _growth("default"), _growth("fixed")
    assert fixed < 5.0, f"{fixed:.1f} MB kept after freeing 160 MB of arrays"
    # the probe shows the default's fragmentation, so the fixed figure means something
    assert default > 15.0, f"default allocator kept only {default:.1f} MB: the probe is void"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc, /proc")
def test_trimming_gives_the_heap_back_after_large_arrays_are_freed() -> None:
    trimmed = _growth("trimmed")
    assert trimmed < 5.0, f"{trimmed:.1f} MB kept after freeing 160 MB of arrays and trimming"


# Opens a Zenoh session inside realtime_zenoh_threads and prints the scheduling policy of each
# of the process's threads (Zenoh's by name), then of a thread started afterwards and of a pool
# worker that a SCHED_RR thread starts with leave_realtime_class as its initializer.
SCHED_PROBE = """
import os, threading
from concurrent.futures import ThreadPoolExecutor
from server.bus.realtime import leave_realtime_class, realtime_zenoh_threads
from server.bus.zenoh_session import open_session
try:
    os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
except PermissionError:
    print("no-permission")
    raise SystemExit
with realtime_zenoh_threads(7):
    session = open_session("peer")
    pool = ThreadPoolExecutor(max_workers=1, initializer=leave_realtime_class)
    worker = pool.submit(lambda: os.sched_getscheduler(0)).result()
def policy(tid):
    return os.sched_getscheduler(int(tid))
for tid in os.listdir("/proc/self/task"):
    name = open(f"/proc/self/task/{tid}/comm").read().strip()
    print("thread", name, policy(tid))
later = []
t = threading.Thread(target=lambda: later.append(os.sched_getscheduler(0)))
t.start(); t.join()
print("main", os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))
print("later", later[0])
print("worker", worker)
session.close()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling classes")
def test_zenoh_threads_run_real_time_and_the_rest_of_the_process_does_not() -> None:
    out = subprocess.run([sys.executable, "-c", SCHED_PROBE], capture_output=True, text=True,
                         check=True, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": "."}).stdout
    if out.strip() == "no-permission":
        pytest.skip("this user may not set SCHED_RR (the cell then runs at nice -20 only)")
    lines = [line.split() for line in out.splitlines()]
    zenoh_threads = {w[1]: int(w[2]) for w in lines if w[0] == "thread" and w[1] != "python"}
    assert zenoh_threads, out
    # with SCHED_RESET_ON_FORK every Zenoh thread would be left in SCHED_OTHER
    assert all(p == 2 for p in zenoh_threads.values()), zenoh_threads  # SCHED_RR
    values = {w[0]: [int(v) for v in w[1:]] for w in lines if w[0] != "thread"}
    assert values["main"] == [0, -20], out  # back in CFS at nice -20
    assert values["later"] == [0] and values["worker"] == [0], out


def test_the_freer_frees_what_it_is_given_in_its_own_thread() -> None:
    class Item:
        pass

    items = [Item() for _ in range(3)]
    refs = [weakref.ref(i) for i in items]
    gone = threading.Event()
    weakref.finalize(items[-1], gone.set)
    freer = Freer()
    freer.free(items)
    del items
    assert gone.wait(5.0)
    freer.close()
    assert all(r() is None for r in refs)
