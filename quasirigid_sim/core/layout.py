"""Layouts of the flat arrays the compiled kernels share (one home for each offset).

State vector (``N_STATE`` numbers; see docs/physics.md, "State and coordinates"):

* ``QUAT``        unit quaternion (w, x, y, z) of Q, body → lab
* ``SHAPE``       r_α with M_α = r_α² (regular where M_α → 0)
* ``SHAPE_RATE``  v_α = dr_α/dt, so Π_α = 2 r_α v_α and K_dil = 2 Σ v_α²
* ``E_DIFFUSION`` energy dissipated by orientational diffusion so far
* ``E_FRICTION``  energy dissipated by dilational friction so far

Parameter vector (``N_PARAMS``): d, γ, Σ, M^rest, S (3 each), the rigid flag
and the per-axis moment bound of the blow-up check.

Integer offsets (``*_0``) are what compiled code indexes with (numba folds
module-level ints into constants); the slices are for numpy callers.
"""

from __future__ import annotations

# --- state -------------------------------------------------------------------
QUAT_0, SHAPE_0, SHAPE_RATE_0, E_DIFFUSION, E_FRICTION = 0, 4, 7, 10, 11
N_STATE = 12
QUAT = slice(QUAT_0, QUAT_0 + 4)
SHAPE = slice(SHAPE_0, SHAPE_0 + 3)
SHAPE_RATE = slice(SHAPE_RATE_0, SHAPE_RATE_0 + 3)

# --- parameters --------------------------------------------------------------
P_D, P_GAMMA, P_SIGMA, P_REST, P_S, P_RIGID, P_MOMENT_LIMIT = 0, 3, 6, 9, 12, 15, 16
N_PARAMS = 19

# --- derived quantities of a sample (columns of equations.derived) -----------
D_QUAT_0 = 0           # unit quaternion (4)
D_MOMENTS_0 = 4        # M (3)
D_PI_0 = 7             # Π (3)
D_INERTIA_0 = 10       # I (3)
D_S_BODY_0 = 13        # s = Qᵀ S (3)
D_SPIN_BODY_0 = 16     # Ω_p = s / I (3)
D_OMEGA_BODY_0 = 19    # ω, body frame (3)
D_OMEGA_LAB_0 = 22     # ω, lab frame (3)
D_SPIN_LAB_0 = 25      # Ω, lab frame (3)
D_K_ROT, D_K_DIL, D_V_EL, D_E_MECH, D_E_DISS, D_RATE_DIFFUSION, D_RATE_FRICTION = range(28, 35)
D_ROTATION_0 = 35      # Q, row-major (9)
N_DERIVED = 44


def _triple(start: int) -> slice:
    return slice(start, start + 3)


D_QUAT = slice(D_QUAT_0, D_QUAT_0 + 4)
D_MOMENTS, D_PI, D_INERTIA = _triple(D_MOMENTS_0), _triple(D_PI_0), _triple(D_INERTIA_0)
D_S_BODY, D_SPIN_BODY = _triple(D_S_BODY_0), _triple(D_SPIN_BODY_0)
D_OMEGA_BODY, D_OMEGA_LAB, D_SPIN_LAB = _triple(D_OMEGA_BODY_0), _triple(D_OMEGA_LAB_0), _triple(D_SPIN_LAB_0)
D_ROTATION = slice(D_ROTATION_0, D_ROTATION_0 + 9)
