"""Statistical tests of the thermal model (issue 14, tests 1–6; docs/physics.md, "Thermal fluctuations").

Every run is seeded; every tolerance is SE_TOLERANCE standard errors of the sample itself, printed
with the value (``pytest -s`` shows them). The derived densities come from test/thermal_theory.py,
written from the docs, not from the package.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from thermal_theory import (
    alignment_bin_probabilities,
    barrier,
    centrifugal_minimum,
    check,
    favro,
    inertia,
    mean_se,
    moment_bin_probabilities,
    ratio_se,
    rigid_alignment_bin_probabilities,
)

from quasirigid_sim import Integrator, SimParameters
from quasirigid_sim.core.analysis import centrifugal_equilibrium
from quasirigid_sim.core.equations import derived, pack_parameters, quaternion_to_matrix
from quasirigid_sim.core.layout import (
    D_E_MECH,
    D_INERTIA,
    D_S_BODY,
    N_STATE,
    N_THERMAL_STATE,
    SHAPE,
    SHAPE_RATE,
)
from quasirigid_sim.core.thermal import sample_paths

#: the relaxed state of the presets: e₁ along S = (0, 0, 4.25) (rotation −π/2 about y maps e₁ to z)
RELAXED_ROTVEC = [0.0, -math.pi / 2, 0.0]
S_PRESET = 4.25


def _derived(states: np.ndarray, params: SimParameters) -> np.ndarray:
    """derived quantities of states (..., ≥ N_STATE): (..., N_DERIVED)."""
    flat = np.ascontiguousarray(states[..., :N_STATE].reshape(-1, N_STATE))
    out = derived(flat, pack_parameters(params))
    return out.reshape(*states.shape[:-1], -1)


def _relaxed(**values) -> SimParameters:
    """Case (e) variants started at the relaxed state (e₁ ∥ S, shape at its centrifugal equilibrium)."""
    base = SimParameters(**values)
    moments, _ = centrifugal_equilibrium(base)
    return base.replace(initial_rotvec=RELAXED_ROTVEC, initial_moments=moments)


@pytest.mark.slow
def test_1_orientations_become_haar_uniform_at_zero_spin():
    # T d = (0.05, 0.1, 0.2): the slowest l = 1 rate T (d₁ + d₂) = 0.15 leaves e^-6 of the start by t = 40
    params = SimParameters(angular_momentum=[0, 0, 0], d=[5.0, 10.0, 20.0], gamma=0.5, sigma=0.1,
                           temperature=0.01, sde_dt=0.1, seed=11, initial_rotvec=[math.pi / 2, 0, 0.01])
    n = 8000
    out, status = sample_paths([params] * n, np.array([40.0]), workers=2)
    assert (status == 0).all()
    q = out[:, -1, :4]
    rotation = quaternion_to_matrix(q)
    e1z = rotation[:, 2, 0]
    ks = stats.kstest(e1z, "uniform", args=(-1, 2))
    print(f"\n(1) Haar, {n} bodies, S = 0, T d = {params.temperature * params.d}, t = 40; KS of e1.z vs "
          f"U[-1, 1]: D = {ks.statistic:.4f}, p = {ks.pvalue:.3f} (refused below 1e-3)")
    assert ks.pvalue > 1e-3
    for power, exact in ((1, 0.0), (2, 1 / 3), (3, 0.0), (4, 1 / 5)):
        check(f"<(e1.z)^{power}>", *mean_se(e1z**power), exact)
    for i in range(4):
        for j in range(i, 4):
            check(f"<q{i} q{j}>", *mean_se(q[:, i] * q[:, j]), 0.25 if i == j else 0.0)


@pytest.mark.slow
def test_2_favro_rotational_correlations_at_zero_spin():
    d = np.array([5.0, 10.0, 20.0])
    params = SimParameters(angular_momentum=[0, 0, 0], d=d, gamma=0.5, sigma=0.01, temperature=0.01, sde_dt=0.05,
                           seed=22, initial_rotvec=[0.3, -0.2, 1.0])
    n = 20000
    times = np.array([0.0, 2.0, 4.0, 6.0, 10.0])
    out, status = sample_paths([params] * n, times, workers=2)
    assert (status == 0).all()
    rotation = quaternion_to_matrix(out[:, :, :4])           # (n, t, lab, body)
    pairs = np.einsum("ntia,nib->ntab", rotation, rotation[:, 0])   # e_a(t) . e_b(0)
    print(f"\n(2) Favro, {n} bodies, S = 0, Sigma = 0.01, T d = {params.temperature * d}")
    for k, t in enumerate(times[1:], start=1):
        exact = favro(d, params.temperature, t)
        for a in range(3):
            check(f"t = {t:g}: <e{a + 1}(t).e{a + 1}(0)>", *mean_se(pairs[:, k, a, a]), exact[a])
    off = [mean_se(pairs[:, k, a, b]) for k in range(1, times.size) for a in range(3) for b in range(3) if a != b]
    worst = max(abs(m) / se for m, se in off)
    print(f"  {len(off)} cross-correlations <e_a(t).e_b(0)>, a != b: largest |z| = {worst:.2f} (tolerance 4)")
    assert worst <= 4.0


def _moment_edges(rest: float, sigma: float, temperature: float) -> np.ndarray:
    """Bins of M over ±4 thermal spreads (finer near M = 0, where ρ ∝ M^(-1/2)), neighbours merged
    until each holds at least 0.2 % of the derived density (an empty bin has no standard error)."""
    spread = math.sqrt(temperature * sigma)
    low = max(0.0, rest - 4 * spread)
    edges = np.linspace(low, rest + 4 * spread, 25)
    if low == 0.0:
        edges = np.unique(np.concatenate([np.linspace(0.0, 0.02, 5), edges]))
    edges = list(np.concatenate([edges, [np.inf]]))
    while True:
        probabilities = moment_bin_probabilities(rest, sigma, temperature, np.array(edges))
        small = int(np.argmin(probabilities))
        if probabilities[small] >= 2e-3:
            return np.array(edges)
        del edges[small + 1 if small == 0 else small]    # merge the bin with a neighbour


@pytest.mark.slow
def test_3_equipartition_and_the_density_of_the_moments():
    temperature, sigma = 0.05, 0.1
    params = SimParameters(angular_momentum=[0, 0, 0], d=0.1, gamma=0.5, sigma=sigma, temperature=temperature,
                           sde_dt=0.05, seed=33)
    n = 1000
    times = np.arange(20.0, 220.0 + 1e-9, 1.0)      # after 20 time units of burn-in
    out, status = sample_paths([params] * n, times, workers=2)
    assert (status == 0).all()
    v, moments = out[..., SHAPE_RATE], out[..., SHAPE] ** 2
    print(f"\n(3) S = 0, T = {temperature}, Sigma = {sigma}, {n} bodies x 200 time units")
    for a in range(3):
        check(f"<Pi_{a + 1}^2 / (2 M_{a + 1})> = <2 v^2>", *mean_se((2 * v[..., a] ** 2).mean(axis=1)), temperature / 2)
    for a in range(3):
        edges = _moment_edges(params.rest_moments[a], sigma, temperature)
        per_body = np.stack([np.histogram(moments[b, :, a], edges)[0] / times.size for b in range(n)])
        freq, se = per_body.mean(axis=0), per_body.std(axis=0, ddof=1) / math.sqrt(n)
        derived_p = moment_bin_probabilities(params.rest_moments[a], sigma, temperature, edges)
        chi2 = float(np.sum(((freq - derived_p) / se) ** 2))
        dof = len(freq) - 1
        alternatives = {name: float(np.sum(((freq - moment_bin_probabilities(params.rest_moments[a], sigma,
                                                                               temperature, edges, power)) / se) ** 2))
                        for name, power in (("M^(+1/2) (flat in M, Pi)", 0.5), ("flat in M", 0.0))}
        p_value = stats.chi2.sf(chi2, dof)
        print(f"  M_{a + 1}: histogram ({len(freq)} bins) vs M^(-1/2) exp(-(M - M_rest)^2/(2 T Sigma)): chi2 = "
              f"{chi2:.1f} / {dof} (p = {p_value:.3f}; refused below 1e-3); alternatives: "
              + ", ".join(f"{k} chi2 = {x:.0f}" for k, x in alternatives.items()))
        assert p_value > 1e-3
        assert all(stats.chi2.sf(x, dof) < 1e-6 for x in alternatives.values())


@pytest.mark.slow
def test_4_orientation_density_at_fixed_spin_integrates_the_shape_out():
    temperature = 0.1
    params = _relaxed(temperature=temperature, sde_dt=0.05, seed=44)
    n = 200
    times = np.arange(100.0, 700.0 + 1e-9, 1.0)
    out, status = sample_paths([params] * n, times, workers=2)
    assert (status == 0).all()
    alignment = np.abs(_derived(out, params)[..., D_S_BODY][..., 0]) / S_PRESET
    edges = np.unique(np.concatenate([[0.0], np.linspace(0.5, 0.9, 9), np.linspace(0.92, 1.0, 9)]))
    per_body = np.stack([np.histogram(alignment[b], edges)[0] / times.size for b in range(n)])
    freq, se = per_body.mean(axis=0), per_body.std(axis=0, ddof=1) / math.sqrt(n)
    derived_p = alignment_bin_probabilities(params.rest_moments, params.sigma, S_PRESET, temperature, edges)
    chi2 = float(np.sum(((freq - derived_p) / se) ** 2))
    dof = len(freq) - 1
    p_value = stats.chi2.sf(chi2, dof)
    relaxed_m = centrifugal_minimum(0, params.rest_moments, params.sigma, S_PRESET)[1]
    rigid = {name: float(np.sum(((freq - rigid_alignment_bin_probabilities(inertia(m), S_PRESET, temperature,
                                                                          edges)) / se) ** 2))
             for name, m in (("rigid at the rest shape", params.rest_moments), ("rigid at the relaxed shape", relaxed_m))}
    print(f"\n(4) case e at T = {temperature}, {n} bodies x 600 time units: |e1.S| histogram ({len(freq)} bins) vs "
          f"the shape-integrated density: chi2 = {chi2:.1f} / {dof} (p = {p_value:.3f}; refused below 1e-3); "
          + ", ".join(f"{k}: chi2 = {x:.0f}" for k, x in rigid.items()))
    assert p_value > 1e-3
    assert all(stats.chi2.sf(x, dof) < 1e-6 for x in rigid.values())


def _adiabatic_energies(out: np.ndarray, params: SimParameters) -> tuple[np.ndarray, np.ndarray]:
    """(E_mech, ℰ) of sampled adiabatic states (the last column is T = ℰ/C)."""
    return _derived(out, params)[..., D_E_MECH], params.heat_capacity * out[..., N_STATE]


@pytest.mark.slow
def test_5_adiabatic_conservation_and_heating_over_an_alignment():
    capacity, start_temperature = 50.0, 0.002
    n = 100
    times = np.arange(0.0, 300.0 + 1e-9, 1.0)
    drifts = {}
    print(f"\n(5a, b) case e from the intermediate axis, C = {capacity}, T(0) = {start_temperature}, {n} paths")
    for h in (0.05, 0.025):
        params = SimParameters(thermal="adiabatic", heat_capacity=capacity, temperature=start_temperature, sde_dt=h,
                               seed=55)
        out, status = sample_paths([params] * n, times, workers=2)
        assert (status == 0).all()
        mech, thermal_energy = _adiabatic_energies(out, params)
        total = mech + thermal_energy
        drifts[h] = float(np.max(np.abs(total - total[:, :1])))
        print(f"  h = {h}: max over paths and t <= 300 of |E_mech + E_thermal - E_tot(0)| = {drifts[h]:.2e}")
    ratio = drifts[0.05] / drifts[0.025]
    print(f"  ratio per halving of h: {ratio:.1f} (RK4's order 4: 16; the noise sub-flows conserve it exactly)")
    assert drifts[0.025] < 1e-5 and ratio > 8
    heating = out[:, -1, N_STATE] - start_temperature
    lost = (mech[:, 0] - mech[:, -1]) / capacity
    print(f"  T(300) - T(0) vs (E_mech(0) - E_mech(300))/C on every path: largest difference "
          f"{np.max(np.abs(heating - lost)):.2e}")
    assert np.max(np.abs(heating - lost)) <= drifts[0.025] / capacity * 1.0001
    alignment = np.abs(_derived(out[:, -1], params)[..., D_S_BODY][..., 0]) / S_PRESET
    print(f"  relaxed at t = 300 (|e1.S| > 0.95): {np.mean(alignment > 0.95):.3f} of the paths")
    assert np.mean(alignment > 0.95) >= 0.95
    e_star = centrifugal_minimum(0, params.rest_moments, params.sigma, S_PRESET)[0]
    e_total = float(mech[0, 0]) + capacity * start_temperature
    # 8 quadratic degrees of freedom about the relaxed state: n2, n3, r (3), v (3)
    predicted = (e_total - e_star) * (capacity + 1) / (capacity + 1 + 8 / 2) / capacity
    naive = (e_total - e_star) / capacity
    mean, se = mean_se(out[:, -1, N_STATE])
    check("<T(300)> vs the relaxed-state share", mean, se, predicted)
    print(f"  the naive 'all of E_mech(0) - E*(e1) is heat' = {naive:.6f} is {abs(naive - mean) / se:.0f} se away")
    assert abs(naive - mean) > 4 * se


def _j_c(s: np.ndarray, inv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """c = Ω_p × s and J_α c_α = (1/I_β − 1/I_γ)(s_γ² − s_β²) ((α, β, γ) cyclic)."""
    omega = s * inv
    c = np.cross(omega, s)
    jc = np.stack([(inv[..., (a + 1) % 3] - inv[..., (a + 2) % 3]) * (s[..., (a + 2) % 3] ** 2 - s[..., (a + 1) % 3] ** 2)
                   for a in range(3)], axis=-1)
    return c, jc


@pytest.mark.slow
def test_5_adiabatic_stationary_marginal_is_the_microcanonical_one():
    """ρ ∝ (E_tot − E_mech)^C: ⟨2 v_α²⟩ = ⟨ℰ⟩/(2(C+1)) and ⟨(J_α c_α) ℰ⟩ = (C+1) ⟨c_α²⟩ exactly; a wrong
    exponent m gives (C+1)/(m+1) (the Itô factor 1 + 1/C in this Stratonovich scheme: m = C + ½, 0.857)."""
    capacity = 2.0
    base = _relaxed(thermal="adiabatic", heat_capacity=capacity, temperature=0.03 * (capacity + 4) / capacity,
                    sde_dt=0.025, seed=56)
    n = 100
    times = np.arange(100.0, 1100.0 + 1e-9, 0.5)
    out, status = sample_paths([base] * n, times, workers=2)
    assert (status == 0).all()
    d = _derived(out, base)
    thermal_energy = capacity * out[..., N_STATE]
    c, jc = _j_c(d[..., D_S_BODY], 1.0 / d[..., D_INERTIA])
    v = out[..., SHAPE_RATE]
    print(f"\n(5c) adiabatic stationary state, case e, C = {capacity}, {n} paths x 1000 time units, <T> = "
          f"{out[..., N_STATE].mean():.4f}; a wrong exponent C +- 1/2 gives {(capacity + 1) / (capacity + 1.5):.3f} "
          f"/ {(capacity + 1) / (capacity + 0.5):.3f}")
    for a in range(3):
        check(f"2(C+1)<2 v_{a + 1}^2> / <E_thermal>", *ratio_se(2 * (capacity + 1) * 2 * v[..., a] ** 2, thermal_energy),
              1.0)
    for a in range(3):
        check(f"(C+1)<c_{a + 1}^2> / <(J c_{a + 1}) E_thermal>", *ratio_se((capacity + 1) * c[..., a] ** 2,
                                                                       jc[..., a] * thermal_energy), 1.0)


def _reversal_rate(params: SimParameters, bodies: int, span: float, threshold: float = 0.5) -> tuple[float, int]:
    """Reversals of e₁·Ŝ between > +threshold and < −threshold per time unit, counted on samples every
    0.25 over ``span`` per body (the Integrator path: chunks of 500 time units)."""
    events = 0
    for body in range(bodies):
        integ = Integrator(params, stream=(body, 0))
        pole = 1.0
        while integ.t < span - 1e-9:
            t0 = integ.t
            states = integ.advance(min(t0 + 500.0, span), t0 + 0.25 * np.arange(1, int(round(
                (min(t0 + 500.0, span) - t0) / 0.25)) + 1))
            n1 = _derived(states, params)[:, D_S_BODY][:, 0] / S_PRESET
            poles = np.concatenate([[pole], np.sign(n1[np.abs(n1) > threshold])])   # hysteresis
            events += int(np.count_nonzero(np.diff(poles)))
            pole = poles[-1]
    return events / (bodies * span), events


@pytest.mark.slow
def test_6_arrhenius_slope_of_thermal_reversals_is_the_derived_barrier():
    rest, sigma = SimParameters().rest_moments, SimParameters().sigma
    delta = barrier(rest, sigma, S_PRESET)
    rigid = 0.5 * S_PRESET**2 * (1 / inertia(rest)[1] - 1 / inertia(rest)[0])
    rows = []
    print(f"\n(6) case e: barrier Delta = E*(e2) - E*(e1) = {delta:.5f} (rigid, rest shape: {rigid:.5f})")
    for ratio, span in ((3.0, 8000.0), (3.5, 14000.0), (4.0, 24000.0), (4.5, 40000.0), (5.0, 64000.0)):
        temperature = delta / ratio
        params = _relaxed(temperature=temperature, sde_dt=0.05, seed=66)
        rate, events = _reversal_rate(params, 8, span)
        rows.append((temperature, rate, events))
        print(f"  Delta/T = {ratio}: T = {temperature:.5f}, {events} reversals in 8 x {span:g} -> k = {rate:.3e}")
    t, k, events = (np.array(x) for x in zip(*rows, strict=True))
    weights = events.astype(float)                    # var(ln k) = 1/events (Poisson)
    design = np.vstack([np.ones_like(t), 1 / t]).T
    cov = np.linalg.inv(design.T @ (design * weights[:, None]))
    coef = cov @ (design.T @ (weights * np.log(k)))
    slope, se = -coef[1], math.sqrt(cov[1, 1])
    chi2 = float(np.sum(weights * (np.log(k) - design @ coef) ** 2))
    print(f"  weighted fit ln k = a - E_a/T: chi2 = {chi2:.2f} / {len(t) - 2}, prefactor e^a = {math.exp(coef[0]):.3f}")
    check("Arrhenius E_a vs the barrier Delta", slope, se, delta)
    print(f"  the rigid barrier {rigid:.4f} is {abs(rigid - slope) / se:.1f} se away")
    assert abs(rigid - slope) > 4 * se


def test_sample_paths_returns_each_bodys_temperature_and_refuses_deterministic_bodies():
    params = SimParameters(thermal="adiabatic", heat_capacity=5.0, temperature=0.01, sde_dt=0.05)
    out, status = sample_paths([params], np.array([0.0, 1.0]), workers=1)
    assert out.shape == (1, 2, N_THERMAL_STATE) and status[0] == 0
    assert out[0, 0, N_STATE] == 0.01 and out[0, 1, N_STATE] != 0.01   # the isolated body's T moves
    with pytest.raises(ValueError, match="thermal noise"):
        sample_paths([SimParameters()], np.array([1.0]))
