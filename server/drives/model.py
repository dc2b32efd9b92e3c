"""PMSM servo axis with a 16 kHz cascade (current PI, speed PI, position P), transport-free.

Plant, at the motor shaft (q-axis of field-oriented control, d-axis current held at 0)::

    L di/dt = u - R i - Ke w            Ke = Kt / 1.5 (amplitude-invariant dq)
    J dw/dt = Kt i - B w - F(w) + T_load    J = J_motor + J_load / ratio^2
    dth/dt  = w                         joint position = th / ratio

``F`` is Coulomb friction ``Tc sign(w)``, made linear inside the stiction band ``|w| <= w_s``
(``Tc w / w_s``) so that a standing axis settles instead of chattering.

Controller, every tick of 62.5 us, on the references of that tick (``th_r, w_ff, a_ff``)::

    w_ref = Kp (th_r - th) + k_vff w_ff
    i_ref = sat_Imax( Kv (w_ref - w) + xi_v + k_aff J/Kt a_ff )       xi_v += Kv Ts/Ti e_v
    u     = sat_Umax( Kpi (i_ref - i) + xi_i + Ke w )                 xi_i += Ki Ts e_i

with conditional integration (an integrator stops while its output is saturated in the
direction of its error) and integrator limits (``|xi_v| <= Imax``, ``|xi_i| <= Umax``) as
anti-windup, and the plant advanced exactly over the tick with the voltage held (zero-order
hold, matrix exponential). The references are a quintic Hermite interpolation of the 0.5 ms
setpoint samples (position, velocity, acceleration) at tick times ``t_prev + j Ts``,
``j = 0..7``, so an axis reaches sample k exactly at its time stamp.

Simulating this tick by tick in Python runs at a few times real time per axis, so
:class:`AxisModel` advances whole chunks (1..8 samples, up to 64 ticks) in closed form: with
no limit reached and one friction regime the tick map is affine, ``z+ = A z + B q``, so the
states at every tick of the chunk are one precomputed matrix times ``[z0, samples, T_d]``.
The chunk is checked afterwards (no current, voltage or integrator limit reached, the speed
stayed in the friction regime it started in); from the first tick that breaks a condition,
the sample is re-run tick by tick and :meth:`AxisModel.run` then resumes closed form. Both
paths compute the same discrete system; ``tests/test_drive_model.py`` checks that they agree
to rounding (1e-9 rad at the motor). :meth:`AxisModel.try_fast` folds the drive's monitoring
limits into the same product, so a quiet chunk costs one matrix-vector product, and
:meth:`AxisModel.try_fast_chunks` tests a virtual-time frame's 30 chunks with one lifted product
for the states at their boundaries and one matrix product for all their checks.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from server.drives.params import SAMPLE_PERIOD, TICK, TICKS_PER_SAMPLE, DriveParams

MAX_CHUNK = 8
"""Most samples advanced by one closed-form step."""

BULK_CHUNKS = 30
"""Most 8-sample chunks in one product of :meth:`AxisModel.try_fast_chunks` (a 240-sample
virtual-time frame)."""

QUIET_MEMO_SIZE = 512
"""Most quiet chunks :meth:`AxisModel.try_fast` remembers (then it starts afresh)."""

BULK_MIN_CHUNKS = 4
"""Fewest chunks worth :meth:`AxisModel.try_fast_chunks`: its product costs about 47 us from
2 to 4 chunks, :meth:`AxisModel.try_fast` 15 us a chunk (break-even at 3)."""

_BAND = 0
_SLIDING = 1
_PLUS = 1
_MINUS = 2


@dataclass(frozen=True)
class _BulkMatrices:
    """:meth:`AxisModel.try_fast_chunks` for one friction regime (row vectors throughout)."""

    check: np.ndarray
    """(34, checks): a chunk's ``[z0, 9 samples, T_d, 1]`` to its check rows (FE rows last)."""
    n_fe: int
    """Following-error rows at the end of the check rows."""
    inputs_to_z: np.ndarray
    """(27, 5): the 9 samples' part of the state after a chunk."""
    tail_to_z: np.ndarray
    """(2, 5): the ``[T_d, 1]`` part of the state after a chunk."""
    powers: np.ndarray
    """(5, 5 B): ``[P, P^2, .., P^B]``, P the chunk's state map."""
    lifted: np.ndarray
    """(5 B, 5 B): block ``(j, c)`` is ``P^(c - j)`` for ``j <= c``: the inputs of chunk j in
    the state after chunk c."""


def _bulk_matrices(fast: tuple[np.ndarray, int, int]) -> _BulkMatrices:
    """The lifted matrices of :meth:`AxisModel.try_fast_chunks` from the 8-sample
    :meth:`AxisModel.try_fast` matrix ``fast`` of the same regime."""
    mat_t, n_check, n_fe = fast
    to_z = mat_t[:, n_check:]
    n_in = 3 * (MAX_CHUNK + 1)
    step = to_z[:5]
    powers = [np.eye(5)]
    for _ in range(BULK_CHUNKS):
        powers.append(powers[-1] @ step)
    lifted = np.zeros((5 * BULK_CHUNKS, 5 * BULK_CHUNKS))
    for j in range(BULK_CHUNKS):
        for c in range(j, BULK_CHUNKS):
            lifted[5 * j:5 * j + 5, 5 * c:5 * c + 5] = powers[c - j]
    return _BulkMatrices(
        check=np.ascontiguousarray(mat_t[:, :n_check]), n_fe=n_fe,
        inputs_to_z=np.ascontiguousarray(to_z[5:5 + n_in]),
        tail_to_z=np.ascontiguousarray(to_z[5 + n_in:]),
        powers=np.hstack(powers[1:]), lifted=lifted)


_MATRIX_CACHE: dict[DriveParams, tuple[list[list[np.ndarray]],
                                        list[list[tuple[np.ndarray, int, int]]],
                                        list[_BulkMatrices]]] = {}


@functools.lru_cache(maxsize=4)
def hermite_matrix(ticks: int = TICKS_PER_SAMPLE, period: float = SAMPLE_PERIOD) -> np.ndarray:
    """Quintic Hermite interpolation at ``t = j period / ticks``, ``j = 0..ticks-1``.

    Returns:
        Array (ticks, 3, 6): for each tick, the rows ``(position, velocity, acceleration)``
        as linear combinations of ``(p0, v0, a0, p1, v1, a1)`` of the two samples.
    """
    basis: list[list[float]] = [  # coefficients of tau^0..tau^5
        [1, 0, 0, -10, 15, -6], [0, 1, 0, -6, 8, -3], [0, 0, 0.5, -1.5, 1.5, -0.5],
        [0, 0, 0, 10, -15, 6], [0, 0, 0, -4, 7, -3], [0, 0, 0, 0.5, -1.0, 0.5],
    ]
    scale = [1.0, period, period**2, 1.0, period, period**2]
    out = np.zeros((ticks, 3, 6))
    for j in range(ticks):
        tau = j / ticks
        for c, coef in enumerate(basis):
            poly = np.polynomial.Polynomial(coef)
            out[j, 0, c] = poly(tau) * scale[c]
            out[j, 1, c] = poly.deriv(1)(tau) * scale[c] / period
            out[j, 2, c] = poly.deriv(2)(tau) * scale[c] / period**2
    return out


@dataclass
class Trace:
    """Per-sample results of one :meth:`AxisModel.run` (joint units: m or rad, SI)."""

    position: np.ndarray
    """Joint position at the end of each sample, shape (k,)."""
    velocity: np.ndarray
    """Joint velocity at the end of each sample, shape (k,)."""
    current: np.ndarray
    """q-axis current at the end of each sample [A], shape (k,)."""
    peak_current: np.ndarray
    """Largest |i| over the ticks of each sample [A], shape (k,)."""
    states: np.ndarray
    """Model state ``[i, w, th, xi_v, xi_i]`` (motor side) after each sample, shape (k, 5)."""
    references: np.ndarray
    """The samples that were played, shape (k, 3), joint units."""
    measured: np.ndarray
    """Encoder reading (joint units) at the end of each sample, shape (k,)."""
    ticked: int
    """How many samples needed the tick-by-tick path."""


class AxisModel:
    """One PMSM axis with its cascade, advanced in 0.5 ms samples.

    State (motor side): ``z = [i (A), w (rad/s), th (rad), xi_v (A), xi_i (V)]``. The previous
    sample (joint units) is kept in :attr:`prev` as the start of the next interpolation.
    """

    def __init__(self, params: DriveParams, position: float = 0.0) -> None:
        """Build the discrete matrices of ``params`` and put the axis at rest at ``position``."""
        self.params = params
        p = params
        self.ratio = p.ratio
        jt = p.total_inertia
        kt = p.torque_constant
        ke = p.back_emf_constant
        self.ke = ke
        wci = 2.0 * math.pi * p.current_bandwidth
        wcv = 2.0 * math.pi * p.speed_bandwidth
        self.kpi = p.inductance * wci
        self.kii = p.resistance * wci * TICK
        self.kv = jt * wcv / kt
        self.kvi = self.kv * TICK / p.speed_integral_time
        self.kp = p.position_gain
        self.kvff = p.velocity_feedforward
        self.kaff = p.acceleration_feedforward * jt / kt
        self.imax = p.max_current
        self.umax = p.max_voltage
        self.wband = p.friction_band
        self.tc = p.coulomb_friction
        self.tload = p.load_torque
        self.brake = p.brake_torque
        self.jt = jt
        self._herm = hermite_matrix().copy()
        self._herm_flat = np.ascontiguousarray(self._herm.reshape(TICKS_PER_SAMPLE * 3, 6))
        self._plant = []
        self._loop: list[tuple[np.ndarray, np.ndarray]] = []
        for regime in (_BAND, _SLIDING):
            visc = p.viscous_friction + (self.tc / self.wband if regime == _BAND else 0.0)
            ad, bu, bd = _discrete_plant(p.resistance, p.inductance, ke, kt, jt, visc, TICK)
            self._plant.append((ad, bu, bd))
            self._loop.append(self._closed_loop(ad, bu, bd))
        # Jammed load (w = 0): only the electrical state moves.
        a_j = math.exp(-p.resistance / p.inductance * TICK)
        self._jam = (a_j, (1.0 - a_j) / p.resistance)
        self._plant_tuples = [
            (tuple(ad.ravel().tolist()), tuple(bu.tolist()), tuple(bd.tolist()))
            for ad, bu, bd in self._plant
        ]
        cached = _MATRIX_CACHE.get(p)
        if cached is None:
            fast = [self._fast_matrices(regime) for regime in (_BAND, _PLUS, _MINUS)]
            cached = ([self._chunk_matrices(regime) for regime in (_BAND, _SLIDING)], fast,
                      [_bulk_matrices(f[MAX_CHUNK - 1]) for f in fast])
            if len(_MATRIX_CACHE) >= 32:
                _MATRIX_CACHE.pop(next(iter(_MATRIX_CACHE)))
            _MATRIX_CACHE[p] = cached
        # read-only, shared by the models of equal params
        self._chunks, self._fast, self._bulk = cached
        self._tails = [np.array([self.tload, 1.0]), np.array([self.tload - self.tc, 1.0]),
                       np.array([self.tload + self.tc, 1.0])]
        self._tail_drive = [t @ b.tail_to_z for t, b in zip(self._tails, self._bulk, strict=True)]
        self._quiet_memo: dict[bytes, tuple[np.ndarray, tuple[float, float]]] = {}
        """Quiet chunks of :meth:`try_fast` from rest: their input ``[z, prev, samples, T_d,
        1]`` as bytes -> ``(z after it, its result)``."""
        self.z = np.zeros(5)
        self.prev = np.zeros(3)
        self.set_position(position)

    # -- state -----------------------------------------------------------------------------
    def set_position(self, position: float) -> None:
        """Put the axis at rest at ``position`` [m or rad], controller reset."""
        self.z = np.array([0.0, 0.0, position * self.ratio, 0.0, 0.0])
        self.prev = np.array([position, 0.0, 0.0])

    def reset_control(self, demand: float | None = None) -> None:
        """Clear the integrators and the current (power stage just enabled).

        Args:
            demand: start of the interpolation [m or rad]; the actual position when None.
        """
        self.z[0] = 0.0
        self.z[3] = 0.0
        self.z[4] = 0.0
        start = self.position if demand is None else demand
        self.prev = np.array([start, 0.0, 0.0])

    @property
    def position(self) -> float:
        """Joint position [m or rad]."""
        return float(self.z[2]) / self.ratio

    @property
    def velocity(self) -> float:
        """Joint velocity [m/s or rad/s]."""
        return float(self.z[1]) / self.ratio

    @property
    def current(self) -> float:
        """q-axis current [A]."""
        return float(self.z[0])

    def restore(self, trace: Trace, index: int) -> None:
        """Roll the state back to the end of sample ``index`` of ``trace``."""
        self.z = trace.states[index].copy()
        self.prev = trace.references[index].copy()

    # -- powered -----------------------------------------------------------------------------
    def try_fast(self, samples: np.ndarray) -> tuple[float, float] | None:
        """Advance 1..8 samples in closed form if nothing at all happens in them.

        "Nothing" means: no current, voltage or integrator limit reached, the speed stays in
        its friction regime, |i| stays under the overcurrent trip, the following error inside
        its window and the demand and the position inside the range. All of it is one matrix-vector
        product whose check rows must all stay within -1..1.

        Quiet chunks that start at rest (zero velocity and acceleration demanded) are
        remembered by their exact input (up to :data:`QUIET_MEMO_SIZE`): an axis that stands
        in Operation enabled on a constant setpoint soon cycles through a few states only (19 to
        a few hundred, to the last bit, with the chunk lengths that the wake-ups give), so its
        chunks are taken as they were, without the product.

        Args:
            samples: shape (k, 3), k = 1..8, joint units (position, velocity, acceleration).

        Returns:
            ``(max |following error|, position)`` at the end [m or rad], or None when some
            check fails; then the state is unchanged and the caller takes :meth:`run`.
        """
        k = samples.shape[0]
        regime = self._regime(float(self.z[1]))
        prev = self.prev
        x = np.concatenate((self.z, prev, samples.ravel(), self._tails[regime]))
        key = x.tobytes() if prev[1] == 0.0 and prev[2] == 0.0 else None  # at rest: remember
        known = None if key is None else self._quiet_memo.get(key)
        if known is not None:  # the same chunk from the same state again
            self.z = known[0].copy()
            self.prev = x[5 + 3 * k:8 + 3 * k]
            return known[1]
        mat_t, n_check, n_fe = self._fast[regime][k - 1]
        y = x @ mat_t
        checks = np.abs(y[:n_check])
        if checks.max() > 1.0:
            return None
        self.z = y[n_check:]
        self.prev = x[5 + 3 * k:8 + 3 * k]  # samples[k - 1]
        result = (float(checks[n_check - n_fe:].max()) * self.params.following_error_window,
                  float(self.z[2]) / self.ratio)
        if key is not None:
            if len(self._quiet_memo) >= QUIET_MEMO_SIZE:
                self._quiet_memo.clear()
            self._quiet_memo[key] = (self.z.copy(), result)
        return result

    def try_fast_chunks(self, samples: np.ndarray) -> tuple[int, float]:
        """Advance the leading run of whole 8-sample chunks in which nothing happens, at once.

        The same test as :meth:`try_fast`, chunk after chunk, for up to :data:`BULK_CHUNKS`
        chunks per product: the states at the chunk boundaries are one lifted product of the
        chunks' inputs (the friction regime of the first chunk is assumed throughout and
        checked afterwards at every boundary), then every chunk's check rows are one matrix
        product. A quiet frame of 240 samples costs about 87 us, six calls of :meth:`try_fast`
        (15 us each) instead of thirty.

        Args:
            samples: shape (k, 3), joint units; only the first ``8 * (k // 8)`` are used.

        Returns:
            ``(samples advanced, max |following error| over them [m or rad])``; the state is
            at the end of the last quiet chunk (unchanged when the first one is not quiet).
        """
        done = 0
        fe_max = 0.0
        n_chunks = samples.shape[0] // MAX_CHUNK
        while done < n_chunks:
            count = min(n_chunks - done, BULK_CHUNKS)
            quiet, fe = self._fast_bulk(samples[MAX_CHUNK * done:MAX_CHUNK * (done + count)],
                                        count)
            done += quiet
            fe_max = max(fe_max, fe)
            if quiet < count:
                break
        return MAX_CHUNK * done, fe_max

    def _regime(self, w: float) -> int:
        """Friction regime of :meth:`try_fast` at motor speed ``w`` [rad/s]."""
        return _BAND if -self.wband <= w <= self.wband else _PLUS if w > 0.0 else _MINUS

    def _fast_bulk(self, samples: np.ndarray, count: int) -> tuple[int, float]:
        """:meth:`try_fast_chunks` for ``count`` chunks (``samples`` has 8 count rows)."""
        regime = self._regime(float(self.z[1]))
        bulk = self._bulk[regime]
        # x: one row per chunk, [z at its start, the sample before it, its 8, T_d, 1]
        tail = 8 + 3 * MAX_CHUNK
        x = np.empty((count, tail + 2))
        x[:, 8:tail] = samples.reshape(count, 3 * MAX_CHUNK)
        x[0, 5:8] = self.prev
        x[1:, 5:8] = samples[MAX_CHUNK - 1:-1:MAX_CHUNK]
        x[:, tail:] = self._tails[regime]
        drive = x[:, 5:tail] @ bulk.inputs_to_z + self._tail_drive[regime]
        n = 5 * count
        ends = (self.z @ bulk.powers[:, :n] + drive.ravel() @ bulk.lifted[:n, :n]
                ).reshape(count, 5)
        x[0, :5] = self.z
        x[1:, :5] = ends[:-1]
        checks = np.abs(x @ bulk.check)
        w = x[:, 1]  # at each chunk's start: in the regime assumed
        if regime == _BAND:
            quiet = np.abs(w) <= self.wband
        elif regime == _PLUS:
            quiet = w > self.wband
        else:
            quiet = w < -self.wband
        if checks.max() <= 1.0 and quiet.all():  # the common case
            accepted = count
        else:
            quiet &= checks.max(axis=1) <= 1.0
            accepted = count if quiet.all() else int(np.argmin(quiet))
        if not accepted:
            return 0, 0.0
        self.z = ends[accepted - 1].copy()
        self.prev = samples[MAX_CHUNK * accepted - 1].copy()
        fe = float(checks[:accepted, -bulk.n_fe:].max()) * self.params.following_error_window
        return accepted, fe

    def run(self, samples: np.ndarray, *, jammed: bool = False,
            frozen_encoder: float | None = None, closed_form: bool = True) -> Trace:
        """Advance ``len(samples)`` samples of 0.5 ms under position control.

        Args:
            samples: shape (k, 3): position, velocity and acceleration references [m, m/s,
                m/s^2 or rad based] at the end of each sample.
            jammed: the load is mechanically blocked (injected following-error fault).
            frozen_encoder: frozen encoder reading [motor rad] (injected encoder fault).
            closed_form: False forces the tick-by-tick path (reference for tests).
        """
        samples = np.asarray(samples, dtype=float).reshape(-1, 3)
        k = samples.shape[0]
        states = np.empty((k, 5))
        peak = np.empty(k)
        ticked = 0
        exact_ok = closed_form and not jammed and frozen_encoder is None
        m = 0
        while m < k:
            if exact_ok:
                done = self._run_closed(samples[m:m + MAX_CHUNK], states[m:], peak[m:])
                m += done
                if m >= k:
                    break
            self._run_ticks(samples[m], states, peak, m, jammed, frozen_encoder)
            ticked += 1
            m += 1
        measured = states[:, 2] / self.ratio
        if frozen_encoder is not None:
            measured = np.full(k, frozen_encoder / self.ratio)
        return Trace(states[:, 2] / self.ratio, states[:, 1] / self.ratio, states[:, 0].copy(),
                     peak, states, samples.copy(), measured, ticked)

    def _run_closed(self, samples: np.ndarray, states: np.ndarray, peak: np.ndarray) -> int:
        """Closed-form advance of up to 8 samples; returns how many were accepted (0..k)."""
        k = samples.shape[0]
        w0 = self.z[1]
        if abs(w0) <= self.wband:
            regime, sign = _BAND, 0.0
        else:
            regime, sign = _SLIDING, (1.0 if w0 > 0 else -1.0)
        mat = self._chunks[regime][k - 1]
        n_ticks = TICKS_PER_SAMPLE * k
        x = np.empty(5 + 3 * (k + 1) + 1)
        x[:5] = self.z
        x[5:8] = self.prev
        x[8:8 + 3 * k] = samples.ravel()
        x[8:-1] *= self.ratio
        x[5:8] *= self.ratio
        x[-1] = self.tload - sign * self.tc
        y = x @ mat
        bad = np.abs(y[n_ticks:5 * n_ticks]) > 1.0
        bad_w = np.abs(y[:n_ticks]) > 1.0 if regime == _BAND else sign * y[:n_ticks] <= 1.0
        first = n_ticks
        if bad.any() or bad_w.any():
            ticks_bad = bad.reshape(4, n_ticks).any(axis=0) | bad_w
            first = int(np.argmax(ticks_bad))
        accepted = first // TICKS_PER_SAMPLE
        if accepted:
            z_rows = y[6 * n_ticks:].reshape(k, 5)
            states[:accepted] = z_rows[:accepted]
            peak[:accepted] = np.abs(
                y[5 * n_ticks:5 * n_ticks + accepted * TICKS_PER_SAMPLE]
            ).reshape(accepted, TICKS_PER_SAMPLE).max(axis=1)
            self.z = z_rows[accepted - 1].copy()
            self.prev = samples[accepted - 1].copy()
        return accepted

    def _run_ticks(self, sample: np.ndarray, states: np.ndarray, peak: np.ndarray, index: int,
                   jammed: bool, frozen: float | None) -> None:
        """One sample, tick by tick, with saturations, friction regimes and injected faults."""
        ratio = self.ratio
        s6 = np.concatenate((self.prev, sample)) * ratio
        refs = (self._herm_flat @ s6).tolist()
        i, w, th, xv, xi = self.z.tolist()
        kp, kvff, kv, kvi, kaff = self.kp, self.kvff, self.kv, self.kvi, self.kaff
        kpi, kii, ke, imax, umax = self.kpi, self.kii, self.ke, self.imax, self.umax
        wband, tc, tload = self.wband, self.tc, self.tload
        a_j, b_j = self._jam
        pk = 0.0
        for j in range(TICKS_PER_SAMPLE):
            thr, wff, aff = refs[3 * j], refs[3 * j + 1], refs[3 * j + 2]
            if frozen is None:
                thm, wm = th, w
            else:
                thm, wm = frozen, 0.0
            e_v = kp * (thr - thm) + kvff * wff - wm
            iref = kv * e_v + xv + kaff * aff
            if iref > imax:
                iref = imax
                if e_v < 0.0:
                    xv += kvi * e_v
            elif iref < -imax:
                iref = -imax
                if e_v > 0.0:
                    xv += kvi * e_v
            else:
                xv += kvi * e_v
            if xv > imax:  # the integrator never holds more than the current limit
                xv = imax
            elif xv < -imax:
                xv = -imax
            e_i = iref - i
            u = kpi * e_i + xi + ke * wm
            if u > umax:
                u = umax
                if e_i < 0.0:
                    xi += kii * e_i
            elif u < -umax:
                u = -umax
                if e_i > 0.0:
                    xi += kii * e_i
            else:
                xi += kii * e_i
            if xi > umax:
                xi = umax
            elif xi < -umax:
                xi = -umax
            if abs(i) > pk:
                pk = abs(i)
            if jammed:
                i = a_j * i + b_j * u
                w = 0.0
                continue
            if abs(w) <= wband:
                ad, bu, bd = self._plant_tuples[_BAND]
                td = tload
            else:
                ad, bu, bd = self._plant_tuples[_SLIDING]
                td = tload - (tc if w > 0.0 else -tc)
            i, w, th = (
                ad[0] * i + ad[1] * w + ad[2] * th + bu[0] * u + bd[0] * td,
                ad[3] * i + ad[4] * w + ad[5] * th + bu[1] * u + bd[1] * td,
                ad[6] * i + ad[7] * w + ad[8] * th + bu[2] * u + bd[2] * td,
            )
        self.z = np.array([i, w, th, xv, xi])
        self.prev = np.array(sample, dtype=float)
        states[index] = self.z
        peak[index] = pk

    # -- unpowered ---------------------------------------------------------------------------
    def run_unpowered(self, k: int) -> Trace:
        """Advance ``k`` samples with the power stage off and the holding brake applied."""
        states = np.empty((k, 5))
        i, w, th = 0.0, float(self.z[1]), float(self.z[2])
        decel = (self.brake + self.tc) / self.jt
        for m in range(k):
            if w != 0.0:
                t_stop = abs(w) / decel
                if t_stop <= SAMPLE_PERIOD:
                    th += 0.5 * w * t_stop
                    w = 0.0
                else:
                    w_new = w - math.copysign(decel * SAMPLE_PERIOD, w)
                    th += 0.5 * (w + w_new) * SAMPLE_PERIOD
                    w = w_new
            states[m] = (i, w, th, 0.0, 0.0)
        self.z = np.array([i, w, th, 0.0, 0.0])
        pos = th / self.ratio
        self.prev = np.array([pos, 0.0, 0.0])
        refs = np.zeros((k, 3))
        refs[:, 0] = states[:, 2] / self.ratio
        return Trace(states[:, 2] / self.ratio, states[:, 1] / self.ratio, np.zeros(k),
                     np.zeros(k), states, refs, states[:, 2] / self.ratio, 0)

    # -- matrices ----------------------------------------------------------------------------
    def _closed_loop(self, ad: np.ndarray, bu: np.ndarray,
                     bd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Affine tick map ``z+ = A z + B q``, ``q = [th_r, w_ff, a_ff, T_d]``, unsaturated."""
        e_v, iref, u = self._loop_rows()
        a = np.zeros((5, 9))
        a[0:3, 0:3] = ad
        a[0:3] += np.outer(bu, u)
        a[0:3, 8] += bd
        a[3] += np.eye(9)[3] + self.kvi * e_v
        a[4] += np.eye(9)[4] + self.kii * (iref - np.eye(9)[0])
        return a[:, :5].copy(), a[:, 5:].copy()

    def _loop_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows over ``[z (5), q (4)]`` of the speed error, the current and voltage demands."""
        unit = np.eye(9)
        e_v = self.kp * (unit[5] - unit[2]) + self.kvff * unit[6] - unit[1]
        iref = self.kv * e_v + unit[3] + self.kaff * unit[7]
        u = self.kpi * (iref - unit[0]) + unit[4] + self.ke * unit[1]
        return e_v, iref, u

    def _fast_matrices(self, regime: int) -> list[tuple[np.ndarray, int, int]]:
        """Matrices of :meth:`try_fast` for k = 1..8: ``(M^T, check rows, FE rows)``.

        Columns: ``[z0 (5), samples (k+1) x (p, v, a) in joint units, T_d, 1]``. Rows: the
        checks, each of which must stay within -1..1 (the last ``k`` are FE / window), then z
        after the chunk. Built once for 8 samples; a shorter chunk is its causal sub-matrix.
        Stored transposed: ``x @ M^T`` is about twice as fast as ``M @ x`` at this size.
        """
        p = self.params
        a, bq = self._loop[_SLIDING if regime != _BAND else _BAND]
        _e_v, iref, u = self._loop_rows()
        kmax = MAX_CHUNK
        n_ticks = TICKS_PER_SAMPLE * kmax
        cols = 5 + 3 * (kmax + 1) + 2
        one = np.zeros(cols)
        one[-1] = 1.0
        zt = np.zeros((5, cols))
        zt[:, :5] = np.eye(5)
        w_rows, i_rows, u_rows, c_rows, z_ends = [], [], [], [], []
        xv_rows, xi_rows = [], []
        big = 1e6  # |(w/ws -+ (1 + big)) / big| <= 1  <=>  w beyond +-ws on one side
        for t in range(n_ticks):
            m, j = divmod(t, TICKS_PER_SAMPLE)
            q = np.zeros((4, cols))
            q[0:3, 5 + 3 * m:5 + 3 * m + 6] = self._herm[j]
            q[3, -2] = 1.0
            w = zt[1] / self.wband
            if regime == _PLUS:
                w = (w - (1.0 + big) * one) / big
            elif regime == _MINUS:
                w = (w + (1.0 + big) * one) / big
            w_rows.append(w)
            i_rows.append((iref[:5] @ zt + iref[5:] @ q) / self.imax)
            u_rows.append((u[:5] @ zt + u[5:] @ q) / self.umax)
            c_rows.append(zt[0] / p.overcurrent_trip)
            zt = a @ zt + bq @ q
            xv_rows.append(zt[3] / self.imax)
            xi_rows.append(zt[4] / self.umax)
            if j == TICKS_PER_SAMPLE - 1:
                z_ends.append(zt.copy())
        mid = 0.5 * (p.max_position + p.min_position)
        half = 0.5 * (p.max_position - p.min_position)
        tol = 1e-9 * max(1.0, abs(p.min_position), abs(p.max_position))
        win = p.following_error_window
        out = []
        for k in range(1, kmax + 1):
            nt = TICKS_PER_SAMPLE * k
            lim, fe = [], []
            for m in range(k):
                e_p = np.zeros(cols)
                e_p[5 + 3 * (m + 1)] = 1.0  # position of sample m (motor rad before scaling)
                th = z_ends[m][2]
                lim.append((e_p / self.ratio - mid * one) / (half + tol))
                lim.append((th / self.ratio - mid * one) / (half + win))
                fe.append((e_p - th) / (self.ratio * win))
            rows = np.vstack([np.array(w_rows[:nt]), np.array(i_rows[:nt]),
                              np.array(u_rows[:nt]), np.array(xv_rows[:nt]),
                              np.array(xi_rows[:nt]), np.array(c_rows[:nt]), np.array(lim),
                              np.array(fe), z_ends[k - 1]])
            keep = [*list(range(5 + 3 * (k + 1))), cols - 2, cols - 1]
            mat = rows[:, keep]
            mat[:, 5:5 + 3 * (k + 1)] *= self.ratio  # samples given in joint units
            out.append((np.ascontiguousarray(mat.T), rows.shape[0] - 5, k))  # x @ M^T: faster
        return out

    def _chunk_matrices(self, regime: int) -> list[np.ndarray]:
        """Matrices of the detailed closed form for k = 1..8 samples (stored transposed).

        Rows: w/w_s, i_ref/Imax, u/Umax at each tick start, xi_v/Imax and xi_i/Umax after each
        tick, i at each tick start, then z after each sample.
        Columns: ``[z0 (5), samples (k+1) x (p, v, a) in motor units, T_d]``. Built for 8
        samples; a shorter chunk is its causal sub-matrix.
        """
        a, bq = self._loop[regime]
        _e_v, iref, u = self._loop_rows()
        kmax = MAX_CHUNK
        n_ticks = TICKS_PER_SAMPLE * kmax
        cols = 5 + 3 * (kmax + 1) + 1
        zt = np.zeros((5, cols))
        zt[:, :5] = np.eye(5)
        rows_w, rows_i, rows_u, rows_xv, rows_xi, rows_c, rows_z = [], [], [], [], [], [], []
        for t in range(n_ticks):
            m, j = divmod(t, TICKS_PER_SAMPLE)
            q = np.zeros((4, cols))
            q[0:3, 5 + 3 * m:5 + 3 * m + 6] = self._herm[j]
            q[3, -1] = 1.0
            rows_w.append(zt[1] / self.wband)
            rows_i.append((iref[:5] @ zt + iref[5:] @ q) / self.imax)
            rows_u.append((u[:5] @ zt + u[5:] @ q) / self.umax)
            rows_c.append(zt[0].copy())
            zt = a @ zt + bq @ q
            rows_xv.append(zt[3] / self.imax)
            rows_xi.append(zt[4] / self.umax)
            if j == TICKS_PER_SAMPLE - 1:
                rows_z.append(zt.copy())
        out = []
        for k in range(1, kmax + 1):
            nt = TICKS_PER_SAMPLE * k
            rows = np.vstack([np.array(rows_w[:nt]), np.array(rows_i[:nt]),
                              np.array(rows_u[:nt]), np.array(rows_xv[:nt]),
                              np.array(rows_xi[:nt]), np.array(rows_c[:nt]), *rows_z[:k]])
            keep = [*list(range(5 + 3 * (k + 1))), cols - 1]
            out.append(np.ascontiguousarray(rows[:, keep].T))
        return out


def _discrete_plant(r: float, ind: float, ke: float, kt: float, j: float, visc: float,
                    dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretization of the PMSM plant: ``x+ = Ad x + bu u + bd T_d``."""
    ac = np.array([[-r / ind, -ke / ind, 0.0], [kt / j, -visc / j, 0.0], [0.0, 1.0, 0.0]])
    bc = np.array([[1.0 / ind, 0.0], [0.0, 1.0 / j], [0.0, 0.0]])
    big = np.zeros((5, 5))
    big[:3, :3] = ac
    big[:3, 3:] = bc
    e = expm(big * dt)
    return e[:3, :3].copy(), e[:3, 3].copy(), e[:3, 4].copy()
