"""Shared command line of the examples: where the cell is."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from server.client import Agebot


def connect(description: str, add_arguments: Callable[[argparse.ArgumentParser], object]
            | None = None) -> tuple[Agebot, argparse.Namespace]:
    """Parse ``--connect`` / ``--robot-id`` (and the example's own arguments) and open a
    client."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447",
                        help="Zenoh router of the cell (default: the one of 'make run')")
    parser.add_argument("--robot-id", default="agebot1")
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args()
    return Agebot(connect=args.connect, robot_id=args.robot_id, name=Path(sys.argv[0]).stem,
                  timeout=10.0), args
