"""One compiled DOP853 step, its dense output and its acceptance, for every driver.

A port of ``scipy.integrate.DOP853`` (step, error norm, step-size control,
7th-order dense output) specialised to :func:`.equations.rhs`. The pieces are
separate so that the single run, the node's incremental advances
(:mod:`.integrator`) and the batch (:mod:`.batch`) share one step
implementation and differ only in what they do with the accepted steps.

A :class:`Workspace`-like tuple of arrays (``new_workspace``) holds the
stages between the calls; it is allocated once per run, not per step.
"""

from __future__ import annotations

import enum

import numpy as np

from . import dop853_tables as tables
from ._compiled import inline_kernel, kernel
from .equations import quaternion_norm, rhs
from .layout import N_STATE, P_MOMENT_LIMIT, SHAPE_0

N_STAGES = tables.N_STAGES
N_EXTRA = tables.N_STAGES_EXTENDED - tables.N_STAGES - 1
A = np.ascontiguousarray(tables.A[:N_STAGES, :N_STAGES])
B = np.ascontiguousarray(tables.B)
E3 = np.ascontiguousarray(tables.E3)
E5 = np.ascontiguousarray(tables.E5)
D = np.ascontiguousarray(tables.D)
A_EXTRA = np.ascontiguousarray(tables.A[N_STAGES + 1:])
ERROR_EXPONENT = -1.0 / (tables.ERROR_ORDER + 1)
#: step-size controller (scipy's): safety factor and bounds of the change per step
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
#: rows of the stage matrix: the step's stages, the FSAL stage, the dense-output stages
N_K_ROWS = tables.N_STAGES_EXTENDED
#: rows of the dense-output coefficients F
N_DENSE = tables.INTERPOLATOR_POWER


class SolverStatus(enum.IntEnum):
    """Outcome of an advance (the compiled drivers return the int)."""

    OK = 0
    NONFINITE = 1
    STEP_TOO_SMALL = 2
    MOMENTS_UNBOUNDED = 3
    MAX_STEPS = 4


# module-level ints: numba folds them into the compiled code
OK, NONFINITE, STEP_TOO_SMALL, MOMENTS_UNBOUNDED, MAX_STEPS = (int(s) for s in SolverStatus)


def new_workspace() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scratch arrays of one run: stages K, y_new, a stage argument, its derivative, dense F."""
    return (np.empty((N_K_ROWS, N_STATE)), np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE),
            np.empty((N_DENSE, N_STATE)))


@kernel
def _rms(x: np.ndarray) -> float:  # pragma: no cover - compiled
    return np.sqrt(np.sum(x * x) / x.size)


@kernel
def initial_step(y: np.ndarray, f: np.ndarray, p: np.ndarray, interval: float,
                 rtol: float, atol: float) -> float:  # pragma: no cover - compiled
    """scipy's ``select_initial_step`` for an error estimator of order 7."""
    scale = atol + np.abs(y) * rtol
    d0 = _rms(y / scale)
    d1 = _rms(f / scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    f1 = np.empty_like(y)
    rhs(y + h0 * f, p, f1)
    d2 = _rms((f1 - f) / scale) / h0
    if not np.isfinite(d2):
        return h0  # the trial left the domain: start small, the step control takes over
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (tables.ERROR_ORDER + 1))
    return min(100 * h0, h1, interval)


@inline_kernel
def _combine(y, h, K, weights, rows, out):  # pragma: no cover - compiled
    """out = y + h Σ_{j < rows} weights[j] K[j]: a stage argument or the new state."""
    for k in range(y.size):
        acc = 0.0
        for j in range(rows):
            acc += K[j, k] * weights[j]
        out[k] = y[k] + h * acc


# The step is split where scipy splits it: error norm and step factor apart, the stages
# (scipy's rk_step) left in the step's loop. The stages as a function of their own cost
# simulate() 1.4 % more instructions (callgrind) and ≈ 6 % more time; as here (error_norm
# inlined at numba-IR level, step_factor inlined by LLVM) the count is unchanged.

@inline_kernel
def error_norm(y, y_new, K, h_abs, rtol, atol):  # pragma: no cover - compiled
    """The step's error estimate relative to the tolerances (scipy's ``DOP853._estimate_error_norm``):
    the 5th-order estimate corrected by the 3rd-order one, RMS over the components; < 1 passes."""
    n = y.size
    err5 = 0.0
    err3 = 0.0
    for k in range(n):
        sc = atol + max(abs(y[k]), abs(y_new[k])) * rtol
        e5 = 0.0
        e3 = 0.0
        for j in range(N_STAGES + 1):
            e5 += K[j, k] * E5[j]
            e3 += K[j, k] * E3[j]
        err5 += (e5 / sc) ** 2
        err3 += (e3 / sc) ** 2
    if err5 == 0.0 and err3 == 0.0:
        return 0.0
    return h_abs * err5 / np.sqrt((err5 + 0.01 * err3) * n)


@kernel
def step_factor(error, step_rejected):  # pragma: no cover - compiled
    """Factor of the next step size after an error estimate (scipy's DOP853 controller).

    Passed (error < 1): grow by SAFETY·error^(−1/8), at most MAX_FACTOR, and not at all
    right after a rejection. Failed: shrink, at most to MIN_FACTOR. A non-finite error
    (a stage left the domain: a zero inertia, an overflow) shrinks as for a large one.
    """
    if not np.isfinite(error):
        return MIN_FACTOR
    if error < 1.0:
        factor = MAX_FACTOR if error == 0.0 else min(MAX_FACTOR, SAFETY * error ** ERROR_EXPONENT)
        return min(1.0, factor) if step_rejected else factor
    return max(MIN_FACTOR, SAFETY * error ** ERROR_EXPONENT)


@kernel
def step(y, f, t, h_abs, t_bound, p, rtol, atol, K, y_new, arg, dy):  # pragma: no cover - compiled
    """Try steps from (t, y) until one is accepted (at most to ``t_bound``).

    On success ``y_new`` holds the new state and ``K`` its stages (row
    N_STAGES = f(y_new)). Returns (status, t_new, h, h_abs_next, nfev): status
    OK or STEP_TOO_SMALL; ``h`` is the step taken.
    """
    nfev = 0
    step_rejected = False
    while True:
        min_step = 10.0 * np.abs(np.nextafter(t, np.inf) - t)
        if not h_abs >= min_step:  # also catches a NaN step
            return STEP_TOO_SMALL, t, 0.0, h_abs, nfev
        t_new = min(t + h_abs, t_bound)
        h = t_new - t
        h_abs = abs(h)
        K[0, :] = f                   # the stages (scipy's rk_step); row N_STAGES is f(y_new)
        for s in range(1, N_STAGES):
            _combine(y, h, K, A[s], s, arg)
            rhs(arg, p, dy)
            K[s, :] = dy
        _combine(y, h, K, B, N_STAGES, y_new)
        rhs(y_new, p, dy)
        K[N_STAGES, :] = dy
        nfev += N_STAGES
        error = error_norm(y, y_new, K, h_abs, rtol, atol)
        factor = step_factor(error, step_rejected)
        if error < 1.0:
            return OK, t_new, h, h_abs * factor, nfev
        h_abs *= factor
        step_rejected = True


@kernel
def dense_prepare(y, y_new, h, p, K, F, arg, dy):  # pragma: no cover - compiled
    """Dense-output coefficients F of the accepted step y → y_new; returns nfev."""
    n = y.size
    for s in range(N_EXTRA):
        row = N_STAGES + 1 + s
        _combine(y, h, K, A_EXTRA[s], row, arg)
        rhs(arg, p, dy)
        K[row, :] = dy
    for k in range(n):
        delta = y_new[k] - y[k]
        F[0, k] = delta
        F[1, k] = h * K[0, k] - delta
        F[2, k] = 2.0 * delta - h * (K[N_STAGES, k] + K[0, k])
        for r in range(D.shape[0]):
            acc = 0.0
            for j in range(N_K_ROWS):
                acc += D[r, j] * K[j, k]
            F[3 + r, k] = h * acc
    return N_EXTRA


@kernel
def dense_eval(F, y, x, out):  # pragma: no cover - compiled
    """State at fraction ``x`` ∈ [0, 1] of the step (quaternion renormalised)."""
    n = y.size
    order = F.shape[0]
    for k in range(n):
        val = 0.0
        for i in range(order):
            val += F[order - 1 - i, k]
            if i % 2 == 0:
                val *= x
            else:
                val *= 1.0 - x
        out[k] = val + y[k]
    qn = quaternion_norm(out)
    for k in range(4):
        out[k] /= qn


@kernel
def accept(y, f, y_new, K, p):  # pragma: no cover - compiled
    """Move to y_new (|q| = 1 kept: the rhs scales exactly with |q|, so f follows).

    Returns OK, NONFINITE or MOMENTS_UNBOUNDED for the new state.
    """
    n = y.size
    qn = quaternion_norm(y_new)
    for k in range(n):
        y[k] = y_new[k]
        f[k] = K[N_STAGES, k]
    for k in range(4):
        y[k] /= qn
        f[k] /= qn
    for k in range(n):
        if not np.isfinite(y[k]):
            return NONFINITE
    for a in range(3):
        if y[SHAPE_0 + a] * y[SHAPE_0 + a] > p[P_MOMENT_LIMIT + a]:
            return MOMENTS_UNBOUNDED
    return OK


@kernel
def advance_sampled(y, f, t, h_abs, t_bound, t_stop, p, rtol, atol, sample_t, samples, i_sample,
                    i_stop, max_steps, K, y_new, arg, dy, F):  # pragma: no cover - compiled
    """Step from t until t ≥ t_stop (never past t_bound), filling samples by dense output.

    Also returns after the step that fills sample ``i_stop - 1`` (chunked
    bulk runs; the samples inside that step are all filled). ``y`` and ``f``
    are updated in place. Returns (status, t, h_abs, i_sample, nsteps, nfev).
    """
    nsteps = 0
    nfev = 0
    n_samples = sample_t.size
    while t < t_stop and i_sample < i_stop:
        if nsteps >= max_steps:
            return MAX_STEPS, t, h_abs, i_sample, nsteps, nfev
        status, t_new, h, h_next, evals = step(y, f, t, h_abs, t_bound, p, rtol, atol, K, y_new, arg, dy)
        nfev += evals
        if status != OK:
            return status, t, h_next, i_sample, nsteps, nfev
        nsteps += 1
        if i_sample < n_samples and sample_t[i_sample] <= t_new:
            nfev += dense_prepare(y, y_new, h, p, K, F, arg, dy)
            while i_sample < n_samples and sample_t[i_sample] <= t_new:
                dense_eval(F, y, (sample_t[i_sample] - t) / h, samples[i_sample])
                i_sample += 1
        status = accept(y, f, y_new, K, p)
        t = t_new
        h_abs = h_next
        if status != OK:
            return status, t, h_abs, i_sample, nsteps, nfev
    return OK, t, h_abs, i_sample, nsteps, nfev
