"""A plain implementation of the source's equations with scipy's solve_ivp.

Written straight from docs/physics.md in the source's own variables (rotation vector
Λ with B(Λ), moments M, dilational momentum Π = dM/dt), numpy only, no
compiled code and nothing shared with the package. Λ is kept at |Λ| ≤ π by
the substitution Λ → Λ (1 − 2π/|Λ|) at a terminal event. Used by the
tests as an independent check and by benchmarks/bench_core.py as the baseline.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def hat(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm_so3(lam):
    """exp([Λ]×) by Rodrigues' formula."""
    theta = np.linalg.norm(lam)
    if theta < 1e-12:
        return np.eye(3) + hat(lam)
    k = hat(lam / theta)
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k


def b_matrix(lam):
    """B(Λ), the inverse left Jacobian of SO(3), with its series near 0."""
    theta = np.linalg.norm(lam)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * hat(lam) + hat(lam) @ hat(lam) / 12.0
    n = hat(lam / theta)
    return np.eye(3) - 0.5 * theta * n + (1 - 0.5 * theta * np.sin(theta) / (1 - np.cos(theta))) * n @ n


def make_rhs(d, gamma, sigma, rest, S, rigid=False):
    d, gamma, sigma, rest, S = (np.broadcast_to(np.asarray(x, float), (3,)) for x in (d, gamma, sigma, rest, S))

    def rhs(t, y):
        lam, M, Pi = y[0:3], y[3:6], y[6:9]
        if rigid:
            M = rest
        R = expm_so3(-lam)                     # rows are e_alpha
        inertia_p = 4.0 * (M.sum() - M)
        inertia_lab = R.T @ np.diag(inertia_p) @ R
        omega = np.linalg.solve(inertia_lab, S)
        if rigid:
            dlam = b_matrix(lam) @ omega
            return np.concatenate([dlam, np.zeros(7)])
        D = R.T @ np.diag(d) @ R
        cross = np.cross(omega, S)
        dlam = b_matrix(lam) @ (omega - D @ cross)
        omega_p = R @ omega
        nu = Pi / M
        sig = (M - rest) / sigma
        K = M * (0.5 * nu**2 + 2.0 * (omega_p @ omega_p - omega_p**2) - sig)
        dPi = K - gamma * Pi
        dE = cross @ D @ cross + np.sum(gamma * Pi**2 / M)
        return np.concatenate([dlam, Pi, dPi, [dE]])

    return rhs


def solve_reference(d, gamma, sigma, rest, S, lam0, t_eval, rtol=1e-10, atol=1e-12,
                    rigid=False, M0=None, method="DOP853"):
    """States (len(t_eval), 10) = [Λ, M, Π, E_dissipated] at t_eval."""
    rhs = make_rhs(d, gamma, sigma, rest, S, rigid)
    y = np.concatenate([lam0, rest if M0 is None else M0, np.zeros(3), [0.0]])

    def wrap(t, y):
        return np.linalg.norm(y[0:3]) - (np.pi + 0.5)

    wrap.terminal = True
    wrap.direction = 1
    t0, t_end = 0.0, float(t_eval[-1])
    out = np.empty((len(t_eval), 10))
    while True:
        pending = t_eval[t_eval >= t0]
        sol = solve_ivp(rhs, (t0, t_end), y, method=method, t_eval=pending, events=wrap,
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(sol.message)
        out[len(t_eval) - len(pending): len(t_eval) - len(pending) + sol.y.shape[1]] = sol.y.T
        if sol.status != 1:
            return out
        t0 = float(sol.t_events[0][0])
        y = sol.y_events[0][0].copy()
        theta = np.linalg.norm(y[0:3])
        y[0:3] *= 1.0 - 2.0 * np.pi / theta     # same rotation, |Λ| ≤ π


def principal_axes(lam_samples):
    """e_1, e_2, e_3 (rows) in the lab frame for each Λ sample: (n, 3, 3)."""
    return np.array([expm_so3(-lam) for lam in lam_samples])
