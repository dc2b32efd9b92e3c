"""The ``agebot`` command: ``serve``, ``drive``, ``check``, ``simulate``."""

from __future__ import annotations

import argparse
import importlib
import sys


def _not_built(what: str) -> int:
    print(f"agebot: {what} is not built yet in this version; see README.md for what is.",
          file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``agebot`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="agebot", description="AGEBOT cell: simulator, "
                                     "Zenoh API and operator HMI")
    parser.add_argument("command", choices=["serve", "drive", "check", "simulate"])
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    args, rest = parser.parse_known_args(argv[:1])
    rest = argv[1:]
    if args.command == "drive":
        try:
            process = importlib.import_module("server.drives.process")
        except ImportError:
            return _not_built("the drive process")
        return int(process.main(rest))
    return _not_built(f"'agebot {args.command}'")


if __name__ == "__main__":
    raise SystemExit(main())
