"""The thermal model's derived results, computed independently of the package (docs/physics.md,
"Thermal fluctuations"): the stationary densities, the Arrhenius barrier, Favro's correlations, and a
statistics helper that prints every comparison with its standard error and tolerance.

Isothermal: ρ ∝ exp(−E_mech/T) on Haar(SO(3)) × dr dv (r = √M, v = dr/dt); adiabatic: (E_tot − E_mech)^C.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import integrate, optimize

#: tolerances are this many standard errors of the sample
SE_TOLERANCE = 4.0


def check(name: str, value: float, se: float, expected: float, k: float = SE_TOLERANCE) -> None:
    """Print value ± se against the expectation with the tolerance k·se, and assert it."""
    z = (value - expected) / se if se > 0 else math.inf
    print(f"  {name:42s} {value: .6g} ± {se:.2g} (expected {expected: .6g}; z = {z:+.2f}; tolerance "
          f"{k:g} se = {k * se:.2g})")
    assert abs(value - expected) <= k * se, name


def mean_se(per_body: np.ndarray) -> tuple[float, float]:
    """Mean and standard error over independent bodies (axis 0)."""
    per_body = np.asarray(per_body, dtype=float)
    return float(per_body.mean()), float(per_body.std(ddof=1) / math.sqrt(per_body.shape[0]))


def ratio_se(numerator: np.ndarray, denominator: np.ndarray) -> tuple[float, float]:
    """⟨num⟩/⟨den⟩ over independent bodies (axis 0) and its standard error (delta method)."""
    num, den = numerator.mean(axis=tuple(range(1, numerator.ndim))), denominator.mean(
        axis=tuple(range(1, denominator.ndim)))
    r = num.mean() / den.mean()
    return float(r), float((num - r * den).std(ddof=1) / math.sqrt(num.size) / den.mean())


def inertia(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    return 4.0 * (m.sum(-1, keepdims=True) - m)


def centrifugal_minimum(axis: int, rest: np.ndarray, sigma: np.ndarray, s_norm: float) -> tuple[float, np.ndarray]:
    """min over M of |S|²/(2 I_axis(M)) + V_el(M), by a general minimiser (not the fixed point)."""
    def energy(m: np.ndarray) -> float:
        return 0.5 * s_norm**2 / inertia(m)[axis] + 0.5 * float(np.sum((m - rest) ** 2 / sigma))
    result = optimize.minimize(energy, rest, method="Nelder-Mead",
                               options=dict(xatol=1e-13, fatol=1e-15, maxiter=40_000))
    return float(result.fun), result.x


def barrier(rest: np.ndarray, sigma: np.ndarray, s_norm: float) -> float:
    """Δ = E*(e₂) − E*(e₁): the lowest saddle of E_mech above its minimum (the shape relaxed at each)."""
    return centrifugal_minimum(1, rest, sigma, s_norm)[0] - centrifugal_minimum(0, rest, sigma, s_norm)[0]


def favro(d: np.ndarray, temperature: float, t: float) -> np.ndarray:
    """⟨e_α(t)·e_α(0)⟩ = exp(−T (d_β + d_γ) t) of body-frame rotational diffusion."""
    d = np.asarray(d, dtype=float)
    return np.exp(-temperature * (d.sum() - d) * t)


def moment_bin_probabilities(rest: float, sigma: float, temperature: float, edges: np.ndarray,
                             power: float = -0.5) -> np.ndarray:
    """Bin probabilities of M ∝ M^power exp(−(M − M_rest)²/(2TΣ)) on M > 0 (S = 0; power −½ derived)."""
    def mass(a: float, b: float) -> float:
        # in r = √M: M^power dM = 2 r^(2 power + 1) dr, regular at 0
        def density(r: float) -> float:
            return 2.0 * r ** (2 * power + 1) * math.exp(-(r * r - rest) ** 2 / (2 * temperature * sigma))
        return integrate.quad(density, math.sqrt(max(a, 0.0)), math.sqrt(b), limit=200)[0]
    top = max(edges[-1], rest + 40 * math.sqrt(temperature * sigma))
    probabilities = np.array([mass(a, min(b, top)) for a, b in zip(edges[:-1], edges[1:], strict=True)])
    return probabilities / mass(0.0, top)


@numba.njit(cache=True)
def _n_density(n1s, phis, rg, wr, rest, sigma, s_norm, temperature):  # pragma: no cover - compiled
    """∫ d³r exp(−(K_rot(n, r²) + V_el(r²))/T) at n = (n1, √(1−n1²) cos φ, √(1−n1²) sin φ)."""
    out = np.zeros((n1s.size, phis.size))
    na = rg.shape[1]
    for i in range(n1s.size):
        n1 = n1s[i]
        st = math.sqrt(max(1.0 - n1 * n1, 0.0))
        for j in range(phis.size):
            n2 = st * math.cos(phis[j])
            n3 = st * math.sin(phis[j])
            acc = 0.0
            for a in range(na):
                m0 = rg[0, a] ** 2
                v0 = 0.5 * (m0 - rest[0]) ** 2 / sigma[0]
                for b in range(na):
                    m1 = rg[1, b] ** 2
                    v1 = v0 + 0.5 * (m1 - rest[1]) ** 2 / sigma[1]
                    w01 = wr[0, a] * wr[1, b]
                    for c in range(na):
                        m2 = rg[2, c] ** 2
                        tr = m0 + m1 + m2
                        k = 0.5 * s_norm * s_norm * (n1 * n1 / (4 * (tr - m0)) + n2 * n2 / (4 * (tr - m1))
                                                     + n3 * n3 / (4 * (tr - m2)))
                        acc += w01 * wr[2, c] * math.exp(-(k + v1 + 0.5 * (m2 - rest[2]) ** 2 / sigma[2]) / temperature)
            out[i, j] = acc
    return out


def alignment_bin_probabilities(rest: np.ndarray, sigma: np.ndarray, s_norm: float, temperature: float,
                                edges: np.ndarray, nr: int = 24, nphi: int = 16, nsub: int = 8,
                                width: float = 9.0) -> np.ndarray:
    """Bin probabilities of |e₁·Ŝ| = |n₁| under ρ(n) ∝ ∫ d³r exp(−[K_rot(n, r²) + V_el(r²)]/T), n uniform
    on the sphere (Haar's projection): the shape integrated out. Gauss–Legendre in r over the thermal
    range of both wells' shapes, in n₁ within each bin; the density depends on φ through cos 2φ, so
    φ ∈ [0, π/2) suffices."""
    x, w = np.polynomial.legendre.leggauss(nr)
    rg, wr = np.empty((3, nr)), np.empty((3, nr))
    wells = [centrifugal_minimum(axis, rest, sigma, s_norm)[1] for axis in (0, 1)]
    for a in range(3):
        spread = math.sqrt(temperature * sigma[a])
        lo = max(0.0, min(wells[0][a], wells[1][a], rest[a]) - width * spread)
        hi = max(wells[0][a], wells[1][a], rest[a]) + width * spread
        rlo, rhi = math.sqrt(lo), math.sqrt(hi)
        rg[a] = 0.5 * (rhi - rlo) * x + 0.5 * (rhi + rlo)
        wr[a] = 0.5 * (rhi - rlo) * w
    xs, ws = np.polynomial.legendre.leggauss(nsub)
    points = np.concatenate([0.5 * (b - a) * xs + 0.5 * (b + a) for a, b in zip(edges[:-1], edges[1:], strict=True)])
    weights = np.concatenate([0.5 * (b - a) * ws for a, b in zip(edges[:-1], edges[1:], strict=True)])
    phis = (np.arange(nphi) + 0.5) * 0.5 * math.pi / nphi
    density = _n_density(points, phis, rg, wr, np.asarray(rest, float), np.asarray(sigma, float), s_norm,
                         temperature).mean(axis=1)
    probabilities = (density * weights).reshape(len(edges) - 1, nsub).sum(axis=1)
    return probabilities / probabilities.sum()


def rigid_alignment_bin_probabilities(inertia_: np.ndarray, s_norm: float, temperature: float,
                                      edges: np.ndarray) -> np.ndarray:
    """The same for a rigid body of inertia I (the alternative that test 4 rules out)."""
    from scipy.special import i0e
    n1 = np.linspace(0.0, 1.0, 20001)
    a = s_norm**2 / (2 * temperature)
    u = 1 - n1**2
    mean = 0.5 * (1 / inertia_[1] + 1 / inertia_[2])
    half = 0.5 * (1 / inertia_[1] - 1 / inertia_[2])
    density = np.exp(-a * (n1**2 / inertia_[0] + u * mean) + a * u * abs(half)) * i0e(a * u * half)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(n1))])
    probabilities = np.diff(np.interp(edges, n1, cdf))
    return probabilities / probabilities.sum()
