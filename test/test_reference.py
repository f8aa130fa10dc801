"""The core against a plain solve_ivp implementation of the source's equations."""

from __future__ import annotations

import numpy as np
import pytest
from plain_reference import principal_axes, solve_reference

from quasirigid_sim import simulate


# Case (b) drives M₁ to ~6e-8 at t ≈ 28, where the source's ν = Π/M is singular
# and the plain reference loses it (its M₁ goes negative); the core's shape
# coordinates do not. So (b) is compared up to t = 25.
@pytest.mark.parametrize("case, horizon", [("a", 30.0), ("b", 25.0), ("c", 30.0), ("d", 30.0), ("e", 30.0)])
def test_core_matches_plain_reference(case_params, case, horizon):
    # rtol 1e-12 for both: near the separatrix (cases a, b) round-off and
    # truncation errors grow fast, and at 1e-10 either code is off by ~5e-6.
    params = case_params(case, rtol=1e-12, atol=1e-14)
    t_eval = np.linspace(0.0, horizon, int(horizon / 0.05) + 1)
    ref = solve_reference(params.d, params.gamma, params.sigma, params.rest_moments,
                          params.angular_momentum, params.initial_rotvec, t_eval,
                          rtol=1e-12, atol=1e-14, rigid=params.rigid)
    traj = simulate(params, horizon, 0.05).trajectory
    assert np.allclose(traj.t, t_eval)
    ref_axes = principal_axes(ref[:, 0:3])
    assert np.max(np.abs(ref_axes - traj.principal_axes)) < 1e-6
    if not params.rigid:
        assert np.max(np.abs(ref[:, 3:6] - traj.moments)) < 1e-6
        assert np.max(np.abs(ref[:, 6:9] - traj.dilational_momentum)) < 1e-6
        assert np.max(np.abs(ref[:, 9] - traj.dissipated_energy)) < 1e-6
    # the rotation vector of the reference really went past π and was wrapped
    assert np.linalg.norm(ref[:, 0:3], axis=1).max() > np.pi

