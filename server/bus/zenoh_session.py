"""Zenoh configuration and sessions with explicit endpoints (no multicast scouting).

Every AGEBOT process opens its session here, so the choices live in one place: the mode
(``router``, ``peer`` or ``client``), the endpoints it listens on and connects to, multicast
scouting off unless asked for, and optional user/password authentication
(``transport/auth/usrpwd``). A router that authenticates clients gets a dictionary file of
``user:password`` lines; anything else (e.g. an ``access_control`` block) goes in ``extra`` as
``{config path: JSON-able value}``.
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import zenoh

Mode = Literal["router", "peer", "client"]
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Endpoint of the embedded router of ``agebot serve``."""

_ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/[^\s]+")


class SessionConfigError(ValueError):
    """A session option is wrong; the message names it."""


DIRECT_LINK_ENDPOINT = "tcp/127.0.0.1:0"
"""Where the controller of an open cell on loopback listens as a Zenoh peer (a free port,
announced by the router's gossip): a script in peer mode on the same host then links to the
controller directly, one Zenoh hop instead of two through the router (``api/state`` p50
0.63 -> 0.47 ms). A router does not forward between two peers, so this is only
for a cell that nothing off this host can reach (docs/api.md, "Links")."""

TX_QUEUE_BATCHES = 16
"""Batches a link's data-priority transmit queue holds (Zenoh's default is 2)."""


def make_config(mode: Mode = "client", *, listen: Sequence[str] = (),
                connect: Sequence[str] = (), user: str | None = None,
                password: str | None = None, dictionary_file: str | Path | None = None,
                multicast_scouting: bool = False,
                extra: Mapping[str, Any] | None = None) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    Args:
        mode: ``router``, ``peer`` or ``client``.
        listen: endpoints to listen on, e.g. ``["tcp/127.0.0.1:7447"]``.
        connect: endpoints to connect to.
        user: user name for ``transport/auth/usrpwd`` (with ``password``).
        password: password of ``user``.
        dictionary_file: router side: file of ``user:password`` lines it accepts.
        multicast_scouting: enable multicast scouting (off by default: explicit endpoints).
        extra: further settings, ``{"path/in/config": value}``; values are JSON-encoded.

    Raises:
        SessionConfigError: naming the option and the value.
    """
    if mode not in ("router", "peer", "client"):
        raise SessionConfigError(f"mode = {mode!r} must be router, peer or client")
    listen = _endpoints("listen", listen)
    connect = _endpoints("connect", connect)
    if mode == "client" and not connect:
        raise SessionConfigError("a client needs at least one connect endpoint, e.g. "
                                 f"{DEFAULT_ENDPOINT}")
    if mode == "client" and listen:
        raise SessionConfigError(f"listen = {listen!r}: a client does not listen")
    if (user is None) != (password is None):
        raise SessionConfigError("user and password go together (one of them is missing)")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if mode == "peer" and connect:
        # as a client does: opening fails at once when the router is not there (a peer would
        # otherwise open anyway and keep trying in the background)
        cfg.insert_json5("connect/exit_on_failure", "true")
        cfg.insert_json5("connect/timeout_ms", "0")
    # Zenoh's default is 2 batches per priority queue, waiting 1 ms for room before dropping:
    # seven express setpoint frames (one batch each) put at once lost the last five whenever
    # the transmit thread ran 1 ms late, measured as whole frames missing at th3..th7.
    cfg.insert_json5("transport/link/tx/queue/size/data", json.dumps(TX_QUEUE_BATCHES))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if dictionary_file is not None:
        path = Path(dictionary_file)
        if not path.is_file():
            raise SessionConfigError(f"dictionary_file = {str(path)!r} is not a file")
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(path)))
    for key, value in (extra or {}).items():
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError: the message says what is wrong
            raise SessionConfigError(f"extra[{key!r}] = {value!r}: {exc}") from exc
    return cfg


def open_session(mode: Mode = "client", *, listen: Sequence[str] = (),
                 connect: Sequence[str] = (), user: str | None = None,
                 password: str | None = None, dictionary_file: str | Path | None = None,
                 multicast_scouting: bool = False,
                 extra: Mapping[str, Any] | None = None) -> zenoh.Session:
    """Open a session with :func:`make_config` (same arguments).

    Raises:
        SessionConfigError: on a wrong option.
        zenoh.ZError: when zenoh cannot open it (e.g. no router at the connect endpoint).
    """
    cfg = make_config(mode, listen=listen, connect=connect, user=user, password=password,
                      dictionary_file=dictionary_file, multicast_scouting=multicast_scouting,
                      extra=extra)
    return zenoh.open(cfg)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that is free now (nothing listens on it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` with a port that is free now (tests and benchmarks)."""
    return f"tcp/{host}:{free_port(host)}"


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` (``tcp/127.0.0.1:7447``, ``tcp/localhost:7447``,
    ``tcp/[::1]:7447``) is an address of this host's loopback."""
    _, _, address = endpoint.partition("/")
    host = address.rsplit(":", 1)[0].strip("[]").split("#", 1)[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _endpoints(name: str, values: Sequence[str]) -> list[str]:
    if isinstance(values, str):
        values = [values]
    out = []
    for value in values:
        if not isinstance(value, str) or not _ENDPOINT.fullmatch(value):
            raise SessionConfigError(f"{name} endpoint {value!r} must look like "
                                     f"{DEFAULT_ENDPOINT}")
        out.append(value)
    return out
