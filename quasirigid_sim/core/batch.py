"""Many independent bodies at once: compiled, on SIMD lanes, on every core, summaries only.

Each body has its own parameters, initial state and adaptive DOP853 step
control (the same :mod:`.dop853` step and :mod:`.lanes` driver loop as a single
run), is sampled every ``dt_out`` by dense output exactly as :func:`.run.simulate`
samples it, and is summarised on the fly by :mod:`.summary` — no trajectory is
kept, so the memory per body does not depend on t_end. A body's row does not
depend on the lanes, the threads, the order or its neighbours: bit for bit the
row of a run on its own.

Lanes: each thread advances S bodies in lockstep across the vector lanes
(:func:`.lanes.lane_count`: 8 with AVX-512, 4 with AVX2; ``lanes`` or
$QUASIRIGID_LANES override it), and a lane whose body finishes takes the next
body. The bodies are handed out dearest first (:func:`cost_order`), so that the
lanes run similar bodies side by side and the cheap ones fill the final drain.

Parallelism: threads over the ``nogil`` driver, each taking the next small block
of bodies into its lanes (mid-flight: the lanes keep their bodies between
blocks). Why not numba ``prange``: the cost per body varies by 10× and more (a
relaxed body, a stiff one, a step-limited one), and ``prange`` splits the range
statically; numba's default threading layer also aborts when a parallel function
is entered from several threads at once, which is how Dask workers run tasks. A
thread pool hands out blocks dynamically and is safe inside a Dask worker.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from . import thermal
from ._compiled import default_workers
from .equations import initial_state, pack_parameters
from .lanes import STAT_FINISHED, Lanes, lane_count
from .layout import N_PARAMS, N_STATE, N_SUMMARY, P_GAMMA, P_NOISE, P_REST, P_S, P_SDE_DT, REPLICA_LIMIT
from .parameters import SimParameters
from .run import sample_count, sample_times
from .summary import DetectorSettings

#: most bodies per block handed to a thread's lanes
BLOCK = 64
#: at least this many blocks per thread (small batches: every thread gets work)
BLOCKS_PER_THREAD = 4


#: the default bound on one body's steps (a guard against a stalled run: status MAX_STEPS)
STEP_LIMIT = 1_000_000


class Bodies:
    """Initial states and packed parameters of N bodies, ready for :func:`run_batch`.

    ``keys`` (N, 4) name each body's random stream at T > 0 (:func:`.thermal.stream_keys`:
    seed, stream, replica); default seed 0, stream = the body's index, replica 0. A sweep
    passes the global point index as the stream, so that a path does not depend on how
    the points are chunked.
    """

    #: the arrays, each with a row per body, in the constructor's order
    ARRAYS = ("y0", "packed", "rtol", "atol", "keys")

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
        # the random streams read 32 bits of each key word, 16 of the replica's (rng.stream_key_rows)
        if n and ((self.keys[:, :3] >> 32).any() or self.keys[:, 3].max() >= REPLICA_LIMIT):
            raise ValueError(f"Bodies: keys outside (seed low, seed high, stream) < 2^32, replica < {REPLICA_LIMIT}")

    def __len__(self) -> int:
        return self.y0.shape[0]

    def subset(self, index: np.ndarray) -> Bodies:
        """The bodies ``index`` (their random streams kept)."""
        return Bodies(**{name: getattr(self, name)[index] for name in self.ARRAYS})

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


def cost_order(bodies: Bodies) -> np.ndarray:
    """Body indices by expected cost, dearest first.

    The steps of a run scale with its fastest rotation rate |S|/I₃ (at rest) and fall
    with the friction γ (on issue 15's set, nfev against γ correlates at −0.89); the
    order only speeds the lanes up, it does not change a row.
    """
    rest = bodies.packed[:, P_REST:P_REST + 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.linalg.norm(bodies.packed[:, P_S:P_S + 3], axis=1) / (4.0 * (rest.sum(axis=1) - rest.max(axis=1)))
        cost = np.log(rate) - 3.0 * bodies.packed[:, P_GAMMA:P_GAMMA + 3].mean(axis=1)
    return np.argsort(-np.nan_to_num(cost, nan=np.inf), kind="stable")


def run_batch(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings | None = None,
              workers: int | None = None, max_steps: int = STEP_LIMIT,
              progress: Callable[[int], None] | None = None, lanes: int | None = None) -> np.ndarray:
    """Summary rows (N, N_SUMMARY) of every body run from t = 0 to t_end.

    ``workers`` threads (default: every core this process may use);
    ``max_steps`` caps the steps of one body (status MAX_STEPS past it);
    ``progress(n_done)`` is called from this thread as bodies finish;
    ``lanes`` bodies per thread in lockstep (default :func:`.lanes.lane_count`).
    Bodies at T > 0 take the stochastic path (:class:`.thermal.ThermalLanes`, on lanes too),
    after the deterministic ones.
    """
    noisy = bodies.packed[:, P_NOISE] != 0.0
    if not noisy.any():
        return run_lanes(bodies, t_end, dt_out, settings, workers, max_steps, progress, lanes)
    quiet, loud = np.flatnonzero(~noisy), np.flatnonzero(noisy)
    out = np.full((len(bodies), N_SUMMARY), np.nan)
    out[quiet] = run_lanes(bodies.subset(quiet), t_end, dt_out, settings, workers, max_steps, progress, lanes)
    offset = (lambda done: progress(quiet.size + done)) if progress is not None else None
    out[loud] = run_thermal_lanes(bodies.subset(loud), t_end, dt_out, settings, workers, max_steps, offset, lanes)
    return out


def run_thermal_lanes(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings | None = None,
                      workers: int | None = None, max_steps: int = STEP_LIMIT,
                      progress: Callable[[int], None] | None = None, lanes: int | None = None) -> np.ndarray:
    """:func:`run_batch` of bodies that all have thermal noise, on the thermal lanes (:mod:`.thermal`).

    Dearest first: the bodies with the smallest step (the most steps) start first.
    """
    times = sample_times(t_end, dt_out)
    g = (settings or DetectorSettings()).as_array()
    out = np.full((len(bodies), N_SUMMARY), np.nan)
    args = (bodies.y0, bodies.packed, bodies.keys, bodies.rtol, bodies.atol)

    def advance(work: thermal.ThermalLanes, queue: np.ndarray, drain: bool) -> None:
        work.advance_batch(*args, queue, times, g, max_steps, out, drain)

    _scheduled(np.argsort(bodies.packed[:, P_SDE_DT], kind="stable"), lane_count(lanes), workers,
               lambda count: thermal.ThermalLanes(count, g.size), advance, lambda w: int(w.finished[0]), progress)
    return out


def run_thermal_scalar(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings | None = None,
                       max_steps: int = STEP_LIMIT) -> np.ndarray:
    """The thermal rows one body after another on one thread (:func:`.thermal.run_block`, the scalar path
    the lanes reproduce bit for bit): the reference of the tests and benchmarks/bench_thermal.py."""
    out = np.full((len(bodies), N_SUMMARY), np.nan)
    thermal.run_block(bodies.y0, bodies.packed, bodies.keys, bodies.rtol, bodies.atol, float(t_end), float(dt_out),
                      sample_count(t_end, dt_out), (settings or DetectorSettings()).as_array(), max_steps, out)
    return out


def run_lanes(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings | None = None,
              workers: int | None = None, max_steps: int = STEP_LIMIT,
              progress: Callable[[int], None] | None = None, lanes: int | None = None,
              observe: bool = True) -> np.ndarray:
    """:func:`run_batch`; ``observe`` False evaluates the samples without observing them.

    That variant is for measuring where the time goes (benchmarks/bench_sweep.py): its
    rows hold the final state and the counts, not a summary.
    """
    times = sample_times(t_end, dt_out)
    g = (settings or DetectorSettings()).as_array()
    out = np.full((len(bodies), N_SUMMARY), np.nan)
    args = (bodies.y0, bodies.packed, bodies.rtol, bodies.atol)

    def advance(work: Lanes, queue: np.ndarray, drain: bool) -> None:
        work.advance_batch(*args, queue, float(t_end), times, g, max_steps, out, drain, observe)

    _scheduled(cost_order(bodies), lane_count(lanes), workers, lambda count: Lanes(count), advance,
               lambda w: int(w.work.stats[STAT_FINISHED]), progress)
    return out


def _scheduled(order: np.ndarray, count: int, workers: int | None, workspace: Callable[[int], Any],
               advance: Callable[[Any, np.ndarray, bool], None], finished: Callable[[Any], int],
               progress: Callable[[int], None] | None) -> None:
    """Run the bodies ``order`` on threads, each with a workspace of ``count`` lanes taking the next small
    block of bodies (``advance(workspace, queue, drain)``: the lanes keep their bodies between blocks, and
    drain them at the end); ``progress`` gets the sum of ``finished(workspace)`` from this thread."""
    if order.size == 0:
        return
    n_threads = max(1, min(workers or default_workers(), -(-order.size // count)))
    block = max(1, min(BLOCK, -(-order.size // (BLOCKS_PER_THREAD * n_threads))))
    blocks = iter([order[lo:lo + block] for lo in range(0, order.size, block)])
    lock = threading.Lock()
    workspaces = [workspace(count) for _ in range(n_threads)]
    reported = [0]

    def report() -> None:
        done = sum(finished(w) for w in workspaces)
        if progress is not None and done != reported[0]:
            reported[0] = done
            progress(done)

    stop = threading.Event()   # set when this thread leaves early (Ctrl-C): the others end after their block

    def work(lanes_: Any, after_block: Callable[[], None]) -> None:
        while not stop.is_set():
            with lock:
                queue = next(blocks, None)
            if queue is None:
                break
            advance(lanes_, queue, False)
            after_block()
        if not stop.is_set():
            advance(lanes_, order[:0], True)

    if n_threads == 1:
        work(workspaces[0], report)
    else:
        with ThreadPoolExecutor(n_threads - 1, thread_name_prefix="lanes") as pool:
            others = [pool.submit(work, w, lambda: None) for w in workspaces[1:]]
            try:
                work(workspaces[0], report)   # this thread is a worker too, and reports
                for future in others:
                    future.result()
            finally:
                stop.set()
    report()

