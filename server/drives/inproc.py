"""Seven drives in the caller's process, in virtual time, behind the drive-bus interface.

:class:`InProcessDrives` takes the place of the controller's Zenoh drive link when the cell
is simulated in one process (``recipe_rtf_inproc``, tests): it has the same duck-typed
interface (``links``, ``index``, ``axes``, ``send_frame``, ``send_control``, ``wait_frame``,
``wait_control``, ``wait_until``, ``poll``, ``close``) and answers every frame and control
message at once, exactly as the drive processes do in ``--virtual-time`` (same
:class:`~server.drives.drive.Drive`, same actuals, bit for bit), without Zenoh in between.
``agebot controller --virtual-time --inproc-drives`` (``agebot simulate --inproc-drives``)
runs the cell this way.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.bus.codecs import (
    SAMPLE_PERIOD_NS,
    ActualReason,
    ControlMessage,
    DriveActual,
    Injection,
    decode_actual,
    decode_control,
    decode_setpoint,
    encode_actual,
    encode_control,
    encode_setpoint,
)
from server.drives.drive import Drive
from server.drives.params import AXIS_NAMES, drive_params_from_config


@dataclass
class LocalLink:
    """What the controller knows of one in-process drive (mirrors its Zenoh link)."""

    axis: str
    actual: DriveActual | None = None
    received: float = 0.0
    """Monotonic time the last actual was produced [s]."""
    alive: bool = True
    losses: int = 0
    """Times its liveliness went (:meth:`InProcessDrives.kill`)."""
    losses_seen: int = 0
    decode_errors: int = 0

    @property
    def frame_seq(self) -> int:
        """Seq of the last frame this drive answered (-1 before the first)."""
        a = self.actual
        return a.seq if a is not None and a.reason == ActualReason.FRAME else -1

    def control_pending(self, now: float, within: float = 0.25) -> bool:
        """Never: an in-process drive applies a control message before the call returns."""
        return False


class InProcessDrives:
    """Seven :class:`Drive` objects answering frames synchronously (virtual time)."""

    def __init__(self, config: Mapping[str, Any] | None = None,
                 positions: Sequence[float] | None = None,
                 axes: tuple[str, ...] = AXIS_NAMES, *, through_codecs: bool = False) -> None:
        """Build and boot the drives.

        Args:
            config: robot config mapping (mm/deg, ``axes:`` and ``drives:``); defaults if None.
            positions: initial joint positions [SI], one per axis (0 when None).
            axes: the axes, in the order of the frames' second dimension.
            through_codecs: encode and decode every message as on the bus (slower; proves
                that nothing is lost in the payloads).
        """
        self.axes = axes
        self.index = {axis: i for i, axis in enumerate(axes)}
        start = [0.0] * len(axes) if positions is None else [float(p) for p in positions]
        self.drives = [Drive(drive_params_from_config(config or {}, a), start[i])
                       for i, a in enumerate(axes)]
        self.links = [LocalLink(a) for a in axes]
        self.through_codecs = through_codecs
        self._seq = 0
        self._control_seq = 0
        self._started = False
        self._dead: set[int] = set()
        for i, d in enumerate(self.drives):
            d.boot()
            self._publish(i, ActualReason.PERIODIC)

    def _publish(self, i: int, reason: ActualReason) -> None:
        d = self.drives[i]
        act = d.actual(reason, seq=self._seq, control_seq=self._control_seq,
                       t_ns=(d.sample + 1) * SAMPLE_PERIOD_NS)
        if self.through_codecs:
            act = decode_actual(encode_actual(act))
        link = self.links[i]
        link.actual = act
        link.received = time.monotonic()

    def send_frame(self, seq: int, first_sample: int, t_ns: int, samples: np.ndarray) -> None:
        """One frame to every drive; ``samples`` has shape (n, axes, 3) [SI]. Answered at once."""
        samples = np.asarray(samples, dtype=float)
        self._seq = seq & 0xFFFFFFFF
        for i, d in enumerate(self.drives):
            if i in self._dead:
                continue
            block = samples[:, i, :]
            if self.through_codecs:
                block = decode_setpoint(encode_setpoint(seq, first_sample, t_ns, block)).samples
            if not self._started:
                d.sample = first_sample - 1
            expected = d.sample + 1
            if first_sample > expected:
                d.advance_idle(first_sample - expected)
            skip = max(0, expected - first_sample)
            if skip:
                d.late += min(skip, block.shape[0])
            if skip < block.shape[0]:
                d.advance(block[skip:])
            self._publish(i, ActualReason.FRAME)
        self._started = True

    def send_control(self, controlword: int | None = None, axes: list[int] | None = None,
                     injection: Injection = Injection.NONE, value: float = 0.0,
                     clear: bool = False) -> int:
        """A control message to ``axes`` (all by default); returns its seq."""
        self._control_seq += 1
        msg = ControlMessage(self._control_seq, controlword, injection, value, clear)
        if self.through_codecs:
            msg = decode_control(encode_control(msg))
        for i in range(len(self.axes)) if axes is None else axes:
            if i in self._dead:
                continue
            d = self.drives[i]
            if msg.clear:
                d.clear_injections()
            if msg.injection != Injection.NONE:
                d.inject(msg.injection, msg.value)
            if msg.controlword is not None:
                d.apply_controlword(msg.controlword)
            self._publish(i, ActualReason.CONTROL)
        return self._control_seq

    def wait_frame(self, seq: int, timeout: float) -> bool:
        """Every drive has answered frame ``seq`` (always true once sent)."""
        return all(lk.actual is not None and lk.actual.seq == seq
                   and lk.actual.reason == ActualReason.FRAME for lk in self.links)

    def wait_control(self, seq: int, axes: list[int] | None, timeout: float) -> bool:
        """``axes`` have applied control message ``seq`` (always, once sent)."""
        chosen = range(len(self.links)) if axes is None else axes
        return all(self.links[i].actual is not None
                   and self.links[i].actual.control_seq == seq  # type: ignore[union-attr]
                   for i in chosen if self.links[i].alive)

    def wait_until(self, predicate: Callable[[list[LocalLink]], bool], timeout: float) -> bool:
        """``predicate(links)`` now (nothing changes while waiting in virtual time)."""
        return bool(predicate(self.links))

    def poll(self) -> int:
        """Nothing to take in: every answer is stored as it is made."""
        return 0

    def kill(self, axis: str) -> None:
        """Simulate a killed drive process: it stops answering and its liveliness goes."""
        i = self.index[axis]
        self._dead.add(i)
        self.links[i].alive = False
        self.links[i].losses += 1

    def close(self) -> None:
        """Nothing to release."""
