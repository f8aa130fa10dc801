"""The tail rate of a lightly damped shape: tail_rate_theory against the fit (docs/physics.md, "Tail rate of a
lightly damped shape").

The observer's window sums are held to an independent computation from a stored trajectory (numpy
averages, scipy's expm); the theory is held to the fit on a log grid that is not the one the validity
criterion was set on, with the tolerance the docs state for unflagged points.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.core import layout as L
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.summary import PARAMETRIC_LIMIT, DetectorSettings, TailFit, TailTheory

#: what docs/physics.md states for points the criterion does not flag ("Validity criterion": within 5 %;
#: "What would falsify it: an unflagged point off by more than 5 %")
TOLERANCE = 0.05


def _window(amplitude: np.ndarray, settings: DetectorSettings) -> slice:
    """The fit's window: after the last sample above fit_max, up to the first below fit_min."""
    above = np.nonzero(~(amplitude <= settings.fit_max))[0]
    start = above[-1] + 1
    below = np.nonzero(amplitude[start:] < settings.fit_min)[0]
    return slice(start, start + (below[0] if below.size else amplitude.size - start))


def _theory_of_trajectory(params: SimParameters, t_end: float) -> tuple[float, float, float, float]:
    """(Λ_ext, P_w, min r, max r) from the stored run, computed without the observer's kernels."""
    traj = simulate(params, t_end, 0.05).trajectory
    n, u = traj.axis_alignment, 1.0 / traj.inertia
    with np.errstate(invalid="ignore"):   # off the major axis (the flip): NaN, above the window
        amplitude = np.sqrt(((u[:, 1] - u[:, 0]) * n[:, 1] ** 2 + (u[:, 2] - u[:, 0]) * n[:, 2] ** 2)
                            / (u[:, 1] - u[:, 0]))
    w = _window(amplitude, DetectorSettings())
    n, u, pi = n[w], u[w], traj.dilational_momentum[w]
    a, b = u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]
    tau = traj.t[w] - traj.t[w][0]
    weights = tau * (tau[-1] - tau)
    a_mean, b_mean = np.average(a, weights=weights), np.average(b, weights=weights)
    s = np.linalg.norm(params.angular_momentum)
    d2, d3 = params.d[1], params.d[2]
    matrix = np.array([[-d3 * s * s * a_mean, -s * b_mean], [s * a_mean, -d2 * s * s * b_mean]])
    start = n[0, 1:]
    step = tau[1] - tau[0]
    assert np.allclose(np.diff(tau), step, rtol=1e-9)   # sampled every dt_out
    propagator = expm(matrix * step)
    model = [start]
    for _ in tau[1:]:
        model.append(propagator @ model[-1])
    model = np.array(model)
    slope = np.polyfit(tau, 0.5 * np.log(a_mean * model[:, 0] ** 2 + b_mean * model[:, 1] ** 2), 1)[0]
    # pumping: κ̇ cos 2φ with κ = ¼ ln(a/b); dI_α/dt from Π = dM/dt
    inertia_rate = 4.0 * (pi.sum(axis=1)[:, None] - pi)
    u_rate = -inertia_rate * u ** 2
    kappa_rate = 0.25 * ((u_rate[:, 1] - u_rate[:, 0]) / a - (u_rate[:, 2] - u_rate[:, 0]) / b)
    ya, zb = a * n[:, 1] ** 2, b * n[:, 2] ** 2
    pumping = np.average(kappa_rate * (ya - zb) / (ya + zb), weights=weights)
    ratio = (0.5 * s * s * (a * d3 + b * d2)) ** 2 / (s * s * a * b * (1 + d2 * d3 * s * s))
    return -slope, pumping, ratio.min(), ratio.max()


@pytest.mark.parametrize("d, gamma, t_end", [(0.23, 0.001, 400.0), (0.05, 0.01, 500.0), (0.4, 0.5, 200.0),
                                             (0.01, 0.001, 1000.0), ([0.1, 0.3, 0.05], 0.02, 400.0)])
def test_tail_rate_theory_is_the_averaged_linear_solution_over_the_fit_window(d, gamma, t_end):
    params = SimParameters(d=d, gamma=gamma)
    row = run_batch(Bodies.from_parameters([params]), t_end, 0.05)[0]
    assert TailFit(int(row[L.S_TAIL_FIT])) == TailFit.OK
    rate, pumping, r_min, r_max = _theory_of_trajectory(params, t_end)
    reason = TailTheory(int(row[L.S_TAIL_THEORY]))
    if r_min < 1.0 < r_max:
        expected = TailTheory.EXCEPTIONAL_POINT
    elif abs(pumping) > PARAMETRIC_LIMIT * rate:
        expected = TailTheory.PARAMETRIC
    else:
        expected = TailTheory.OK
    assert reason == expected, (rate, pumping / rate, r_min, r_max)
    if expected == TailTheory.OK:
        assert row[L.S_TAIL_RATE_THEORY] == pytest.approx(rate, rel=1e-9)
    else:
        assert np.isnan(row[L.S_TAIL_RATE_THEORY])


def test_tail_rate_theory_without_a_fit_or_with_thermal_noise_is_nan_with_a_reason():
    rows = run_batch(Bodies.from_parameters([
        SimParameters(d=0.0, gamma=0.0),                       # still flipping: no tail
        SimParameters(),                                       # ends < 1 e-fold into the tail
    ]), 51.5, 0.05)
    # fitted, but with noise (the stochastic path)
    rows = np.vstack([rows, run_batch(Bodies.from_parameters([SimParameters(d=0.2, gamma=0.5, temperature=1e-7)]),
                                      200.0, 0.05)])
    assert np.isnan(rows[:, L.S_TAIL_RATE_THEORY]).all()
    assert TailFit(int(rows[2, L.S_TAIL_FIT])) == TailFit.OK
    assert [TailTheory(int(f)) for f in rows[:, L.S_TAIL_THEORY]] == [TailTheory.NO_FIT, TailTheory.NO_FIT,
                                                                       TailTheory.THERMAL]


@pytest.mark.slow
def test_tail_rate_theory_is_within_5_percent_of_the_fit_where_it_applies_on_a_log_grid():
    # 24 × 24, offset from the 48 × 48 grid (d logspace(-2, 0), γ logspace(-3, 0)) the criterion was set on
    ds, gammas = np.logspace(-1.97, -0.03, 24), np.logspace(-2.96, -0.04, 24)
    params = [SimParameters(d=d, gamma=g) for d in ds for g in gammas]
    rows = run_batch(Bodies.from_parameters(params), 1000.0, 0.05)
    fitted = rows[:, L.S_TAIL_FIT] == int(TailFit.OK)
    assert fitted.all()   # every point relaxes by t_end 1000: the whole grid is tested
    reason = rows[:, L.S_TAIL_THEORY]
    ok = reason == int(TailTheory.OK)
    error = np.abs(rows[:, L.S_TAIL_RATE] / rows[:, L.S_TAIL_RATE_THEORY] - 1)
    gamma = np.tile(gammas, ds.size)
    counts = {v.label: int((reason == int(v)).sum()) for v in TailTheory}
    print(f"\ntail_theory on the 24 x 24 grid: {counts}; unflagged error median {np.median(error[ok]):.2%}, "
          f"max {error[ok].max():.2%}")
    assert np.isnan(rows[~ok, L.S_TAIL_RATE_THEORY]).all()
    assert error[ok].max() < TOLERANCE, np.nonzero(ok & (error >= TOLERANCE))
    # the theory applies on most of the grid, and at every point with γ ≥ 0.1 (docs: flags only where γ < 0.06)
    assert ok.mean() > 0.75
    assert ok[gamma >= 0.1].all()
