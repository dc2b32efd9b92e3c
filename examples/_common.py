"""Shared command line of the examples: where the cell is and who logs in."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from server.client import Agebot


def connect(description: str, add_arguments: Callable[[argparse.ArgumentParser], object]
            | None = None) -> tuple[Agebot, argparse.Namespace]:
    """Parse ``--connect`` / ``--robot-id`` / ``--user`` (and the example's own arguments),
    open a client and log in when a user is given.

    The password of ``--user`` comes from ``AGEBOT_PASSWORD``. Without a user, the calls are
    anonymous: the operator role on a local cell without users (``make run``), else a viewer.
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447",
                        help="Zenoh router of the cell (default: the one of 'make run')")
    parser.add_argument("--robot-id", default="agebot1")
    parser.add_argument("--user", default=os.environ.get("AGEBOT_USER"),
                        help="log in as this user of the cell (default $AGEBOT_USER); the "
                        "password comes from $AGEBOT_PASSWORD")
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args()
    robot = Agebot(connect=args.connect, robot_id=args.robot_id, name=Path(sys.argv[0]).stem,
                   timeout=10.0)
    if args.user:
        role = robot.login(args.user, os.environ.get("AGEBOT_PASSWORD", ""))["role"]
        print(f"logged in as {args.user} ({role})")
    return robot, args
