"""Zenoh sessions with explicit endpoints: configuration, a real router on loopback, auth."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh

from server.bus.zenoh_session import (
    SessionConfigError,
    free_tcp_endpoint,
    is_loopback,
    make_config,
    open_session,
)


def test_config_has_explicit_endpoints_and_no_multicast() -> None:
    cfg = make_config("peer", listen=["tcp/127.0.0.1:7999"], connect=["tcp/127.0.0.1:7447"])
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    cfg = make_config("client", connect="tcp/127.0.0.1:7447", user="u", password="p4ssword",
                      extra={"transport/unicast/max_links": 2})
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "u"
    assert json.loads(cfg.get_json("transport/unicast/max_links")) == 2


def test_loopback_endpoints() -> None:
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447",
                     "tcp/127.0.0.2:1", "udp/127.0.0.1:7447#iface=lo"):
        assert is_loopback(endpoint), endpoint
    for endpoint in ("tcp/0.0.0.0:7447", "tcp/192.168.1.20:7447", "tcp/[::]:7447",
                     "tcp/robot.example:7447", "tcp/localhost.example:7447"):
        assert not is_loopback(endpoint), endpoint


def test_a_peer_fails_to_open_without_its_router() -> None:
    with pytest.raises(zenoh.ZError, match="Connection refused"):
        open_session("peer", connect=[free_tcp_endpoint()])


def test_config_errors(tmp_path: Path) -> None:
    with pytest.raises(SessionConfigError, match="mode = 'server' must be router, peer or client"):
        make_config("server")  # type: ignore[arg-type]
    with pytest.raises(SessionConfigError, match="a client needs at least one connect endpoint"):
        make_config("client")
    with pytest.raises(SessionConfigError, match=r"listen = \['tcp/127.0.0.1:1'\]: a client"):
        make_config("client", connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:1"])
    with pytest.raises(SessionConfigError, match=r"connect endpoint '127.0.0.1:7447' must look"):
        make_config("client", connect=["127.0.0.1:7447"])
    with pytest.raises(SessionConfigError, match="user and password go together"):
        make_config("client", connect=["tcp/127.0.0.1:7447"], user="alice")
    with pytest.raises(SessionConfigError, match=r"dictionary_file = .* is not a file"):
        make_config("router", listen=["tcp/127.0.0.1:7447"], dictionary_file=tmp_path / "x")
    with pytest.raises(SessionConfigError, match=r"extra\['no/such/key'\]"):
        make_config("router", extra={"no/such/key": 1})


def test_router_and_clients_on_loopback() -> None:
    endpoint = free_tcp_endpoint()
    router = open_session("router", listen=[endpoint])
    try:
        a = open_session("client", connect=[endpoint])
        b = open_session("client", connect=[endpoint])
        got = threading.Event()
        received: list[bytes] = []

        def on_sample(sample: zenoh.Sample) -> None:
            received.append(sample.payload.to_bytes())
            got.set()

        sub = b.declare_subscriber("agebot/t/x", on_sample)
        for _ in range(100):  # the subscription needs a moment to reach the router
            a.put("agebot/t/x", b"hello")
            if got.wait(0.05):
                break
        assert received and received[0] == b"hello"
        sub.undeclare()
        a.close()
        b.close()
    finally:
        router.close()


def test_no_router_no_session() -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        open_session("client", connect=[free_tcp_endpoint()])


def test_user_password_authentication(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("controller:s3cret-pass\n", encoding="utf-8")
    endpoint = free_tcp_endpoint()
    router = open_session("router", listen=[endpoint], dictionary_file=users,
                          user="controller", password="s3cret-pass")
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_session("client", connect=[endpoint], user="controller", password="wrong-pass")
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_session("client", connect=[endpoint])
        ok = open_session("client", connect=[endpoint], user="controller",
                          password="s3cret-pass")
        ok.close()
    finally:
        router.close()
