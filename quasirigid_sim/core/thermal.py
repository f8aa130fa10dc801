"""Runs of the thermal model: the incremental path, the batch, and summaries meaningful under noise.

The stochastic steps are in :mod:`.sde`; this module drives them the three
ways the project runs the model, as the deterministic core does:

* :class:`ThermalPath`: the stochastic state of an :class:`.integrator.Integrator`
  (ℰ, the step index, the random stream), so that ``simulate`` and the node's
  incremental advances land exactly on their times at T > 0;
* :func:`run_block` / :func:`sample_paths`: many bodies, summarised on the fly
  (sweeps) or sampled (studies, tests);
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

from . import dop853, sde
from ._compiled import default_workers, inline_kernel, kernel
from .dop853 import SolverStatus
from .equations import initial_state, pack_parameters
from .layout import (
    N_OBSERVER,
    N_STATE,
    N_SUMMARY,
    N_THERMAL_STATE,
    P_HEAT_CAPACITY,
    P_NOISE,
    P_S,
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
from .rng import stream_key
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
#: stochastic bodies per block handed to a thread (the stochastic path has no lanes)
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
