"""T → 0 converges to the deterministic model (issue 14, test 7); docs/physics.md, "Thermal fluctuations".

That T = 0 *is* the deterministic model of f7f864d bit for bit (batch rows of every verdict, simulate,
the node's ticks, the thermal columns 0) is held by test_identity.py's golden results.
"""

from __future__ import annotations

import math

import numpy as np

from quasirigid_sim import SimParameters, simulate


def test_noise_needs_dissipation_and_a_temperature():
    # T does nothing without dissipation (the rigid model, d = γ = 0): those stay on DOP853, bit for bit
    for values in (dict(model="euler"), dict(d=0.0, gamma=0.0)):
        hot = simulate(SimParameters(temperature=0.05, **values), 20.0, 0.05)
        cold = simulate(SimParameters(**values), 20.0, 0.05)
        assert np.array_equal(hot.trajectory.y, cold.trajectory.y)
        assert (hot.trajectory.temperature == 0.05).all()
    assert not SimParameters().thermal_noise and SimParameters(temperature=1e-300).thermal_noise
    # an isolated body is stochastic even from T(0) = 0: its own losses heat it
    assert SimParameters(thermal="adiabatic", heat_capacity=10.0).thermal_noise


def test_t_to_0_converges_to_the_deterministic_path_like_sqrt_t():
    """docs/physics.md (test 7): the RMS over paths of max_t |R − R_det| falls like √T, down to the
    stochastic integrator's own (RK4) distance from DOP853 when the noise is negligible (T = 1e-300)."""
    reference = simulate(SimParameters(rtol=1e-12, atol=1e-14), 40.0, 1.0).trajectory.rotation
    temperatures = (1e-6, 1e-8, 1e-10, 1e-12, 1e-300)
    errors = []
    for temperature in temperatures:
        paths = [simulate(SimParameters(temperature=temperature, sde_dt=0.01), 40.0, 1.0, stream=(k, 0))
                 for k in range(12)]
        worst = [np.max(np.abs(p.trajectory.rotation - reference)) for p in paths]
        errors.append(math.sqrt(np.mean(np.square(worst))))
    slope = np.polyfit(np.log(temperatures[:4]), np.log(errors[:4]), 1)[0]
    print(f"RMS over 12 paths of max_t |R - R_det| at T = {temperatures}: {[f'{e:.3g}' for e in errors]}; "
          f"slope of log error vs log T {slope:.3f} (sqrt: 0.5)")
    assert abs(slope - 0.5) < 0.05
    assert errors[-1] < 1e-6 < errors[-2]
