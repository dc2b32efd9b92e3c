"""A recipe's plan from the worker process to the controller's process, through a file.

A plan is the blocks of ``compile_program``: a long CP block's feed tables are tens of MB of
arrays. Sent back as the worker's result, they are unpickled in one piece (a copy of every
byte under the GIL, ~30 ms for rinse-dry's 97 MB), which the controller's 2 kHz loop, waiting
for the GIL, cannot spare. So the worker writes each block as pickle protocol 5 metadata and
its arrays' raw buffers to a file; the controller's process reads the buffers into arrays
(the reads release the GIL) and builds each block around them without a copy.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

PackedBlock = tuple[bytes, list[bytes]]
"""A block as its pickle metadata and its out-of-band buffers."""


@dataclass(frozen=True)
class PlanFile:
    """Where the worker wrote a plan, and how to read it back."""

    path: str
    layout: list[tuple[int, list[int]]]
    """Per block: the metadata's length and each buffer's length [bytes], in file order."""
    end: np.ndarray
    """The plan's end joints [m, rad]."""


def pack_blocks(blocks: list[Any]) -> list[PackedBlock]:
    """Each block pickled (protocol 5) with its arrays' buffers out of band."""
    packed = []
    for block in blocks:
        buffers: list[pickle.PickleBuffer] = []
        meta = pickle.dumps(block, protocol=5, buffer_callback=buffers.append)
        packed.append((meta, [bytes(b.raw()) for b in buffers]))
    return packed


def write_plan(packed: list[PackedBlock], end: np.ndarray) -> PlanFile:
    """Write a packed plan to a new temporary file (in the worker process)."""
    fd, path = tempfile.mkstemp(prefix="agebot-plan-", suffix=".bin")
    layout = []
    with os.fdopen(fd, "wb") as f:
        for meta, buffers in packed:
            f.write(meta)
            for buffer in buffers:
                f.write(buffer)
            layout.append((len(meta), [len(b) for b in buffers]))
    return PlanFile(path, layout, np.asarray(end, dtype=float).copy())


def read_plan(plan: PlanFile) -> list[Any]:
    """The blocks of ``plan``, read one at a time with a pause between them; the file is
    deleted."""
    blocks = []
    try:
        with open(plan.path, "rb") as f:
            for meta_len, sizes in plan.layout:
                meta = f.read(meta_len)
                buffers = []
                for size in sizes:
                    buffer = np.empty(size, dtype=np.uint8)  # not zeroed: read into at once
                    if f.readinto(buffer.data) != size:
                        raise OSError(f"plan file {plan.path} ends early")
                    buffers.append(buffer)
                blocks.append(pickle.loads(meta, buffers=buffers))  # our own worker's file
                time.sleep(0.002)
    finally:
        os.unlink(plan.path)
    return blocks
