"""The stochastic integrator of the thermal model (compiled): one step, and fixed steps to a time.

docs/physics.md, "Thermal fluctuations", The integrator. One step of size h
is a palindromic Strang splitting of exact noise sub-flows around one RK4
step D of today's right-hand side (:func:`.equations.rhs`):

* isothermal: ``X₁X₂X₃ V | D(h) | V X₃X₂X₁`` — X_α the exact Brownian
  rotation about body axis α by √(2Td_α) ΔW, V the kicks v_α += √(Tγ_α/2) ΔW
  (ΔW ~ N(0, h/2));
* adiabatic: ``X₁X₂X₃ U₁U₂U₃ | D_κ(h) | U₃U₂U₁ X₃X₂X₁`` — D_κ with d and γ
  multiplied by κ = 1 + 1/(2C) (Stratonovich form), the thermal energy
  ℰ gaining what the loss integrals gain; X_α and U_α conserve E_mech + ℰ
  exactly (a rotation of (v_α, √(ℰ/2)) for U_α).

Weak order 2, strong order ½ (1 with additive noise only). Each D is checked
by its energy balance (E_mech + losses is constant along D): a residual above
``ENERGY_CHECK_TEMPERATURE``·T + ``ENERGY_CHECK_RELATIVE``·E_mech redoes it
from the same state with the core's adaptive DOP853 (a posteriori check of
the step; the a priori one is in :func:`.parameters.validate`).

The kernels work on the extended state of :data:`.layout.N_THERMAL_STATE`
numbers (ℰ at ``THERMAL_ENERGY``) and draw the step's normals from
:func:`.rng.normals` by step index, so a path is a pure function of
(seed, stream, replica) and the steps taken.
"""

from __future__ import annotations

import math

import numpy as np

from . import dop853
from ._compiled import inline_kernel, kernel, uncounted_kernel
from .equations import (
    ONE_LANE,
    body_angular_momentum,
    current_moments,
    lane_moments,
    lane_quaternion_norm,
    principal_inertia,
    quaternion_norm,
    rhs,
    rhs_lanes,
)
from .lanes import FLOAT_ROWS, INT_ROWS, N_STATS, ONE_BODY, advance_single, lane_views, load_state
from .layout import (
    E_DIFFUSION,
    E_FRICTION,
    N_PARAMS,
    N_STATE,
    N_THERMAL_STATE,
    P_D,
    P_GAMMA,
    P_HEAT_CAPACITY,
    P_MOMENT_LIMIT,
    P_REST,
    P_RIGID,
    P_S,
    P_SDE_DT,
    P_SIGMA,
    P_TEMPERATURE,
    SHAPE_0,
    SHAPE_RATE_0,
    THERMAL_ENERGY,
)
from .rng import SLOTS_PER_STEP, normals

#: slots of a step's normals: kicks of the first and second half, rotations of the first and second half
KICK_FIRST, KICK_SECOND, TURN_FIRST, TURN_SECOND = 0, 3, 6, 9
#: the drift's energy check: residual allowed per step, in units of T and of |E_mech|
ENERGY_CHECK_TEMPERATURE, ENERGY_CHECK_RELATIVE = 1e-4, 1e-6
#: DOP853 steps a redone drift may take before the step counts as failed (stiff: "step too small")
FALLBACK_MAX_STEPS = 100_000
#: most steps step_count gives (far above any step limit, far below int64's range)
STEP_COUNT_MAX = 2.0 ** 62
#: the moment bound at T > 0 allows E_mech(0) + THERMAL_MARGIN·T (isothermal; an adiabatic body has
#: E_mech ≤ E_mech(0) + ℰ(0) exactly): V_el beyond it has Boltzmann weight < e^-40 at the bound's factor 2
THERMAL_MARGIN = 10.0
#: below this |angle| cos and sin come from their Taylor series (truncated after x¹⁰ / x¹¹: < 1e-21; the sums
#: round to libm's results or 1 ulp beside them): the steps' angles are that small, and libm's cos and sin
#: cost ~10× more
_SERIES_ANGLE = 0.05


def new_workspace() -> tuple[np.ndarray, ...]:
    """Scratch arrays of one path (allocated once per run, not per step): see :func:`workspace`."""
    return workspace()


@kernel
def workspace():  # pragma: no cover - compiled
    """(RK4 stages and backup, the DOP853 fallback's one-lane workspace (:mod:`.lanes`: floats, ints),
    the step's normals, p with d and γ × κ, body-frame S, 1/I, the sub-flows' amplitudes (turn, kick),
    the step h as the one lane of :func:`rk4_lanes`)."""
    return (np.empty((6, N_THERMAL_STATE)), np.zeros(FLOAT_ROWS + ONE_BODY), np.zeros(INT_ROWS + N_STATS, np.int64),
            np.zeros(SLOTS_PER_STEP), np.empty(N_PARAMS), np.empty(3), np.empty(3), np.empty((2, 3)), np.zeros(1))


# --- small helpers -----------------------------------------------------------------

@inline_kernel
def cos_sin(x):  # pragma: no cover - compiled
    """(cos x, sin x), by their series to x¹⁰ / x¹¹ for small x."""
    if abs(x) < _SERIES_ANGLE:
        # on the adiabatic step's critical path (each turn needs the one before): constant reciprocals
        # (folded), not divisions, and the polynomials in x² by Estrin's scheme (in pairs, then x⁴):
        # 3 multiply-add levels after x⁴ instead of Horner's 5. The leading 1 (and x) is added last, to the
        # small rest: added first, its rounding made 1 in 5 results differ from libm's by an ulp
        x2 = x * x
        x4 = x2 * x2
        c = 1.0 + ((-0.5 * x2) + x4 * ((1.0 / 24 - x2 * (1.0 / 720))
                                       + x4 * (1.0 / 40320 - x2 * (1.0 / 3628800))))
        s = x + x * ((-x2 * (1.0 / 6)) + x4 * ((1.0 / 120 - x2 * (1.0 / 5040))
                                               + x4 * (1.0 / 362880 - x2 * (1.0 / 39916800))))
        return c, s
    return math.cos(x), math.sin(x)


@inline_kernel
def rotate_body(x, axis, phi):  # pragma: no cover - compiled
    """q ← q ⊗ (cos φ/2, sin φ/2 e_axis): the exact rotation by φ about a body axis."""
    if phi == 0.0:
        return
    c, s = cos_sin(0.5 * phi)
    _turn_quaternion(x, axis, c, s)


@inline_kernel
def _turn_quaternion(x, axis, c, s):  # pragma: no cover - compiled
    """q ← q ⊗ (c, s e_axis) with c, s the cosine and sine of half the angle."""
    w, i, j, k = x[0], x[1], x[2], x[3]
    if axis == 0:
        x[0], x[1], x[2], x[3] = w * c - i * s, i * c + w * s, j * c + k * s, k * c - j * s
    elif axis == 1:
        x[0], x[1], x[2], x[3] = w * c - j * s, i * c - k * s, j * c + w * s, k * c + i * s
    else:
        x[0], x[1], x[2], x[3] = w * c - k * s, i * c + j * s, j * c - i * s, k * c + w * s


@inline_kernel
def _normalise(x):  # pragma: no cover - compiled
    inverse = 1.0 / quaternion_norm(x)    # one division, not four
    for k in range(4):
        x[k] *= inverse


@inline_kernel
def lane_mechanical_energy(y, S, j, p, lane):  # pragma: no cover - compiled
    """E_mech = K_rot + K_dil + V_el of slot j of the flat lane array y (rows of S) with lane ``lane``'s
    parameters (the first N_STATE rows). The elastic terms are computed and selected (no branch), so a
    loop over lanes stays vectorized."""
    norm = lane_quaternion_norm(y, S, j)
    s0, s1, s2 = body_angular_momentum(y[j] / norm, y[S + j] / norm, y[2 * S + j] / norm, y[3 * S + j] / norm,
                                       p[P_S * S + lane], p[(P_S + 1) * S + lane], p[(P_S + 2) * S + lane])
    m0, m1, m2 = lane_moments(y, j, p, lane, S)
    i0, i1, i2 = principal_inertia(m0, m1, m2)
    energy = 0.5 * (s0 * s0 / i0 + s1 * s1 / i1 + s2 * s2 / i2)
    v0, v1, v2 = y[SHAPE_RATE_0 * S + j], y[(SHAPE_RATE_0 + 1) * S + j], y[(SHAPE_RATE_0 + 2) * S + j]
    soft = energy + 2.0 * (v0 ** 2 + v1 ** 2 + v2 ** 2)
    soft += 0.5 * ((m0 - p[P_REST * S + lane]) ** 2 / p[P_SIGMA * S + lane]
                   + (m1 - p[(P_REST + 1) * S + lane]) ** 2 / p[(P_SIGMA + 1) * S + lane]
                   + (m2 - p[(P_REST + 2) * S + lane]) ** 2 / p[(P_SIGMA + 2) * S + lane])
    return soft if p[P_RIGID * S + lane] == 0.0 else energy


@inline_kernel
def mechanical_energy(y, p):  # pragma: no cover - compiled
    """E_mech = K_rot + K_dil + V_el of state ``y`` (the first N_STATE numbers): one lane."""
    return lane_mechanical_energy(y, 1, 0, p, 0)


@inline_kernel
def is_adiabatic(p):  # pragma: no cover - compiled
    """An isolated body (C finite) rather than a bath (C = inf)."""
    return np.isfinite(p[P_HEAT_CAPACITY])


@inline_kernel
def drift_parameters(p, pk, adiabatic):  # pragma: no cover - compiled
    """The parameters the drift runs on: pk (p with d, γ × κ, :func:`prepare`) for an adiabatic body, else p."""
    return pk if adiabatic else p


@inline_kernel
def temperature_of(x, p):  # pragma: no cover - compiled
    """T now: ℰ/C of an adiabatic body, the bath's T otherwise."""
    if is_adiabatic(p):
        return x[THERMAL_ENERGY] / p[P_HEAT_CAPACITY]
    return p[P_TEMPERATURE]


@kernel
def prepare(x, p, pk):  # pragma: no cover - compiled
    """Set p's moment bound for a path starting at ``x``, and pk = p with d, γ × κ (the adiabatic drift).

    The bound is today's M_rest + 2 √(2 Σ E) (docs/physics.md, hazard 5) with E = E_mech + ℰ for an
    adiabatic body (exact: E_mech never exceeds it) and E_mech + THERMAL_MARGIN·T in a bath.
    """
    energy = mechanical_energy(x, p)
    energy += x[THERMAL_ENERGY] if is_adiabatic(p) else THERMAL_MARGIN * p[P_TEMPERATURE]
    for a in range(3):
        p[P_MOMENT_LIMIT + a] = p[P_REST + a] + 2.0 * np.sqrt(2.0 * p[P_SIGMA + a] * energy)
    kappa = 1.0 + 0.5 / p[P_HEAT_CAPACITY]
    for k in range(N_PARAMS):
        pk[k] = p[k]
    for a in range(3):
        pk[P_D + a] = kappa * p[P_D + a]
        pk[P_GAMMA + a] = kappa * p[P_GAMMA + a]


# --- the drift D: RK4, checked by its energy balance ------------------------------------

# The hot kernels take their scratch arrays one by one, unpacked once per advance: a row view
# (ws[0]) or a tuple item made per step costs reference counting (~0.3 µs per step measured).

@inline_kernel
def rk4_lanes(tag, L, x, p, h, k1, k2, k3, k4, arg):  # pragma: no cover - compiled
    """One classical RK4 step of rhs on every lane l < L of the flat lane array x (rows of S = len(tag), the
    first N_STATE rows), lane l by h[l] (k1–k4: stages, arg: the stage argument; as rhs_lanes, L the runtime
    trip count that lets LLVM vectorize the loops). One lane (ONE_LANE, L = 1) is the scalar step."""
    S = len(tag)
    rhs_lanes(tag, L, x, p, k1)
    for i in range(N_STATE):
        for lane in range(L):
            m = i * S + lane
            arg[m] = x[m] + 0.5 * h[lane] * k1[m]
    rhs_lanes(tag, L, arg, p, k2)
    for i in range(N_STATE):
        for lane in range(L):
            m = i * S + lane
            arg[m] = x[m] + 0.5 * h[lane] * k2[m]
    rhs_lanes(tag, L, arg, p, k3)
    for i in range(N_STATE):
        for lane in range(L):
            m = i * S + lane
            arg[m] = x[m] + h[lane] * k3[m]
    rhs_lanes(tag, L, arg, p, k4)
    for i in range(N_STATE):
        for lane in range(L):
            m = i * S + lane
            x[m] += h[lane] * (k1[m] + 2.0 * (k2[m] + k3[m]) + k4[m]) / 6.0


@inline_kernel
def lane_energy_before(x, S, j, p, lane):  # pragma: no cover - compiled
    """(E_mech, E_mech + the losses so far) of slot j of the lane array x before a drift: what its energy
    balance compares with."""
    mech = lane_mechanical_energy(x, S, j, p, lane)
    return mech, mech + x[E_DIFFUSION * S + j] + x[E_FRICTION * S + j]


@inline_kernel
def lane_balanced(x, S, j, p, lane, mech, before, temperature):  # pragma: no cover - compiled
    """Whether the drift that led to slot j of the lane array x kept its energy balance (E_mech + losses
    constant): the residual within ENERGY_CHECK_TEMPERATURE·T + ENERGY_CHECK_RELATIVE·|E_mech| (a NaN
    residual, RK4 having left the domain, fails)."""
    residual = lane_mechanical_energy(x, S, j, p, lane) + x[E_DIFFUSION * S + j] + x[E_FRICTION * S + j] - before
    return abs(residual) <= ENERGY_CHECK_TEMPERATURE * temperature + ENERGY_CHECK_RELATIVE * abs(mech)


@kernel
def _drift_adaptive(x, p, h, rtol, atol, lane_floats, lane_ints):  # pragma: no cover - compiled
    """D over h by the core's adaptive DOP853 (the fallback): (status, nfev).

    The one driver loop of :mod:`.lanes` on a one-lane workspace (its buffers: the
    path's scratch), single mode, no samples, ending exactly on h.
    """
    tag = (0,)
    w = lane_views(tag, lane_floats, lane_ints)
    load_state(w, 0, x, p, rtol, atol)
    w.body[0] = 0
    rhs(w.y, w.p, w.K[0])
    status, _, _, nfev = advance_single(tag, lane_floats, lane_ints, h, np.empty(0), np.empty((0, N_STATE)), 0, 1,
                                        FALLBACK_MAX_STEPS)
    if status == dop853.MAX_STEPS:
        return dop853.STEP_TOO_SMALL, 1 + nfev
    if status != dop853.OK:
        return status, 1 + nfev
    for i in range(N_STATE):
        x[i] = w.y[i]
    return dop853.OK, 1 + nfev


@inline_kernel
def _drift_rk4(x, p, hv, temperature, k1, k2, k3, k4, arg, backup):  # pragma: no cover - compiled
    """The D sub-flow over h = hv[0] by RK4, checked by its energy balance: True if accepted; else x is as
    before."""
    mech, before = lane_energy_before(x, 1, 0, p, 0)
    for i in range(N_STATE):
        backup[i] = x[i]
    rk4_lanes(ONE_LANE, 1, x, p, hv, k1, k2, k3, k4, arg)
    if lane_balanced(x, 1, 0, p, 0, mech, before, temperature):
        return True
    for i in range(N_STATE):
        x[i] = backup[i]
    return False


@inline_kernel
def drift(x, p, hv, temperature, rtol, atol, k1, k2, k3, k4, arg, backup, lane_floats,
          lane_ints):  # pragma: no cover - compiled
    """The D sub-flow over h = hv[0]: (status, nfev, 1 if redone by DOP853 else 0)."""
    if _drift_rk4(x, p, hv, temperature, k1, k2, k3, k4, arg, backup):
        return dop853.OK, 4, 0
    status, nfev = _drift_adaptive(x, p, hv[0], rtol, atol, lane_floats, lane_ints)
    return status, 4 + nfev, 1


@inline_kernel
def _energy_of_angle(phi, k_axis, s1, s2, u1, u2):  # pragma: no cover - compiled
    """K_rot after turning the body-frame pair (s1, s2) by φ (the component along the axis is fixed)."""
    c, s = cos_sin(phi)
    a = c * s1 + s * s2
    b = -s * s1 + c * s2
    return k_axis + 0.5 * (a * a * u1 + b * b * u2)


@kernel
def _turn_angle_rk4(total, k_axis, s1, s2, u1, u2, coef, dw):  # pragma: no cover - compiled
    """φ(dw) of :func:`_adiabatic_turn` by RK4 in w on 8 sub-increments, stopping where ℰ reaches 0 (the
    rare large turn: not inlined, so that the six inlined turns of a step stay small)."""
    phi = 0.0
    dws = dw / 8.0
    for _ in range(8):
        e1 = total - _energy_of_angle(phi, k_axis, s1, s2, u1, u2)
        if not e1 > 0:
            break
        r1 = coef * math.sqrt(e1)
        e2 = total - _energy_of_angle(phi + 0.5 * dws * r1, k_axis, s1, s2, u1, u2)
        if not e2 >= 0:
            break
        r2 = coef * math.sqrt(e2)
        e3 = total - _energy_of_angle(phi + 0.5 * dws * r2, k_axis, s1, s2, u1, u2)
        if not e3 >= 0:
            break
        r3 = coef * math.sqrt(e3)
        e4 = total - _energy_of_angle(phi + dws * r3, k_axis, s1, s2, u1, u2)
        if not e4 >= 0:
            break
        trial = phi + dws * (r1 + 2.0 * (r2 + r3) + coef * math.sqrt(e4)) / 6.0
        if not total - _energy_of_angle(trial, k_axis, s1, s2, u1, u2) >= 0:
            break
        phi = trial
    return phi


@inline_kernel
def _adiabatic_turn(x, axis, coef, dw, sb, inv_i):  # pragma: no cover - compiled
    """The adiabatic rotational noise of one axis over the Brownian increment dw.

    Along it E_mech + ℰ = A is constant, so with ℰ = A − K_rot(φ) the angle obeys
    dφ/dw = coef √(A − K_rot(φ)), coef = √(2 d_α / C): solved by its Taylor series to dw⁴
    (odd local error O(dw⁵): weak O(h³)), or by RK4 in w on 8 sub-increments when ℰ changes by
    more than ~10 % (stopping where ℰ reaches 0: √ℰ is not Lipschitz there and the sub-flow
    alone reaches it; this is its minimal solution). ℰ is then set from the exact K_rot(φ).
    sb, inv_i: body-frame S and 1/I of x (sb is updated). False if ℰ went negative.
    """
    if coef == 0.0 or dw == 0.0:
        return True
    b1 = 1 if axis == 0 else (2 if axis == 1 else 0)
    b2 = 2 if axis == 0 else (0 if axis == 1 else 1)
    s1, s2, u1, u2 = sb[b1], sb[b2], inv_i[b1], inv_i[b2]
    k_axis = 0.5 * sb[axis] ** 2 * inv_i[axis]
    g0 = x[THERMAL_ENERGY]
    total = g0 + k_axis + 0.5 * (s1 * s1 * u1 + s2 * s2 * u2)
    if g0 == 0.0:
        return True               # no thermal energy, no noise: the sub-flow is the identity
    if not g0 > 0:
        return False
    # g(φ) = A − K(φ): g′ = −s1 s2 Δ, g″ = −(s2² − s1²) Δ, g‴ = −4 g′ (Δ = u1 − u2). With
    # y = coef √g₀ dw, u = g′/g₀ and v = g″/g₀ the series of φ(dw) to dw⁴ is
    # φ = y (1 + y (u/4 + y (v/12 + y u (v − 8)/96)))
    delta = u1 - u2
    inv_g = 1.0 / g0
    u = -s1 * s2 * delta * inv_g
    v = -(s2 * s2 - s1 * s1) * delta * inv_g
    y = coef * math.sqrt(g0) * dw
    if abs(0.5 * u * y) < 0.05:
        # the same polynomial by Estrin's scheme (y² beside the pairs): shorter latency, as in cos_sin
        phi = y * ((1.0 + 0.25 * u * y) + (y * y) * (v * (1.0 / 12.0) + y * (u * (v - 8.0) * (1.0 / 96.0))))
    else:
        phi = _turn_angle_rk4(total, k_axis, s1, s2, u1, u2, coef, dw)
    ch, sh = cos_sin(0.5 * phi)   # the half angle turns the quaternion; the double-angle formulas, s
    c, s = 1.0 - 2.0 * sh * sh, 2.0 * sh * ch
    a = c * s1 + s * s2
    b = -s * s1 + c * s2
    sb[b1] = a
    sb[b2] = b
    energy = total - k_axis - 0.5 * (a * a * u1 + b * b * u2)
    if not energy >= 0:
        if energy > -1e-12 * total:
            energy = 0.0          # round-off at the boundary ℰ = 0
        else:
            return False
    _turn_quaternion(x, axis, ch, sh)
    x[THERMAL_ENERGY] = energy
    return True


@inline_kernel
def _adiabatic_kicks(x, coef, sq, xi, first):  # pragma: no cover - compiled
    """U_α for α = 0, 1, 2: (v_α, u = √(ℰ/2)) turned by coef_α √(h/2) ξ (exact; u ≥ 0 is kept)."""
    u = math.sqrt(0.5 * x[THERMAL_ENERGY])
    for a in range(3):
        if coef[a] != 0.0:
            v = x[SHAPE_RATE_0 + a]
            c, s = cos_sin(coef[a] * sq * xi[first + a])
            x[SHAPE_RATE_0 + a] = v * c + u * s
            u = abs(u * c - v * s)
    x[THERMAL_ENERGY] = 2.0 * u * u


@inline_kernel
def _adiabatic_turns(x, p, coef, sq, xi, first, sb, inv_i):  # pragma: no cover - compiled
    """X_α for α = 0, 1, 2 (first half) or 2, 1, 0 (second half); False if ℰ went negative."""
    inverse = 1.0 / quaternion_norm(x)    # one division, not four: the turns wait for sb
    sb[0], sb[1], sb[2] = body_angular_momentum(x[0] * inverse, x[1] * inverse, x[2] * inverse, x[3] * inverse,
                                                p[P_S], p[P_S + 1], p[P_S + 2])
    m0, m1, m2 = current_moments(x, p)
    i0, i1, i2 = principal_inertia(m0, m1, m2)
    inv_i[0], inv_i[1], inv_i[2] = 1.0 / i0, 1.0 / i1, 1.0 / i2
    ok = True
    for j in range(3):
        a = j if first == TURN_FIRST else 2 - j
        ok &= _adiabatic_turn(x, a, coef[a], sq * xi[first + a], sb, inv_i)
    return ok


# --- one step: the noise of its first half, the drift, the noise of its second half -------------

@inline_kernel
def _first_half(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i):  # pragma: no cover - compiled
    """X₁X₂X₃ V (isothermal) or X₁X₂X₃ U₁U₂U₃ (adiabatic) with the normals xi and the sub-flows'
    amplitudes per standard normal (:func:`amplitudes`). False if ℰ went negative."""
    if adiabatic:
        sq = math.sqrt(0.5 * h)
        ok = True
        if turning:
            ok &= _adiabatic_turns(x, p, turn, sq, xi, TURN_FIRST, sb, inv_i)
        _adiabatic_kicks(x, kick, sq, xi, KICK_FIRST)
        return ok
    for a in range(3):
        rotate_body(x, a, turn[a] * xi[TURN_FIRST + a])
    for a in range(3):
        x[SHAPE_RATE_0 + a] += kick[a] * xi[KICK_FIRST + a]
    return True


@inline_kernel
def _second_half(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i, losses):  # pragma: no cover - compiled
    """After the drift: ℰ gains the drift's losses (adiabatic; ``losses`` = E_diff + E_fric before it),
    then V X₃X₂X₁ or U₃U₂U₁ X₃X₂X₁ (the kicks commute with each other), then |q| = 1. False if ℰ < 0."""
    ok = True
    if adiabatic:
        x[THERMAL_ENERGY] += x[E_DIFFUSION] + x[E_FRICTION] - losses
        sq = math.sqrt(0.5 * h)
        _adiabatic_kicks(x, kick, sq, xi, KICK_SECOND)
        if turning:
            ok &= _adiabatic_turns(x, p, turn, sq, xi, TURN_SECOND, sb, inv_i)
    else:
        for a in range(3):
            x[SHAPE_RATE_0 + a] += kick[a] * xi[KICK_SECOND + a]
        for a in range(2, -1, -1):
            rotate_body(x, a, turn[a] * xi[TURN_SECOND + a])
    _normalise(x)
    return ok


@inline_kernel
def _drift_temperature(x, p):  # pragma: no cover - compiled
    """The T of the drift's energy check: the bath's, or ℰ/C before the drift."""
    return x[THERMAL_ENERGY] / p[P_HEAT_CAPACITY] if is_adiabatic(p) else p[P_TEMPERATURE]


# --- fixed steps to a time ---------------------------------------------------------------

@inline_kernel
def step_count(span, bound):  # pragma: no cover - compiled
    """Equal steps of at most ``bound`` that cover ``span`` (a span of k·bound takes k, not k + 1).

    At most STEP_COUNT_MAX (then the step limit stops the run): numba's math.ceil returns an int,
    which overflows to a negative number above 2⁶³, and max(1, ·) made that one huge step.
    """
    return max(1, int(min(np.ceil(span / bound * (1.0 - 1e-12)), STEP_COUNT_MAX)))


@inline_kernel
def _checked(x, p):  # pragma: no cover - compiled
    """OK, NONFINITE or MOMENTS_UNBOUNDED for the state after a step."""
    for k in range(N_THERMAL_STATE):
        if not np.isfinite(x[k]):
            return dop853.NONFINITE
    for a in range(3):
        if x[SHAPE_0 + a] * x[SHAPE_0 + a] > p[P_MOMENT_LIMIT + a]:
            return dop853.MOMENTS_UNBOUNDED
    return dop853.OK


@kernel
def amplitudes(p, h, work):  # pragma: no cover - compiled
    """The sub-flows' amplitudes per standard normal for steps of h, into work[7] = (turn, kick)
    (:func:`set_amplitudes`). Returns (kicking, turning): whether each channel has noise."""
    return set_amplitudes(p, h, work[7][0], work[7][1])


@inline_kernel
def set_amplitudes(p, h, turn, kick):  # pragma: no cover - compiled
    """The sub-flows' amplitudes per standard normal for steps of h, into turn and kick (3 each):
    isothermal √(T d_α h) and √(T γ_α h)/2; adiabatic √(2 d_α / C) and √(γ_α / C) (× √(ℰ h/2) in the step).
    Returns (kicking, turning): whether each channel has noise."""
    adiabatic = is_adiabatic(p)
    for a in range(3):
        if adiabatic:
            turn[a] = math.sqrt(2.0 * p[P_D + a] / p[P_HEAT_CAPACITY])
            kick[a] = math.sqrt(p[P_GAMMA + a] / p[P_HEAT_CAPACITY])
        else:
            turn[a] = math.sqrt(p[P_TEMPERATURE] * p[P_D + a] * h)
            kick[a] = 0.5 * math.sqrt(p[P_TEMPERATURE] * p[P_GAMMA + a] * h)
    return (kick[0] != 0.0 or kick[1] != 0.0 or kick[2] != 0.0), (turn[0] != 0.0 or turn[1] != 0.0 or turn[2] != 0.0)


@inline_kernel
def _finished(status, ok, x, p):  # pragma: no cover - compiled
    """A step's status: the drift's, NONFINITE if ℰ went negative, then the state's checks (_checked)."""
    if status == dop853.OK and not ok:
        status = dop853.NONFINITE
    if status == dop853.OK:
        status = _checked(x, p)
    return status


@inline_kernel
def drawn_slots(kicking, turning):  # pragma: no cover - compiled
    """(first, count) of the slots of a step's normals a body draws: a channel without noise draws nothing."""
    if kicking and turning:
        return 0, SLOTS_PER_STEP
    if kicking:
        return KICK_FIRST, 6
    if turning:
        return TURN_FIRST, 6
    return 0, 0


@inline_kernel
def start_step(x, p, key, step, adiabatic, kicking, turning, h, xi, turn, kick, sb, inv_i):  # pragma: no cover
    """A step's normals (into xi) and its first half: :func:`begin_step`."""
    first, count = drawn_slots(kicking, turning)
    normals(key, step, first, count, xi)
    return begin_step(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i)


@inline_kernel
def begin_step(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i):  # pragma: no cover - compiled
    """A step's first half with its normals xi: (first half kept ℰ ≥ 0, the losses so far, the T of the
    drift's energy check)."""
    ok = _first_half(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i)
    return ok, x[E_DIFFUSION] + x[E_FRICTION], _drift_temperature(x, p)


@inline_kernel
def end_step(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i, losses, status, ok):  # pragma: no cover
    """After the drift (its ``status``): the second half and the step's checks; the step's status."""
    ok &= _second_half(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i, losses)
    return _finished(status, ok, x, p)


@inline_kernel
def redo_drift(x, p, pk, adiabatic, turning, h, xi, turn, kick, sb, inv_i, ok, rtol, atol, lane_floats,
               lane_ints):  # pragma: no cover - compiled
    """A step whose RK4 drift missed its energy balance (x: after the first half, ``ok`` its flag): the drift
    redone by DOP853 from the same state, then the end of the step: (status, DOP853's evaluations)."""
    losses = x[E_DIFFUSION] + x[E_FRICTION]
    status, evals = _drift_adaptive(x, drift_parameters(p, pk, adiabatic), h, rtol, atol, lane_floats, lane_ints)
    return end_step(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i, losses, status, ok), evals


@inline_kernel
def interval(t0, t1, bound, steps_left):  # pragma: no cover - compiled
    """The equal steps from t0 to t1, each at most ``bound``: (OK, n, h); n = 0 if not t1 > t0; (MAX_STEPS, 0, 0)
    if more than ``steps_left`` are needed (then none is taken)."""
    if not t1 > t0:
        return dop853.OK, 0, 0.0
    n = step_count(t1 - t0, bound)
    if n > steps_left:
        return dop853.MAX_STEPS, 0, 0.0
    return dop853.OK, n, (t1 - t0) / n


@kernel
def one_step(x, p, pk, h, xi, rtol, atol, turning, work):  # pragma: no cover - compiled
    """One step (isothermal or adiabatic) with normals xi, checked: (status, nfev, fallbacks).

    ``amplitudes`` set work's amplitudes for steps of h and ``prepare`` its pk (p with d, γ × κ, the
    adiabatic drift's parameters).
    """
    stages, lane_floats, lane_ints, _, _, sb, inv_i, amp, hv = work
    adiabatic = is_adiabatic(p)
    hv[0] = h
    ok, losses, temperature = begin_step(x, p, adiabatic, turning, h, xi, amp[0], amp[1], sb, inv_i)
    status, nfev, fell_back = drift(x, drift_parameters(p, pk, adiabatic), hv, temperature, rtol, atol, stages[0],
                                    stages[1], stages[2], stages[3], stages[4], stages[5], lane_floats, lane_ints)
    return end_step(x, p, adiabatic, turning, h, xi, amp[0], amp[1], sb, inv_i, losses, status, ok), nfev, fell_back


#: _steps' status of a step whose RK4 drift missed its energy balance (x: after the first half)
REDO_DRIFT = -1


@uncounted_kernel
def _steps(x, p, pk, key, step, k, n, hv, kicking, turning, xi, turn, kick, sb, inv_i, k1, k2, k3, k4, arg,
           backup):  # pragma: no cover - compiled
    """Steps k … n − 1 (step k's normals named by ``step``) until all are taken, one fails, or one's RK4
    drift misses its energy balance (REDO_DRIFT: x is after that step's first half, xi holds its normals).
    Returns (status, the k after the last step taken, whether step k's first half kept ℰ ≥ 0 (REDO_DRIFT)).

    Without reference counting (uncounted_kernel): with it, the step's dozen array arguments, passed down
    through helpers inlined at IR level, cost atomic increfs and decrefs on every step (~0.3 µs of ~0.65
    µs, bench_thermal.py). The fallback (it allocates) runs in the caller.
    """
    adiabatic = is_adiabatic(p)
    q = drift_parameters(p, pk, adiabatic)
    h = hv[0]
    while k < n:
        ok, losses, temperature = start_step(x, p, key, step, adiabatic, kicking, turning, h, xi, turn, kick, sb,
                                             inv_i)
        if not _drift_rk4(x, q, hv, temperature, k1, k2, k3, k4, arg, backup):
            return REDO_DRIFT, k, ok
        status = end_step(x, p, adiabatic, turning, h, xi, turn, kick, sb, inv_i, losses, dop853.OK, ok)
        step += 1
        k += 1
        if status != dop853.OK:
            return status, k, True
    return dop853.OK, k, True


@kernel
def advance(x, p, key, t0, t1, step, max_steps, rtol, atol, work):  # pragma: no cover - compiled
    """Equal steps from t0 to exactly t1, each at most p[P_SDE_DT] (``prepare`` set p's bound and work's pk).

    ``step`` is the index of the first step (it names its random numbers). Returns
    (status, next step index, steps, nfev, fallbacks, time reached); a span needing more than
    ``max_steps`` steps takes none and returns MAX_STEPS.
    """
    status, n, h = interval(t0, t1, p[P_SDE_DT], max_steps)
    if n == 0:
        return status, step, 0, 0, 0, t0
    kicking, turning = amplitudes(p, h, work)
    stages, lane_floats, lane_ints, xi, pk, sb, inv_i, amp, hv = work
    hv[0] = h
    k1, k2, k3, k4, arg, backup = stages[0], stages[1], stages[2], stages[3], stages[4], stages[5]
    turn, kick = amp[0], amp[1]
    adiabatic = is_adiabatic(p)
    nfev = 0
    fallbacks = 0
    k = 0
    while k < n:
        status, done, ok = _steps(x, p, pk, key, step + k, k, n, hv, kicking, turning, xi, turn, kick, sb, inv_i,
                                  k1, k2, k3, k4, arg, backup)
        nfev += 4 * (done - k)
        k = done
        if status == REDO_DRIFT:    # step k's drift, redone by DOP853 from the same state
            status, evals = redo_drift(x, p, pk, adiabatic, turning, h, xi, turn, kick, sb, inv_i,
                                       ok, rtol, atol, lane_floats, lane_ints)
            nfev += 4 + evals
            fallbacks += 1
            k += 1
        if status != dop853.OK:
            return status, step + k, k, nfev, fallbacks, t0 + k * h
    return dop853.OK, step + n, n, nfev, fallbacks, t1


@inline_kernel
def store_sample(x, p, row):  # pragma: no cover - compiled
    """A sample row: the state, then T if the row has room for it."""
    for k in range(N_STATE):
        row[k] = x[k]
    if row.size > N_STATE:
        row[N_STATE] = temperature_of(x, p)


@kernel
def advance_sampled(x, p, key, t, times, samples, i_sample, i_stop, t_final, step, max_steps, rtol, atol,
                    work):  # pragma: no cover - compiled
    """Land on times[i_sample:i_stop] in turn, storing each sample; then on t_final if
    i_stop == times.size. Returns (status, t, i_sample, step, steps, nfev, fallbacks); t is where
    the state is (after a failure: the failed step's end)."""
    nsteps = 0
    nfev = 0
    fallbacks = 0
    targets = i_stop + 1 if i_stop >= times.size else i_stop
    while i_sample < targets:
        target = times[i_sample] if i_sample < times.size else t_final
        status, step, taken, evals, fell_back, reached = advance(x, p, key, t, target, step, max_steps - nsteps,
                                                                 rtol, atol, work)
        nsteps += taken
        nfev += evals
        fallbacks += fell_back
        if status != dop853.OK:
            return status, reached, i_sample, step, nsteps, nfev, fallbacks
        t = reached
        if i_sample < times.size:
            store_sample(x, p, samples[i_sample])
        i_sample += 1
    return dop853.OK, t, min(i_sample, times.size), step, nsteps, nfev, fallbacks


@kernel
def advance_with_normals(x, p, h, xis, every, rtol, atol, out):  # pragma: no cover - compiled
    """Steps of h with given normals xis (steps, 12), storing every ``every``-th state in ``out``
    (out[0] = start): coupled paths at several h (accuracy studies and tests). Returns the status."""
    work = workspace()
    pk = work[4]
    prepare(x, p, pk)
    _, turning = amplitudes(p, h, work)
    store_sample(x, p, out[0])
    j = 1
    for k in range(xis.shape[0]):
        status, _, _ = one_step(x, p, pk, h, xis[k], rtol, atol, turning, work)
        if status != dop853.OK:
            return status
        if (k + 1) % every == 0 and j < out.shape[0]:
            store_sample(x, p, out[j])
            j += 1
    return dop853.OK


def coarse_normals(normals_fine: np.ndarray) -> np.ndarray:
    """The normals (steps/2, 12) of steps 2h on the Brownian path of ``normals_fine`` (steps, 12) at h:
    the coarse first half is fine step 2k, the second half fine step 2k + 1, each half's increment the
    sum of two (coupled paths: their differences resolve weak errors far below a mean's noise)."""
    first, second = normals_fine[0::2], normals_fine[1::2]
    out = np.empty_like(first)
    for a in range(3):
        for one, two in ((KICK_FIRST + a, KICK_SECOND + a), (TURN_FIRST + a, TURN_SECOND + a)):
            out[:, one] = (first[:, one] + first[:, two]) / math.sqrt(2.0)
            out[:, two] = (second[:, one] + second[:, two]) / math.sqrt(2.0)
    return out
