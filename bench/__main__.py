"""Run the benchmarks and print one JSON object per line (docs/benchmarks.md).

Usage: ``python -m bench [AREA ...]`` where AREA is a module of this package
(e.g. ``kinematics``); all areas when none is given.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: tiny matrices, no threads

import importlib
import json
import pkgutil
import sys
import traceback
from pathlib import Path


def main(argv: list[str]) -> int:
    here = Path(__file__).resolve().parent
    areas = argv or sorted(m.name for m in pkgutil.iter_modules([str(here)])
                           if not m.name.startswith("_"))
    failed = 0
    for area in areas:
        try:
            module = importlib.import_module(f"bench.{area}")
            results = module.run()
        except Exception as exc:  # one broken area must not hide the others' figures
            traceback.print_exc()
            print(json.dumps({"name": area, "error": f"{type(exc).__name__}: {exc}"}), flush=True)
            failed += 1
            continue
        for row in results:
            print(json.dumps(row), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
