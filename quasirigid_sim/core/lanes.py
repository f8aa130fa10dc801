"""The one driver loop: S bodies advanced in lockstep across SIMD lanes, each lane refilled as it finishes.

Every lane has its own body, t, step size, accept/reject, sample index and solver
status; one iteration of :func:`_drive` is one step *attempt* per lane:

1. (batch) a lane whose body is done writes its summary row and takes the next body
   of the queue, so lanes do not idle while bodies remain;
2. per lane (scalar): the step limit, the smallest step, the step clipped at t_end;
3. vector: the 12 stages and the error estimate (:mod:`.dop853`);
4. per lane: accept or reject, the next step size;
5. if an accepted step holds samples: dense output for every lane, then the samples
   in up to ROUNDS rounds across the lanes (one sample per lane per round), the rest
   of a lane's samples vectorized over its samples (step sizes differ by 10× across
   lanes: unbounded rounds ran ~12 per step at 31 % lane use);
6. accepted lanes move to their new state.

The same loop serves every run: the batch (S lanes, summary rows by the observer of
:mod:`.summary`) and, with S = 1, the single run (the samples are stored) and the
node's incremental advances (the lane keeps its body between calls; each call ends
exactly on its t_end). ``mode`` (BATCH or SINGLE, a type) selects what a sample is
for; each mode compiles to its own specialisation, without the other's code.

Layout: structure of arrays, flat, indexed ``[row·S + lane]``; S is a compile-time
constant (``S = len(tag)``, ``tag`` a tuple of S zeros): numba compiles one
specialisation per S, and with every row offset a constant LLVM vectorizes the loops
over the lanes. The state and scratch live in two flat buffers (floats, ints); the
kernels see them through :class:`LaneWork`, named views built in compiled code, so a
call costs the unboxing of two arrays, not of thirty (the node calls once per tick).

Sample times come from one array, ``times`` (:func:`.run.sample_times`, the one home
of the schedule min(k·dt_out, t_end); the node's explicit times likewise).

The thermal SDE's batch (:func:`.thermal.advance_lanes`) runs on lanes of the same
form (layout [row·S + lane], S = len(tag); refill from a queue, ``drain``; the threads
of :func:`.batch._scheduled`; rhs_lanes with L the runtime trip count) but in a loop
of its own, not as a mode of _drive: its fixed steps land on the sample times (no
dense output, no rounds), a sample's thresholds follow the lane's T, and a drift
that misses its energy balance is redone by DOP853 through :func:`advance_single`,
that is through _drive itself, which a mode of _drive could not call.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
from numba.core import config as numba_config

from ._compiled import kernel, uncounted_kernel
from .dop853 import (
    MAX_STEPS,
    N_DENSE,
    N_EXTRA,
    N_K_ROWS,
    N_STAGES,
    OK,
    SCRATCH_ROW,
    STEP_TOO_SMALL,
    accept,
    dense_eval,
    dense_eval_points,
    dense_prepare,
    error_norms,
    initial_steps,
    stages,
    state_status,
    step_factor,
)
from .equations import apply_moment_bound, rhs_lanes
from .layout import N_OBSERVER, N_PARAMS, N_STATE, SHAPE_RATE_0
from .parameters import ParameterError
from .summary import (
    G_RELAXED_ANGLE,
    N_TERMS,
    angular_momentum_norm,
    finish,
    init_observer,
    observe,
    observe_geometry,
    relaxed_cosine,
    sample_geometry,
)

#: most lanes a workspace may have
MAX_LANES = 64
#: components the observer reads (q, r, v: v for the tail-rate theory's κ̇): the batch's dense output computes
#: no more
N_OBSERVED = SHAPE_RATE_0 + 3
#: rounds of one sample per lane after a step, before a lane's remaining samples go across its own samples
ROUNDS = 4
#: the modes of the driver (types: numba compiles each without the others' code): the batch, the single
#: run, and the batch without its observer (the samples are evaluated, not observed: for measuring where
#: the time goes, benchmarks/bench_sweep.py; its rows hold no summary)
BATCH, SINGLE, BATCH_UNOBSERVED = (), (0,), (0, 0)

# rows (of S numbers) of the aux scratch: |q| of y_new, initial_steps' two, a lane's sample fractions and times,
# the observer's terms of a round's samples (summary.sample_geometry)
AUX_QN, AUX_INITIAL, AUX_X, AUX_T, AUX_TERMS = 0, 1, 3, 4, 5
AUX_ROWS = AUX_TERMS + N_TERMS
#: counters of a workspace (ints after the lane rows): bodies finished, attempts, dense outputs, sample rounds,
#: calls of dense_eval_points
STAT_FINISHED, STAT_ATTEMPTS, STAT_DENSE, STAT_ROUNDS, STAT_POINTS = range(5)
N_STATS = 5
#: float rows of a workspace: 10 state-sized arrays, K, F, p, o, aux and 8 per-lane numbers
FLOAT_ROWS = (10 + N_K_ROWS + N_DENSE) * N_STATE + N_PARAMS + N_OBSERVER + AUX_ROWS + 8
#: one body's contiguous copies (state, parameters, observer) for the scalar kernels that take a vector
ONE_BODY = N_STATE + N_PARAMS + N_OBSERVER
#: int rows: 6 counters and 5 flags per lane
INT_ROWS = 11


class LaneWork(NamedTuple):
    """State and scratch of S lanes: views into a workspace's two buffers, indexed [row·S + lane]."""

    tag: tuple            # S zeros: S = len(tag) at compile time
    y: np.ndarray         # (N_STATE·S) state at t
    y_new: np.ndarray     # (N_STATE·S) state at t_new of the attempt
    arg: np.ndarray       # (N_STATE·S) a stage argument
    sample: np.ndarray    # (N_STATE·S) dense-output samples, one per slot
    hm: np.ndarray        # (N_STATE·S) the lane's step h, per component
    xm: np.ndarray        # (N_STATE·S) the lane's sample fraction x, per component
    rtm: np.ndarray       # (N_STATE·S) rtol, per component
    atm: np.ndarray       # (N_STATE·S) atol, per component
    e5: np.ndarray        # (N_STATE·S) error terms
    e3: np.ndarray        # (N_STATE·S)
    K: np.ndarray         # (N_K_ROWS, N_STATE·S) stages; row 0 is f(y) (first same as last)
    F: np.ndarray         # (N_DENSE, N_STATE·S) dense-output coefficients
    p: np.ndarray         # (N_PARAMS·S) packed parameters (moment bound set)
    o: np.ndarray         # (N_OBSERVER·S) observer states
    aux: np.ndarray       # (AUX_ROWS·S) scratch
    t: np.ndarray         # (S,) time of the lane
    t_new: np.ndarray     # (S,) end of its attempt
    h: np.ndarray         # (S,) step of the attempt
    h_abs: np.ndarray     # (S,) step size to try next (NaN: not chosen yet)
    h_next: np.ndarray    # (S,) step size after an accepted attempt
    err: np.ndarray       # (S,) error estimate of the attempt
    ts: np.ndarray        # (S,) time of the lane's sample in a round
    s_norm: np.ndarray    # (S,) |S| of the lane's body
    y1: np.ndarray        # (N_STATE,) one body's contiguous copies
    p1: np.ndarray        # (N_PARAMS,)
    o1: np.ndarray        # (N_OBSERVER,)
    status: np.ndarray    # (S,) int: solver status of the lane's body
    body: np.ndarray      # (S,) int: index of the lane's body, -1 idle
    nsteps: np.ndarray    # (S,) int: accepted steps
    nfev: np.ndarray      # (S,) int: rhs evaluations
    i_sample: np.ndarray  # (S,) int: next sample
    steps_base: np.ndarray  # (S,) int: nsteps when the step limit's count began
    rejected: np.ndarray  # (S,) 0/1: retrying after a rejected attempt
    attempted: np.ndarray  # (S,) 0/1: the lane attempts a step in this iteration
    accepted: np.ndarray  # (S,) 0/1
    due: np.ndarray       # (S,) 0/1: a sample falls inside the accepted step
    fresh: np.ndarray     # (S,) 0/1: the lane (re)starts in this iteration
    stats: np.ndarray     # (N_STATS,) int counters


@kernel
def lane_views(tag, floats, ints):  # pragma: no cover - compiled
    """The LaneWork of S = len(tag) lanes over the buffers (sizes FLOAT_ROWS·S + ONE_BODY, INT_ROWS·S + N_STATS).

    In LaneWork's order; no allocation (the node builds these views once per tick).
    """
    S = len(tag)
    M = N_STATE * S
    v = floats[:10 * M].reshape((10, M))
    a = 10 * M
    K = floats[a:a + N_K_ROWS * M].reshape((N_K_ROWS, M))
    a += N_K_ROWS * M
    F = floats[a:a + N_DENSE * M].reshape((N_DENSE, M))
    a += N_DENSE * M
    p = floats[a:a + N_PARAMS * S]
    o = floats[a + N_PARAMS * S:a + (N_PARAMS + N_OBSERVER) * S]
    a += (N_PARAMS + N_OBSERVER) * S
    aux = floats[a:a + AUX_ROWS * S]
    a += AUX_ROWS * S
    f = floats[a:a + 8 * S].reshape((8, S))
    one = floats[a + 8 * S:a + 8 * S + ONE_BODY]
    c = ints[:INT_ROWS * S].reshape((INT_ROWS, S))
    return LaneWork(tag, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], K, F, p, o, aux,
                    f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7],
                    one[:N_STATE], one[N_STATE:N_STATE + N_PARAMS], one[N_STATE + N_PARAMS:],
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10],
                    ints[INT_ROWS * S:INT_ROWS * S + N_STATS])


# ---------------------------------------------------------------------------------------------
# the loop
#
# Why one long function: numba increfs every array a function receives (a LaneWork passed
# to a helper is 38 of them, ~80 atomic operations per call), and a helper inlined at
# numba-IR level does the same through its argument assignments. Helpers of the per-attempt
# path therefore take a few arrays (the vector kernels, the observer rounds) or are written
# in the loop; the LaneWork's views are unpacked once per call. The observer's rounds are
# compiled without reference counting (uncounted_kernel): they are called per sample round.


@uncounted_kernel
def _observe_round(tag, L, o, ts, states, p, s_norm, g, due, cos_relaxed, terms):  # pragma: no cover - compiled
    """summary.observe of the sample in slot l of ``states`` for every lane l with due[l] (one per lane).

    Vector: every lane's summary.sample_geometry into the rows of ``terms`` (lanes not due compute numbers
    nobody reads); then, per due lane, the bookkeeping (summary.observe_geometry: it branches).
    """
    S = len(tag)
    for lane in range(L):
        sample_geometry(terms, states, lane, p, lane, S, s_norm[lane])
    for lane in range(S):
        if due[lane]:
            observe_geometry(o, S, lane, ts[lane], terms, states, lane, p, s_norm[lane], g, cos_relaxed)


@uncounted_kernel
def _observe_points(tag, o, lane, ts, n, states, p, s_norm, g, cos_relaxed, terms):  # pragma: no cover - compiled
    """summary.observe of lane ``lane``'s samples in slots j < n of ``states`` at times ts[j], in order.

    Vector over the samples (summary.sample_geometry), then the bookkeeping sample by sample.
    """
    S = len(tag)
    for j in range(n):
        sample_geometry(terms, states, j, p, lane, S, s_norm)
    for j in range(n):
        observe_geometry(o, S, lane, ts[j], terms, states, j, p, s_norm, g, cos_relaxed)


@kernel
def load_state(w, lane, y, p, rtol, atol):  # pragma: no cover - compiled
    """Lane ``lane`` takes the state y[:N_STATE] and parameters p as they are, at t = 0 with fresh counters."""
    S = len(w.tag)
    for k in range(N_STATE):
        w.y[k * S + lane] = y[k]
        w.rtm[k * S + lane] = rtol
        w.atm[k * S + lane] = atol
    for k in range(N_PARAMS):
        w.p[k * S + lane] = p[k]
    w.s_norm[lane] = angular_momentum_norm(w.p, S, lane)
    w.t[lane] = 0.0
    w.h[lane] = 0.0
    w.h_abs[lane] = np.nan
    w.status[lane] = OK
    w.nsteps[lane] = 0
    w.nfev[lane] = 0
    w.i_sample[lane] = 0
    w.steps_base[lane] = 0
    w.rejected[lane] = 0


@kernel
def _load_lane(w, lane, b, y0, P, rtol, atol):  # pragma: no cover - compiled
    """Lane ``lane`` takes body b: its state (moment bound set), parameters, tolerances, a fresh observer."""
    S = len(w.tag)
    w.y1[:] = y0[b]
    w.p1[:] = P[b]
    apply_moment_bound(w.y1, w.p1)
    load_state(w, lane, w.y1, w.p1, rtol[b], atol[b])
    init_observer(w.o1)
    for k in range(N_OBSERVER):
        w.o[k * S + lane] = w.o1[k]
    w.body[lane] = b


@kernel
def _finish_lane(w, lane, g, row):  # pragma: no cover - compiled
    """The summary row of lane ``lane``'s body (summary.finish on contiguous copies)."""
    S = len(w.tag)
    for k in range(N_STATE):
        w.y1[k] = w.y[k * S + lane]
    for k in range(N_PARAMS):
        w.p1[k] = w.p[k * S + lane]
    for k in range(N_OBSERVER):
        w.o1[k] = w.o[k * S + lane]
    finish(w.o1, w.t[lane], w.y1, w.p1, g, w.status[lane], w.nsteps[lane], w.nfev[lane], row)


@kernel
def _drive(w, y0, P, rtol, atol, queue, t_end, times, g, max_steps, out, drain, i_stop, store,
           mode):  # pragma: no cover - compiled
    """The loop (module docstring). Returns the number of bodies taken from the queue.

    Batch: runs the bodies ``queue`` (indices into y0, P, rtol, atol) and writes their
    rows into ``out``; returns when the queue is used up and a lane wants a body
    (``drain`` False: the lanes keep their bodies for the next call) or when every lane
    is idle. Single (S = 1, the lane's body loaded by the caller): steps until t_end,
    a failure, or sample ``i_stop - 1`` filled; samples go into ``store``.
    """
    tag = w.tag
    S = len(tag)
    L = w.y.size // N_STATE   # = S, as a runtime trip count (see equations.rhs_lanes)
    batch = len(mode) != 1
    observed = len(mode) == 0
    ncomp = N_OBSERVED if batch else N_STATE
    n_samples = times.size
    y, y_new, arg, sample, hm, xm = w.y, w.y_new, w.arg, w.sample, w.hm, w.xm
    K, F, p, o = w.K, w.F, w.p, w.o
    t, t_new, h, h_abs, h_next, err, ts, s_norm = w.t, w.t_new, w.h, w.h_abs, w.h_next, w.err, w.ts, w.s_norm
    status, body, nsteps, nfev, i_sample, steps_base = w.status, w.body, w.nsteps, w.nfev, w.i_sample, w.steps_base
    rejected, attempted, accepted, due, fresh, stats = w.rejected, w.attempted, w.accepted, w.due, w.fresh, w.stats
    qn = w.aux[AUX_QN * S:(AUX_QN + 1) * S]
    initial = w.aux[AUX_INITIAL * S:(AUX_INITIAL + 2) * S]
    xs = w.aux[AUX_X * S:(AUX_X + 1) * S]
    tj = w.aux[AUX_T * S:(AUX_T + 1) * S]
    terms = w.aux[AUX_TERMS * S:(AUX_TERMS + N_TERMS) * S]
    cos_relaxed = 0.0
    if batch:
        cos_relaxed = relaxed_cosine(g[G_RELAXED_ANGLE])
    taken = 0
    wants = False
    start = not batch   # a call of the single run: its lane (re)starts, the step limit counts from here
    if start:
        steps_base[0] = nsteps[0]
        fresh[0] = 1
    while True:
        # --- (batch) retire finished bodies, refill from the queue
        if batch:
            wants = False
            for lane in range(S):
                fresh[lane] = 0
                b = body[lane]
                if b >= 0 and (status[lane] != OK or t[lane] >= t_end):
                    _finish_lane(w, lane, g, out[b])
                    body[lane] = -1
                    stats[STAT_FINISHED] += 1
                if body[lane] < 0:
                    if taken < queue.size:
                        _load_lane(w, lane, queue[taken], y0, P, rtol, atol)
                        taken += 1
                        fresh[lane] = 1
                        start = True
                    else:
                        wants = True
            if start:
                # f(y) of the fresh lanes into K row 0
                rhs_lanes(tag, L, y, p, K[SCRATCH_ROW])
                for k in range(N_STATE):
                    for lane in range(S):
                        m = k * S + lane
                        K[0, m] = K[SCRATCH_ROW, m] if fresh[lane] else K[0, m]
        # --- fresh lanes: the samples at or before t are the state itself; then the first step size
        if start:
            start = False
            for lane in range(S):
                if not fresh[lane]:
                    continue
                i = i_sample[lane]
                while i < n_samples and times[i] <= t[lane]:
                    if observed:
                        observe(o, S, lane, times[i], y, lane, p, s_norm[lane], g, cos_relaxed)
                    elif not batch:
                        for k in range(N_STATE):
                            store[i, k] = y[k * S + lane]
                    i += 1
                i_sample[lane] = i
            if not batch and i_sample[0] >= i_stop:
                return 0
            some = False
            for lane in range(S):
                fresh[lane] = fresh[lane] if np.isnan(h_abs[lane]) else 0
                some = some or fresh[lane] != 0
            if some:
                initial_steps(tag, L, y, K, arg, p, w.rtm, w.atm, t, t_end, fresh, initial, h_abs)
        if batch:
            if wants and not drain:
                return taken
            idle = True
            for lane in range(S):
                idle = idle and body[lane] < 0
            if idle:
                return taken
        elif status[0] != OK or t[0] >= t_end or i_sample[0] >= i_stop:
            return 0
        # --- per lane: the step limit, the smallest step, the attempt clipped at t_end
        moving = False
        for lane in range(S):
            ok = False
            if body[lane] >= 0 and status[lane] == OK and t[lane] < t_end:
                if not rejected[lane] and nsteps[lane] - steps_base[lane] >= max_steps:
                    status[lane] = MAX_STEPS
                else:
                    t0 = t[lane]
                    min_step = 10.0 * np.abs(np.nextafter(t0, np.inf) - t0)
                    if not h_abs[lane] >= min_step:  # also catches a NaN step
                        status[lane] = STEP_TOO_SMALL
                    else:
                        t1 = min(t0 + h_abs[lane], t_end)
                        t_new[lane] = t1
                        h[lane] = t1 - t0
                        h_abs[lane] = abs(h[lane])
                        ok = True
            if not ok:
                h[lane] = 0.0   # lanes that do not attempt compute with h = 0 and are not committed
            attempted[lane] = ok
            moving = moving or ok
        if not moving:
            continue
        for k in range(N_STATE):
            for lane in range(S):
                hm[k * S + lane] = h[lane]
        stats[STAT_ATTEMPTS] += 1
        # --- vector: the stages and the error estimate
        stages(tag, L, y, hm, p, K, arg, y_new)
        error_norms(tag, L, y, y_new, K, w.rtm, w.atm, w.e5, w.e3, h_abs, err)
        # --- per lane: accept or reject, the next step size, samples inside the step
        any_due = False
        for lane in range(S):
            acc = False
            if attempted[lane]:
                nfev[lane] += N_STAGES
                factor = step_factor(err[lane], rejected[lane] != 0)
                if err[lane] < 1.0:
                    h_next[lane] = h_abs[lane] * factor
                    rejected[lane] = 0
                    nsteps[lane] += 1
                    acc = True
                else:
                    h_abs[lane] *= factor
                    rejected[lane] = 1
            accepted[lane] = acc
            i = i_sample[lane]
            due[lane] = acc and i < n_samples and times[i] <= t_new[lane]
            any_due = any_due or due[lane] != 0
        # --- dense output, and the samples: rounds across the lanes, then the rest per lane
        if any_due:
            stats[STAT_DENSE] += 1
            dense_prepare(tag, L, y, y_new, hm, p, K, F, arg, ncomp)
            for lane in range(S):
                if due[lane]:
                    nfev[lane] += N_EXTRA
            for _ in range(ROUNDS):
                some = False
                for lane in range(S):
                    x = 0.0
                    if due[lane]:
                        ts[lane] = times[i_sample[lane]]
                        x = (ts[lane] - t[lane]) / h[lane]
                        some = True
                    for k in range(ncomp):
                        xm[k * S + lane] = x
                if not some:
                    break
                stats[STAT_ROUNDS] += 1
                dense_eval(tag, L, F, y, xm, sample, ncomp)
                if observed:
                    _observe_round(tag, L, o, ts, sample, p, s_norm, g, due, cos_relaxed, terms)
                for lane in range(S):
                    if due[lane]:
                        i = i_sample[lane]
                        if not batch:
                            for k in range(N_STATE):
                                store[i, k] = sample[k * S + lane]
                        i_sample[lane] = i + 1
                        due[lane] = i + 1 < n_samples and times[i + 1] <= t_new[lane]
            for lane in range(S):
                while due[lane]:
                    i = i_sample[lane]
                    n = 0
                    while n < S and i + n < n_samples and times[i + n] <= t_new[lane]:
                        tj[n] = times[i + n]
                        xs[n] = (tj[n] - t[lane]) / h[lane]
                        n += 1
                    stats[STAT_POINTS] += 1
                    dense_eval_points(tag, F, y, lane, xs, n, sample, ncomp)
                    if observed:
                        _observe_points(tag, o, lane, tj, n, sample, p, s_norm[lane], g, cos_relaxed, terms)
                    elif not batch:
                        for j in range(n):
                            for k in range(N_STATE):
                                store[i + j, k] = sample[k * S + j]
                    i += n
                    i_sample[lane] = i
                    due[lane] = i < n_samples and times[i] <= t_new[lane]
        # --- accepted lanes move on
        accept(tag, L, y, y_new, K, accepted, qn)
        for lane in range(S):
            if accepted[lane]:
                status[lane] = state_status(y, p, S, lane)
                t[lane] = t_new[lane]
                h_abs[lane] = h_next[lane]


@kernel
def advance_batch(tag, floats, ints, y0, P, rtol, atol, queue, t_end, times, g, max_steps, out, drain,
                  mode):  # pragma: no cover - compiled
    """The batch's entry: _drive in ``mode`` BATCH (or BATCH_UNOBSERVED) on the workspace (floats, ints)."""
    no_store = np.empty((0, N_STATE))
    return _drive(lane_views(tag, floats, ints), y0, P, rtol, atol, queue, t_end, times, g, max_steps, out, drain,
                  0, no_store, mode)


@kernel
def advance_single(tag, floats, ints, t_end, times, store, start, i_stop, max_steps):  # pragma: no cover
    """The single run's entry: _drive in SINGLE mode on a one-lane workspace whose body is loaded.

    Samples from ``start`` on; returns (status, samples filled up to, nsteps, nfev) of the lane.
    """
    w = lane_views(tag, floats, ints)
    w.i_sample[0] = start
    bodies = np.empty((0, N_STATE))
    params = np.empty((0, N_PARAMS))
    none = np.empty(0)
    _drive(w, bodies, params, none, none, np.empty(0, np.int64), t_end, times, none, max_steps, params, True,
           i_stop, store, SINGLE)
    return w.status[0], w.i_sample[0], w.nsteps[0], w.nfev[0]


# ---------------------------------------------------------------------------------------------
# workspaces

class Lanes:
    """A workspace of ``count`` lanes: two flat buffers and their named views (``work``, a LaneWork)."""

    def __init__(self, count: int) -> None:
        check_lanes("lanes", count)
        self.tag = (0,) * count
        self.floats = np.zeros(FLOAT_ROWS * count + ONE_BODY)
        self.ints = np.zeros(INT_ROWS * count + N_STATS, np.int64)
        self.work = lane_views(self.tag, self.floats, self.ints)
        self.work.body[:] = -1

    @property
    def count(self) -> int:
        """S, the number of lanes."""
        return len(self.tag)

    def advance_batch(self, y0: np.ndarray, packed: np.ndarray, rtol: np.ndarray, atol: np.ndarray,
                      queue: np.ndarray, t_end: float, times: np.ndarray, settings: np.ndarray, max_steps: int,
                      out: np.ndarray, drain: bool, observe: bool = True) -> int:
        """Run the bodies ``queue`` on the lanes (see _drive); returns how many it took.

        ``observe`` False: the samples are evaluated but not observed (a timing variant; no summaries).
        """
        return advance_batch(self.tag, self.floats, self.ints, y0, packed, rtol, atol, queue, t_end, times,
                             settings, max_steps, out, drain, BATCH if observe else BATCH_UNOBSERVED)

    def advance_single(self, t_end: float, times: np.ndarray, store: np.ndarray, start: int, i_stop: int,
                       max_steps: int) -> tuple[int, int, int, int]:
        """Step lane 0's body toward t_end, samples ``start`` … into ``store`` (see _drive).

        Returns (solver status, samples filled up to, nsteps, nfev).
        """
        return advance_single(self.tag, self.floats, self.ints, t_end, times, store, start, i_stop, max_steps)


def check_lanes(name: str, value: object) -> int:
    """``value`` as a lane count, or ParameterError naming ``name`` and the allowed range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= MAX_LANES:
        raise ParameterError(name, value, f"an integer in [1, {MAX_LANES}]")
    return int(value)


def default_lanes() -> int:
    """Doubles per vector register of the CPU numba compiles for: 8 with AVX-512, 4 with AVX2, else 2.

    The features are numba's target (NUMBA_CPU_FEATURES if set, else the host's).
    """
    features = numba_config.CPU_FEATURES
    if not features:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features().flatten()
    enabled = {f[1:] for f in features.split(",") if f.startswith("+")}
    if "avx512f" in enabled:
        return 8
    if "avx2" in enabled:
        return 4
    return 2


def lane_count(lanes: int | None = None) -> int:
    """The lanes a batch runs on: ``lanes`` if given, else $QUASIRIGID_LANES, else :func:`default_lanes`."""
    if lanes is not None:
        return check_lanes("lanes", lanes)
    override = os.environ.get("QUASIRIGID_LANES")
    if override:
        try:
            value: object = int(override)
        except ValueError:
            value = override
        return check_lanes("QUASIRIGID_LANES", value)
    return default_lanes()
