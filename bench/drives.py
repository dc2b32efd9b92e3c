"""Drive benchmarks (docs/benchmarks.md).

- ``drive_rtf``: real-time factor of the drive model alone, seven axes at 16 kHz, on a
  synchronized jerk-limited PTP back and forth at the axis limits, fed in 8-sample frames.
  Peer: the same model run tick by tick (the fallback path), same input.
- ``drive_full_rtf``: the same with seven complete :class:`~server.drives.drive.Drive` objects
  (CiA 402, interpolation, monitoring), as an in-process simulation would run them.
- ``drive_inproc_rtf``: the same through :class:`~server.drives.inproc.InProcessDrives` (the
  drive-link interface in process, 64-sample frames).
- ``drive_vt_frame``: virtual time through Zenoh: seven drive processes in lockstep, one
  8-sample frame to each and wait for the seven actuals; µs per frame (p50, p99) and the
  real-time factor that bounds ``sim_rtf``. ``drive_vt_frame32`` / ``64``: the same with 32
  and 64 samples per frame (virtual time allows up to 240), which spread the round trip.
- ``drive_rt_cpu``: real time: CPU load of one drive process while seven of them play a
  2 kHz stream (4 timestamped samples every 2 ms, 8 samples ahead), with the underruns.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from functools import partial
from typing import Any

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from server.bus import keys
from server.bus.codecs import (
    SETPOINT_MONOTONIC,
    ActualReason,
    ControlMessage,
    DriveState,
    decode_actual,
    encode_control,
    encode_setpoint,
)
from server.bus.zenoh_session import free_tcp_endpoint, open_session
from server.drives.drive import Drive
from server.drives.inproc import InProcessDrives
from server.drives.model import AxisModel
from server.drives.params import AXIS_NAMES, SAMPLE_PERIOD, default_drive_params

_LIMITS = {  # v, a, j per axis (docs/architecture.md "Axis and TCP limits")
    "d1": (1.5, 3.0, 30.0), "th": (2.0, 6.0, 60.0), "l": (0.5, 5.0, 100.0),
}


def _limits(axis: str) -> tuple[float, float, float]:
    return _LIMITS["d1" if axis == "d1" else axis[:-1] if axis[0] == "l" else "th"]


def reference_motion(seconds: float = 6.0) -> np.ndarray:
    """Synchronized 7-axis PTPs between two poses, at the axis limits: (n, 7, 3) samples."""
    a = np.array([0.5, -1.0, 1.2, -0.8, -0.05, 0.2, 0.0])
    b = np.array([4.5, 1.0, -1.0, 1.2, 0.2, -0.05, 0.15])
    lim = np.array([_limits(x) for x in AXIS_NAMES])
    otg = Ruckig(7, SAMPLE_PERIOD)
    rows: list[np.ndarray] = []
    start, goal = a, b
    while len(rows) * SAMPLE_PERIOD < seconds:
        inp, out = InputParameter(7), OutputParameter(7)
        inp.current_position = start.tolist()
        inp.target_position = goal.tolist()
        inp.max_velocity = lim[:, 0].tolist()
        inp.max_acceleration = lim[:, 1].tolist()
        inp.max_jerk = lim[:, 2].tolist()
        while True:
            res = otg.update(inp, out)
            rows.append(np.array([out.new_position, out.new_velocity,
                                  out.new_acceleration]).T)
            out.pass_to_input(inp)
            if res == Result.Finished:
                break
        rows.extend([np.stack([goal, np.zeros(7), np.zeros(7)], axis=1)] * 200)
        start, goal = goal, start
    n = int(seconds / SAMPLE_PERIOD) // 8 * 8
    return np.array(rows[:n])


class _Clock:
    """Wall and CPU time of a block (the machine is shared: both are reported)."""

    def __enter__(self) -> _Clock:
        self.wall0, self.cpu0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.wall0
        self.cpu = time.process_time() - self.cpu0


def _model_rtf(ref: np.ndarray, closed_form: bool) -> tuple[float, float, int]:
    """RTF (wall, CPU) of the seven models alone, and how many samples ran tick by tick."""
    models = [AxisModel(default_drive_params(x), float(ref[0, i, 0]))
              for i, x in enumerate(AXIS_NAMES)]
    ticked = 0
    with _Clock() as clock:
        for s in range(0, ref.shape[0], 8):
            for i, m in enumerate(models):
                block = ref[s:s + 8, i]
                if not closed_form or m.try_fast(block) is None:
                    ticked += m.run(block, closed_form=closed_form).ticked
    sim = ref.shape[0] * SAMPLE_PERIOD
    return sim / clock.wall, sim / clock.cpu, ticked


def _inproc_rtf(ref: np.ndarray, per_frame: int = 64) -> tuple[float, float]:
    cell = InProcessDrives(positions=ref[0, :, 0].tolist())
    for cw in (0x06, 0x07, 0x0F):
        cell.send_control(cw)
    with _Clock() as clock:
        for seq, k in enumerate(range(0, ref.shape[0], per_frame)):
            cell.send_frame(seq, k, k * 500_000, ref[k:k + per_frame])
    assert all(lk.actual is not None and lk.actual.state == DriveState.OPERATION_ENABLED
               for lk in cell.links)
    sim = ref.shape[0] * SAMPLE_PERIOD
    return sim / clock.wall, sim / clock.cpu


def _drive_rtf(ref: np.ndarray) -> tuple[float, float, float]:
    drives = [Drive(default_drive_params(x), float(ref[0, i, 0]))
              for i, x in enumerate(AXIS_NAMES)]
    for d in drives:
        d.boot()
        for cw in (0x06, 0x07, 0x0F):
            d.apply_controlword(cw)
    fe = 0.0
    with _Clock() as clock:
        for s in range(0, ref.shape[0], 8):
            for i, d in enumerate(drives):
                d.advance(ref[s:s + 8, i])
    for d in drives:
        assert d.state == DriveState.OPERATION_ENABLED, d.fault_detail
        fe = max(fe, d.actual().max_following_error / d.params.following_error_window)
    sim = ref.shape[0] * SAMPLE_PERIOD
    return sim / clock.wall, sim / clock.cpu, fe


def _best(fn: Any, repeats: int = 3) -> tuple[Any, ...]:
    """Best of ``repeats`` runs (highest wall RTF, highest CPU RTF), other fields of the last."""
    runs = [fn() for _ in range(repeats)]
    return (max(r[0] for r in runs), max(r[1] for r in runs), *runs[-1][2:])


class _Cell:
    """A router, a fake controller token and seven drive processes on loopback."""

    def __init__(self, virtual: bool, robot_id: str = "benchdrv",
                 positions: np.ndarray | None = None) -> None:
        self.rid = robot_id
        self.endpoint = free_tcp_endpoint()
        self.router = open_session("router", listen=[self.endpoint])
        self.token = self.router.liveliness().declare_token(keys.controller_alive_key(robot_id))
        self.cond = threading.Condition()
        self.actuals: dict[str, list[Any]] = {a: [] for a in AXIS_NAMES}
        self.sub = self.router.declare_subscriber(keys.drives_actual_wildcard(robot_id),
                                                  self._on_actual)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        args = ["--connect", self.endpoint, "--robot-id", robot_id, "--startup-timeout", "30"]
        if virtual:
            args.append("--virtual-time")
        pos = np.zeros(7) if positions is None else positions
        self.procs = [subprocess.Popen(
            [sys.executable, "-m", "server.drives.process", "--axis", a, *args, "--position",
             repr(float(pos[i] * default_drive_params(a).scale))], env=env)
            for i, a in enumerate(AXIS_NAMES)]
        self.pubs = {a: self.router.declare_publisher(keys.drive_setpoint_key(robot_id, a),
                                                      express=True) for a in AXIS_NAMES}
        deadline = time.monotonic() + 30
        while any(not v for v in self.actuals.values()):
            if time.monotonic() > deadline:
                raise RuntimeError("drive processes did not come up in 30 s")
            time.sleep(0.02)

    def _on_actual(self, sample: Any) -> None:
        axis = str(sample.key_expr).split("/")[3]
        act = decode_actual(sample.payload.to_bytes())
        with self.cond:
            self.actuals[axis].append(act)
            self.cond.notify_all()

    def answered(self, seq: int) -> bool:
        """Every drive's last actual answers setpoint frame ``seq`` (hold ``cond``)."""
        return all(bool(self.actuals[a]) and self.actuals[a][-1].reason == ActualReason.FRAME
                   and self.actuals[a][-1].seq == seq for a in AXIS_NAMES)

    def control(self, cw: int) -> None:
        for a in AXIS_NAMES:
            self.router.put(keys.drive_control_key(self.rid, a),
                            encode_control(ControlMessage(seq=cw, controlword=cw)))
        time.sleep(0.05)

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.sub.undeclare()
        self.token.undeclare()
        self.router.close()


def _vt_frames(seconds: float = 3.0, per_frame: int = 8) -> dict[str, Any]:
    ref = reference_motion(seconds + 0.1)
    frames = int(seconds / SAMPLE_PERIOD) // per_frame
    cell = _Cell(virtual=True, positions=ref[0, :, 0])
    try:
        cell.control(0x06)
        cell.control(0x07)
        cell.control(0x0F)
        start = [len(cell.actuals[a]) for a in AXIS_NAMES]
        times = []
        n = per_frame
        for f in range(frames):
            t0 = time.perf_counter()
            block = ref[n * f:n * f + n]
            for i, a in enumerate(AXIS_NAMES):
                cell.pubs[a].put(encode_setpoint(f, n * f, n * f * 500_000, block[:, i]))
            with cell.cond:
                ok = cell.cond.wait_for(partial(cell.answered, f), timeout=5.0)
            if not ok:
                raise RuntimeError(f"frame {f}: not all seven actuals came back in 5 s")
            times.append(time.perf_counter() - t0)
        faults = [a for a in AXIS_NAMES
                  if cell.actuals[a][-1].state != DriveState.OPERATION_ENABLED]
        count = sum(len(cell.actuals[a]) - s for a, s in zip(AXIS_NAMES, start, strict=True))
    finally:
        cell.close()
    us = np.array(times) * 1e6
    name = "drive_vt_frame" if per_frame == 8 else f"drive_vt_frame{per_frame}"
    return {"name": name, "value": float(np.percentile(us, 50)), "unit": "us",
            "p99_us": float(np.percentile(us, 99)), "frames": frames,
            "samples_per_frame": per_frame,
            "rtf": float(per_frame * SAMPLE_PERIOD / (us.mean() * 1e-6)), "actuals": count,
            "drives_not_enabled": faults, "load_avg_1min": os.getloadavg()[0]}


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rt_cpu(seconds: float = 3.0, lead: int = 8) -> dict[str, Any]:
    """Seven real-time drives fed like the controller does: 4 timestamped samples every 2 ms,
    computed ``lead`` samples ahead of their due time."""
    cell = _Cell(virtual=False, robot_id="benchrt")
    try:
        cell.control(0x06)
        cell.control(0x07)
        cell.control(0x0F)
        pos = {a: cell.actuals[a][-1].position for a in AXIS_NAMES}
        under0 = sum(cell.actuals[a][-1].underruns for a in AXIS_NAMES)
        cpu0 = [_cpu_seconds(p.pid) for p in cell.procs]
        t0 = time.monotonic_ns() + lead * 500_000  # due time of sample 0
        k = 0
        late = []
        while (time.monotonic_ns() - t0) * 1e-9 < seconds:
            for a in AXIS_NAMES:
                block = np.zeros((4, 3))
                block[:, 0] = pos[a]
                cell.pubs[a].put(encode_setpoint(k // 4, k, t0 + k * 500_000, block,
                                                 flags=SETPOINT_MONOTONIC))
            k += 4
            wake = t0 + (k - lead) * 500_000  # when the next frame is computed
            now = time.monotonic_ns()
            if wake > now:
                time.sleep((wake - now) * 1e-9)
            late.append(max(0, time.monotonic_ns() - wake) * 1e-3)
        wall = (time.monotonic_ns() - t0) * 1e-9 + lead * 0.5e-3
        cpu = [(_cpu_seconds(p.pid) - c) / wall * 100 for p, c in zip(cell.procs, cpu0,
                                                                        strict=True)]
        time.sleep(0.05)
        under = sum(cell.actuals[a][-1].underruns for a in AXIS_NAMES) - under0
        states = {cell.actuals[a][-1].state.name for a in AXIS_NAMES}
    finally:
        cell.close()
    return {"name": "drive_rt_cpu", "value": float(np.mean(cpu)), "unit": "% of a core per drive",
            "max_pct": float(np.max(cpu)), "seconds": seconds, "underruns": int(under),
            "underrun_pct": 100.0 * under / (7 * k), "samples": 7 * k, "lead_samples": lead,
            "states": sorted(states), "sender_late_p99_us": float(np.percentile(late, 99)),
            "load_avg_1min": os.getloadavg()[0]}


def run() -> list[dict[str, Any]]:
    """All drive benchmarks (in-process figures: best of three runs of 6 s of motion)."""
    ref = reference_motion(6.0)
    load = os.getloadavg()[0]
    rtf, rtf_cpu, ticked = _best(lambda: _model_rtf(ref, closed_form=True))
    peer, peer_cpu, _ = _best(lambda: _model_rtf(ref[:2000], closed_form=False), 2)
    full, full_cpu, fe = _best(lambda: _drive_rtf(ref))
    inproc, inproc_cpu = _best(lambda: _inproc_rtf(ref))
    rows: list[dict[str, Any]] = [
        {"name": "drive_rtf", "value": rtf, "unit": "x real time", "peer": "tick-by-tick loop",
         "peer_value": peer, "ratio": rtf / peer, "rtf_cpu": rtf_cpu, "peer_rtf_cpu": peer_cpu,
         "axes": 7, "rate_hz": 16000, "simulated_s": ref.shape[0] * SAMPLE_PERIOD,
         "ticked_fraction": ticked / (7 * ref.shape[0]), "target": ">= 20",
         "load_avg_1min": load},
        {"name": "drive_full_rtf", "value": full, "unit": "x real time", "rtf_cpu": full_cpu,
         "axes": 7, "max_following_error_of_window": fe},
        {"name": "drive_inproc_rtf", "value": inproc, "unit": "x real time",
         "rtf_cpu": inproc_cpu, "axes": 7, "samples_per_frame": 64,
         "note": "InProcessDrives: the drive-link interface without Zenoh (virtual time)"},
    ]
    for name, fn in (("drive_vt_frame", lambda: _vt_frames(3.0, 8)),
                     ("drive_vt_frame32", lambda: _vt_frames(6.0, 32)),
                     ("drive_vt_frame64", lambda: _vt_frames(10.0, 64)),
                     ("drive_rt_cpu", _rt_cpu)):
        try:
            rows.append(fn())
        except Exception as exc:  # the model figures stand without the process figures
            rows.append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
    return rows


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
