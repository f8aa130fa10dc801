"""Right-hand side of the dissipative Euler equations (compiled) and energies.

The state removes the two singularities of the source's variables
(docs/physics.md, "Numerical hazards"): a unit quaternion instead of the
rotation vector Λ (singular at |Λ| = 2π), and shape coordinates r_α = √M_α
instead of (M, Π) (ν = Π/M is singular at M_α → 0). The layout of the state
and parameter vectors is in :mod:`.layout`.

Everything is computed in the principal (body) frame: with s = Qᵀ S,
Ω_p = s / I, the body-frame angular velocity of the principal axes is
ω = Ω_p − d ∘ (Ω_p × s) and dq/dt = ½ q ⊗ (0, ω).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._compiled import kernel
from .layout import (
    D_E_DISS,
    D_E_MECH,
    D_INERTIA_0,
    D_K_DIL,
    D_K_ROT,
    D_MOMENTS_0,
    D_OMEGA_BODY_0,
    D_OMEGA_LAB_0,
    D_PI_0,
    D_QUAT_0,
    D_RATE_DIFFUSION,
    D_RATE_FRICTION,
    D_ROTATION_0,
    D_S_BODY_0,
    D_SPIN_BODY_0,
    D_SPIN_LAB_0,
    D_V_EL,
    E_DIFFUSION,
    E_FRICTION,
    N_DERIVED,
    N_PARAMS,
    N_STATE,
    P_D,
    P_GAMMA,
    P_HEAT_CAPACITY,
    P_MOMENT_LIMIT,
    P_NOISE,
    P_REST,
    P_RIGID,
    P_S,
    P_SDE_DT,
    P_SIGMA,
    P_TEMPERATURE,
    P_WELL,
    QUAT,
    SHAPE,
    SHAPE_0,
    SHAPE_RATE,
    SHAPE_RATE_0,
)
from .parameters import SimParameters

# E_mech never increases and V_el ≤ E_mech, so an exact solution keeps
# |M_α − M_α^rest| ≤ √(2 Σ_α E_mech). Moments past twice that bound mean the
# numerical solution has run away (docs/physics.md, "Numerical hazards").
MOMENT_BOUND_MARGIN = 2.0


def pack_parameters(params: SimParameters) -> np.ndarray:
    """Flatten a parameter set into the vector the compiled kernels read."""
    noise = params.thermal_noise
    return pack_parameter_rows(
        1, d=params.d, gamma=params.gamma, sigma=params.sigma, rest_moments=params.rest_moments,
        angular_momentum=params.angular_momentum, rigid=params.rigid, temperature=params.temperature,
        # the thermal model (docs/physics.md, "Thermal fluctuations"); C = inf is the bath (isothermal)
        heat_capacity=params.heat_capacity if params.adiabatic else np.inf, noise=1.0 if noise else 0.0,
        sde_step=params.sde_step if noise else np.nan, well=params.drift_scales[1] if noise else np.nan)[0]


def pack_parameter_rows(n: int, *, d: Any, gamma: Any, sigma: Any, rest_moments: Any, angular_momentum: Any,
                        rigid: bool, temperature: Any, heat_capacity: Any, noise: Any, sde_step: Any,
                        well: Any) -> np.ndarray:
    """The packed vectors (n, N_PARAMS) of n bodies: each argument one value for all (a triple, a number)
    or one per body ((n, 3), (n,)). :func:`pack_parameters` is the case n = 1 (sweeps pack blocks)."""
    p = np.zeros((n, N_PARAMS))
    p[:, P_D:P_D + 3] = 0.0 if rigid else d
    p[:, P_GAMMA:P_GAMMA + 3] = gamma
    p[:, P_SIGMA:P_SIGMA + 3] = sigma
    p[:, P_REST:P_REST + 3] = rest_moments
    p[:, P_S:P_S + 3] = angular_momentum
    p[:, P_RIGID] = 1.0 if rigid else 0.0
    p[:, P_MOMENT_LIMIT:P_MOMENT_LIMIT + 3] = np.inf
    p[:, P_TEMPERATURE] = temperature
    p[:, P_HEAT_CAPACITY] = heat_capacity
    p[:, P_NOISE] = noise
    p[:, P_SDE_DT] = sde_step
    p[:, P_WELL] = well
    return p


def initial_state(params: SimParameters) -> np.ndarray:
    """State vector at t = 0 from Λ(0), M(0) and Π(0)."""
    return initial_states(quaternion_from_rotvec(params.initial_rotvec), params.start_moments,
                          params.start_dilational_momentum)[0]


def initial_states(quaternions: np.ndarray, start_moments: np.ndarray,
                   start_dilational_momentum: np.ndarray) -> np.ndarray:
    """States (n, N_STATE) at t = 0 from q(0) (n, 4), M(0) and Π(0) (n, 3; or one for all);
    :func:`initial_state` is the case n = 1."""
    quaternions = np.atleast_2d(quaternions)
    y = np.zeros((quaternions.shape[0], N_STATE))
    y[:, QUAT] = quaternions
    r = np.sqrt(start_moments)
    y[:, SHAPE] = r
    y[:, SHAPE_RATE] = start_dilational_momentum / (2.0 * r)
    return y


def quaternion_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of exp([Λ]×); any |Λ| is fine."""
    theta = float(np.linalg.norm(rotvec))
    half = 0.5 * theta
    # sin(θ/2)/θ with its series near 0
    k = 0.5 - theta**2 / 48.0 if theta < 1e-4 else np.sin(half) / theta
    return np.array([np.cos(half), *(k * np.asarray(rotvec, dtype=float))])


# --- physics helpers shared by the kernels -------------------------------------
# Plain kernels, not inline_kernel: LLVM inlines them and rhs compiles to the same
# machine code as with the formulas written out (201 instructions, no call). Inlined at
# numba-IR level, a helper that takes arrays brings reference-count calls on them
# (rhs: 300 instructions, 8 calls; derived over 6001 samples 3× slower).
#
# Lanes: the batch advances S bodies at once in flat arrays indexed [row·S + lane]
# (structure of arrays, :mod:`.lanes`); a single state vector is the case S = 1. The
# helpers read slot ``j`` of a state array and lane ``l`` of a parameter array (the same
# lane, or the j-th sample of lane l's step); both are 0 for a plain vector.

#: the lane tag of a plain state vector: one lane (S = len(tag), a compile-time constant)
ONE_LANE = (0,)


@kernel
def lane_quaternion_norm(y, S, j):  # pragma: no cover - compiled
    """|q| of the quaternion (w, x, y, z) in slot j of the flat lane array y."""
    w, x, yq, z = y[j], y[S + j], y[2 * S + j], y[3 * S + j]
    return np.sqrt(w * w + x * x + yq * yq + z * z)


@kernel
def quaternion_norm(q):  # pragma: no cover - compiled
    """|q| of the quaternion (w, x, y, z) in q[0:4] (a state, a sample or a derived row)."""
    return lane_quaternion_norm(q, 1, 0)


@kernel
def lane_moments(y, j, p, lane, S):  # pragma: no cover - compiled
    """M_α of slot j of the lane array y with lane l's parameters: r_α², or M^rest if rigid.

    Both values are computed and one is selected (no branch), so a loop over lanes with
    rigid and soft bodies mixed stays vectorized.
    """
    rigid = p[P_RIGID * S + lane] != 0.0
    r0, r1, r2 = y[SHAPE_0 * S + j], y[(SHAPE_0 + 1) * S + j], y[(SHAPE_0 + 2) * S + j]
    rest0, rest1, rest2 = p[P_REST * S + lane], p[(P_REST + 1) * S + lane], p[(P_REST + 2) * S + lane]
    m0, m1, m2 = r0 * r0, r1 * r1, r2 * r2
    return (rest0 if rigid else m0), (rest1 if rigid else m1), (rest2 if rigid else m2)


@kernel
def current_moments(y, p):  # pragma: no cover - compiled
    """M_α of state ``y``: r_α², or M^rest in Euler's rigid limit (p[P_RIGID])."""
    return lane_moments(y, 0, p, 0, 1)


@kernel
def principal_inertia(m0, m1, m2):  # pragma: no cover - compiled
    """Principal moments of inertia I_α = 4 (M₁ + M₂ + M₃ − M_α) from the central moments."""
    trace = m0 + m1 + m2
    return 4.0 * (trace - m0), 4.0 * (trace - m1), 4.0 * (trace - m2)


@kernel
def body_angular_momentum(w, x, y, z, s0, s1, s2):  # pragma: no cover - compiled
    """s = Qᵀ S for the unit quaternion (w, x, y, z) of Q: S rotated by the conjugate quaternion.

    v' = v + 2w (u × v) + 2 u × (u × v) with u = −(x, y, z): fewer operations than
    building Qᵀ, and the one formula rhs, derived and the summary all use.
    """
    ux, uy, uz = -x, -y, -z
    tx = 2.0 * (uy * s2 - uz * s1)
    ty = 2.0 * (uz * s0 - ux * s2)
    tz = 2.0 * (ux * s1 - uy * s0)
    return (s0 + w * tx + (uy * tz - uz * ty),
            s1 + w * ty + (uz * tx - ux * tz),
            s2 + w * tz + (ux * ty - uy * tx))


@kernel
def rhs_lanes(tag, L, y, p, out):  # pragma: no cover - compiled
    """dy/dt of every lane: out[k·S + l] from y[k·S + l] and p[k·S + l], l < L (S = len(tag)).

    The dissipative (or, with p[P_RIGID], Euler's rigid) equations. S, the layout, is a
    compile-time constant; L (= S) the runtime trip count: with a constant one LLVM
    unrolls the lane loop fully and the unrolled code is not vectorized, with a runtime
    one the loop is vectorized behind one alias check per pair of arrays. Branch-free
    (the rigid case selects 0), so lanes of both kinds share the vector instructions.
    """
    S = len(tag)
    for lane in range(L):
        w, x, yq, z = y[lane], y[S + lane], y[2 * S + lane], y[3 * S + lane]
        norm = lane_quaternion_norm(y, S, lane)
        b0, b1, b2 = body_angular_momentum(w / norm, x / norm, yq / norm, z / norm,
                                           p[P_S * S + lane], p[(P_S + 1) * S + lane], p[(P_S + 2) * S + lane])
        rigid = p[P_RIGID * S + lane] != 0.0
        m0, m1, m2 = lane_moments(y, lane, p, lane, S)
        i0, i1, i2 = principal_inertia(m0, m1, m2)
        o0, o1, o2 = b0 / i0, b1 / i1, b2 / i2          # Ω_p
        c0 = o1 * b2 - o2 * b1                          # Ω_p × s = R (Ω × S)
        c1 = o2 * b0 - o0 * b2
        c2 = o0 * b1 - o1 * b0
        d0, d1, d2 = p[P_D * S + lane], p[(P_D + 1) * S + lane], p[(P_D + 2) * S + lane]
        a0, a1, a2 = o0 - d0 * c0, o1 - d1 * c1, o2 - d2 * c2   # ω, body frame
        # dq/dt = ½ q ⊗ (0, ω); uses q itself so |q| is an exact invariant
        out[lane] = 0.5 * (-x * a0 - yq * a1 - z * a2)
        out[S + lane] = 0.5 * (w * a0 + yq * a2 - z * a1)
        out[2 * S + lane] = 0.5 * (w * a1 + z * a0 - x * a2)
        out[3 * S + lane] = 0.5 * (w * a2 + x * a1 - yq * a0)
        omega_sq = o0 * o0 + o1 * o1 + o2 * o2
        r0, r1, r2 = y[SHAPE_0 * S + lane], y[(SHAPE_0 + 1) * S + lane], y[(SHAPE_0 + 2) * S + lane]
        v0, v1, v2 = y[SHAPE_RATE_0 * S + lane], y[(SHAPE_RATE_0 + 1) * S + lane], y[(SHAPE_RATE_0 + 2) * S + lane]
        g0, g1, g2 = p[P_GAMMA * S + lane], p[(P_GAMMA + 1) * S + lane], p[(P_GAMMA + 2) * S + lane]
        rest0, rest1, rest2 = p[P_REST * S + lane], p[(P_REST + 1) * S + lane], p[(P_REST + 2) * S + lane]
        sigma0, sigma1, sigma2 = p[P_SIGMA * S + lane], p[(P_SIGMA + 1) * S + lane], p[(P_SIGMA + 2) * S + lane]
        # dv/dt = r (|Ω_p|² − Ω_p,α²) − ½ r σ_α − γ v, σ_α = (M_α − M_rest)/Σ_α
        q0 = r0 * (omega_sq - o0 * o0) - 0.5 * r0 * (m0 - rest0) / sigma0 - g0 * v0
        q1 = r1 * (omega_sq - o1 * o1) - 0.5 * r1 * (m1 - rest1) / sigma1 - g1 * v1
        q2 = r2 * (omega_sq - o2 * o2) - 0.5 * r2 * (m2 - rest2) / sigma2 - g2 * v2
        diffusion = d0 * c0 * c0 + d1 * c1 * c1 + d2 * c2 * c2
        friction = 4.0 * (g0 * v0 * v0 + g1 * v1 * v1 + g2 * v2 * v2)
        # a rigid body's shape stands still and dissipates nothing
        out[SHAPE_0 * S + lane] = 0.0 if rigid else v0
        out[(SHAPE_0 + 1) * S + lane] = 0.0 if rigid else v1
        out[(SHAPE_0 + 2) * S + lane] = 0.0 if rigid else v2
        out[SHAPE_RATE_0 * S + lane] = 0.0 if rigid else q0
        out[(SHAPE_RATE_0 + 1) * S + lane] = 0.0 if rigid else q1
        out[(SHAPE_RATE_0 + 2) * S + lane] = 0.0 if rigid else q2
        out[E_DIFFUSION * S + lane] = 0.0 if rigid else diffusion
        out[E_FRICTION * S + lane] = 0.0 if rigid else friction


@kernel
def rhs(y: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """dy/dt of the dissipative (or, with p[P_RIGID], Euler's rigid) equations: one lane of rhs_lanes."""
    rhs_lanes(ONE_LANE, 1, y, p, out)


# --- derived quantities of samples (compiled, one pass) ---------------------

@kernel
def derived(ys: np.ndarray, p: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Physical quantities of each state row of ``ys`` (n, N_STATE) → (n, N_DERIVED)."""
    n = ys.shape[0]
    out = np.empty((n, N_DERIVED))
    rigid = p[P_RIGID] != 0.0
    S = p[P_S:P_S + 3]
    for k in range(n):
        y = ys[k]
        o = out[k]
        norm = quaternion_norm(y)
        w, x, yy, z = y[0] / norm, y[1] / norm, y[2] / norm, y[3] / norm
        o[D_QUAT_0], o[D_QUAT_0 + 1], o[D_QUAT_0 + 2], o[D_QUAT_0 + 3] = w, x, yy, z
        # Q (body → lab), row-major; column α is e_α in the lab frame
        q = o[D_ROTATION_0:D_ROTATION_0 + 9]
        q[0], q[1], q[2] = 1 - 2 * (yy * yy + z * z), 2 * (x * yy - w * z), 2 * (x * z + w * yy)
        q[3], q[4], q[5] = 2 * (x * yy + w * z), 1 - 2 * (x * x + z * z), 2 * (yy * z - w * x)
        q[6], q[7], q[8] = 2 * (x * z - w * yy), 2 * (yy * z + w * x), 1 - 2 * (x * x + yy * yy)
        moments = o[D_MOMENTS_0:D_MOMENTS_0 + 3]
        moments[0], moments[1], moments[2] = current_moments(y, p)
        for a in range(3):
            o[D_PI_0 + a] = 0.0 if rigid else 2.0 * y[SHAPE_0 + a] * y[SHAPE_RATE_0 + a]
        inertia = o[D_INERTIA_0:D_INERTIA_0 + 3]
        inertia[0], inertia[1], inertia[2] = principal_inertia(moments[0], moments[1], moments[2])
        s = o[D_S_BODY_0:D_S_BODY_0 + 3]
        spin = o[D_SPIN_BODY_0:D_SPIN_BODY_0 + 3]
        s[0], s[1], s[2] = body_angular_momentum(w, x, yy, z, S[0], S[1], S[2])
        k_rot = 0.0
        for a in range(3):
            spin[a] = s[a] / inertia[a]                                  # Ω_p
            k_rot += 0.5 * s[a] * spin[a]
        c0 = spin[1] * s[2] - spin[2] * s[1]                              # Ω_p × s
        c1 = spin[2] * s[0] - spin[0] * s[2]
        c2 = spin[0] * s[1] - spin[1] * s[0]
        d0 = 0.0 if rigid else p[P_D]
        d1 = 0.0 if rigid else p[P_D + 1]
        d2 = 0.0 if rigid else p[P_D + 2]
        omega = o[D_OMEGA_BODY_0:D_OMEGA_BODY_0 + 3]
        omega[0], omega[1], omega[2] = spin[0] - d0 * c0, spin[1] - d1 * c1, spin[2] - d2 * c2
        for i in range(3):
            o[D_OMEGA_LAB_0 + i] = q[3 * i] * omega[0] + q[3 * i + 1] * omega[1] + q[3 * i + 2] * omega[2]
            o[D_SPIN_LAB_0 + i] = q[3 * i] * spin[0] + q[3 * i + 1] * spin[1] + q[3 * i + 2] * spin[2]
        k_dil = 0.0
        v_el = 0.0
        friction = 0.0
        if not rigid:
            for a in range(3):
                k_dil += 2.0 * y[SHAPE_RATE_0 + a] ** 2
                v_el += 0.5 * (moments[a] - p[P_REST + a]) ** 2 / p[P_SIGMA + a]
                friction += 4.0 * p[P_GAMMA + a] * y[SHAPE_RATE_0 + a] ** 2
        o[D_K_ROT], o[D_K_DIL], o[D_V_EL] = k_rot, k_dil, v_el
        o[D_E_MECH] = k_rot + k_dil + v_el
        o[D_E_DISS] = y[E_DIFFUSION] + y[E_FRICTION]
        o[D_RATE_DIFFUSION] = d0 * c0 * c0 + d1 * c1 * c1 + d2 * c2 * c2
        o[D_RATE_FRICTION] = friction
    return out


@kernel
def apply_moment_bound(y, p):  # pragma: no cover - compiled
    """Set p's moment bound from state y: M_rest + MOMENT_BOUND_MARGIN √(2 Σ E_mech(y))."""
    energy = derived(np.ascontiguousarray(y).reshape(1, y.size), p)[0, D_E_MECH]
    for a in range(3):
        p[P_MOMENT_LIMIT + a] = p[P_REST + a] + MOMENT_BOUND_MARGIN * np.sqrt(2.0 * p[P_SIGMA + a] * energy)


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

