"""Many independent bodies at once: compiled, on every core, summaries only.

Each body has its own parameters, initial state and adaptive DOP853 step
control (the same :mod:`.dop853` step as a single run), is sampled every
``dt_out`` by dense output exactly as :func:`.run.simulate` samples it, and
is summarised on the fly by :mod:`.summary` — no trajectory is kept, so the
memory per body does not depend on t_end.

Parallelism: threads over a ``nogil`` kernel, each taking the next small
block of bodies. Why not numba ``prange``: the cost per body varies by 10× and
more (a relaxed body, a stiff one, a step-limited one), and ``prange``
splits the range statically; numba's default threading layer also aborts
when a parallel function is entered from several threads at once, which is
how Dask workers run tasks. A thread pool hands out blocks dynamically and is
safe inside a Dask worker.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import dop853, thermal
from ._compiled import kernel
from .equations import apply_moment_bound, initial_state, pack_parameters, rhs
from .layout import N_OBSERVER, N_PARAMS, N_STATE, N_SUMMARY, P_NOISE
from .parameters import SimParameters
from .run import sample_count
from .summary import DetectorSettings, finish, init_observer, observe

#: bodies per block handed to a thread
BLOCK = 8


@kernel
def run_body(y0, p, rtol, atol, t_end, dt_out, n_samples, g, max_steps, out):  # pragma: no cover
    """Integrate one body from t = 0 to t_end and write its summary row to ``out``.

    Samples at min(k·dt_out, t_end), k < n_samples, as :func:`.run.sample_times`.
    """
    y = y0.copy()
    f = np.empty(N_STATE)
    apply_moment_bound(y, p)
    rhs(y, p, f)
    K = np.empty((dop853.N_K_ROWS, N_STATE))
    y_new = np.empty(N_STATE)
    arg = np.empty(N_STATE)
    dy = np.empty(N_STATE)
    F = np.empty((dop853.N_DENSE, N_STATE))
    sample = np.empty(N_STATE)
    n = np.empty(3)
    inertia = np.empty(3)
    o = np.empty(N_OBSERVER)
    init_observer(o)
    t = 0.0
    i = 0
    while i < n_samples and min(dt_out * i, t_end) <= t:
        observe(o, min(dt_out * i, t_end), y, p, g, n, inertia)
        i += 1
    h_abs = dop853.initial_step(y, f, p, max(t_end, 1e-12), rtol, atol)
    status = dop853.OK
    nsteps = 0
    nfev = 0
    while t < t_end:
        if nsteps >= max_steps:
            status = dop853.MAX_STEPS
            break
        st, t_new, h, h_next, evals = dop853.step(y, f, t, h_abs, t_end, p, rtol, atol, K, y_new, arg, dy)
        nfev += evals
        if st != dop853.OK:
            status = st
            break
        nsteps += 1
        if i < n_samples and min(dt_out * i, t_end) <= t_new:
            nfev += dop853.dense_prepare(y, y_new, h, p, K, F, arg, dy)
            while i < n_samples and min(dt_out * i, t_end) <= t_new:
                ts = min(dt_out * i, t_end)
                dop853.dense_eval(F, y, (ts - t) / h, sample)
                observe(o, ts, sample, p, g, n, inertia)
                i += 1
        st = dop853.accept(y, f, y_new, K, p)
        t = t_new
        h_abs = h_next
        if st != dop853.OK:
            status = st
            break
    finish(o, t, y, p, g, status, nsteps, nfev, out)


@kernel
def run_block(y0, p, rtol, atol, t_end, dt_out, n_samples, g, max_steps, out):  # pragma: no cover
    """:func:`run_body` for every row of the arrays (one thread's share)."""
    for k in range(y0.shape[0]):
        run_body(y0[k], p[k].copy(), rtol[k], atol[k], t_end, dt_out, n_samples, g, max_steps, out[k])


class Bodies:
    """Initial states and packed parameters of N bodies, ready for :func:`run_batch`.

    ``keys`` (N, 4) name each body's random stream at T > 0 (:func:`.thermal.stream_keys`:
    seed, stream, replica); default seed 0, stream = the body's index, replica 0. A sweep
    passes the global point index as the stream, so that a path does not depend on how
    the points are chunked.
    """

    def __init__(self, y0: np.ndarray, packed: np.ndarray, rtol: np.ndarray, atol: np.ndarray,
                 keys: np.ndarray | None = None) -> None:
        self.y0 = np.ascontiguousarray(y0, dtype=float)
        self.packed = np.ascontiguousarray(packed, dtype=float)
        self.rtol = np.ascontiguousarray(rtol, dtype=float)
        self.atol = np.ascontiguousarray(atol, dtype=float)
        n = self.y0.shape[0]
        if keys is None:
            keys = np.zeros((n, 4), dtype=np.uint64)
            keys[:, 2] = np.arange(n)
        self.keys = np.ascontiguousarray(keys, dtype=np.uint64)
        if self.y0.shape != (n, N_STATE) or self.packed.shape != (n, N_PARAMS) or self.rtol.shape != (n,) \
                or self.atol.shape != (n,) or self.keys.shape != (n, 4):
            raise ValueError("Bodies: inconsistent shapes")

    def __len__(self) -> int:
        return self.y0.shape[0]

    @classmethod
    def from_parameters(cls, params: Sequence[SimParameters], streams: Sequence[int] | None = None,
                        replicas: Sequence[int] | None = None) -> Bodies:
        """Bodies from validated parameter sets (one per body); ``streams`` / ``replicas`` name their
        random streams at T > 0 (default: the index in ``params``, replica 0)."""
        return cls(np.array([initial_state(p) for p in params]).reshape(-1, N_STATE),
                   np.array([pack_parameters(p) for p in params]).reshape(-1, N_PARAMS),
                   np.array([p.rtol for p in params], dtype=float),
                   np.array([p.atol for p in params], dtype=float),
                   thermal.stream_keys(params, streams, replicas))


def run_batch(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings | None = None,
              workers: int | None = None, max_steps: int = 1_000_000,
              progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Summary rows (N, N_SUMMARY) of every body run from t = 0 to t_end.

    ``workers`` threads (default: every core this process may use);
    ``max_steps`` caps the steps of one body (status MAX_STEPS past it);
    ``progress(n_done)`` is called from this thread as blocks finish.
    """
    n_samples = sample_count(t_end, dt_out)
    g = (settings or DetectorSettings()).as_array()
    out = np.full((len(bodies), N_SUMMARY), np.nan)
    blocks = [(lo, min(lo + BLOCK, len(bodies))) for lo in range(0, len(bodies), BLOCK)]

    noisy = bodies.packed[:, P_NOISE] != 0.0   # T > 0: the stochastic path (.thermal)

    def work(block: tuple[int, int]) -> int:
        lo, hi = block
        if not noisy[lo:hi].any():
            run_block(bodies.y0[lo:hi], bodies.packed[lo:hi], bodies.rtol[lo:hi], bodies.atol[lo:hi],
                      float(t_end), float(dt_out), n_samples, g, max_steps, out[lo:hi])
            return hi - lo
        quiet, loud = lo + np.flatnonzero(~noisy[lo:hi]), lo + np.flatnonzero(noisy[lo:hi])
        rows = np.full((hi - lo, N_SUMMARY), np.nan)
        run_block(bodies.y0[quiet], bodies.packed[quiet], bodies.rtol[quiet], bodies.atol[quiet],
                  float(t_end), float(dt_out), n_samples, g, max_steps, rows[:quiet.size])
        thermal.run_block(bodies.y0[loud], bodies.packed[loud], bodies.keys[loud], bodies.rtol[loud],
                          bodies.atol[loud], float(t_end), float(dt_out), n_samples, g, max_steps, rows[quiet.size:])
        out[quiet], out[loud] = rows[:quiet.size], rows[quiet.size:]
        return hi - lo

    n_threads = workers or default_workers()
    done = 0
    if n_threads == 1 or len(blocks) == 1:
        for block in blocks:
            done += work(block)
            if progress is not None:
                progress(done)
        return out
    with ThreadPoolExecutor(n_threads, thread_name_prefix="bodies") as pool:
        for count in pool.map(work, blocks):
            done += count
            if progress is not None:
                progress(done)
    return out


def default_workers() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
