"""The cell processes' allocator settings (server.bus.realtime)."""

from __future__ import annotations

import subprocess
import sys

import pytest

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
