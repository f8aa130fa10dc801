"""Adaptive Dormand–Prince 8(5,3) integrator with dense output, compiled.

A port of the step, error control and dense output of
``scipy.integrate.DOP853`` (Hairer, Nørsett & Wanner), using scipy's own
coefficient tables, specialised to :func:`equations.rhs`. The Python
:class:`Integrator` holds the solver state between calls, so it serves both
ways the project needs:

* bulk: one :meth:`Integrator.advance` to t_end with output times sampled by
  dense output (the steps are not cut at the samples);
* incremental: many short advances (the ROS node's ticks), each ending exactly
  on its target, with d/γ/Σ changed in between without a restart.

The solver contract follows ``scipy.integrate._ivp``: ``t``, ``y``, a step
size carried between calls, ``nfev``/``nsteps`` counters and a status.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
from scipy.integrate._ivp import dop853_coefficients as _dop

from .equations import N_STATE, P_MOMENT_LIMIT, initial_state, moment_bound, pack_parameters, rhs
from .parameters import SimParameters

_N_STAGES = _dop.N_STAGES
_A = np.ascontiguousarray(_dop.A[:_N_STAGES, :_N_STAGES])
_B = np.ascontiguousarray(_dop.B)
_C = np.ascontiguousarray(_dop.C[:_N_STAGES])
_E3 = np.ascontiguousarray(_dop.E3)
_E5 = np.ascontiguousarray(_dop.E5)
_D = np.ascontiguousarray(_dop.D)
_A_EXTRA = np.ascontiguousarray(_dop.A[_N_STAGES + 1:])
_C_EXTRA = np.ascontiguousarray(_dop.C[_N_STAGES + 1:])

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_STEP_TOO_SMALL = 2
STATUS_MOMENTS_UNBOUNDED = 3
STATUS_MAX_STEPS = 4


class BlowUpError(RuntimeError):
    """The solution left the physical domain; ``reason`` says how, ``t`` when."""

    def __init__(self, reason: str, t: float, samples: np.ndarray | None = None) -> None:
        self.reason = reason
        self.t = t
        #: the samples of the failed advance that precede the failure
        self.samples = np.empty((0, N_STATE)) if samples is None else samples
        super().__init__(f"simulation blew up at t = {t:.6g}: {reason}")


@numba.njit(cache=True)
def _rms(x: np.ndarray) -> float:  # pragma: no cover - compiled
    return np.sqrt(np.sum(x * x) / x.size)


@numba.njit(cache=True)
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
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    return min(100 * h0, h1, interval)


@numba.njit(cache=True)
def _advance(y, f, t, h_abs, t_bound, t_stop, p, rtol, atol, sample_t, samples, i_sample,
             i_stop, max_steps, A, B, C, E3, E5, D, A_EXTRA, C_EXTRA):  # pragma: no cover - compiled
    """Step from t until t ≥ t_stop (never past t_bound), filling samples.

    Also returns after the step that fills sample ``i_stop - 1`` (chunked
    bulk runs; the samples inside that step are all filled).

    ``y`` and ``f`` are updated in place. Returns
    (status, t, h_abs, i_sample, nsteps, nfev).
    """
    n = y.size
    n_stages = B.size
    K = np.empty((n_stages + 1 + A_EXTRA.shape[0], n))
    y_new = np.empty(n)
    dy = np.empty(n)
    tmp = np.empty(n)
    F = np.empty((7, n))
    nsteps = 0
    nfev = 0
    n_samples = sample_t.size
    lim0, lim1, lim2 = p[16], p[17], p[18]
    while t < t_stop and i_sample < i_stop:
        if nsteps >= max_steps:
            return STATUS_MAX_STEPS, t, h_abs, i_sample, nsteps, nfev
        step_rejected = False
        while True:
            min_step = 10.0 * np.abs(np.nextafter(t, np.inf) - t)
            if not h_abs >= min_step:  # also catches a NaN step
                return STATUS_STEP_TOO_SMALL, t, h_abs, i_sample, nsteps, nfev
            t_new = t + h_abs
            if t_new > t_bound:
                t_new = t_bound
            h = t_new - t
            h_abs = abs(h)
            # Runge–Kutta stages
            K[0, :] = f
            for s in range(1, n_stages):
                for k in range(n):
                    acc = 0.0
                    for j in range(s):
                        acc += K[j, k] * A[s, j]
                    tmp[k] = y[k] + h * acc
                rhs(tmp, p, dy)
                K[s, :] = dy
            for k in range(n):
                acc = 0.0
                for j in range(n_stages):
                    acc += K[j, k] * B[j]
                y_new[k] = y[k] + h * acc
            rhs(y_new, p, dy)
            K[n_stages, :] = dy
            nfev += n_stages
            # error estimate (scipy's DOP853._estimate_error_norm)
            err5 = 0.0
            err3 = 0.0
            for k in range(n):
                sc = atol + max(abs(y[k]), abs(y_new[k])) * rtol
                e5 = 0.0
                e3 = 0.0
                for j in range(n_stages + 1):
                    e5 += K[j, k] * E5[j]
                    e3 += K[j, k] * E3[j]
                err5 += (e5 / sc) ** 2
                err3 += (e3 / sc) ** 2
            if err5 == 0.0 and err3 == 0.0:
                error_norm = 0.0
            else:
                error_norm = h_abs * err5 / np.sqrt((err5 + 0.01 * err3) * n)
            if not np.isfinite(error_norm):
                # a stage left the domain: shrink the step, as for a large error
                h_abs *= 0.2
                step_rejected = True
                continue
            if error_norm < 1.0:
                if error_norm == 0.0:
                    factor = 10.0
                else:
                    factor = min(10.0, 0.9 * error_norm ** (-1.0 / 8.0))
                if step_rejected:
                    factor = min(1.0, factor)
                h_abs_next = h_abs * factor
                break
            h_abs *= max(0.2, 0.9 * error_norm ** (-1.0 / 8.0))
            step_rejected = True
        nsteps += 1
        # dense output for the samples inside (t, t_new]
        if i_sample < n_samples and sample_t[i_sample] <= t_new:
            for s in range(A_EXTRA.shape[0]):
                row = n_stages + 1 + s
                for k in range(n):
                    acc = 0.0
                    for j in range(row):
                        acc += K[j, k] * A_EXTRA[s, j]
                    tmp[k] = y[k] + h * acc
                rhs(tmp, p, dy)
                K[row, :] = dy
            nfev += A_EXTRA.shape[0]
            for k in range(n):
                delta = y_new[k] - y[k]
                F[0, k] = delta
                F[1, k] = h * K[0, k] - delta
                F[2, k] = 2.0 * delta - h * (K[n_stages, k] + K[0, k])
                for r in range(4):
                    acc = 0.0
                    for j in range(K.shape[0]):
                        acc += D[r, j] * K[j, k]
                    F[3 + r, k] = h * acc
            while i_sample < n_samples and sample_t[i_sample] <= t_new:
                x = (sample_t[i_sample] - t) / h
                for k in range(n):
                    val = 0.0
                    for i in range(7):
                        val += F[6 - i, k]
                        if i % 2 == 0:
                            val *= x
                        else:
                            val *= 1.0 - x
                    samples[i_sample, k] = val + y[k]
                qn = np.sqrt(samples[i_sample, 0] ** 2 + samples[i_sample, 1] ** 2
                             + samples[i_sample, 2] ** 2 + samples[i_sample, 3] ** 2)
                for k in range(4):
                    samples[i_sample, k] /= qn
                i_sample += 1
        # accept; keep |q| = 1 (the rhs scales exactly with |q|, so f follows)
        qn = np.sqrt(y_new[0] ** 2 + y_new[1] ** 2 + y_new[2] ** 2 + y_new[3] ** 2)
        for k in range(n):
            y[k] = y_new[k]
            f[k] = K[n_stages, k]
        for k in range(4):
            y[k] /= qn
            f[k] /= qn
        t = t_new
        h_abs = h_abs_next
        finite = True
        for k in range(n):
            if not np.isfinite(y[k]):
                finite = False
        if not finite:
            return STATUS_NONFINITE, t, h_abs, i_sample, nsteps, nfev
        if y[4] * y[4] > lim0 or y[5] * y[5] > lim1 or y[6] * y[6] > lim2:
            return STATUS_MOMENTS_UNBOUNDED, t, h_abs, i_sample, nsteps, nfev
    return STATUS_OK, t, h_abs, i_sample, nsteps, nfev


@dataclasses.dataclass
class SolverStats:
    """Work counters, as in scipy's OdeResult."""

    nsteps: int = 0
    nfev: int = 0


class Integrator:
    """Solver state for one run: advance it in bulk or tick by tick.

    >>> integ = Integrator(SimParameters())
    >>> integ.advance(10.0)   # doctest: +SKIP
    """

    #: upper bound on steps in one advance, a guard against a stalled solver
    max_steps: int = 1_000_000

    def __init__(self, params: SimParameters) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Back to t = 0 and the initial state of the current parameters."""
        self.t = 0.0
        self.y = initial_state(self.params)
        self._f = np.empty(N_STATE)
        self._load_parameters()
        self._h_abs = np.nan  # chosen on the first advance
        self.stats = SolverStats()
        self.failure: BlowUpError | None = None

    def set_parameters(self, params: SimParameters) -> None:
        """Take d, γ and Σ of ``params`` from the next step on (the state is kept).

        Everything else (model, body, S, initial state, tolerances) stays as it
        is until a new Integrator is made: those define the run, not its course.
        """
        self.params = dataclasses.replace(self.params, d=params.d, gamma=params.gamma, sigma=params.sigma)
        self._load_parameters()

    def _load_parameters(self) -> None:
        self._p = pack_parameters(self.params)
        self._p[P_MOMENT_LIMIT:P_MOMENT_LIMIT + 3] = moment_bound(self.params, self.y)
        rhs(self.y, self._p, self._f)

    def advance(self, t_end: float, sample_times: np.ndarray | None = None) -> np.ndarray:
        """Integrate to exactly ``t_end``; return the states at ``sample_times``.

        ``sample_times`` must be sorted and within [t, t_end]; samples are
        interpolated by dense output, the steps are not cut at them. Raises
        :class:`BlowUpError` (carrying the samples before the failure) and
        keeps the state at the failure.
        """
        times = np.empty(0) if sample_times is None else np.ascontiguousarray(sample_times, float)
        samples = np.empty((times.size, N_STATE))
        done = self.fill_samples(times, samples, 0, times.size, t_end)
        return samples[:done]

    def fill_samples(self, times: np.ndarray, samples: np.ndarray, start: int, stop: int,
                     t_final: float) -> int:
        """Step toward ``t_final`` until samples[start:stop] are filled.

        The last step may fill samples beyond ``stop`` (it is not cut); the
        count of filled samples is returned, so a bulk run split into chunks
        takes exactly the steps of one call. Ends exactly on ``t_final``.
        """
        if self.failure is not None:
            raise BlowUpError(self.failure.reason, self.failure.t)
        i0 = start
        while i0 < times.size and times[i0] <= self.t:
            samples[i0] = self.y
            i0 += 1
        last_chunk = stop >= times.size
        if not last_chunk and i0 >= stop:
            return i0
        if np.isnan(self._h_abs):
            interval = max(t_final - self.t, 1e-12)
            self._h_abs = initial_step(self.y, self._f, self._p, interval,
                                       self.params.rtol, self.params.atol)
        t_stop, i_stop = (t_final, times.size + 1) if last_chunk else (np.inf, stop)
        status, t, h_abs, i_done, nsteps, nfev = _advance(
            self.y, self._f, self.t, self._h_abs, t_final, t_stop, self._p,
            self.params.rtol, self.params.atol, times, samples, i0, i_stop,
            self.max_steps, _A, _B, _C, _E3, _E5, _D, _A_EXTRA, _C_EXTRA,
        )
        self.t, self._h_abs = t, h_abs
        self.stats.nsteps += nsteps
        self.stats.nfev += nfev
        if status != STATUS_OK:
            self.failure = BlowUpError(_REASONS[status](self), t, samples[start:i_done])
            raise self.failure
        return i_done

    @property
    def packed_parameters(self) -> np.ndarray:
        """The parameter vector the compiled kernels read (do not modify)."""
        return self._p


_REASONS = {
    STATUS_NONFINITE: lambda s: "the state became non-finite",
    STATUS_STEP_TOO_SMALL: lambda s: "the step size fell below round-off (stiff or singular state)",
    STATUS_MOMENTS_UNBOUNDED: lambda s: (
        "central moments grow without bound (M = "
        + np.array2string(s.y[4:7] ** 2, precision=4)
        + ", more than 1000× the largest rest moment): the body is too soft "
        "(2ΣΩ² ≳ 1) to have an elastic equilibrium at this spin"
    ),
    STATUS_MAX_STEPS: lambda s: f"more than {s.max_steps} steps in one advance",
}
