"""One compiled DOP853 step, error estimate and dense output, on SIMD lanes, for every driver.

A port of ``scipy.integrate.DOP853`` (step, error norm, step-size control,
7th-order dense output) specialised to :func:`.equations.rhs_lanes`. Each kernel
works on S bodies at once: flat arrays indexed ``[row·S + lane]`` (structure of
arrays, lane innermost), S a compile-time constant (``S = len(tag)``), so the loops
over ``m = row·S + lane`` vectorize across the lanes. Every lane has its own step
``h`` (``hm``: h per component), its own tolerances and its own accept/reject;
lanes a phase does not apply to compute with h = 0 and are not committed. One
state vector is the case S = 1: the single run, the node's ticks and the batch run
this one implementation, and the one driver loop of :mod:`.lanes`.

Bit identity with scipy's scalar algorithm as this module wrote it before the
lanes: every lane performs the same IEEE operations in the same order (the same
expressions, sums in the same order with the zero coefficients kept). No fastmath:
LLVM neither reassociates nor contracts a·b + c into an FMA, and packed vmulpd /
vaddpd / vdivpd / vsqrtpd round each lane exactly as their scalar forms; pow stays
a scalar libm call per lane.
"""

from __future__ import annotations

import enum

import numpy as np

from . import dop853_tables as tables
from ._compiled import inline_kernel, kernel
from .equations import lane_quaternion_norm, rhs_lanes
from .layout import N_STATE, P_MOMENT_LIMIT, SHAPE_0, SHAPE_RATE_0

N_STAGES = tables.N_STAGES
N_EXTRA = tables.N_STAGES_EXTENDED - tables.N_STAGES - 1
A = np.ascontiguousarray(tables.A[:N_STAGES, :N_STAGES])
B = np.ascontiguousarray(tables.B)
E3 = np.ascontiguousarray(tables.E3)
E5 = np.ascontiguousarray(tables.E5)
D = np.ascontiguousarray(tables.D)
A_EXTRA = np.ascontiguousarray(tables.A[N_STAGES + 1:])
ERROR_EXPONENT = -1.0 / (tables.ERROR_ORDER + 1)
#: exponent of the initial step's estimate (scipy's select_initial_step, error order 7)
INITIAL_EXPONENT = 1.0 / (tables.ERROR_ORDER + 1)
#: step-size controller (scipy's): safety factor and bounds of the change per step
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
#: rows of the stage matrix: the step's stages, the FSAL stage, the dense-output stages
N_K_ROWS = tables.N_STAGES_EXTENDED
#: rows of the dense-output coefficients F
N_DENSE = tables.INTERPOLATOR_POWER
#: a stage row that is free outside dense_prepare (the trial of initial_steps, a refill's f(y))
SCRATCH_ROW = N_K_ROWS - 1
#: components the rhs reads (q, r, v): a stage argument needs no more (the energies are outputs only)
N_ARG = SHAPE_RATE_0 + 3


class SolverStatus(enum.IntEnum):
    """Outcome of an advance (the compiled drivers return the int)."""

    OK = 0
    NONFINITE = 1
    STEP_TOO_SMALL = 2
    MOMENTS_UNBOUNDED = 3
    MAX_STEPS = 4


# module-level ints: numba folds them into the compiled code
OK, NONFINITE, STEP_TOO_SMALL, MOMENTS_UNBOUNDED, MAX_STEPS = (int(s) for s in SolverStatus)


@inline_kernel
def _combine(tag, L, y, hm, K, weights, rows, ncomp, out):  # pragma: no cover - compiled
    """out = y + h Σ_{j < rows} weights[j] K[j] on components < ncomp, summed in j order.

    A stage argument or the new state. Inlined at numba-IR level with a literal ``rows``:
    LLVM then unrolls the j sum and vectorizes the loop over m (with a runtime row count
    the sum stays scalar, 11× slower).
    """
    for m in range(ncomp * L):
        acc = 0.0
        for j in range(rows):
            acc += K[j, m] * weights[j]
        out[m] = y[m] + hm[m] * acc


@kernel
def stages(tag, L, y, hm, p, K, arg, y_new):  # pragma: no cover - compiled
    """scipy's rk_step for every lane: stages K[1..11], y_new and K[N_STAGES] = f(y_new).

    K row 0 holds f(y) already (first same as last). Written out stage by stage so that
    each sum has a literal row count (see _combine).
    """
    _combine(tag, L, y, hm, K, A[1], 1, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[1])
    _combine(tag, L, y, hm, K, A[2], 2, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[2])
    _combine(tag, L, y, hm, K, A[3], 3, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[3])
    _combine(tag, L, y, hm, K, A[4], 4, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[4])
    _combine(tag, L, y, hm, K, A[5], 5, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[5])
    _combine(tag, L, y, hm, K, A[6], 6, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[6])
    _combine(tag, L, y, hm, K, A[7], 7, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[7])
    _combine(tag, L, y, hm, K, A[8], 8, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[8])
    _combine(tag, L, y, hm, K, A[9], 9, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[9])
    _combine(tag, L, y, hm, K, A[10], 10, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[10])
    _combine(tag, L, y, hm, K, A[11], 11, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[11])
    _combine(tag, L, y, hm, K, B, N_STAGES, N_STATE, y_new)
    rhs_lanes(tag, L, y_new, p, K[N_STAGES])


@kernel
def error_norms(tag, L, y, y_new, K, rtm, atm, e5s, e3s, h_abs, err):  # pragma: no cover - compiled
    """The error estimate of every lane's step relative to its tolerances, into err.

    scipy's ``DOP853._estimate_error_norm``: the 5th-order estimate corrected by the
    3rd-order one, RMS over the components; < 1 passes. The terms are vectorized over
    the lanes (``e5s``, ``e3s``: scratch), then summed per lane in component order.
    """
    S = len(tag)
    for m in range(N_STATE * L):
        e5 = 0.0
        e3 = 0.0
        for j in range(N_STAGES + 1):
            e5 += K[j, m] * E5[j]
            e3 += K[j, m] * E3[j]
        sc = atm[m] + max(abs(y[m]), abs(y_new[m])) * rtm[m]
        e5s[m] = (e5 / sc) ** 2
        e3s[m] = (e3 / sc) ** 2
    for lane in range(L):
        err5 = 0.0
        err3 = 0.0
        for k in range(N_STATE):
            err5 += e5s[k * S + lane]
            err3 += e3s[k * S + lane]
        norm = h_abs[lane] * err5 / np.sqrt((err5 + 0.01 * err3) * N_STATE)
        err[lane] = 0.0 if (err5 == 0.0 and err3 == 0.0) else norm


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
def dense_prepare(tag, L, y, y_new, hm, p, K, F, arg, ncomp):  # pragma: no cover - compiled
    """Dense-output coefficients F (components < ncomp) of every lane's step y → y_new.

    Three more stages (N_EXTRA rhs evaluations per lane), then scipy's F. The batch asks
    only for the components its observer reads.
    """
    _combine(tag, L, y, hm, K, A_EXTRA[0], N_STAGES + 1, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[N_STAGES + 1])
    _combine(tag, L, y, hm, K, A_EXTRA[1], N_STAGES + 2, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[N_STAGES + 2])
    _combine(tag, L, y, hm, K, A_EXTRA[2], N_STAGES + 3, N_ARG, arg)
    rhs_lanes(tag, L, arg, p, K[N_STAGES + 3])
    for m in range(ncomp * L):
        h = hm[m]
        delta = y_new[m] - y[m]
        F[0, m] = delta
        F[1, m] = h * K[0, m] - delta
        F[2, m] = 2.0 * delta - h * (K[N_STAGES, m] + K[0, m])
    for r in range(N_DENSE - 3):
        # r outside the loop over m: the constant-length j sum is unrolled, the m loop vectorized
        for m in range(ncomp * L):
            acc = 0.0
            for j in range(N_K_ROWS):
                acc += D[r, j] * K[j, m]
            F[3 + r, m] = hm[m] * acc


@inline_kernel
def _dense_value(F, m, x):  # pragma: no cover - compiled
    """The dense-output polynomial of column m of F at fraction x (before + y)."""
    val = 0.0
    for i in range(N_DENSE):
        val += F[N_DENSE - 1 - i, m]
        if i % 2 == 0:
            val *= x
        else:
            val *= 1.0 - x
    return val


@inline_kernel
def _normalize_quaternion(out, S, j):  # pragma: no cover - compiled
    """Slot j's quaternion divided by its norm (a dense-output sample is a rotation)."""
    qn = lane_quaternion_norm(out, S, j)
    for k in range(4):
        out[k * S + j] /= qn


@kernel
def dense_eval(tag, L, F, y, xm, out, ncomp):  # pragma: no cover - compiled
    """The state at fraction x of every lane's step (xm: x per component), components < ncomp.

    One sample per lane, in slot l of ``out``; quaternion renormalised.
    """
    S = len(tag)
    for m in range(ncomp * L):
        out[m] = _dense_value(F, m, xm[m]) + y[m]
    for lane in range(L):
        _normalize_quaternion(out, S, lane)


@kernel
def dense_eval_points(tag, F, y, lane, xs, n, out, ncomp):  # pragma: no cover - compiled
    """n samples of lane l's step at fractions xs[:n], into slots j < n of ``out``.

    For a lane with more samples in one step than the others: vectorized over its samples.
    """
    S = len(tag)
    for k in range(ncomp):
        m = k * S + lane
        yk = y[m]
        for j in range(n):
            out[k * S + j] = _dense_value(F, m, xs[j]) + yk
    for j in range(n):
        _normalize_quaternion(out, S, j)


@kernel
def accept(tag, L, y, y_new, K, accepted, qn):  # pragma: no cover - compiled
    """Lanes with ``accepted`` move to y_new with |q| = 1 kept, and K row 0 = f(y_new).

    The rhs scales exactly with |q|, so dividing f's quaternion part by |q| gives f of
    the normalised state. ``qn``: scratch (S).
    """
    S = len(tag)
    for lane in range(L):
        qn[lane] = lane_quaternion_norm(y_new, S, lane)
    for k in range(4):
        for lane in range(L):
            m = k * S + lane
            take = accepted[lane] != 0
            y[m] = y_new[m] / qn[lane] if take else y[m]
            K[0, m] = K[N_STAGES, m] / qn[lane] if take else K[0, m]
    for k in range(4, N_STATE):
        for lane in range(L):
            m = k * S + lane
            take = accepted[lane] != 0
            y[m] = y_new[m] if take else y[m]
            K[0, m] = K[N_STAGES, m] if take else K[0, m]


@kernel
def state_status(y, p, S, lane):  # pragma: no cover - compiled
    """OK, NONFINITE or MOMENTS_UNBOUNDED for lane l's state (after an accepted step)."""
    for k in range(N_STATE):
        if not np.isfinite(y[k * S + lane]):
            return NONFINITE
    for a in range(3):
        r = y[(SHAPE_0 + a) * S + lane]
        if r * r > p[(P_MOMENT_LIMIT + a) * S + lane]:
            return MOMENTS_UNBOUNDED
    return OK


@kernel
def initial_steps(tag, L, y, K, arg, p, rtm, atm, t, t_end, fresh, scratch, h_abs):  # pragma: no cover
    """scipy's ``select_initial_step`` (error order 7) for the lanes with fresh[l], into h_abs.

    K row 0 holds f(y); the interval is max(t_end − t, 1e-12). The trial rhs runs on
    every lane (vectorized); ``scratch``: 2·S numbers.
    """
    S = len(tag)
    for lane in range(S):
        interval = max(t_end - t[lane], 1e-12)
        s0 = 0.0
        s1 = 0.0
        for k in range(N_STATE):
            m = k * S + lane
            scale = atm[m] + np.abs(y[m]) * rtm[m]
            u = y[m] / scale
            v = K[0, m] / scale
            s0 += u * u
            s1 += v * v
        d0 = np.sqrt(s0 / N_STATE)
        d1 = np.sqrt(s1 / N_STATE)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        h0 = min(h0, interval)
        scratch[lane], scratch[S + lane] = d1, h0
        for k in range(N_STATE):
            arg[k * S + lane] = y[k * S + lane] + h0 * K[0, k * S + lane]
    rhs_lanes(tag, L, arg, p, K[SCRATCH_ROW])
    for lane in range(S):
        if not fresh[lane]:
            continue
        interval = max(t_end - t[lane], 1e-12)
        d1, h0 = scratch[lane], scratch[S + lane]
        s2 = 0.0
        for k in range(N_STATE):
            m = k * S + lane
            scale = atm[m] + np.abs(y[m]) * rtm[m]
            u = (K[SCRATCH_ROW, m] - K[0, m]) / scale
            s2 += u * u
        d2 = np.sqrt(s2 / N_STATE) / h0
        if not np.isfinite(d2):
            h_abs[lane] = h0  # the trial left the domain: start small, the step control takes over
            continue
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** INITIAL_EXPONENT
        h_abs[lane] = min(100 * h0, h1, interval)
