"""One simulated servo drive, transport-free: CiA 402, CSP play-out, model and monitoring.

:class:`Drive` is what a drive process runs, and what an in-process simulation can run
directly (seven of them). Time advances only in :meth:`Drive.advance`, by whole 0.5 ms samples;
controlwords and injections act between samples.

In Operation enabled the drive plays the streamed samples (cyclic synchronous position). A
sample that is missing when the clock needs it is an underrun: the drive extrapolates the last
demand at constant velocity, counts it, and after ``watchdog_cycles`` missing samples in a row
trips the setpoint watchdog (quick stop, then Fault). The watchdog is armed by the first sample
received after entering Operation enabled, so enabling before streaming is safe.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from server.bus.codecs import (
    ActualReason,
    DriveActual,
    DriveState,
    FaultCode,
    Injection,
)
from server.drives import cia402
from server.drives.model import BULK_MIN_CHUNKS, MAX_CHUNK, AxisModel, Trace
from server.drives.monitor import REACTIONS, Monitor, Reaction
from server.drives.params import SAMPLE_PERIOD, DriveParams

State = DriveState


class StopRamp:
    """Time-optimal jerk-limited ramp of the demand to standstill (ruckig, velocity interface),
    sampled every 0.5 ms: the drive's own quick stop."""

    def __init__(self, position: float, velocity: float, acceleration: float,
                 deceleration: float, jerk: float) -> None:
        inp = InputParameter(1)
        inp.control_interface = ControlInterface.Velocity
        inp.current_position = [position]
        inp.current_velocity = [velocity]
        inp.current_acceleration = [acceleration]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [max(1e3, 2.0 * abs(velocity))]
        inp.max_acceleration = [deceleration]
        inp.max_jerk = [jerk]
        self.trajectory = Trajectory(1)
        result = Ruckig(1).calculate(inp, self.trajectory)
        assert result in (Result.Working, Result.Finished), result
        self.duration = float(self.trajectory.duration)
        self.t = 0.0
        self.index = 0

    def take(self, n: int) -> tuple[np.ndarray, bool]:
        """The next samples (at most ``n``, shape (m, 3)) and whether standstill is reached."""
        out = np.empty((n, 3))
        done = False
        m = 0
        while m < n:
            self.index += 1
            t = self.index * SAMPLE_PERIOD
            if t >= self.duration:
                t = self.duration
                done = True
            pos, vel, acc = self.trajectory.at_time(t)
            out[m] = (pos[0], 0.0 if done else vel[0], 0.0 if done else acc[0])
            m += 1
            if done:
                break
        return out[:m], done


class Drive:
    """A CiA 402 servo drive in cyclic synchronous position mode (one axis)."""

    def __init__(self, params: DriveParams, position: float = 0.0) -> None:
        """A drive at rest at ``position`` [m or rad], in Not ready to switch on."""
        self.params = params
        self.model = AxisModel(params, position)
        self.monitor = Monitor(params)
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.last_transition = 0
        self.fault = FaultCode.NONE
        self.fault_detail = ""
        self.ramp_active = False
        self.ramp_done = False
        self._ramp: StopRamp | None = None
        self.injections: dict[Injection, float] = {}
        self._frozen: float | None = None
        self._encoder_age = 0
        self.sample = -1
        """Index of the last sample played."""
        self.underruns = 0
        """Samples missing at play-out time while in Operation enabled."""
        self.late = 0
        """Samples that arrived too late (counted by the play-out, see ``process``)."""
        self.missing_run = 0
        self.streaming = False
        self._fe_max = 0.0
        self._limit_active = False
        self._measured = position
        self.transitions: list[tuple[int, State, State]] = []
        """``(transition number, from, to)`` in order (for logs and tests)."""

    # -- commands ---------------------------------------------------------------------------
    def boot(self) -> None:
        """Self-test done: Not ready to switch on -> Switch on disabled (transition 1)."""
        if self.state == State.NOT_READY_TO_SWITCH_ON:
            self._enter(State.SWITCH_ON_DISABLED, 1)

    def apply_controlword(self, controlword: int) -> int:
        """Evaluate one controlword now; returns the transition taken (0 for none)."""
        previous = self.controlword
        self.controlword = controlword & 0xFFFF
        if self.state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
            return 0
        new, number = cia402.transition(
            self.state, self.controlword, previous, ramp_done=self.ramp_done,
            quick_stop_option=self.params.quick_stop_option,
            cause_active=bool(self.injections))
        if number:
            self._enter(new, number)
        return number

    def inject(self, kind: Injection, value: float = 0.0) -> None:
        """Inject a fault; it stays until :meth:`clear_injections` (the cause is gone).

        Args:
            kind: which fault.
            value: following_error: displacement of the jammed load [m or rad], 0 for
                two windows against the direction of motion.
        """
        if kind == Injection.NONE:
            return
        p = self.params
        if kind == Injection.ENCODER_FREEZE and self._frozen is None:
            self._frozen = float(self.model.z[2])
            self._encoder_age = 0
        if kind == Injection.FOLLOWING_ERROR and kind not in self.injections:
            disp = value
            if disp == 0.0:
                disp = -math.copysign(2.0 * p.following_error_window, self.model.prev[1] or 1.0)
            self.model.z[2] += disp * p.ratio
            self.model.z[1] = 0.0
            if self._frozen is None:
                self._measured = float(self.model.z[2]) / p.ratio
        self.injections[kind] = float(value)

    def clear_injections(self) -> None:
        """Remove every injected fault (a latched fault stays until a fault reset)."""
        self.injections.clear()
        self._frozen = None
        self._measured = float(self.model.z[2]) / self.model.ratio

    def raise_fault(self, code: FaultCode, detail: str) -> None:
        """Trip ``code`` now (monitoring, watchdog, controller lost): transition 13."""
        if self.state == State.FAULT:
            return
        reaction = REACTIONS[code]
        if self.state == State.FAULT_REACTION_ACTIVE:
            if reaction == Reaction.DISABLE:  # escalate: the ramp cannot go on
                self._enter(State.FAULT, 14)
            return
        self.fault = code
        self.fault_detail = detail
        powered = self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
        self._enter(State.FAULT_REACTION_ACTIVE, 13)
        if powered and reaction == Reaction.QUICK_STOP:
            self.ramp_active = True
            self.ramp_done = False
            self._ramp = None
        else:
            self._enter(State.FAULT, 14)

    # -- time ----------------------------------------------------------------------------------
    def advance(self, samples: np.ndarray, present: np.ndarray | None = None) -> None:
        """Play ``len(samples)`` samples of 0.5 ms.

        Args:
            samples: shape (k, 3): position, velocity, acceleration demands [SI]; rows that
                are not ``present`` are ignored.
            present: shape (k,), which samples arrived in time (all when None).
        """
        samples = np.asarray(samples, dtype=float).reshape(-1, 3)
        k = samples.shape[0]
        if present is None or present.all():
            if self.state == State.OPERATION_ENABLED and np.isfinite(samples).all():
                self.missing_run = 0
                self.streaming = True
                played = self._run(samples, check_following=True)
                if played == k:
                    return
                samples = samples[played:]
                k = samples.shape[0]
            present = np.ones(k, dtype=bool)
        pos = 0
        while pos < k:
            st = self.state
            if st == State.OPERATION_ENABLED:
                pos += self._play_stream(samples[pos:], present[pos:])
            elif st in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE) and self.ramp_active:
                pos += self._play_ramp(k - pos)
            elif st == State.QUICK_STOP_ACTIVE:
                pos += self._play_hold(k - pos)
            else:
                pos += self._play_unpowered(k - pos)

    def advance_idle(self, count: int) -> None:
        """Play ``count`` samples with no setpoint at all (all missing)."""
        self.advance(np.zeros((count, 3)), np.zeros(count, dtype=bool))

    # -- reporting ------------------------------------------------------------------------------
    @property
    def position(self) -> float:
        """Encoder position [m or rad]."""
        return self._measured

    @property
    def demand(self) -> float:
        """Position demand of the interpolator [m or rad]."""
        return float(self.model.prev[0])

    @property
    def following_error(self) -> float:
        """Demand minus encoder position [m or rad]."""
        if self.state not in cia402.POWERED_STATES:
            return 0.0
        return self.demand - self._measured

    @property
    def statusword(self) -> int:
        """CiA 402 statusword (cyclic synchronous position mode)."""
        return self._statusword(self.following_error)

    def _statusword(self, following_error: float) -> int:
        """:attr:`statusword`, given :attr:`following_error`."""
        fe = abs(following_error)
        window = self.params.following_error_window
        target = (self.state == State.OPERATION_ENABLED and self.model.prev[1] == 0.0
                  and fe < 0.1 * window)
        return cia402.statusword(self.state, target_reached=target,
                                 internal_limit=self._limit_active,
                                 following_error=fe > window, warning=bool(self.injections))

    @property
    def injection_mask(self) -> int:
        """Bit mask of the active injections, bit (code - 1)."""
        mask = 0
        for kind in self.injections:
            mask |= 1 << (int(kind) - 1)
        return mask

    def actual(self, reason: ActualReason = ActualReason.PERIODIC, *, seq: int = 0,
               control_seq: int = 0, t_ns: int = 0, sample: int | None = None) -> DriveActual:
        """The actual to publish now; resets the max following error it reports.

        Args:
            reason: why it is published.
            seq: echo of the last setpoint frame's seq.
            control_seq: echo of the last control message's seq.
            t_ns: drive time [ns].
            sample: stream index of the last sample played (:attr:`sample` when None).
        """
        fe_max = self._fe_max
        self._fe_max = 0.0
        fe = self.following_error
        model = self.model
        return DriveActual(
            reason, self.state, self._statusword(fe), self.fault,
            self.injection_mask if self.injections else 0, seq, control_seq,
            self.sample if sample is None else sample, t_ns, self._measured, model.velocity,
            model.current, float(model.prev[0]), fe, fe_max, self.underruns, self.late)

    # -- internals ------------------------------------------------------------------------------
    def _enter(self, new: State, number: int) -> None:
        old = self.state
        self.state = new
        self.last_transition = number
        self.transitions.append((number, old, new))
        if new == State.OPERATION_ENABLED and old != State.QUICK_STOP_ACTIVE:
            self.model.reset_control(self._measured)
            self.monitor.reset()
            self.streaming = False
            self.missing_run = 0
        if new == State.OPERATION_ENABLED:
            self.streaming = False
            self.missing_run = 0
            self.ramp_active = False
            self.ramp_done = False
        elif new == State.QUICK_STOP_ACTIVE:
            self.ramp_active = True
            self.ramp_done = False
            self._ramp = None
        elif new not in cia402.POWERED_STATES:
            self.ramp_active = False
            self.ramp_done = False
            self._power_off()
        if number == 15:
            self.fault = FaultCode.NONE
            self.fault_detail = ""

    def _power_off(self) -> None:
        z = self.model.z
        z[0] = z[3] = z[4] = 0.0
        self.model.prev = np.array([float(z[2]) / self.model.ratio, 0.0, 0.0])
        self._limit_active = False

    @property
    def _jammed(self) -> bool:
        return Injection.FOLLOWING_ERROR in self.injections

    def _account(self, trace: Trace, used: int, following: bool = True) -> None:
        self.sample += used
        self._encoder_age += used
        self._measured = float(trace.measured[used - 1])
        if following:
            fe_max = float(np.abs(trace.references[:used, 0] - trace.measured[:used]).max())
            if fe_max > self._fe_max:
                self._fe_max = fe_max
        self._limit_active = bool(trace.peak_current[:used].max()
                                  >= 0.999 * self.params.max_current)

    def _run(self, refs: np.ndarray, check_following: bool) -> int:
        """Run powered samples with monitoring; returns how many were played.

        Chunks in which nothing happens (no limit, no fault, see :meth:`AxisModel.try_fast`)
        advance in closed form; any other chunk runs through :meth:`AxisModel.run` and the
        monitor, then the closed form resumes. Injected faults take the monitored path.
        """
        done = 0
        n = refs.shape[0]
        quiet = check_following and not self.injections
        while done < n:
            if quiet:
                done += self._run_quiet(refs[done:] if done else refs)
                if done == n:
                    break
            rest = refs[done:done + MAX_CHUNK] if quiet else refs[done:]
            trace = self.model.run(rest, jammed=self._jammed, frozen_encoder=self._frozen)
            if Injection.OVERCURRENT in self.injections:
                trace.peak_current[:] = 2.0 * self.params.overcurrent_trip
            age = self._encoder_age if self._frozen is not None else None
            trip = self.monitor.check(trace, overcurrent=Injection.OVERCURRENT in self.injections,
                                      check_following=check_following, encoder_age=age)
            if (trip is not None and self.state == State.FAULT_REACTION_ACTIVE
                    and REACTIONS[trip.code] != Reaction.DISABLE):
                trip = None  # already ramping down: only a fault that needs the power off counts
            if trip is not None:
                self.model.restore(trace, trip.index)
                self._account(trace, trip.index + 1)
                self.raise_fault(trip.code, trip.detail)
                return done + trip.index + 1
            self._account(trace, rest.shape[0])
            done += rest.shape[0]
        return n

    def _run_quiet(self, refs: np.ndarray) -> int:
        """The leading quiet chunks of ``refs`` in closed form; returns how many samples."""
        model = self.model
        done = 0
        end = refs.shape[0]  # where chunk-by-chunk tests stop
        if end >= BULK_MIN_CHUNKS * MAX_CHUNK:  # a virtual-time frame: its quiet chunks at once
            done, fe_max = model.try_fast_chunks(refs)
            if done:
                self._measured = model.position
                self._fe_max = max(self._fe_max, fe_max)
            if done < end - end % MAX_CHUNK:  # it stopped at a busy chunk: not tested again
                end = done
        while done < end:
            chunk = refs[done:done + MAX_CHUNK]
            quiet = model.try_fast(chunk)
            if quiet is None:
                break
            fe_max, self._measured = quiet
            if fe_max > self._fe_max:
                self._fe_max = fe_max
            done += chunk.shape[0]
        if done:
            self.sample += done
            self._encoder_age += done
            self._limit_active = False
            self.monitor.fe_count = 0
        return done

    def _play_stream(self, samples: np.ndarray, present: np.ndarray) -> int:
        n = samples.shape[0]
        watchdog = False
        if present.all():
            refs = samples
            self.missing_run = 0
            self.streaming = True
        else:
            refs = np.empty((n, 3))
            last = self.model.prev.copy()
            limit = self.params.watchdog_cycles
            used = n
            for m in range(n):
                if present[m]:
                    refs[m] = samples[m]
                    self.missing_run = 0
                    self.streaming = True
                else:
                    refs[m] = (last[0] + last[1] * SAMPLE_PERIOD, last[1], 0.0)
                    if self.streaming:
                        self.underruns += 1
                        self.missing_run += 1
                        if self.missing_run >= limit:
                            watchdog = True
                            used = m + 1
                            break
                last = refs[m]
            refs = refs[:used]
        finite = np.isfinite(refs).all(axis=1)
        bad_at: int | None = None
        if not finite.all():
            bad_at = int(np.argmin(finite))
            refs = refs[:bad_at]
            watchdog = False
        played = 0
        if refs.shape[0]:
            played = self._run(refs, check_following=True)
            if played < refs.shape[0] or self.state != State.OPERATION_ENABLED:
                return played
        if bad_at is not None:
            self.raise_fault(FaultCode.INVALID_SETPOINT,
                             f"{self.params.axis}: setpoint sample {self.sample + 1} is not finite")
        elif watchdog:
            limit = self.params.watchdog_cycles
            self.raise_fault(FaultCode.WATCHDOG, (
                f"{self.params.axis}: no fresh setpoint for {limit} cycles "
                f"({limit * SAMPLE_PERIOD * 1e3:.1f} ms)"))
        return played

    def _play_ramp(self, n: int) -> int:
        if self._ramp is None:
            p, v, a = (float(x) for x in self.model.prev)
            self._ramp = StopRamp(p, v, a, self.params.quick_stop_deceleration,
                                  self.params.quick_stop_jerk)
        refs, done = self._ramp.take(n)
        in_reaction = self.state == State.FAULT_REACTION_ACTIVE
        played = self._run(refs, check_following=not in_reaction)
        if played < refs.shape[0]:
            return played
        if done:
            self.ramp_active = False
            self.ramp_done = True
            self._ramp = None
            if self.state == State.FAULT_REACTION_ACTIVE:
                self._enter(State.FAULT, 14)
            elif (self.state == State.QUICK_STOP_ACTIVE
                  and self.params.quick_stop_option <= 4):
                self._enter(State.SWITCH_ON_DISABLED, 12)
        return played

    def _play_hold(self, n: int) -> int:
        refs = np.repeat(self.model.prev.reshape(1, 3), n, axis=0)
        refs[:, 1:] = 0.0
        return self._run(refs, check_following=True)

    def _play_unpowered(self, n: int) -> int:
        if self._frozen is not None and self.state != State.FAULT:
            trip = self.monitor.encoder_trip(self._encoder_age, n)
            if trip is not None:
                n = trip.index + 1
        if self.model.z[1] == 0.0 and self.model.z[0] == 0.0:  # held by the brake: no change
            self.sample += n
            self._encoder_age += n
            self._limit_active = False
        else:
            trace = self.model.run_unpowered(n)
            if self._frozen is not None:
                trace.measured[:] = self._frozen / self.model.ratio
            self._account(trace, n, following=False)
            self._limit_active = False
        if self._frozen is not None and self.state != State.FAULT:
            trip = self.monitor.encoder_trip(self._encoder_age - n, n)
            if trip is not None:
                self.raise_fault(trip.code, trip.detail)
        return n
