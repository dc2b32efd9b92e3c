"""Crash test of the store with real processes: SIGKILL mid-write loses nothing acknowledged."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from server.store import Store

ROOT = Path(__file__).resolve().parents[1]

# The child writes points and recipes in a loop and prints each one after its method returned,
# i.e. after the commit. Recipes are large so that a kill often lands inside a write. Each
# acknowledgement is one write of a whole line (under PYTHONUNBUFFERED a print of several
# parts writes them one by one, and a kill between them left a line "recipe r1" in a
# fresh-clone run).
CHILD = r"""
import sys
from server.store import Store

store = Store(sys.argv[1])
run = store.start_run("crash", "0" * 64)
def ack(*parts):
    sys.stdout.write(" ".join(str(p) for p in parts) + "\n")
    sys.stdout.flush()

ack("run", run)
i = 0
while True:
    values = [i, i * 0.5, -i * 0.25, 1.0, 2.0, 3.0, float(i % 7)]
    store.save_point(f"p{i}", "ACS", values, who="child")
    ack("point", f"p{i}")
    if i % 3 == 0:
        name = f"r{i % 4}"
        text = f"# recipe {i}\n" + f"step_{i}: {{z: {i}.0}}\n" * 4000
        v = store.upload_recipe(name, text, who="child")
        ack("recipe", name, v.version, v.sha256)
    store.audit("teach", who="child", detail={"i": i})
    i += 1
"""


def point_values(i: int) -> tuple[float, ...]:
    return (float(i), i * 0.5, -i * 0.25, 1.0, 2.0, 3.0, float(i % 7))


def run_and_kill(data_dir: Path, acks_before_kill: int, extra_delay_s: float) -> list[str]:
    """Start the child, SIGKILL it after some acknowledgements; return all acknowledged lines."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(data_dir)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    enough = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if not line.endswith("\n"):  # cut by the kill: not an acknowledgement
                break
            lines.append(line.strip())
            if len(lines) >= acks_before_kill:
                enough.set()
        enough.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        assert enough.wait(60), "child made no progress"
        time.sleep(extra_delay_s)
        assert proc.poll() is None, f"child exited early: {proc.stderr.read()}"  # type: ignore[union-attr]
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        reader.join(10)
        assert proc.stderr is not None
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return list(lines)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_sigkill_keeps_every_acknowledged_write(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    acks = rng.randint(3, 40)
    delay = rng.uniform(0.0, 0.02)
    lines = run_and_kill(tmp_path, acks, delay)
    assert len(lines) >= acks

    with Store(tmp_path) as s:
        assert s.integrity_check() == "ok"
        assert lines[0].startswith("run ")
        assert s.mark_interrupted_runs() == 1
        run = s.get_run(int(lines[0].split()[1]))
        assert run is not None and run.outcome == "interrupted"

        acked_points = [ln.split()[1] for ln in lines if ln.startswith("point ")]
        for name in acked_points:
            p = s.get_point(name)
            assert p is not None, f"acknowledged point {name} is lost"
            assert p.values == point_values(int(name[1:]))
        for ln in lines:
            if ln.startswith("recipe "):
                _, name, version, sha = ln.split()
                r = s.get_recipe(name, int(version))
                assert r is not None, f"acknowledged recipe {name} v{version} is lost"
                assert r.sha256 == sha

        # What is there is whole: no torn rows, at most the one write after the last
        # acknowledgement, and the versions have no gaps.
        points = s.list_points()
        assert all(p.values == point_values(int(p.name[1:])) for p in points)
        assert len(points) - len(acked_points) in (0, 1)
        for r in s.list_recipes():
            versions = s.recipe_versions(r.name)
            assert [v.version for v in versions] == list(range(1, len(versions) + 1))
            assert all(hashlib.sha256(v.text.encode()).hexdigest() == v.sha256 for v in versions)
        # The store keeps working after recovery.
        assert s.save_point("after", "ACS", [0.0] * 7) is False
        raw = s._query("SELECT values_mm_deg FROM points WHERE name = 'after'")
        assert json.loads(raw[0][0]) == [0.0] * 7
