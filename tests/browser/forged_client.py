"""A hand-made viser websocket client, to send the server GUI messages no browser would.

It speaks viser's wire format: server -> client frames are
``[u64 raw size][u64 compressed size][zstd(msgpack {"messages": [...]})][binary buffers]``;
client -> server frames are ``msgpack({"type": ..., ...})``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import msgspec
import viser
import zstandard
from websockets.sync.client import connect


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server -> client frame."""
    raw_size = int.from_bytes(frame[0:8], "little")
    comp_size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + comp_size],
                                                    max_output_size=raw_size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class ForgedClient:
    """Connects to a viser server like a browser, records every message it is sent."""

    def __init__(self, url: str) -> None:
        ws_url = url.replace("http://", "ws://")
        self.ws = connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                          max_size=None, open_timeout=10)
        self.messages: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._rx, daemon=True)
        self._thread.start()
        # viser registers a client once it reports its camera
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                   "position": [3.0, 3.0, 3.0], "fov": 1.0, "image_height": 600,
                   "image_width": 800, "near": 0.01, "far": 1000.0, "look_at": [0.0, 0.0, 0.0],
                   "up_direction": [0.0, 1.0, 0.0]})

    def _rx(self) -> None:
        with contextlib.suppress(Exception):
            for frame in self.ws:
                if isinstance(frame, bytes):
                    msgs = decode_frame(frame)
                    with self._lock:
                        self.messages.extend(msgs)

    def button_uuid(self, label: str, timeout: float = 10.0) -> str:
        """The uuid of the button the server created with ``label`` for this client."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for m in self.messages:
                    if m.get("type") == "GuiButtonMessage" and \
                            (m.get("props") or {}).get("label") == label:
                        return str(m["uuid"])
            time.sleep(0.05)
        raise AssertionError(f"no button {label!r} was sent to the forged client")

    def send(self, message: dict[str, Any]) -> None:
        """Send one client -> server message."""
        self.ws.send(msgspec.msgpack.encode(message))

    def close(self) -> None:
        """Disconnect."""
        with contextlib.suppress(Exception):
            self.ws.close()
        self._thread.join(timeout=2.0)
