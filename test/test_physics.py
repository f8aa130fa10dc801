"""The core held to the physics of docs/physics.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quasirigid_sim import (
    BlowUpError,
    Integrator,
    SimParameters,
    Trajectory,
    centrifugal_equilibrium,
    simulate,
)
from quasirigid_sim.core.dop853 import SolverStatus
from quasirigid_sim.core.equations import initial_state, pack_parameters, rhs
from quasirigid_sim.core.layout import E_DIFFUSION, N_STATE, QUAT, SHAPE_0


def relative_drift(values):
    return float(np.max(np.abs(values - values[0])) / abs(values[0]))


@pytest.mark.parametrize("case", ["a", "b"])
def test_reversible_energy_conserved_over_2000_time_units(case_params, case):
    params = case_params(case, rtol=1e-12, atol=1e-14)
    traj = simulate(params, 2000.0, 0.1).trajectory
    assert relative_drift(traj.mechanical_energy) <= 1e-8
    assert np.all(traj.dissipated_energy == 0.0)
    if case == "b":
        # the undamped soft body drives the smallest moment to (nearly) zero
        assert traj.moments[:, 0].min() < 1e-3
        assert np.ptp(traj.dilational_energy) > 0.1  # the shape really moves


@pytest.mark.parametrize("case", ["c", "d", "e"])
def test_energy_balance_with_dissipation(case_params, case):
    traj = simulate(case_params(case), 300.0, 0.05).trajectory
    total = traj.mechanical_energy + traj.dissipated_energy
    assert traj.dissipated_energy[-1] > 0.05  # something was dissipated
    assert relative_drift(total) <= 1e-8
    # both mechanisms integrated separately, each non-decreasing
    split = traj.dissipated_energy_split
    assert np.all(np.diff(split, axis=0) >= -1e-15)
    expect_diffusion = case in ("d", "e")
    assert (split[-1, 0] > 0) == expect_diffusion
    assert (split[-1, 1] > 0) == (case in ("c", "e"))


def test_dissipation_rates_non_negative_and_match_integral(case_params):
    traj = simulate(case_params("e"), 100.0, 0.01).trajectory
    rate = traj.diffusion_dissipation_rate + traj.friction_dissipation_rate
    assert rate.min() >= 0.0
    # trapezoid integral of the instantaneous rates ≈ the integrated state
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(traj.t))])
    assert np.max(np.abs(integral - traj.dissipated_energy)) < 1e-4


@settings(max_examples=200, deadline=None)
@given(
    quaternion=arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1),
    d=arrays(np.float64, 3, elements=st.floats(0, 2)),
)
def test_rotational_energy_never_increases_with_frozen_moments(quaternion, d):
    # With M frozen (v = 0 at this instant, γ = 0) the only change of K_rot is
    # the orientation: dK_rot/dt = −(Ω×S)ᵀD(Ω×S) ≤ 0, the diffusion rate.
    params = SimParameters(d=d, gamma=0.0)
    y = initial_state(params)
    y[QUAT] = quaternion / np.linalg.norm(quaternion)
    f = np.empty(N_STATE)
    rhs(y, pack_parameters(params), f)
    f[SHAPE_0:] = 0.0  # frozen moments (and no dissipation to integrate)

    def k_rot(state):
        return Trajectory(np.zeros(1), state[None, :], params).rotational_energy[0]

    h = 1e-6
    dk = (k_rot(y + h * f) - k_rot(y - h * f)) / (2 * h)
    rate = Trajectory(np.zeros(1), y[None, :], params).diffusion_dissipation_rate[0]
    assert dk <= 1e-8
    assert dk == pytest.approx(-rate, abs=1e-7)


def test_rotation_stays_a_rotation_and_body_frame_S_keeps_its_length(case_params):
    params = case_params("e")
    traj = simulate(params, 300.0, 0.5).trajectory
    Q = traj.rotation
    eye = np.einsum("nki,nkj->nij", Q, Q)
    assert np.max(np.abs(eye - np.eye(3))) < 1e-12
    assert np.allclose(np.linalg.det(Q), 1.0, atol=1e-12)
    s = traj.angular_momentum_body
    assert np.max(np.abs(np.linalg.norm(s, axis=1) - np.linalg.norm(params.angular_momentum))) < 1e-12


@pytest.mark.parametrize("d, gamma", [(0.1, 0.05), (0.3, 0.2), (0.05, 0.5)])
def test_relaxed_state_is_the_centrifugal_fixed_point(case_params, d, gamma):
    # the fixed point does not depend on d and γ; reaching it does
    params = case_params("e", d=d, gamma=gamma, rtol=1e-11, atol=1e-13)
    result = simulate(params, 2000.0, 1.0)
    traj = result.trajectory
    assert result.summary().verdict == "relaxed"
    assert abs(traj.axis_alignment[-1, 0]) > 1 - 1e-9   # e1 ∥ or anti-∥ S
    moments, omega = centrifugal_equilibrium(params)
    assert moments[1] - params.rest_moments[1] > 0.1      # a real centrifugal stretch
    assert np.allclose(traj.moments[-1], moments, rtol=0, atol=1e-8)
    assert np.max(np.abs(traj.dilational_momentum[-1])) < 1e-8
    assert np.linalg.norm(traj.spin_velocity[-1]) == pytest.approx(omega, abs=1e-9)


def test_diffusion_without_friction_relaxes_while_the_shape_keeps_ringing(case_params):
    traj = simulate(case_params("d"), 400.0, 0.5).trajectory
    late = traj.t > 300
    assert np.all(traj.precession_angle[late] < np.radians(1.0))
    assert np.ptp(traj.moments[late, 0]) > 0.01   # γ = 0: M keeps oscillating


def test_five_case_claims(case_params):
    for case, expected in zip("abcde", ["flipping"] * 3 + ["relaxed"] * 2, strict=True):
        summary = simulate(case_params(case), 300.0, 0.05).summary()
        assert summary.verdict == expected, case
        if expected == "flipping":
            assert summary.flip_count >= 5
        else:
            assert summary.relaxation_time is not None and summary.relaxation_time < 150


def test_rotation_angle_passes_pi_and_long_runs_have_no_glitch(case_params):
    # 5000 time units of Euler's rigid body: the rotation angle |Λ| sweeps
    # through π again and again, and the flips stay periodic to the end.
    traj = simulate(case_params("a"), 5000.0, 0.05).trajectory
    q = traj.quaternion
    angle = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))     # |Λ| in [0, π]
    assert angle.max() > np.pi - 0.02
    assert np.sum(np.diff((angle > np.pi - 0.1).astype(int)) == 1) > 50  # many passes near π
    axes = traj.principal_axes
    step = np.linalg.norm(np.diff(axes, axis=0), axis=2).max()
    assert step < 0.08          # |ω| ≲ 1.5, dt = 0.05: continuous, no jumps
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) < 1e-14
    flips = np.array(simulate(case_params("a"), 5000.0, 0.05).summary().flip_times)
    assert flips[-1] > 4900
    gaps = np.diff(flips)
    assert np.ptp(gaps) < 1e-3 * gaps.mean()


def test_long_undamped_soft_run_stays_finite_and_conservative(case_params):
    traj = simulate(case_params("b", rtol=1e-12, atol=1e-14), 5000.0, 0.5).trajectory
    assert np.all(np.isfinite(traj.y))
    assert relative_drift(traj.mechanical_energy) <= 1e-8


def test_incremental_equals_bulk_within_tolerance(case_params):
    params = case_params("e")
    bulk = simulate(params, 30.0, 0.01).trajectory
    integ = Integrator(params)
    ticks = [integ.y.copy()]
    for k in range(1, 3001):
        integ.advance(0.01 * k)
        ticks.append(integ.y.copy())
    ticks = np.array(ticks)
    state = slice(0, E_DIFFUSION)   # orientation and shape, not the integrated dissipation
    assert np.max(np.abs(ticks[:, state] - bulk.y[:, state])) < 1e-7


def test_parameters_change_between_advances_without_restart(case_params):
    params = case_params("b")
    integ = Integrator(params)
    integ.advance(20.0)
    y_before = integ.y.copy()
    integ.set_parameters(params.replace(d=0.1, gamma=0.05))
    assert np.array_equal(integ.y, y_before)   # state kept
    samples = integ.advance(400.0, np.arange(20.0, 400.01, 1.0))
    from quasirigid_sim import Trajectory, analyse
    traj = Trajectory(np.arange(20.0, 400.01, 1.0), samples, integ.params)
    assert analyse(traj).verdict == "relaxed"
    assert traj.dissipated_energy[0] == 0.0 and traj.dissipated_energy[-1] > 0


def test_deterministic_across_processes(case_params):
    import hashlib
    import subprocess
    import sys

    code = ("import hashlib, numpy as np; from quasirigid_sim import SimParameters, simulate; "
            "p = SimParameters(d=0.1, gamma=0.05); "
            "print(hashlib.sha256(simulate(p, 100.0, 0.1).trajectory.y.tobytes()).hexdigest())")
    here = hashlib.sha256(simulate(case_params("e"), 100.0, 0.1).trajectory.y.tobytes()).hexdigest()
    others = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                             check=True).stdout.strip() for _ in range(2)]
    assert others == [here, here]


def test_soft_body_inertia_is_reported_as_it_moves(case_params):
    # inertia over time is reported, not assumed: with Σ = 0.1 the moments move
    params = case_params("e")
    traj = simulate(params, 400.0, 0.5).trajectory   # γ = 0.05 damps the shape by e⁻¹⁰ by then
    m = traj.moments
    np.testing.assert_allclose(traj.inertia, 4 * (m.sum(axis=1, keepdims=True) - m), rtol=1e-14)
    assert np.ptp(traj.inertia[:, 0]) > 0.5
    # relaxed: I at the centrifugal fixed point, not at the rest shape (5, 4.25, 1.25)
    moments, _ = centrifugal_equilibrium(params)
    np.testing.assert_allclose(traj.inertia[-1], 4 * (moments.sum() - moments), rtol=1e-4)
    assert abs(traj.inertia[-1, 0] - 5.0) > 0.5


def test_moments_past_their_energy_bound_are_their_own_typed_status():
    from quasirigid_sim.core import dop853
    from quasirigid_sim.core.equations import apply_moment_bound
    from quasirigid_sim.core.integrator import failure_reason
    from quasirigid_sim.core.layout import E_FRICTION, P_MOMENT_LIMIT, SHAPE_0

    params = SimParameters()
    y = initial_state(params)
    p = pack_parameters(params)
    apply_moment_bound(y, p)
    inside, outside, overflowed = y.copy(), y.copy(), y.copy()
    outside[SHAPE_0] = np.sqrt(p[P_MOMENT_LIMIT] * 1.01)   # M₁ 1 % past its bound
    overflowed[E_FRICTION] = np.inf   # no valid body gets here (test_identity); the check must still hold
    # the status of an accepted step's state (one lane: S = 1, lane 0)
    assert dop853.state_status(inside, p, 1, 0) == SolverStatus.OK
    assert dop853.state_status(outside, p, 1, 0) == SolverStatus.MOMENTS_UNBOUNDED
    assert dop853.state_status(overflowed, p, 1, 0) == SolverStatus.NONFINITE
    assert "energy bound" in failure_reason(SolverStatus.MOMENTS_UNBOUNDED, outside, None)


def test_moments_respect_the_energy_bound(case_params):
    # V_el ≤ E_mech(0) bounds every moment: |M_α − M_α^rest| ≤ √(2 Σ_α E_mech(0))
    for case in "bcde":
        params = case_params(case)
        traj = simulate(params, 300.0, 0.05).trajectory
        bound = np.sqrt(2 * params.sigma * traj.mechanical_energy[0])
        assert np.all(np.abs(traj.moments - params.rest_moments) <= bound)


@pytest.mark.slow
def test_step_limit_is_its_own_status_not_a_blow_up_and_no_nan_is_returned():
    params = SimParameters(angular_momentum=[0, 0, 1e8])
    result = simulate(params, 10.0, 0.1)
    assert result.blow_up is not None
    assert result.blow_up.status == SolverStatus.MAX_STEPS
    assert "step limit" in result.blow_up.reason and "not a blow-up" in result.blow_up.reason
    assert np.all(np.isfinite(result.trajectory.y))
    summary = result.summary()
    assert summary.verdict == "unfinished"
    assert [ev.kind for ev in summary.events if ev.kind in ("blow_up", "step_limit")] == ["step_limit"]
    # the integrator stays failed until reset, then runs again
    integ = Integrator(params)
    with pytest.raises(BlowUpError):
        integ.advance(1.0)
    with pytest.raises(BlowUpError):
        integ.advance(2.0)
    integ.reset()
    assert integ.t == 0.0 and integ.failure is None


def test_overflowing_state_is_a_typed_blow_up():
    params = SimParameters(angular_momentum=[0, 0, 1e100])
    with pytest.raises(BlowUpError, match="round-off|non-finite|steps"):
        Integrator(params).advance(1.0)


@pytest.mark.parametrize("t_end, dt_out", [(0.3, 0.1), (0.3, 0.05), (7.000000001, 0.05), (14.25, 0.05)])
def test_sample_times_end_on_t_end_even_when_rounding_overshoots(case_params, t_end, dt_out):
    # 3 × 0.1 = 0.30000000000000004 > 0.3: the last sample must still be reachable
    traj = simulate(case_params("e"), t_end, dt_out).trajectory
    assert traj.t[-1] <= t_end
    assert traj.t[-1] == pytest.approx(dt_out * np.floor(t_end / dt_out + 1e-9), abs=1e-12)


def test_set_parameters_changes_only_d_gamma_sigma(case_params):
    integ = Integrator(case_params("e"))
    integ.advance(1.0)
    integ.set_parameters(case_params("e", model="euler", d=0.3, rtol=1e-6, rest_moments=[1, 2, 3]))
    assert integ.params.model == "dissipative" and integ.params.rtol == 1e-10
    assert np.allclose(integ.params.rest_moments, [1 / 16, 1 / 4, 1])
    assert np.allclose(integ.params.d, 0.3)
