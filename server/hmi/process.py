"""The HMI process (``agebot hmi``, started by ``agebot serve``).

Serves the viser operator HMI and talks to the cell only through the public Zenoh API
(:mod:`server.client`), like any script.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path
from typing import Any

from server.bus.realtime import make_background
from server.bus.zenoh_session import DEFAULT_ENDPOINT
from server.cli.lifetime import watch_supervisor
from server.hmi.app import run_hmi
from server.hmi.link import agebot_factory


def build_parser() -> argparse.ArgumentParser:
    """Options of ``agebot hmi``."""
    parser = argparse.ArgumentParser(prog="agebot hmi", description="AGEBOT operator HMI (viser)")
    parser.add_argument("--connect", action="append", default=None,
                        help=f"Zenoh router of the cell (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--robot-id", default="agebot1")
    parser.add_argument("--config", default=None, help="robot config YAML (default: packaged)")
    parser.add_argument("--cell", default=None, help="cell config YAML (default: packaged)")
    parser.add_argument("--host", default="127.0.0.1", help="HTTP address (default loopback)")
    parser.add_argument("--http-port", type=int, default=8080, help="HTTP port (default 8080)")
    parser.add_argument("--secure", default=None, metavar="CONFIG",
                        help="security profile: the HMI logs in to Zenoh as its 'hmi' user")
    parser.add_argument("--verbose", action="store_true", help="log at INFO level")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the HMI until SIGINT or SIGTERM."""
    args = build_parser().parse_args(argv)
    make_background()  # serve runs at nice -20 for its loops; the HMI must not compete
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="agebot hmi: %(levelname)s %(name)s: %(message)s")
    credentials: dict[str, Any] = {}
    if args.secure:
        from server.bus.security import credentials_for, load_profile

        credentials = credentials_for(load_profile(Path(args.secure)), "hmi")
    connect = (args.connect or [DEFAULT_ENDPOINT])[0]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    watch_supervisor(stop, "hmi")
    factory = agebot_factory(connect, args.robot_id, user=credentials.get("user"),
                             password=credentials.get("password"))
    run_hmi(connect, args.robot_id, args.host, args.http_port, stop, robot_config=args.config,
            cell_config=args.cell, factory=factory)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
