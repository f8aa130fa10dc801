"""The thermal model's numerics: random streams, weak and strong order, the drift's scales and checks.

docs/physics.md, "Thermal fluctuations", The integrator. Coupled paths (the same Brownian path at
several steps: a coarse step's increments are sums of the fine ones) resolve weak errors far below
the sampling noise of a single mean.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from thermal_theory import check

from quasirigid_sim import SimParameters
from quasirigid_sim.core import rng, sde
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.equations import initial_state, pack_parameters, quaternion_to_matrix, rhs
from quasirigid_sim.core.layout import N_STATE, N_THERMAL_STATE, SHAPE_RATE, SUMMARY
from quasirigid_sim.core.relaxed_state import centrifugal_moments, drift_eigenvalues
from quasirigid_sim.core.thermal import start_state

# Random123's tests/kat_vectors, "philox4x32 10": counter[4] key[2] -> output[4]
PHILOX_KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


def test_philox_reproduces_the_random123_known_answers():
    for counter, key, expected in PHILOX_KAT:
        got = rng.philox_block(np.array(counter, np.uint64), np.array(key, np.uint64))
        assert tuple(int(v) for v in got) == expected


def test_a_slot_does_not_depend_on_the_others_and_streams_do_not_overlap():
    key = rng.stream_key(2026, 5, 3)
    full = np.zeros(rng.SLOTS_PER_STEP)
    rng.normals(key, 17, 0, 12, full)
    part = np.zeros(rng.SLOTS_PER_STEP)
    rng.normals(key, 17, 6, 6, part)
    assert np.array_equal(part[6:], full[6:]) and not part[:6].any()
    # neighbouring seeds, streams, replicas and steps give unrelated numbers
    base = rng.normal_table(key, 0, 20000, 12).ravel()
    for other in (rng.stream_key(2027, 5, 3), rng.stream_key(2026, 6, 3), rng.stream_key(2026, 5, 4)):
        r = np.corrcoef(base, rng.normal_table(other, 0, 20000, 12).ravel())[0, 1]
        assert abs(r) < 4 / math.sqrt(base.size), r
    shifted = rng.normal_table(key, 1, 20000, 12).ravel()
    assert abs(np.corrcoef(base[12:], shifted[:-12])[0, 1] - 1.0) < 1e-12   # step k is step k, wherever drawn
    with pytest.raises(ValueError):
        rng.stream_key(2**64)


@pytest.mark.slow
def test_ziggurat_normals_follow_the_normal_law():
    """A χ² of 4.8e7 normals in 102 bins, and the tail beyond the ziggurat's base strip R = 3.44:
    the test that caught a first version's tail bug (docs/physics.md, The integrator)."""
    edges = np.concatenate([[-np.inf], np.linspace(-5, 5, 101), [np.inf]])
    expected = np.diff(stats.norm.cdf(edges))
    counts = np.zeros(expected.size)
    tail = 0
    n = 0
    moments = np.zeros(4)
    for chunk in range(10):
        z = rng.normal_table(rng.stream_key(99, chunk), 0, 400_000, 12).ravel()
        counts += np.histogram(z, edges)[0]
        tail += int(np.count_nonzero(np.abs(z) > rng.ZIGGURAT_R))
        moments += [z.sum(), (z**2).sum(), (z**3).sum(), (z**4).sum()]
        n += z.size
    chi2 = float(np.sum((counts - n * expected) ** 2 / (n * expected)))
    p_value = stats.chi2.sf(chi2, expected.size - 1)
    print(f"\n{n} normals: chi2 = {chi2:.1f} / {expected.size - 1} (p = {p_value:.3f}; refused below 1e-3)")
    assert p_value > 1e-3
    p_tail = 2 * stats.norm.sf(rng.ZIGGURAT_R)
    check("P(|z| > R)", tail / n, math.sqrt(p_tail * (1 - p_tail) / n), p_tail)
    for power, exact, variance in ((1, 0.0, 1.0), (2, 1.0, 2.0), (3, 0.0, 15.0), (4, 3.0, 96.0)):
        check(f"<z^{power}>", moments[power - 1] / n, math.sqrt(variance / n), exact)


def _coupled_states(params: SimParameters, t_end: float, h_fine: float, levels: int, paths: int,
                    seed: int) -> dict[float, np.ndarray]:
    """Final states (paths, N_THERMAL_STATE) at h_fine·2^k, k < levels, on coupled Brownian paths."""
    p = pack_parameters(params)
    steps = int(round(t_end / h_fine))
    y0 = initial_state(params)
    finals = {h_fine * 2**k: np.empty((paths, N_THERMAL_STATE)) for k in range(levels)}
    for path in range(paths):
        xis = rng.normal_table(rng.stream_key(seed, path), 0, steps, 12)
        for k in range(levels):
            if k:
                xis = sde.coarse_normals(xis)
            h = h_fine * 2**k
            x = np.empty(N_THERMAL_STATE)
            start_state(y0, p, x)
            out = np.empty((2, N_THERMAL_STATE))
            assert sde.advance_with_normals(x, p.copy(), h, np.ascontiguousarray(xis), xis.shape[0], 1e-10, 1e-12,
                                            out) == 0
            finals[h][path] = out[1]
    return finals


def _slope(hs: list[float], errors: list[float], ses: list[float]) -> tuple[float, float]:
    """Least-squares slope of ln |error| against ln h, and its standard error (δ ln e = se/e)."""
    x, y = np.log(hs), np.log(np.abs(errors))
    w = (np.abs(errors) / np.array(ses)) ** 2
    design = np.vstack([np.ones_like(x), x]).T
    cov = np.linalg.inv(design.T @ (design * w[:, None]))
    return float((cov @ (design.T @ (w * y)))[1]), math.sqrt(cov[1, 1])


@pytest.mark.slow
def test_weak_order_2_in_the_dilational_channel():
    """Free dilation (S = 0, d = 0, Σ = 1e6): the scheme's variance recursion v ← R (v + a ξ) + a ξ'
    (R = RK4's e^{-γh}, a = √(Tγh)/2) gives ⟨K_dil⟩(t) exactly; its error against h has slope 2."""
    gamma, temperature, t_end = 1.0, 0.05, 4.0
    params = SimParameters(angular_momentum=[0, 0, 0], d=0.0, gamma=gamma, sigma=1e6, temperature=temperature,
                           sde_dt=0.4)
    h_ref = 0.0125
    finals = _coupled_states(params, t_end, h_ref, 6, 2000, seed=121)
    k_dil = {h: 2.0 * np.sum(f[:, SHAPE_RATE] ** 2, axis=1) for h, f in finals.items()}

    def predicted(h: float) -> float:
        z = -gamma * h
        r = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
        a2 = temperature * gamma * h / 4
        var = 0.0
        for _ in range(int(round(t_end / h))):
            var = r * r * (var + a2) + a2
        return 3 * 2 * var
    exact = 3 * 2 * temperature / 4 * (1 - math.exp(-2 * gamma * t_end))
    hs, errors, ses = [], [], []
    print(f"\nweak order, free dilation: gamma = {gamma}, T = {temperature}, <K_dil>({t_end:g}); 2000 coupled paths, "
          f"reference h = {h_ref}")
    for h in sorted(finals)[2:]:
        difference = k_dil[h] - k_dil[h_ref]
        m, se = float(difference.mean()), float(difference.std(ddof=1) / math.sqrt(difference.size))
        check(f"h = {h}: <K_dil>_h - <K_dil>_ref vs the scheme", m, se, predicted(h) - predicted(h_ref))
        hs.append(h)
        errors.append(m + predicted(h_ref) - exact)      # the error of the mean against the exact value
        ses.append(se)
    slope, se = _slope(hs, errors, ses)
    check("slope of the weak error against h", slope, se, 2.0)


@pytest.mark.slow
def test_strong_order_one_half_with_rotational_noise_and_one_with_additive_noise():
    cases = {
        "rotational noise (S = 0, non-commuting)": (SimParameters(angular_momentum=[0, 0, 0], d=[5.0, 10.0, 20.0],
                                                                  gamma=0.0, sigma=0.1, temperature=0.01,
                                                                  sde_dt=0.1), 0.5),
        "additive noise only (d = 0)": (SimParameters(d=0.0, gamma=0.5, temperature=0.01, sde_dt=0.1), 1.0),
    }
    for name, (params, order) in cases.items():
        finals = _coupled_states(params, 2.0, 0.003125, 6, 100, seed=141)
        ref = finals[0.003125]
        hs, errors, ses = [], [], []
        for h in (0.025, 0.05, 0.1):
            if order == 0.5:
                distance = np.linalg.norm(quaternion_to_matrix(finals[h][:, :4]) - quaternion_to_matrix(ref[:, :4]),
                                          axis=(1, 2))
            else:
                distance = np.linalg.norm(finals[h][:, :N_STATE] - ref[:, :N_STATE], axis=1)
            ms = float(np.mean(distance**2))
            hs.append(h)
            errors.append(math.sqrt(ms))
            ses.append(float(np.std(distance**2, ddof=1) / math.sqrt(distance.size)) / (2 * math.sqrt(ms)))
        slope, se = _slope(hs, errors, ses)
        print(f"\nstrong order, {name}: RMS path error at t = 2 for h = {hs}: "
              f"{[f'{e:.3g}' for e in errors]}; slope {slope:.3f} ± {se:.3f} (order {order}; allowed ± 0.15)")
        assert abs(slope - order) < 0.15


def _numerical_jacobian_eigenvalues(params: SimParameters) -> np.ndarray:
    """Eigenvalues of rhs's Jacobian at the relaxed state in the reduced coordinates (s₂, s₃, r, v):
    s = Qᵀ S is fixed there (q itself turns about S), s₂, s₃ are set by body rotations θ₃ = −s₂/|S|,
    θ₂ = s₃/|S|, and ds/dt = s × ω with ω = 2 q̄ ⊗ dq/dt from rhs."""
    p = pack_parameters(params)
    s_norm = float(np.linalg.norm(params.angular_momentum))
    moments, _ = centrifugal_moments(params.rest_moments, params.sigma, s_norm)
    s_hat = params.angular_momentum / s_norm
    axis = np.cross([1.0, 0.0, 0.0], s_hat)          # the rotation taking e₁ to Ŝ
    rotvec = axis / np.linalg.norm(axis) * math.acos(s_hat[0])
    y = initial_state(params.replace(initial_rotvec=rotvec, initial_moments=moments))

    def field(z: np.ndarray) -> np.ndarray:
        yy = y.copy()
        theta = np.array([0.0, z[1] / s_norm, -z[0] / s_norm])
        angle = float(np.linalg.norm(theta))
        if angle > 0:
            b = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * theta / angle])
            w, x1, x2, x3 = yy[:4]
            yy[:4] = [w * b[0] - x1 * b[1] - x2 * b[2] - x3 * b[3], w * b[1] + x1 * b[0] + x2 * b[3] - x3 * b[2],
                      w * b[2] - x1 * b[3] + x2 * b[0] + x3 * b[1], w * b[3] + x1 * b[2] - x2 * b[1] + x3 * b[0]]
        yy[4:10] += z[2:]
        out = np.empty(N_STATE)
        rhs(yy, p, out)
        w, x1, x2, x3 = yy[:4]
        dw, dx1, dx2, dx3 = out[:4]
        omega = 2 * np.array([w * dx1 - x1 * dw - x2 * dx3 + x3 * dx2, w * dx2 + x1 * dx3 - x2 * dw - x3 * dx1,
                              w * dx3 - x1 * dx2 + x2 * dx1 - x3 * dw])
        s_body = quaternion_to_matrix(yy[:4]).T @ params.angular_momentum
        return np.concatenate([np.cross(s_body, omega)[1:], out[4:10]])
    eps = 1e-6
    jacobian = np.array([(field(eps * e) - field(-eps * e)) / (2 * eps) for e in np.eye(8)]).T
    return np.linalg.eigvals(jacobian)


@pytest.mark.parametrize("values", [dict(), dict(d=0.0), dict(gamma=0.0), dict(sigma=0.02, d=[0.1, 0.3, 0.05]),
                                    dict(d=2.0, gamma=0.5, angular_momentum=[1.0, 2.0, 3.0])])
def test_the_linearised_drift_about_the_relaxed_state_is_rhs_s_jacobian(values):
    """relaxed_state's analytic blocks (orientation, shape) have the eigenvalues of the real rhs's
    Jacobian: the a priori step bound rests on them."""
    params = SimParameters(**values)
    analytic = drift_eigenvalues(params.rest_moments, params.sigma, params.d, params.gamma,
                                 float(np.linalg.norm(params.angular_momentum)))
    numerical = _numerical_jacobian_eigenvalues(params)
    assert np.abs(np.sort(np.abs(analytic)) - np.sort(np.abs(numerical))).max() < 1e-5 * np.abs(numerical).max()
    assert np.abs(np.sort(analytic.real) - np.sort(numerical.real)).max() < 1e-5 * np.abs(numerical).max()


def test_the_energy_check_redoes_the_rare_stiff_steps_of_a_hot_soft_body():
    """At T = 0.1, Σ = 0.1 the shape visits needles (M₁, M₂ → 0, I₃ → 0) where a fixed RK4 step loses
    accuracy; the check sends those drifts to DOP853 (docs/physics.md: 3.1e-4 of the steps at h = 0.05).
    At T = 0.01 none is needed."""
    rows = {}
    for temperature in (0.1, 0.01):
        params = SimParameters(temperature=temperature, sde_dt=0.05, seed=3)
        rows[temperature] = run_batch(Bodies.from_parameters([params] * 24), 400.0, 1.0)
    hot, cold = rows[0.1], rows[0.01]
    steps = hot[:, SUMMARY.offset("steps")].sum()
    fallbacks = hot[:, SUMMARY.offset("drift_fallbacks")].sum()
    print(f"\nenergy check, 24 bodies x 400 time units from the preset start: T = 0.1: {fallbacks:.0f} of {steps:.0f} "
          f"drifts redone ({fallbacks / steps:.1e}); T = 0.01: {cold[:, SUMMARY.offset('drift_fallbacks')].sum():.0f}")
    assert (hot[:, SUMMARY.offset("status")] == 0).all() and (cold[:, SUMMARY.offset("status")] == 0).all()
    assert 0 < fallbacks < 1e-2 * steps and cold[:, SUMMARY.offset("drift_fallbacks")].sum() == 0
    # a redone drift costs DOP853's evaluations on top of RK4's four
    assert hot[:, SUMMARY.offset("evaluations")].sum() > 4 * steps
    assert (cold[:, SUMMARY.offset("evaluations")] == 4 * cold[:, SUMMARY.offset("steps")]).all()


def test_drift_of_a_needle_state_falls_back_and_keeps_the_energy_balance():
    """A state with M₁, M₂ near 0 (I₃ → 0: Ω₃ large): RK4 over h = 0.05 misses the energy balance by far
    more than the tolerance; the redone drift meets it to DOP853's accuracy."""
    params = SimParameters(temperature=0.1, sde_dt=0.05, initial_moments=[1e-4, 2e-4, 1.0],
                           initial_rotvec=[0.3, 0.2, 0.1])
    p = pack_parameters(params)
    x = np.empty(N_THERMAL_STATE)
    start_state(initial_state(params), p, x)
    work = sde.workspace()
    sde.prepare(x, p, work[4])
    stages, K, vec = work[0], work[1], work[2]
    before = sde.mechanical_energy(x, p)
    plain = x.copy()
    sde.rk4_lanes((0,), 1, plain, p, np.array([0.05]), stages[0], stages[1], stages[2], stages[3], stages[4])
    residual_rk4 = sde.mechanical_energy(plain, p) + plain[10] + plain[11] - before
    status, nfev, fell_back = sde.drift(x, p, np.array([0.05]), 0.1, 1e-10, 1e-12, stages[0], stages[1], stages[2], stages[3],
                                        stages[4], stages[5], K, vec)
    residual = sde.mechanical_energy(x, p) + x[10] + x[11] - before
    print(f"\nneedle state: RK4 energy residual {residual_rk4:.2e}, after the fallback {residual:.2e} ({nfev} evaluations)")
    assert status == 0 and fell_back == 1 and nfev > 4
    assert abs(residual_rk4) > 1e-4 * 0.1 + 1e-6 * before and abs(residual) < 1e-9 * before


@pytest.mark.parametrize("thermal", ["isothermal", "adiabatic"])
def test_the_hot_loop_and_its_fallback_are_one_step_after_another_bit_for_bit(thermal):
    """sde.advance (the uncounted loop, a drift that misses its balance redone by the caller) against
    one_step fed the same normals step by step: the same states, bit for bit, on a needle path with redone
    drifts, and the same counts."""
    extra = {"thermal": "adiabatic", "heat_capacity": 5.0} if thermal == "adiabatic" else {}
    params = SimParameters(temperature=0.1, sde_dt=0.05, initial_moments=[1e-2, 2e-2, 1.0],
                           initial_rotvec=[0.3, 0.2, 0.1], **extra)
    p = pack_parameters(params)
    x = np.empty(N_THERMAL_STATE)
    start_state(initial_state(params), p, x)
    key = rng.stream_key(3)
    steps = 200
    loop = x.copy()
    work = sde.workspace()
    sde.prepare(loop, p, work[4])
    status, next_step, taken, nfev, fallbacks, reached = sde.advance(loop, p, key, 0.0, steps * 0.05, 0, 10**6,
                                                                     1e-10, 1e-12, work)
    print(f"\n{thermal}: {taken} steps, {fallbacks} drifts redone, {nfev} evaluations")
    assert status == 0 and next_step == taken == steps and reached == steps * 0.05
    assert 5 <= fallbacks <= steps - 5 and nfev > 4 * steps   # both kinds of step, mixed
    normals = rng.normal_table(key, 0, steps, 12)
    out = np.empty((steps + 1, N_STATE + 1))
    assert sde.advance_with_normals(x.copy(), p.copy(), 0.05, normals, 1, 1e-10, 1e-12, out) == 0
    assert (out[-1, :N_STATE].view(np.uint64) == loop[:N_STATE].view(np.uint64)).all()
    assert out[-1, N_STATE] == sde.temperature_of(loop, p)
    # the counts: one_step by one_step, as advance_with_normals takes them
    y, q, one = x.copy(), p.copy(), sde.workspace()
    sde.prepare(y, q, one[4])
    _, turning = sde.amplitudes(q, 0.05, one)
    counted = np.zeros(2, np.int64)
    for k in range(steps):
        status, n, fell_back = sde.one_step(y, q, one[4], 0.05, normals[k], 1e-10, 1e-12, turning, one)
        assert status == 0
        counted += (n, fell_back)
    assert (y.view(np.uint64) == loop.view(np.uint64)).all()
    assert (nfev, fallbacks) == tuple(counted)
