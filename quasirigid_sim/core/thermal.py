"""Runs of the thermal model: the incremental path, the batch, and summaries meaningful under noise.

The stochastic steps are in :mod:`.sde`; this module drives them the three
ways the project runs the model, as the deterministic core does:

* :class:`ThermalPath`: the stochastic state of an :class:`.integrator.Integrator`
  (ℰ, the step index, the random stream), so that ``simulate`` and the node's
  incremental advances land exactly on their times at T > 0;
* :class:`ThermalLanes` / :func:`run_block` / :func:`sample_paths`: many bodies,
  summarised on the fly (sweeps: on SIMD lanes, or one body at a time) or sampled
  (studies, tests);
* :func:`summary_row` / :func:`sample_thresholds`: the summary of a stored
  thermal run, with the same per-sample thresholds as the batch.

**Summaries at T > 0** (docs/physics.md, "Relaxed" and flips at T > 0). The
thermal spread of the precession amplitude at level p (``thermal_level``) is
A_T = √(2 T ln(1/p) / (|S|² a)), a = 1/I₂ − 1/I₁ at the relaxed shape: the
amplitude exceeds it with probability p. At each sample, with the T of that
sample:

* a flip needs e₂·Ŝ beyond max(flip_threshold, A_T) (the spread of e₂·Ŝ in the
  e₁ well at the same level);
* relaxed means the precession angle below max(relaxed_angle, arcsin A_T) for
  hold_time; when A_T ≥ 1 the spread reaches the separatrix, no angle counts
  as relaxed and the verdict is ``thermal``;
* the tail fit only takes amplitudes above max(fit_min, A_T): below it the
  noise, not the decay, sets the amplitude.

At S = 0 the verdict is ``no_spin`` and every Ŝ-based field is NaN.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import dop853, rng, sde
from ._compiled import default_workers, inline_kernel, kernel, uncounted_kernel
from .dop853 import SolverStatus
from .equations import initial_state, pack_parameters
from .lanes import FLOAT_ROWS, INT_ROWS, N_STATS, ONE_BODY, check_lanes
from .layout import (
    N_OBSERVER,
    N_PARAMS,
    N_STATE,
    N_SUMMARY,
    N_THERMAL_STATE,
    P_HEAT_CAPACITY,
    P_NOISE,
    P_S,
    P_SDE_DT,
    P_TEMPERATURE,
    P_WELL,
    S_FALLBACKS,
    S_FIRST_FLIP,
    S_FLIPS,
    S_LAST_FLIP,
    S_PRECESSION_AMPLITUDE,
    S_PRECESSION_ANGLE,
    S_RELAXATION_TIME,
    S_TAIL_FIT,
    S_TAIL_RATE,
    S_TAIL_RATE_THEORY,
    S_TAIL_THEORY,
    S_TEMPERATURE,
    S_VERDICT,
    THERMAL_ENERGY,
)
from .parameters import SimParameters
from .rng import SLOTS_PER_STEP, stream_key
from .summary import (
    G_FIT_MIN,
    G_FLIP,
    G_LEVEL,
    G_RELAXED_ANGLE,
    T_THERMAL,
    V_NO_SPIN,
    V_THERMAL,
    DetectorSettings,
    TailFit,
    angular_momentum_norm,
    finish,
    init_observer,
    observe,
    relaxed_cosine,
)

_NOT_REACHED = int(TailFit.NOT_REACHED)
#: stochastic bodies per block handed to a thread by sample_paths (one body at a time)
BLOCK = 8


# --- thresholds under noise -----------------------------------------------------------

@inline_kernel
def thermal_spread(temperature, well, level):  # pragma: no cover - compiled
    """A_T = √(2 T ln(1/level) / well), well = |S|² a; 0 at T = 0 or where the well is undefined."""
    if not (temperature > 0.0 and well > 0.0):
        return 0.0
    return math.sqrt(2.0 * temperature * math.log(1.0 / level) / well)


@inline_kernel
def _thresholds(g, local, spread):  # pragma: no cover - compiled
    """local = g with the flip threshold, relaxed angle and fit floor raised to the spread."""
    for k in range(g.size):
        local[k] = g[k]
    if spread > 0.0:
        local[G_FLIP] = max(g[G_FLIP], spread)
        local[G_RELAXED_ANGLE] = -1.0 if spread >= 1.0 else max(g[G_RELAXED_ANGLE], math.asin(spread))
        local[G_FIT_MIN] = max(g[G_FIT_MIN], spread)


@kernel
def sample_thresholds(g, temperatures, well):  # pragma: no cover - compiled
    """(flip threshold, relaxed angle, fit floor, A_T) at each temperature: (n, 4)."""
    out = np.empty((temperatures.size, 4))
    local = np.empty(g.size)
    for i in range(temperatures.size):
        spread = thermal_spread(temperatures[i], well, g[G_LEVEL])
        _thresholds(g, local, spread)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = local[G_FLIP], local[G_RELAXED_ANGLE], local[G_FIT_MIN], spread
    return out


@kernel
def observe_thermal(o, t, y, temperature, p, s_norm, g, local):  # pragma: no cover - compiled
    """Feed a sample at temperature T to the observer with the thresholds of T; returns A_T.

    ``s_norm`` = |S| (summary.angular_momentum_norm, once per run).
    """
    spread = thermal_spread(temperature, p[P_WELL], g[G_LEVEL])
    _thresholds(g, local, spread)
    observe(o, 1, 0, t, y, 0, p, s_norm, local, relaxed_cosine(local[G_RELAXED_ANGLE]))
    return spread


@kernel
def finish_thermal(o, t, y, temperature, p, local, spread, status, nsteps, nfev, fallbacks,
                   out):  # pragma: no cover - compiled
    """:func:`.summary.finish` with the final thresholds, T and fallbacks; verdicts no_spin and thermal."""
    finish(o, t, y, p, local, status, nsteps, nfev, out)
    out[S_TEMPERATURE] = temperature
    out[S_FALLBACKS] = fallbacks
    out[S_TAIL_RATE_THEORY] = np.nan   # the tail-rate theory is deterministic (docs/physics.md)
    out[S_TAIL_THEORY] = T_THERMAL
    if status != dop853.OK:
        return
    if p[P_S] == 0.0 and p[P_S + 1] == 0.0 and p[P_S + 2] == 0.0:
        out[S_VERDICT] = V_NO_SPIN
        out[S_FLIPS] = 0.0
        for k in (S_FIRST_FLIP, S_LAST_FLIP, S_RELAXATION_TIME, S_PRECESSION_ANGLE, S_PRECESSION_AMPLITUDE,
                  S_TAIL_RATE):
            out[k] = np.nan
        out[S_TAIL_FIT] = _NOT_REACHED
    elif spread >= 1.0:
        out[S_VERDICT] = V_THERMAL


@kernel
def _observer(g):  # pragma: no cover - compiled
    """A fresh observer state and the thresholds it is fed with."""
    o = np.empty(N_OBSERVER)
    init_observer(o)
    return o, np.empty(g.size)


# --- the batch --------------------------------------------------------------------------

@inline_kernel
def start_state(y0, p, x):  # pragma: no cover - compiled
    """The extended state at t = 0: y0 and ℰ(0) = C·T(0) (0 in a bath)."""
    for k in range(N_STATE):
        x[k] = y0[k]
    x[THERMAL_ENERGY] = p[P_HEAT_CAPACITY] * p[P_TEMPERATURE] if sde.is_adiabatic(p) else 0.0


@kernel
def run_body(y0, p, key, rtol, atol, t_end, dt_out, n_samples, g, max_steps, out):  # pragma: no cover
    """One stochastic body from t = 0 to t_end, summarised at min(k·dt_out, t_end) (as .batch.run_body)."""
    x = np.empty(N_THERMAL_STATE)
    start_state(y0, p, x)
    work = sde.workspace()
    sde.prepare(x, p, work[4])
    o, local = _observer(g)
    s_norm = angular_momentum_norm(p, 1, 0)
    t = 0.0
    step = 0
    nsteps = 0
    nfev = 0
    fallbacks = 0
    status = dop853.OK
    spread = 0.0
    for i in range(n_samples):
        ts = min(dt_out * i, t_end)
        status, step, taken, evals, fell_back, t = sde.advance(x, p, key, t, ts, step, max_steps - nsteps,
                                                               rtol, atol, work)
        nsteps += taken
        nfev += evals
        fallbacks += fell_back
        if status != dop853.OK:
            break
        spread = observe_thermal(o, ts, x, sde.temperature_of(x, p), p, s_norm, g, local)
    finish_thermal(o, t, x[:N_STATE], sde.temperature_of(x, p), p, local, spread, status, nsteps, nfev,
                   fallbacks, out)


@kernel
def run_block(y0, p, keys, rtol, atol, t_end, dt_out, n_samples, g, max_steps, out):  # pragma: no cover
    """:func:`run_body` for every row (one thread's share)."""
    for k in range(y0.shape[0]):
        run_body(y0[k], p[k].copy(), keys[k], rtol[k], atol[k], t_end, dt_out, n_samples, g, max_steps, out[k])


# --- the batch on SIMD lanes ---------------------------------------------------------------
#
# S bodies in lockstep, each lane its own body, random stream, h and step count, refilled as bodies finish
# (core/lanes.py's form). Across the lanes: the step's normals (rng.lane_normals; the rare draw outside the
# ziggurat's rectangles completed per lane), the RK4 drift (sde.rk4_lanes, on equations.rhs_lanes) and its
# energy balance. Per lane, by the scalar path's own helpers on the lane's contiguous copies (state, p,
# observer): the noise sub-flows of the step's two halves, its checks, the sample. A lane whose drift misses
# the balance is redone alone by the DOP853 fallback outside the vector loop (it allocates), as sde.advance
# redoes it outside sde._steps. Every row is thermal.run_body's, bit for bit (test_thermal_lanes.py).

#: a lane's state: no body; stepping; its RK4 drift missed its energy balance (the driver redoes it); its
#: body done (the driver writes its row)
IDLE, STEPPING, REDO, DONE = 0, 1, 2, 3
#: per-lane floats (rows of S): t, the interval's start, its step h, A_T of the last sample, the losses before the
#: drift, the T of its energy check, E_mech and E_mech + losses before it, |S|, the drift kept its balance
F_T, F_T0, F_H, F_SPREAD, F_LOSSES, F_TEMPERATURE, F_MECH, F_BEFORE, F_S_NORM, F_BALANCED = range(10)
N_LANE_FLOATS = F_BALANCED + 1
#: per-lane ints: the body, the lane's state, solver status, the sample stepped to, steps taken of the
#: interval's n, the step index (it names the normals), steps, evaluations, redone drifts, kicking, turning, the
#: step's first half kept ℰ ≥ 0, the slots of the step's normals (first, last + 1)
I_BODY, I_STATE, I_STATUS, I_SAMPLE, I_K, I_N, I_STEP, I_NSTEPS, I_NFEV, I_FALLBACKS, I_KICKING, I_TURNING, \
    I_OK, I_FIRST, I_LAST = range(15)
N_LANE_INTS = I_LAST + 1


@inline_kernel
def _plan(lane, times, g, max_steps, x, p, o, local, turn, kick, lf, li):  # pragma: no cover - compiled
    """From the lane's sample on: the samples at its t are observed (no steps: run_body's advance to a time
    not ahead), then the equal steps to the next sample set up (sde.advance's); DONE after the last sample or
    at the step limit."""
    while True:
        i = li[I_SAMPLE, lane]
        t = lf[F_T, lane]
        status, n, h = sde.interval(t, times[i], p[P_SDE_DT], max_steps - li[I_NSTEPS, lane])
        if status != dop853.OK:
            li[I_STATUS, lane] = status
            li[I_STATE, lane] = DONE
            return
        if n > 0:
            kicking, turning = sde.set_amplitudes(p, h, turn, kick)
            li[I_N, lane], li[I_K, lane], li[I_KICKING, lane], li[I_TURNING, lane] = n, 0, kicking, turning
            lf[F_H, lane], lf[F_T0, lane] = h, t
            li[I_STATE, lane] = STEPPING
            return
        lf[F_SPREAD, lane] = observe_thermal(o, times[i], x, sde.temperature_of(x, p), p, lf[F_S_NORM, lane], g,
                                             local)
        li[I_SAMPLE, lane] = i + 1
        if i + 1 >= times.size:
            li[I_STATE, lane] = DONE
            return


@inline_kernel
def _stepped(lane, status, times, g, max_steps, x, p, o, local, turn, kick, lf, li):  # pragma: no cover - compiled
    """A lane's step is over (its status): counted; a failure ends the body where the step ended; the
    interval's last step lands on its sample time (sde.advance ends exactly there), and _plan goes on."""
    li[I_STEP, lane] += 1
    li[I_K, lane] += 1
    li[I_NSTEPS, lane] += 1
    li[I_NFEV, lane] += 4
    if status != dop853.OK:
        li[I_STATUS, lane] = status
        lf[F_T, lane] = lf[F_T0, lane] + li[I_K, lane] * lf[F_H, lane]
        li[I_STATE, lane] = DONE
    elif li[I_K, lane] == li[I_N, lane]:
        lf[F_T, lane] = times[li[I_SAMPLE, lane]]
        _plan(lane, times, g, max_steps, x, p, o, local, turn, kick, lf, li)


@uncounted_kernel
def _drift_lanes(tag, L, X, PL, hl, K, lf):  # pragma: no cover - compiled
    """The RK4 drift of every lane l < L by hl[l] (sde.rk4_lanes) and whether it kept its energy balance
    (into lf[F_BALANCED]; the T of its check in lf[F_TEMPERATURE]): vector over the lanes
    (scripts/check_vectorized.py)."""
    S = len(tag)
    mech, before, temperature, balanced = lf[F_MECH], lf[F_BEFORE], lf[F_TEMPERATURE], lf[F_BALANCED]
    for lane in range(L):
        mech[lane], before[lane] = sde.lane_energy_before(X, S, lane, PL, lane)
    sde.rk4_lanes(tag, L, X, PL, hl, K[0], K[1], K[2], K[3], K[4])
    for lane in range(L):
        balanced[lane] = 1.0 if sde.lane_balanced(X, S, lane, PL, lane, mech[lane], before[lane],
                                                  temperature[lane]) else 0.0


@uncounted_kernel
def _lane_steps(tag, times, g, max_steps, xs, ps, X, PL, K, xi, amp, sb, inv_i, os, locs, lf,
                li, hl, kl, xl, pending):  # pragma: no cover - compiled
    """Steps of every STEPPING lane in lockstep until a lane needs the driver (REDO or DONE) or none steps.

    Without reference counting (as sde._steps): the row views and helpers inlined at IR level would
    cost atomic increfs per lane and step.
    """
    S = len(tag)
    L = hl.size           # = S, the runtime trip count of the vector loops (equations.rhs_lanes)
    while True:
        some = False
        for lane in range(S):       # the slots each lane draws (none if it does not step)
            first, count = sde.drawn_slots(li[I_KICKING, lane] != 0, li[I_TURNING, lane] != 0)
            if li[I_STATE, lane] != STEPPING:
                first, count = 0, 0
            li[I_FIRST, lane], li[I_LAST, lane] = first, first + count
            some = some or li[I_STATE, lane] == STEPPING
        if not some:
            return
        rng.lane_normals(tag, L, kl, li[I_STEP], li[I_FIRST], li[I_LAST], xl, pending)
        for lane in range(S):       # per lane: its normals, the first half, the energy before the drift
            h = 0.0                 # a lane that does not step computes with h = 0 and is not read
            if li[I_STATE, lane] == STEPPING:
                x, p = xs[lane], ps[lane]
                for j in range(li[I_FIRST, lane], li[I_LAST, lane]):
                    m = j * S + lane
                    xi[lane, j] = xl[m] if pending[m] == 0.0 else rng.slot_normal(kl, S, lane, li[I_STEP, lane], j)
                adiabatic = sde.is_adiabatic(p)
                h = lf[F_H, lane]
                ok, losses, temperature = sde.begin_step(x, p, adiabatic, li[I_TURNING, lane] != 0, h, xi[lane],
                                                         amp[lane, 0], amp[lane, 1], sb[lane], inv_i[lane])
                li[I_OK, lane] = ok
                lf[F_LOSSES, lane], lf[F_TEMPERATURE, lane] = losses, temperature
                for k in range(N_STATE):
                    X[k * S + lane] = x[k]
            hl[lane] = h
        _drift_lanes(tag, L, X, PL, hl, K, lf)
        balanced = lf[F_BALANCED]
        event = False
        for lane in range(S):       # per lane: the second half, the step's checks, the sample
            if li[I_STATE, lane] != STEPPING:
                continue
            if balanced[lane] == 0.0:
                li[I_STATE, lane] = REDO
                event = True
                continue
            x, p = xs[lane], ps[lane]
            for k in range(N_STATE):
                x[k] = X[k * S + lane]
            status = sde.end_step(x, p, sde.is_adiabatic(p), li[I_TURNING, lane] != 0, lf[F_H, lane], xi[lane],
                                  amp[lane, 0], amp[lane, 1], sb[lane], inv_i[lane], lf[F_LOSSES, lane], dop853.OK,
                                  li[I_OK, lane] != 0)
            _stepped(lane, status, times, g, max_steps, x, p, os[lane], locs[lane], amp[lane, 0], amp[lane, 1], lf, li)
            event = event or li[I_STATE, lane] != STEPPING
        if event:
            return


@kernel
def _load_lane(tag, lane, b, y0, P, keys, times, g, max_steps, xs, ps, pks, PL, xi, kl, os, locs, amp, lf,
               li):  # pragma: no cover - compiled
    """Lane ``lane`` takes body b as run_body starts it (state, bound, κ-scaled drift parameters, observer),
    the drift's parameters into the lane arrays; then its first samples and steps (_plan)."""
    S = len(tag)
    x, p = xs[lane], ps[lane]
    p[:] = P[b]
    start_state(y0[b], p, x)
    sde.prepare(x, p, pks[lane])
    init_observer(os[lane])
    q = sde.drift_parameters(p, pks[lane], sde.is_adiabatic(p))
    for k in range(N_PARAMS):
        PL[k * S + lane] = q[k]
    for w in range(4):
        kl[w * S + lane] = keys[b, w]
    xi[lane, :] = 0.0           # as run_body's fresh workspace: the slots a body does not draw stay 0
    lf[F_T, lane], lf[F_SPREAD, lane], lf[F_S_NORM, lane] = 0.0, 0.0, angular_momentum_norm(p, 1, 0)
    li[I_BODY, lane], li[I_STATUS, lane], li[I_SAMPLE, lane], li[I_STEP, lane] = b, dop853.OK, 0, 0
    li[I_NSTEPS, lane], li[I_NFEV, lane], li[I_FALLBACKS, lane] = 0, 0, 0
    _plan(lane, times, g, max_steps, x, p, os[lane], locs[lane], amp[lane, 0], amp[lane, 1], lf, li)


@kernel
def advance_lanes(tag, ws, y0, P, keys, rtol, atol, queue, times, g, max_steps, out,
                  drain):  # pragma: no cover - compiled
    """Run the bodies ``queue`` (indices into y0, P, keys, rtol, atol) on the S = len(tag) lanes of the
    workspace ``ws`` (ThermalLanes.arrays), their rows into ``out``. Returns how many it took, when the
    queue is used up and a lane wants a body (``drain`` False: the lanes keep their bodies for the next call,
    which must pass the same y0, P, keys, rtol, atol and out: a lane holds its body's index into them)
    or when no lane has a body."""
    xs, ps, pks, X, PL, K, xi, amp, sb, inv_i, os, locs, lf, li, hl, kl, xl, pending, lane_floats, lane_ints, \
        finished = ws
    taken = 0
    while True:
        wants = False
        stepping = False
        for lane in range(len(tag)):
            if li[I_STATE, lane] == REDO:   # step's drift, redone by DOP853 from the state after its first half
                b = li[I_BODY, lane]
                x, p = xs[lane], ps[lane]
                adiabatic = sde.is_adiabatic(p)
                status, evals = sde.redo_drift(x, p, pks[lane], adiabatic, li[I_TURNING, lane] != 0,
                                               lf[F_H, lane], xi[lane], amp[lane, 0], amp[lane, 1], sb[lane],
                                               inv_i[lane], li[I_OK, lane] != 0, rtol[b], atol[b], lane_floats,
                                               lane_ints)
                li[I_NFEV, lane] += evals
                li[I_FALLBACKS, lane] += 1
                li[I_STATE, lane] = STEPPING
                _stepped(lane, status, times, g, max_steps, x, p, os[lane], locs[lane], amp[lane, 0], amp[lane, 1],
                         lf, li)
            while True:
                state = li[I_STATE, lane]
                if state == DONE:
                    b = li[I_BODY, lane]
                    x, p = xs[lane], ps[lane]
                    finish_thermal(os[lane], lf[F_T, lane], x[:N_STATE], sde.temperature_of(x, p), p, locs[lane],
                                   lf[F_SPREAD, lane], li[I_STATUS, lane], li[I_NSTEPS, lane], li[I_NFEV, lane],
                                   li[I_FALLBACKS, lane], out[b])
                    li[I_STATE, lane] = IDLE
                    finished[0] += 1
                elif state == IDLE and taken < queue.size:
                    _load_lane(tag, lane, queue[taken], y0, P, keys, times, g, max_steps, xs, ps, pks, PL, xi, kl, os,
                               locs, amp, lf, li)
                    taken += 1
                else:
                    break
            wants = wants or li[I_STATE, lane] == IDLE
            stepping = stepping or li[I_STATE, lane] == STEPPING
        if (wants and not drain) or not stepping:
            return taken
        _lane_steps(tag, times, g, max_steps, xs, ps, X, PL, K, xi, amp, sb, inv_i, os, locs, lf, li, hl,
                    kl, xl, pending)


class ThermalLanes:
    """A workspace of ``count`` lanes for the thermal batch (:func:`advance_lanes`).

    Per lane its body's contiguous copies (extended state, p, p with d, γ × κ, observer, thresholds: the
    scalar helpers' form), the drift's lane arrays [row·S + lane] (state, parameters, RK4 stages), and the
    lane's numbers (F_*, I_*); one DOP853 workspace for the redone drifts. ``arrays`` is in the order
    advance_lanes unpacks it (a reorder must change both).
    """

    def __init__(self, count: int, n_settings: int) -> None:
        check_lanes("lanes", count)
        S = count
        self.tag = (0,) * count
        self.arrays = (np.zeros((S, N_THERMAL_STATE)), np.zeros((S, N_PARAMS)), np.zeros((S, N_PARAMS)),
                       np.zeros(N_STATE * S), np.zeros(N_PARAMS * S), np.zeros((5, N_STATE * S)),
                       np.zeros((S, SLOTS_PER_STEP)), np.zeros((S, 2, 3)), np.zeros((S, 3)), np.zeros((S, 3)),
                       np.zeros((S, N_OBSERVER)), np.zeros((S, n_settings)), np.zeros((N_LANE_FLOATS, S)),
                       np.zeros((N_LANE_INTS, S), np.int64), np.zeros(S), np.zeros(4 * S, np.uint64),
                       np.zeros(SLOTS_PER_STEP * S), np.zeros(SLOTS_PER_STEP * S), np.zeros(FLOAT_ROWS + ONE_BODY),
                       np.zeros(INT_ROWS + N_STATS, np.int64), np.zeros(1, np.int64))
        self.finished = self.arrays[-1]

    @property
    def count(self) -> int:
        """S, the number of lanes."""
        return len(self.tag)

    def advance_batch(self, y0: np.ndarray, packed: np.ndarray, keys: np.ndarray, rtol: np.ndarray,
                      atol: np.ndarray, queue: np.ndarray, times: np.ndarray, settings: np.ndarray, max_steps: int,
                      out: np.ndarray, drain: bool) -> int:
        """Run the bodies ``queue`` on the lanes (see advance_lanes); returns how many it took."""
        if times.size == 0:
            raise ValueError("times: the sample times, at least one (run.sample_times)")
        return advance_lanes(self.tag, self.arrays, y0, packed, keys, rtol, atol, queue, times, settings, max_steps,
                             out, drain)


@kernel
def _sample_block(y0, p, keys, rtol, atol, times, max_steps, out, status):  # pragma: no cover - compiled
    for k in range(y0.shape[0]):
        x = np.empty(N_THERMAL_STATE)
        start_state(y0[k], p[k], x)
        pk = p[k].copy()
        work = sde.workspace()
        sde.prepare(x, pk, work[4])
        i0 = 0
        while i0 < times.size and times[i0] <= 0.0:
            sde.store_sample(x, pk, out[k, i0])
            i0 += 1
        st, _, _, _, _, _, _ = sde.advance_sampled(x, pk, keys[k], 0.0, times, out[k], i0, times.size,
                                                   times[times.size - 1], 0, max_steps, rtol[k], atol[k], work)
        status[k] = st


def stream_keys(params: Sequence[SimParameters], streams: Sequence[int] | np.ndarray | None = None,
                replicas: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
    """The random-stream keys (N, 4) of N bodies: each body's seed, its stream (default its index)
    and replica (default 0). A body's path depends on these only, not on where it runs."""
    n = len(params)
    streams = np.arange(n) if streams is None else np.asarray(streams)
    replicas = np.zeros(n, dtype=int) if replicas is None else np.asarray(replicas)
    if streams.shape != (n,) or replicas.shape != (n,):
        raise ValueError("stream_keys: one stream and one replica per body")
    return np.array([stream_key(p.seed, s, r) for p, s, r in zip(params, streams, replicas, strict=True)],
                    dtype=np.uint64).reshape(n, 4)


def sample_paths(params: Sequence[SimParameters], times: np.ndarray, streams: Sequence[int] | None = None,
                 replicas: Sequence[int] | None = None, max_steps: int = 100_000_000,
                 workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """States of stochastic bodies at ``times`` (sorted, ≥ 0): (N, len(times), N_STATE + 1), the last
    column T; and each body's solver status (0 = ok). For studies and tests; a sweep uses run_batch."""
    if not all(p.thermal_noise for p in params):
        raise ValueError("sample_paths: every body needs thermal noise (T > 0 or adiabatic, with dissipation)")
    times = np.ascontiguousarray(times, dtype=float)
    y0 = np.array([initial_state(p) for p in params]).reshape(-1, N_STATE)
    packed = np.array([pack_parameters(p) for p in params]).reshape(len(params), -1)
    keys = stream_keys(params, streams, replicas)
    rtol = np.array([p.rtol for p in params])
    atol = np.array([p.atol for p in params])
    out = np.full((len(params), times.size, N_THERMAL_STATE), np.nan)
    status = np.zeros(len(params), dtype=np.int64)
    blocks = [(lo, min(lo + BLOCK, len(params))) for lo in range(0, len(params), BLOCK)]

    def work(block: tuple[int, int]) -> None:
        lo, hi = block
        _sample_block(y0[lo:hi], packed[lo:hi], keys[lo:hi], rtol[lo:hi], atol[lo:hi], times, max_steps,
                      out[lo:hi], status[lo:hi])

    with ThreadPoolExecutor(workers or default_workers()) as pool:
        list(pool.map(work, blocks))
    return out, status


# --- the incremental path (Integrator) ---------------------------------------------------------

class ThermalPath:
    """The stochastic part of an Integrator's state: ℰ, the index of the next step, the random stream.

    ``stream`` = (stream, replica) with the parameters' seed names the random numbers; :meth:`reset`
    (the Integrator's) starts them again from step 0 and ℰ from C·temperature. The Integrator calls
    :meth:`load` whenever its parameters change: a changed ``temperature`` of an adiabatic body sets
    ℰ = C·T at once (a bath takes the new T from the next step on).
    """

    def __init__(self, params: SimParameters, stream: tuple[int, int] = (0, 0)) -> None:
        self.stream = (int(stream[0]), int(stream[1]))
        self.key = stream_key(params.seed, *self.stream)
        self.x = np.zeros(N_THERMAL_STATE)
        self.x[THERMAL_ENERGY] = params.heat_capacity * params.temperature if params.adiabatic else 0.0
        self.step = 0
        self.work = sde.new_workspace()
        self._temperature = params.temperature

    def load(self, params: SimParameters, y: np.ndarray, p: np.ndarray) -> None:
        """Take new parameters (p packed from them; its moment bound is set here when noise acts)."""
        if params.adiabatic and params.temperature != self._temperature:
            self.x[THERMAL_ENERGY] = params.heat_capacity * params.temperature
        self._temperature = params.temperature
        if p[P_NOISE] != 0.0:
            self.x[:N_STATE] = y
            sde.prepare(self.x, p, self.work[4])

    def temperature(self, p: np.ndarray) -> float:
        """T now (the adiabatic body's ℰ/C, or the bath's)."""
        return float(self.x[THERMAL_ENERGY] / p[P_HEAT_CAPACITY]) if np.isfinite(p[P_HEAT_CAPACITY]) \
            else float(p[P_TEMPERATURE])

    def fill_samples(self, integ, times: np.ndarray, samples: np.ndarray, start: int, stop: int,
                     t_final: float) -> tuple[int, int]:
        """The stochastic :meth:`.integrator.Integrator.fill_samples`: fixed steps of at most sde_dt
        that land on each sample time (samples with N_STATE + 1 columns also get T). Returns
        (solver status, samples filled); the Integrator's t, y and stats are updated."""
        p = integ.packed
        self.x[:N_STATE] = integ.y
        i0 = start
        while i0 < times.size and times[i0] <= integ.t:
            sde.store_sample(self.x, p, samples[i0])
            i0 += 1
        last_chunk = stop >= times.size
        if not last_chunk and i0 >= stop:
            return int(SolverStatus.OK), i0
        status, t, i_done, self.step, nsteps, nfev, fallbacks = sde.advance_sampled(
            self.x, p, self.key, integ.t, times, samples, i0, times.size if last_chunk else stop, t_final,
            self.step, integ.max_steps, integ.params.rtol, integ.params.atol, self.work)
        integ.y[:] = self.x[:N_STATE]
        integ.t = t
        integ.stats.nsteps += nsteps
        integ.stats.nfev += nfev
        integ.stats.fallbacks += fallbacks
        return status, i_done


# --- stored runs ----------------------------------------------------------------------------

@kernel
def _summarise(ts, ys, temperatures, p, g, status, nsteps, nfev, fallbacks, out):  # pragma: no cover
    o, local = _observer(g)
    s_norm = angular_momentum_norm(p, 1, 0)
    spread = 0.0
    for i in range(ts.size):
        spread = observe_thermal(o, ts[i], ys[i], temperatures[i], p, s_norm, g, local)
    last = ts.size - 1
    finish_thermal(o, ts[last], ys[last], temperatures[last], p, local, spread, status, nsteps, nfev,
                   fallbacks, out)


def summary_row(traj, settings: DetectorSettings | None, status: int, nsteps: int, nfev: int,
                fallbacks: int) -> np.ndarray:
    """The summary row of a stored thermal run: the batch's row for the same path."""
    g = (settings or DetectorSettings()).as_array()
    row = np.empty(N_SUMMARY)
    _summarise(np.ascontiguousarray(traj.t, dtype=float), np.ascontiguousarray(traj.y, dtype=float),
               np.ascontiguousarray(traj.temperature, dtype=float), pack_parameters(traj.params), g,
               int(status), nsteps, nfev, fallbacks, row)
    return row


def detector_settings(settings: DetectorSettings | None, params: SimParameters,
                      temperature: float | None = None) -> DetectorSettings:
    """The thresholds a streaming :class:`.analysis.EventDetector` should use at temperature T
    (default: the parameters'); the node updates them as T changes."""
    settings = settings or DetectorSettings()
    if not params.thermal_noise:
        return settings
    t = params.temperature if temperature is None else temperature
    flip, angle, fit_min, _ = sample_thresholds(settings.as_array(), np.array([float(t)]),
                                                pack_parameters(params)[P_WELL])[0]
    return dataclasses.replace(settings, flip_threshold=float(flip), relaxed_angle=float(angle),
                               fit_min=float(fit_min))
