"""Solver state of one run, advanced in bulk or tick by tick.

The compiled DOP853 step is in :mod:`.dop853` and the driver loop in
:mod:`.lanes`; the run is one lane of a one-lane workspace, which keeps the
state between calls, so it serves both ways the project needs:

* bulk: one :meth:`Integrator.advance` to t_end with output times sampled by
  dense output (the steps are not cut at the samples);
* incremental: many short advances (the ROS node's ticks), each ending exactly
  on its target, with d/γ/Σ (and T) changed in between without a restart.

At T > 0 (``params.thermal_noise``) the same calls take the stochastic path
(:class:`.thermal.ThermalPath`): fixed steps of at most ``sde_dt`` that land
exactly on each sample time and on t_end; the random stream restarts at
:meth:`Integrator.reset` from the parameters' seed.

The solver contract follows ``scipy.integrate``'s OdeSolver: ``t``, ``y``, a
step size carried between calls, ``nfev``/``nsteps`` counters and a status.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .dop853 import SolverStatus
from .equations import apply_moment_bound, initial_state, pack_parameters, rhs
from .lanes import Lanes
from .layout import N_STATE, P_NOISE, SHAPE
from .parameters import SimParameters
from .thermal import ThermalPath
from .trajectory import Trajectory


class BlowUpError(RuntimeError):
    """The run stopped early; ``reason`` says how, ``t`` when, ``status`` which way.

    ``status`` MAX_STEPS is the step limit, not a blow-up of the solution.
    """

    def __init__(self, reason: str, t: float, samples: np.ndarray | None = None,
                 status: SolverStatus = SolverStatus.NONFINITE) -> None:
        self.reason = reason
        self.t = t
        self.status = status
        #: the samples of the failed advance that precede the failure
        self.samples = np.empty((0, N_STATE)) if samples is None else samples
        super().__init__(f"simulation blew up at t = {t:.6g}: {reason}")


@dataclasses.dataclass
class SolverStats:
    """Work counters, as in scipy's OdeResult."""

    nsteps: int = 0
    nfev: int = 0
    #: stochastic steps whose drift the energy check sent to DOP853 (T > 0)
    fallbacks: int = 0


class Integrator:
    """Solver state for one run: advance it in bulk or tick by tick.

    >>> integ = Integrator(SimParameters())
    >>> integ.advance(10.0)   # doctest: +SKIP
    """

    #: upper bound on steps in one advance, a guard against a stalled solver
    max_steps: int = 1_000_000

    def __init__(self, params: SimParameters, stream: tuple[int, int] = (0, 0)) -> None:
        self.params = params
        #: (stream, replica) of the random numbers at T > 0 (.rng: with the seed, they name the path)
        self.stream = stream
        self.reset()

    def reset(self) -> None:
        """Back to t = 0 and the initial state of the current parameters."""
        self._lanes = Lanes(1)
        self._work = work = self._lanes.work
        work.y[:] = initial_state(self.params)
        work.rtm[:] = self.params.rtol
        work.atm[:] = self.params.atol
        work.body[0] = 0          # the lane holds this run from now on
        work.h_abs[0] = np.nan    # chosen on the first advance
        self._lane_counts = (0, 0)   # the lane's nsteps, nfev already in stats
        self.thermal = ThermalPath(self.params, self.stream)
        self._load_parameters()
        self.stats = SolverStats()
        self.failure: BlowUpError | None = None

    @property
    def t(self) -> float:
        """Time of the current state."""
        return float(self._work.t[0])

    @t.setter
    def t(self, value: float) -> None:
        self._work.t[0] = value

    @property
    def y(self) -> np.ndarray:
        """The current state (the solver's own array: updated in place by every advance)."""
        return self._work.y

    def set_parameters(self, params: SimParameters) -> None:
        """Take d, γ, Σ and the temperature of ``params`` from the next step on (the state is kept).

        A new temperature of an adiabatic body sets its thermal energy ℰ = C·T at once.
        Everything else of ``params`` (model, body, S, initial state, tolerances, thermal
        mode, C, seed, sde_dt) is not taken: those define the run, not its course; a new
        Integrator takes them (:meth:`reset` starts the current run again).
        """
        self.params = continued(self.params, params)
        self._load_parameters()

    def _load_parameters(self) -> None:
        work = self._work
        work.p[:] = pack_parameters(self.params)
        apply_moment_bound(work.y, work.p)
        rhs(work.y, work.p, work.K[0])   # f(y) of the new parameters: the next step's first stage
        self.thermal.load(self.params, work.y, work.p)

    @property
    def packed(self) -> np.ndarray:
        """The packed parameters the solver uses now (equations.pack_parameters, moment bound set)."""
        return self._work.p

    @property
    def temperature(self) -> float:
        """T now: the bath's, or the adiabatic body's ℰ/C (it heats while it aligns)."""
        return self.thermal.temperature(self._work.p)

    def advance(self, t_end: float, sample_times: np.ndarray | None = None) -> np.ndarray:
        """Integrate to exactly ``t_end``; return the states at ``sample_times``.

        ``sample_times`` must be sorted and within [t, t_end]; samples are
        interpolated by dense output, the steps are not cut at them. Raises
        :class:`BlowUpError` (carrying the samples before the failure) and
        keeps the state at the failure.
        """
        if sample_times is None:
            self.fill_samples(_NO_TIMES, _NO_SAMPLES, 0, 0, t_end)
            return _NO_SAMPLES
        times = np.ascontiguousarray(sample_times, float)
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
            raise BlowUpError(self.failure.reason, self.failure.t, status=self.failure.status)
        if self._work.p[P_NOISE] != 0.0:
            status, done = self.thermal.fill_samples(self, times, samples, start, stop, t_final)
            if status != SolverStatus.OK:
                self.failure = BlowUpError(failure_reason(SolverStatus(status), self.y, self.max_steps), self.t,
                                           samples[start:done, :N_STATE], SolverStatus(status))
                raise self.failure
            return done
        # the last chunk runs to t_final; an earlier one stops after the step that fills sample stop - 1
        i_stop = times.size + 1 if stop >= times.size else stop
        status, i_done, nsteps, nfev = self._lanes.advance_single(
            float(t_final), times, samples, start, i_stop, self.max_steps)
        # the lane counts its steps since reset; the thermal path adds its own to stats
        self.stats.nsteps += int(nsteps) - self._lane_counts[0]
        self.stats.nfev += int(nfev) - self._lane_counts[1]
        self._lane_counts = (int(nsteps), int(nfev))
        if status != SolverStatus.OK:
            reason = SolverStatus(status)
            self.failure = BlowUpError(failure_reason(reason, self.y, self.max_steps), self.t,
                                       samples[start:i_done], reason)
            raise self.failure
        return i_done

    def current(self) -> Trajectory:
        """The state now as a one-sample trajectory (for publishing it)."""
        return Trajectory(np.array([self.t]), self.y[None, :], self.params, self._work.p.copy(),
                          sampled_temperature=np.array([self.temperature]))


def continued(current: SimParameters, new: SimParameters) -> SimParameters:
    """The parameters a run under ``current`` goes on with after :meth:`Integrator.set_parameters` of ``new``:
    d, γ, Σ and T of ``new``, the rest of ``current`` (validated: ParameterError if they do not go together,
    e.g. S = 0 at T = 0)."""
    return dataclasses.replace(current, d=new.d, gamma=new.gamma, sigma=new.sigma, temperature=new.temperature)


#: what an advance without sample times passes and returns (empty: nothing is ever written to them)
_NO_TIMES = np.empty(0)
_NO_SAMPLES = np.empty((0, N_STATE))


def failure_reason(status: SolverStatus, y: np.ndarray | None, max_steps: int | None) -> str:
    """The text of a non-OK solver status at state ``y`` (None: without the state's numbers)."""
    if status == SolverStatus.NONFINITE:
        return "the state became non-finite"
    if status == SolverStatus.STEP_TOO_SMALL:
        return "the step size fell below round-off (stiff or singular state)"
    if status == SolverStatus.MOMENTS_UNBOUNDED:
        shown = "" if y is None else " (M = " + np.array2string(y[SHAPE] ** 2, precision=4) + ")"
        return (f"central moments left their energy bound{shown}, beyond M_rest + 2 sqrt(2 Sigma E_mech): "
                "the numerical solution ran away")
    if status == SolverStatus.MAX_STEPS:
        limit = "the" if max_steps is None else f"more than {max_steps}"
        return f"step limit reached: {limit} steps in one advance (not a blow-up)"
    return "ok"
