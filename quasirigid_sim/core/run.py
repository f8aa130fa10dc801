"""Bulk runs: t = 0..t_end sampled every dt_out, with the run's verdict."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .analysis import DetectorSettings, RunSummary, analyse
from .integrator import BlowUpError, Integrator, SolverStats
from .layout import N_STATE, N_THERMAL_STATE
from .parameters import ParameterError, SimParameters
from .trajectory import Trajectory

#: samples per chunk of a bulk run (between progress reports)
CHUNK_SAMPLES = 2000
#: most samples a stored run may hold (12 doubles each: ~1 GB); sweeps keep none and have no limit
MAX_STORED_SAMPLES = 10_000_000


@dataclasses.dataclass
class RunResult:
    """A sampled run; ``blow_up`` is set when it stopped early."""

    trajectory: Trajectory
    blow_up: BlowUpError | None
    stats: SolverStats

    def summary(self, settings: DetectorSettings | None = None) -> RunSummary:
        """Verdict, flips and relaxation of this run."""
        failure = self.blow_up
        return analyse(self.trajectory, settings, failure.reason if failure else None,
                       failure.status if failure else None, self.stats.nsteps, self.stats.nfev,
                       self.stats.fallbacks)


def sample_count(t_end: float, dt_out: float) -> int:
    """Number of samples of a run: multiples of dt_out from 0 to t_end inclusive."""
    if not np.isfinite(t_end) or t_end <= 0:
        raise ParameterError("t_end", t_end, "a finite number > 0")
    if not np.isfinite(dt_out) or not 0 < dt_out <= t_end:
        raise ParameterError("dt_out", dt_out, f"a finite number in (0, t_end = {t_end:g}]")
    return int(np.floor(t_end / dt_out * (1 + 1e-12) + 1e-9)) + 1


def check_stored_run(t_end: float, dt_out: float) -> int:
    """Sample count of a stored run, or ParameterError if it would exceed MAX_STORED_SAMPLES."""
    n = sample_count(t_end, dt_out)
    if n > MAX_STORED_SAMPLES:
        raise ParameterError("dt_out", dt_out, f"≥ t_end / {MAX_STORED_SAMPLES:.0e} = "
                             f"{t_end / MAX_STORED_SAMPLES:.3g}: a stored run holds at most "
                             f"{MAX_STORED_SAMPLES:,} samples (sweeps store none)")
    return n


def sample_times(t_end: float, dt_out: float) -> np.ndarray:
    """Multiples of dt_out from 0 to t_end inclusive (t_end included if a multiple).

    The one home of the sample schedule: single runs, the batch and sweeps all sample at
    these times (the driver of :mod:`.lanes` reads this array).
    """
    # k·dt_out can round past t_end (3 × 0.1 > 0.3): clip, or it is never reached
    return np.minimum(dt_out * np.arange(sample_count(t_end, dt_out)), t_end)


def simulate(params: SimParameters, t_end: float, dt_out: float,
             progress: Callable[[float], None] | None = None, stream: tuple[int, int] = (0, 0)) -> RunResult:
    """Integrate from t = 0 to t_end; sample every dt_out by dense output.

    The steps do not depend on ``progress`` or on chunking: the run is the
    same as one solver call to t_end. A blow-up ends the run early and is
    returned in :attr:`RunResult.blow_up` with the samples reached so far.
    At T > 0 the stochastic path lands on every sample (steps ≤ sde_dt);
    ``stream`` = (stream, replica) picks its random numbers (a batch's body
    ``k`` is stream k: the same path).
    """
    check_stored_run(t_end, dt_out)
    times = sample_times(t_end, dt_out)
    noise = params.thermal_noise
    samples = np.empty((times.size, N_THERMAL_STATE if noise else N_STATE))   # T in the last column
    integ = Integrator(params, stream)
    failure: BlowUpError | None = None
    done = 0
    try:
        while done < times.size:
            before = done
            done = integ.fill_samples(times, samples, done, min(done + CHUNK_SAMPLES, times.size),
                                      float(t_end))
            if done == before:
                raise RuntimeError(f"no progress at t = {integ.t!r} (sample {times[done]!r})")
            if progress is not None:
                progress(float(times[done - 1]))
    except BlowUpError as err:
        failure = err
        done += err.samples.shape[0]
    t, y = times[:done], samples[:done]
    if noise:
        return RunResult(Trajectory(t, y[:, :N_STATE], params, sampled_temperature=y[:, N_STATE].copy()),
                         failure, integ.stats)
    return RunResult(Trajectory(t, y, params), failure, integ.stats)

