"""The batched core: same numbers as one run, every verdict, the tail rate and its theory."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.integrate._ivp import dop853_coefficients as scipy_tables

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.core import dop853_tables
from quasirigid_sim.core import layout as L
from quasirigid_sim.core.analysis import linear_tail_rate
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.summary import DetectorSettings, TailFit, Verdict


def test_dop853_tables_are_scipys():
    for name in ("A", "B", "C", "E3", "E5", "D"):
        assert np.array_equal(getattr(dop853_tables, name), getattr(scipy_tables, name)), name
    assert dop853_tables.N_STAGES == scipy_tables.N_STAGES
    assert dop853_tables.N_STAGES_EXTENDED == scipy_tables.N_STAGES_EXTENDED
    assert dop853_tables.INTERPOLATOR_POWER == scipy_tables.INTERPOLATOR_POWER


def _random_parameters(rng: np.random.Generator, n: int) -> list[SimParameters]:
    out = []
    for k in range(n):
        sides = rng.uniform(0.5, 4.0, 3)
        out.append(SimParameters(
            model="euler" if k % 9 == 0 else "dissipative",
            d=rng.uniform(0, 0.4, 3) if k % 4 else rng.uniform(0, 0.4),
            gamma=rng.uniform(0, 0.5, 3), sigma=rng.uniform(0.01, 0.3, 3),
            rest_moments=np.sort(sides ** 2 / 12.0)[::-1] if k % 3 == 0 else [1 / 16, 1 / 4, 1.0],
            angular_momentum=rng.normal(size=3) * rng.uniform(1.0, 6.0),
            initial_rotvec=rng.normal(size=3) * rng.uniform(0.0, 3.0),
        ))
    return out


def test_batch_summaries_equal_simulate_and_analyse_on_random_points():
    params = _random_parameters(np.random.default_rng(2026), 240)
    rows = run_batch(Bodies.from_parameters(params), 40.0, 0.05)
    for p, row in zip(params, rows, strict=True):
        result = simulate(p, 40.0, 0.05)
        summary = result.summary()
        # bit for bit: the same step and observer code, on the lanes and in one run (t_end is a sample)
        assert np.array_equal(row, summary.row, equal_nan=True), (p, row - summary.row)
        # the Python EventDetector (an independent implementation) counts the same flips
        assert row[L.S_FLIPS] == len(summary.flip_times)
        if summary.flip_times:
            assert row[L.S_FIRST_FLIP] == pytest.approx(summary.flip_times[0], abs=1e-12)
            assert row[L.S_LAST_FLIP] == pytest.approx(summary.flip_times[-1], abs=1e-12)
        assert row[L.S_STEPS] == result.stats.nsteps and row[L.S_NFEV] == result.stats.nfev


def test_batch_does_not_depend_on_threads_or_order():
    params = _random_parameters(np.random.default_rng(7), 24)
    one = run_batch(Bodies.from_parameters(params), 30.0, 0.05, workers=1)
    two = run_batch(Bodies.from_parameters(params[::-1]), 30.0, 0.05, workers=2)[::-1]
    assert np.array_equal(one, two, equal_nan=True)


def _verdict(params: SimParameters, t_end: float, **kw) -> Verdict:
    row = run_batch(Bodies.from_parameters([params]), t_end, 0.05, **kw)[0]
    return Verdict(int(row[L.S_VERDICT]))


def test_every_verdict_is_reachable_and_means_what_it_says():
    assert _verdict(SimParameters(d=0.0, gamma=0.0), 300.0) == Verdict.FLIPPING
    assert _verdict(SimParameters(), 300.0) == Verdict.RELAXED
    # flips stop near t ≈ 114 and e₁ precesses about S, not yet within 5°
    assert _verdict(SimParameters(d=0.0, gamma=0.5), 300.0) == Verdict.PRECESSING
    # the source's exact state: nothing happens within 30 time units
    assert _verdict(SimParameters(initial_rotvec=[np.pi / 2, 0, 0]), 30.0) == Verdict.INTERMEDIATE
    # rigid, e₃ close to S: a stable spin about the minor axis
    assert _verdict(SimParameters(model="euler", initial_rotvec=[0.05, 0, 0]), 50.0) == Verdict.MINOR_AXIS
    assert _verdict(SimParameters(angular_momentum=[0, 0, 1e100]), 1.0) == Verdict.BLEW_UP
    assert _verdict(SimParameters(), 300.0, max_steps=50) == Verdict.UNFINISHED


def test_tail_fit_equals_an_independent_least_squares_fit():
    params = SimParameters(d=[0.1, 0.2, 0.05], gamma=0.1)
    settings = DetectorSettings()
    traj = simulate(params, 200.0, 0.05).trajectory
    n = traj.axis_alignment
    u = 1.0 / traj.inertia
    amplitude = np.sqrt(((u[:, 1] - u[:, 0]) * n[:, 1] ** 2 + (u[:, 2] - u[:, 0]) * n[:, 2] ** 2)
                        / (u[:, 1] - u[:, 0]))
    above = np.nonzero(amplitude > settings.fit_max)[0]
    start = above[-1] + 1
    below = np.nonzero(amplitude[start:] < settings.fit_min)[0]
    stop = start + (below[0] if below.size else amplitude.size - start)
    slope = np.polyfit(traj.t[start:stop], np.log(amplitude[start:stop]), 1)[0]
    row = run_batch(Bodies.from_parameters([params]), 200.0, 0.05)[0]
    assert TailFit(int(row[L.S_TAIL_FIT])) == TailFit.OK
    assert row[L.S_TAIL_RATE] == pytest.approx(-slope, rel=1e-9)


def test_tail_rate_without_a_tail_is_nan_with_a_reason():
    rows = run_batch(Bodies.from_parameters([
        SimParameters(d=0.0, gamma=0.0),           # still flipping
        SimParameters(),                              # ends < 1 e-fold into the tail
    ]), 51.5, 0.05)
    assert np.isnan(rows[:, L.S_TAIL_RATE]).all()
    assert [TailFit(int(f)) for f in rows[:, L.S_TAIL_FIT]] == [TailFit.NOT_RELAXING, TailFit.TOO_SHORT]


def test_fitted_tail_rate_agrees_with_the_linear_theory_within_5_percent():
    # anisotropic d₂, d₃, several γ and Σ, under- and overdamped (docs/physics.md, "Tail relaxation rate")
    params = [SimParameters(d=[0.1, d2, d3], gamma=g, sigma=sig)
              for d2, d3, g, sig in itertools.product([0.02, 0.1, 0.3, 1.0], [0.02, 0.1, 0.3], [0.05, 0.5],
                                                      [0.02, 0.1])]
    params += [SimParameters(d=[0.0, d2, d3], gamma=0.0, sigma=0.02)
               for d2, d3 in ((0.1, 0.1), (0.3, 0.02))]   # undamped but stiff: shape stays put
    rows = run_batch(Bodies.from_parameters(params), 600.0, 0.05)
    theory = np.array([linear_tail_rate(p) for p in params])
    assert (rows[:, L.S_TAIL_FIT] == int(TailFit.OK)).all()
    assert np.max(np.abs(rows[:, L.S_TAIL_RATE] / theory - 1)) < 0.05
    # the theory does not involve d₁: changing it leaves the fitted rate where it was
    again = run_batch(Bodies.from_parameters([p.replace(d=[0.4, *p.d[1:]]) for p in params[:4]]), 600.0, 0.05)
    np.testing.assert_allclose(again[:, L.S_TAIL_RATE], rows[:4, L.S_TAIL_RATE], rtol=0.05)


def test_escape_time_from_the_intermediate_axis_grows_like_log_of_one_over_tilt():
    tilts = np.logspace(-8, -1, 8)
    rows = run_batch(Bodies.from_parameters([SimParameters(initial_rotvec=[np.pi / 2, 0, t]) for t in tilts]),
                     400.0, 0.05)
    relax = rows[:, L.S_RELAXATION_TIME]
    assert np.isfinite(relax).all()
    slope, intercept = np.polyfit(np.log(1 / tilts), relax, 1)
    residual = relax - (slope * np.log(1 / tilts) + intercept)
    assert slope > 0
    assert np.max(np.abs(residual)) < 0.05 * (relax.max() - relax.min())
