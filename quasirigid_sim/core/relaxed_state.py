"""The relaxed state and the drift linearised about it (numpy only: parameter checks use it).

A relaxed body spins about e₁ ∥ ±S with its shape at the centrifugal
equilibrium (docs/physics.md, "Centrifugal equilibrium"). About that spin the
drift's Jacobian splits into an orientation block (docs/physics.md, "Tail
relaxation rate") and a shape block (the shape equations at steady spin,
"Tail rate of a lightly damped shape"), because the orientation enters the
shape's forcing and the shape the orientation's coefficients only at second
order. Two scales of the thermal model come from it (docs/physics.md,
"Thermal fluctuations"):

* the fastest mode |λ|_max, which bounds the stochastic step a priori
  (h·|λ|_max, :data:`STEP_PER_RATE_LIMIT`) and sets its default
  (:data:`STEP_PER_RATE_DEFAULT`);
* the curvature |S|² (1/I₂ − 1/I₁) of the e₁ well, which sets the thermal
  spread of the precession amplitude.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: the default stochastic step is STEP_PER_RATE_DEFAULT / |λ|_max: the 1 % level of the means for every
#: preset, including γ = 0 (case d), where only the rotational coupling damps RK4's error in the shape
STEP_PER_RATE_DEFAULT = 0.18
#: a step with h·|λ|_max above this is refused: there RK4 damps the fastest mode's variance by several
#: % (the presets' means are off by 4–15 % at h·|λ|_max ≈ 0.5, 6–32 % at 0.7)
STEP_PER_RATE_LIMIT = 0.5


def inertia(moments: np.ndarray) -> np.ndarray:
    """I_α = 4 (M₁ + M₂ + M₃ − M_α), as :func:`.equations.principal_inertia` computes it."""
    trace = moments[0] + moments[1] + moments[2]
    return np.array([4.0 * (trace - moments[0]), 4.0 * (trace - moments[1]), 4.0 * (trace - moments[2])])


def centrifugal_moments(rest: np.ndarray, sigma: np.ndarray, s_norm: float, axis: int = 0,
                        tol: float = 1e-14, max_iterations: int = 10_000) -> tuple[np.ndarray, float] | None:
    """M and Ω of the spin about e_axis at its centrifugal equilibrium, or None without one.

    The fixed point M_axis = M_axis^rest, M_β = M_β^rest + 2 Σ_β Ω² (β ≠ axis), Ω = |S| / I_axis(M)
    (the minimiser of |S|²/(2 I_axis) + V_el). A very soft body has none (docs/physics.md, hazard 5).
    """
    across = np.ones(3)
    across[axis] = 0.0
    moments = np.asarray(rest, dtype=float).copy()
    for _ in range(max_iterations):
        omega = s_norm / inertia(moments)[axis]
        new = rest + 2.0 * sigma * omega**2 * across
        if np.max(np.abs(new - moments)) < tol:
            return new, s_norm / inertia(new)[axis]
        if not np.all(np.isfinite(new)):
            return None
        moments = new
    return None


def drift_eigenvalues(rest: np.ndarray, sigma: np.ndarray, d: np.ndarray, gamma: np.ndarray,
                      s_norm: float) -> np.ndarray:
    """The 8 eigenvalues of the drift's Jacobian about the spin about e₁ (the 9th, the angle about S, is 0).

    Orientation (s₂, s₃): [[−d₃ S² a, −S b], [S a, −d₂ S² b]]; shape (r, v): dr = v,
    dv_α = r_α (S²/I₁² [α ≠ 1] − σ_α/2) − γ_α v_α with I₁ = 4 (r₂² + r₃²). Without a
    centrifugal equilibrium the rest shape stands in for it (an estimate).
    """
    relaxed = centrifugal_moments(rest, sigma, s_norm)
    moments = rest if relaxed is None else relaxed[0]
    inv = 1.0 / inertia(moments)
    a, b = inv[1] - inv[0], inv[2] - inv[0]
    s2 = s_norm * s_norm
    orientation = np.array([[-d[2] * s2 * a, -s_norm * b], [s_norm * a, -d[1] * s2 * b]])
    i1 = 4.0 * (moments[1] + moments[2])
    force = np.zeros((3, 3))   # ∂(dv_α/dt)/∂r_β
    force[0, 0] = -0.5 * (3.0 * moments[0] - rest[0]) / sigma[0]
    for k in (1, 2):
        force[k, k] = s2 / i1**2 - 16.0 * moments[k] * s2 / i1**3 - 0.5 * (3.0 * moments[k] - rest[k]) / sigma[k]
    force[1, 2] = force[2, 1] = -16.0 * math.sqrt(moments[1] * moments[2]) * s2 / i1**3
    shape = np.block([[np.zeros((3, 3)), np.eye(3)], [force, -np.diag(gamma)]])
    return np.concatenate([np.linalg.eigvals(orientation), np.linalg.eigvals(shape)])


@functools.lru_cache(maxsize=4096)
def _scales(rest: tuple, sigma: tuple, d: tuple, gamma: tuple, s_norm: float) -> tuple[float, float]:
    rest_a, sigma_a = np.array(rest), np.array(sigma)
    fastest = float(np.max(np.abs(drift_eigenvalues(rest_a, sigma_a, np.array(d), np.array(gamma), s_norm))))
    relaxed = centrifugal_moments(rest_a, sigma_a, s_norm)
    well = math.nan
    if relaxed is not None and s_norm > 0:
        inv = 1.0 / inertia(relaxed[0])
        if inv[1] > inv[0]:
            well = s_norm * s_norm * float(inv[1] - inv[0])
    return fastest, well


def drift_scales(rest: np.ndarray, sigma: np.ndarray, d: np.ndarray, gamma: np.ndarray,
                 s_norm: float) -> tuple[float, float]:
    """(|λ|_max, |S|² a): the drift's fastest rate and the curvature of the e₁ well (NaN if e₁ is
    not the major axis of the relaxed shape, or S = 0). Cached: sweeps validate many equal bodies."""
    return _scales(*(tuple(float(v) for v in x) for x in (rest, sigma, d, gamma)), float(s_norm))
