"""Regenerate ``recipes/schema.json``: ``python -m server.recipes.schema [--check]``.

``--check`` writes nothing and exits 1 when the file differs from the model's schema.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from server.recipes.files import SCHEMA_FILE, schema_text


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` compare) the schema file; returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m server.recipes.schema",
                                     description="Export the recipe JSON Schema.")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if the file differs from the model's schema")
    parser.add_argument("--output", type=Path, default=SCHEMA_FILE, help="file to write")
    args = parser.parse_args(argv)
    text = schema_text()
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run python -m server.recipes.schema",
                  file=sys.stderr)
            return 1
        print(f"{args.output} is up to date")
        return 0
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
