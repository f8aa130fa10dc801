"""Right-hand side of the dissipative Euler equations (compiled) and energies.

State layout (12 numbers), chosen to remove the two singularities of the
source's variables (MODEL.md, hazards 1 and 2):

* ``y[0:4]``  unit quaternion (w, x, y, z) of Q, body → lab. Regular
  everywhere, unlike the rotation vector Λ at |Λ| = 2π.
* ``y[4:7]``  shape coordinates r_α with M_α = r_α²; regular at M_α → 0,
  where ν = Π/M is singular.
* ``y[7:10]`` v_α = dr_α/dt, so Π_α = 2 r_α v_α and K_dil = 2 Σ v_α².
* ``y[10]``   energy dissipated by orientational diffusion, ∫ (Ω×S)ᵀD(Ω×S) dt
* ``y[11]``   energy dissipated by dilational friction, ∫ Σ γ_α Π_α²/M_α dt

Everything is computed in the principal (body) frame: with s = Qᵀ S,
Ω_p = s / I, the body-frame angular velocity of the principal axes is
ω = Ω_p − d ∘ (Ω_p × s) and dq/dt = ½ q ⊗ (0, ω).
"""

from __future__ import annotations

import numba
import numpy as np

from .parameters import SimParameters

N_STATE = 12
QUAT = slice(0, 4)
SHAPE = slice(4, 7)
SHAPE_RATE = slice(7, 10)
E_DIFFUSION = 10
E_FRICTION = 11

# Layout of the flat parameter vector handed to compiled code.
P_D, P_GAMMA, P_SIGMA, P_REST, P_S, P_RIGID, P_MOMENT_LIMIT = 0, 3, 6, 9, 12, 15, 16
N_PARAMS = 19

# E_mech never increases and V_el ≤ E_mech, so an exact solution keeps
# |M_α − M_α^rest| ≤ √(2 Σ_α E_mech). Moments past twice that bound mean the
# numerical solution has run away (MODEL.md, hazard 5).
MOMENT_BOUND_MARGIN = 2.0


def pack_parameters(params: SimParameters) -> np.ndarray:
    """Flatten a parameter set into the vector the compiled kernels read."""
    p = np.zeros(N_PARAMS)
    p[P_D:P_D + 3] = 0.0 if params.rigid else params.d
    p[P_GAMMA:P_GAMMA + 3] = params.gamma
    p[P_SIGMA:P_SIGMA + 3] = params.sigma
    p[P_REST:P_REST + 3] = params.rest_moments
    p[P_S:P_S + 3] = params.angular_momentum
    p[P_RIGID] = 1.0 if params.rigid else 0.0
    p[P_MOMENT_LIMIT:P_MOMENT_LIMIT + 3] = np.inf
    return p


def moment_bound(params: SimParameters, y: np.ndarray) -> np.ndarray:
    """Largest M_α an accurate solution from state ``y`` can reach (per axis)."""
    from .trajectory import Trajectory

    energy = Trajectory(np.zeros(1), y[None, :], params).mechanical_energy[0]
    return params.rest_moments + MOMENT_BOUND_MARGIN * np.sqrt(2.0 * params.sigma * energy)


def initial_state(params: SimParameters) -> np.ndarray:
    """State vector at t = 0 from Λ(0), M(0) and Π(0)."""
    y = np.zeros(N_STATE)
    y[QUAT] = quaternion_from_rotvec(params.initial_rotvec)
    r = np.sqrt(params.start_moments)
    y[SHAPE] = r
    y[SHAPE_RATE] = params.start_dilational_momentum / (2.0 * r)
    return y


def quaternion_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of exp([Λ]×); any |Λ| is fine."""
    theta = float(np.linalg.norm(rotvec))
    half = 0.5 * theta
    # sin(θ/2)/θ with its series near 0
    k = 0.5 - theta**2 / 48.0 if theta < 1e-4 else np.sin(half) / theta
    return np.array([np.cos(half), *(k * np.asarray(rotvec, dtype=float))])


@numba.njit(cache=True, fastmath=False)
def rhs(y: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """dy/dt of the dissipative (or, with p[P_RIGID], Euler's rigid) equations."""
    w, x, yq, z = y[0], y[1], y[2], y[3]
    norm = np.sqrt(w * w + x * x + yq * yq + z * z)
    wn, xn, yn, zn = w / norm, x / norm, yq / norm, z / norm
    s0, s1, s2 = p[P_S], p[P_S + 1], p[P_S + 2]
    # s = Qᵀ S: rotate S by the conjugate quaternion (u → −u)
    ux, uy, uz = -xn, -yn, -zn
    tx = 2.0 * (uy * s2 - uz * s1)
    ty = 2.0 * (uz * s0 - ux * s2)
    tz = 2.0 * (ux * s1 - uy * s0)
    b0 = s0 + wn * tx + (uy * tz - uz * ty)
    b1 = s1 + wn * ty + (uz * tx - ux * tz)
    b2 = s2 + wn * tz + (ux * ty - uy * tx)

    rigid = p[P_RIGID] != 0.0
    if rigid:
        m0, m1, m2 = p[P_REST], p[P_REST + 1], p[P_REST + 2]
    else:
        m0, m1, m2 = y[4] * y[4], y[5] * y[5], y[6] * y[6]
    trace = m0 + m1 + m2
    i0, i1, i2 = 4.0 * (trace - m0), 4.0 * (trace - m1), 4.0 * (trace - m2)
    o0, o1, o2 = b0 / i0, b1 / i1, b2 / i2          # Ω_p
    c0 = o1 * b2 - o2 * b1                          # Ω_p × s = R (Ω × S)
    c1 = o2 * b0 - o0 * b2
    c2 = o0 * b1 - o1 * b0
    d0, d1, d2 = p[P_D], p[P_D + 1], p[P_D + 2]
    a0, a1, a2 = o0 - d0 * c0, o1 - d1 * c1, o2 - d2 * c2   # ω, body frame
    # dq/dt = ½ q ⊗ (0, ω); uses q itself so |q| is an exact invariant
    out[0] = 0.5 * (-x * a0 - yq * a1 - z * a2)
    out[1] = 0.5 * (w * a0 + yq * a2 - z * a1)
    out[2] = 0.5 * (w * a1 + z * a0 - x * a2)
    out[3] = 0.5 * (w * a2 + x * a1 - yq * a0)
    if rigid:
        for k in range(4, 12):
            out[k] = 0.0
        return
    omega_sq = o0 * o0 + o1 * o1 + o2 * o2
    r0, r1, r2 = y[4], y[5], y[6]
    v0, v1, v2 = y[7], y[8], y[9]
    g0, g1, g2 = p[P_GAMMA], p[P_GAMMA + 1], p[P_GAMMA + 2]
    out[4] = v0
    out[5] = v1
    out[6] = v2
    # dv/dt = r (|Ω_p|² − Ω_p,α²) − ½ r σ_α − γ v, σ_α = (M_α − M_rest)/Σ_α
    out[7] = r0 * (omega_sq - o0 * o0) - 0.5 * r0 * (m0 - p[P_REST]) / p[P_SIGMA] - g0 * v0
    out[8] = r1 * (omega_sq - o1 * o1) - 0.5 * r1 * (m1 - p[P_REST + 1]) / p[P_SIGMA + 1] - g1 * v1
    out[9] = r2 * (omega_sq - o2 * o2) - 0.5 * r2 * (m2 - p[P_REST + 2]) / p[P_SIGMA + 2] - g2 * v2
    out[10] = d0 * c0 * c0 + d1 * c1 * c1 + d2 * c2 * c2
    out[11] = 4.0 * (g0 * v0 * v0 + g1 * v1 * v1 + g2 * v2 * v2)


# --- derived quantities of samples (compiled, one pass) ---------------------

# Columns of derived(): each name is a Trajectory property (see trajectory.py).
D_QUAT, D_MOMENTS, D_PI, D_INERTIA = slice(0, 4), slice(4, 7), slice(7, 10), slice(10, 13)
D_S_BODY, D_SPIN_BODY, D_OMEGA_BODY = slice(13, 16), slice(16, 19), slice(19, 22)
D_OMEGA_LAB, D_SPIN_LAB = slice(22, 25), slice(25, 28)
D_K_ROT, D_K_DIL, D_V_EL, D_E_MECH, D_E_DISS, D_RATE_DIFFUSION, D_RATE_FRICTION = range(28, 35)
D_ROTATION = slice(35, 44)
N_DERIVED = 44


@numba.njit(cache=True)
def derived(ys: np.ndarray, p: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Physical quantities of each state row of ``ys`` (n, 12) → (n, N_DERIVED)."""
    n = ys.shape[0]
    out = np.empty((n, N_DERIVED))
    rigid = p[P_RIGID] != 0.0
    S = p[P_S:P_S + 3]
    for k in range(n):
        y = ys[k]
        o = out[k]
        norm = np.sqrt(y[0] ** 2 + y[1] ** 2 + y[2] ** 2 + y[3] ** 2)
        w, x, yy, z = y[0] / norm, y[1] / norm, y[2] / norm, y[3] / norm
        o[0], o[1], o[2], o[3] = w, x, yy, z
        # Q (body → lab), row-major; column α is e_α in the lab frame
        q = o[35:44]
        q[0], q[1], q[2] = 1 - 2 * (yy * yy + z * z), 2 * (x * yy - w * z), 2 * (x * z + w * yy)
        q[3], q[4], q[5] = 2 * (x * yy + w * z), 1 - 2 * (x * x + z * z), 2 * (yy * z - w * x)
        q[6], q[7], q[8] = 2 * (x * z - w * yy), 2 * (yy * z + w * x), 1 - 2 * (x * x + yy * yy)
        trace = 0.0
        for a in range(3):
            if rigid:
                o[4 + a] = p[P_REST + a]
                o[7 + a] = 0.0
            else:
                o[4 + a] = y[4 + a] ** 2
                o[7 + a] = 2.0 * y[4 + a] * y[7 + a]
            trace += o[4 + a]
        k_rot = 0.0
        for a in range(3):
            o[10 + a] = 4.0 * (trace - o[4 + a])
            o[13 + a] = q[a] * S[0] + q[3 + a] * S[1] + q[6 + a] * S[2]   # s = Qᵀ S
            o[16 + a] = o[13 + a] / o[10 + a]                            # Ω_p
            k_rot += 0.5 * o[13 + a] * o[16 + a]
        c0 = o[17] * o[15] - o[18] * o[14]                               # Ω_p × s
        c1 = o[18] * o[13] - o[16] * o[15]
        c2 = o[16] * o[14] - o[17] * o[13]
        d0 = 0.0 if rigid else p[P_D]
        d1 = 0.0 if rigid else p[P_D + 1]
        d2 = 0.0 if rigid else p[P_D + 2]
        o[19], o[20], o[21] = o[16] - d0 * c0, o[17] - d1 * c1, o[18] - d2 * c2
        for i in range(3):
            o[22 + i] = q[3 * i] * o[19] + q[3 * i + 1] * o[20] + q[3 * i + 2] * o[21]
            o[25 + i] = q[3 * i] * o[16] + q[3 * i + 1] * o[17] + q[3 * i + 2] * o[18]
        k_dil = 0.0
        v_el = 0.0
        friction = 0.0
        if not rigid:
            for a in range(3):
                k_dil += 2.0 * y[7 + a] ** 2
                v_el += 0.5 * (o[4 + a] - p[P_REST + a]) ** 2 / p[P_SIGMA + a]
                friction += 4.0 * p[P_GAMMA + a] * y[7 + a] ** 2
        o[28], o[29], o[30] = k_rot, k_dil, v_el
        o[31] = k_rot + k_dil + v_el
        o[32] = y[10] + y[11]
        o[33] = d0 * c0 * c0 + d1 * c1 * c1 + d2 * c2 * c2
        o[34] = friction
    return out


# --- vectorised helpers (numpy) ----------------------------------------------

def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices Q (…, 3, 3) of unit quaternions (…, 4), w first.

    Columns of Q are the principal unit vectors e₁, e₂, e₃ in the lab frame.
    """
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)

