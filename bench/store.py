"""Benchmarks of the SQLite store: acknowledged (fsynced) writes, listing, password check."""

from __future__ import annotations

import json
import sqlite3
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.store import DB_FILENAME, Store

_N_WRITES = 200
_N_POINTS = 1000


def _percentiles_us(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def _raw_insert_us(data_dir: Path) -> list[float]:
    """Same write with bare sqlite3 (WAL, synchronous=FULL, one transaction per insert)."""
    conn = sqlite3.connect(data_dir / "raw.sqlite3", isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = FULL")
    conn.execute("CREATE TABLE points (name TEXT PRIMARY KEY, frame TEXT, pcs TEXT, "
                 "values_mm_deg TEXT, elbow INTEGER, created_unix_s REAL, updated_unix_s REAL, "
                 "who TEXT)")
    times = []
    for i in range(_N_WRITES):
        t0 = time.perf_counter()
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("INSERT OR REPLACE INTO points VALUES (?, 'ACS', NULL, ?, 1, ?, ?, 'bench')",
                     (f"p{i}", json.dumps([float(i)] * 7), time.time(), time.time()))
        conn.execute("COMMIT")
        times.append(time.perf_counter() - t0)
    conn.close()
    return times


def run() -> list[dict[str, Any]]:
    """Point-save latency against bare sqlite3, audit append, list and login costs."""
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="agebot-bench-store-") as d:
        data_dir = Path(d)
        with Store(data_dir) as store:
            save = []
            for i in range(_N_WRITES):
                values = [float(i), 10.0, -20.0, 30.0, 60.0, 60.0, 60.0]
                t0 = time.perf_counter()
                store.save_point(f"p{i}", "ACS", values, who="bench")
                save.append(time.perf_counter() - t0)
            raw = _raw_insert_us(data_dir)
            p50, p99 = _percentiles_us(save)
            raw50, _ = _percentiles_us(raw)
            results.append({"name": "store_point_save", "value": p50, "unit": "us p50",
                             "p99_us": p99, "peer": "bare sqlite3 insert, same pragmas",
                             "peer_value": raw50, "ratio": p50 / raw50, "n": _N_WRITES,
                             "synchronous": "FULL"})

            audit = []
            for i in range(_N_WRITES):
                t0 = time.perf_counter()
                store.audit("jog_start", who="bench", detail={"axis": "th2", "i": i})
                audit.append(time.perf_counter() - t0)
            a50, a99 = _percentiles_us(audit)
            results.append({"name": "store_audit", "value": a50, "unit": "us p50",
                            "p99_us": a99, "n": _N_WRITES})

            with store.transaction():
                for i in range(_N_WRITES, _N_POINTS):
                    store.save_point(f"p{i}", "ACS", [float(i)] * 7)
            reps = 20
            t0 = time.perf_counter()
            for _ in range(reps):
                points = store.list_points()
            dt = (time.perf_counter() - t0) / reps
            assert len(points) == _N_POINTS
            results.append({"name": "store_list_points", "value": dt * 1e3, "unit": "ms",
                            "points": _N_POINTS})

            store.add_user("bench", "bench password", "operator")
            t0 = time.perf_counter()
            for _ in range(5):
                assert store.verify_user("bench", "bench password") == "operator"
            results.append({"name": "store_verify_user", "value": (time.perf_counter() - t0) / 5
                            * 1e3, "unit": "ms", "hash": "scrypt n=2^14 r=8 p=1"})
            size = (data_dir / DB_FILENAME).stat().st_size
            results.append({"name": "store_file_size", "value": size / 1024, "unit": "KiB",
                            "points": _N_POINTS, "audit_entries": _N_WRITES})
    return results


if __name__ == "__main__":
    for row in run():
        print(json.dumps(row))
