"""What a run did, computed sample by sample in compiled code (no trajectory kept).

:func:`observe` takes one sample at a time and keeps a small state vector:
the flip detector (hysteresis on e₂·Ŝ, as :class:`.analysis.EventDetector`),
the relaxation detector (precession angle below a threshold for a hold time)
and running sums of a least-squares fit of the tail relaxation rate
(:data:`.layout.OBSERVER`). :func:`finish` turns that state and the final
sample into one summary row (:data:`.layout.SUMMARY`). The batch (:mod:`.batch`) and :func:`.analysis.analyse`
both use these two functions, so a sweep point and a single run are
summarised by the same code. The batch keeps its bodies' observer states in
flat lane arrays (field F of lane ``lane`` at ``o[F·S + lane]``, :mod:`.lanes`);
one run is the case S = 1, lane 0. The lane batch splits a sample in two: its
arithmetic (:func:`sample_geometry`: alignment, inertia, the polhode's amplitude;
branch-free) runs as one vector loop over a round's lanes, its bookkeeping
(:func:`observe_geometry`: the detectors, the fit's ln, the theory's sums) per
lane; :func:`observe` is the two in one, the same operations in the same order.

**Tail relaxation rate.** The osculating precession amplitude is
a = √(ε / (1/I₂ − 1/I₁)) with ε = Σ_α (1/I_α − 1/I₁) (e_α·Ŝ)²: the sine of
the largest angle between e₁ and S on the rigid-body polhode through the
current state. Unlike the angle itself it has no fast nutation wobble, and in
the linear regime it decays as exp(−λt) (docs/physics.md, "Tail relaxation
rate"). λ is fitted by least squares on ln a over the last stretch of
samples with ``fit_min`` ≤ a ≤ ``fit_max`` (entering above ``fit_max``
again restarts the fit; dropping below ``fit_min``, the round-off floor,
freezes it). The fit counts only with at least ``fit_min_samples`` samples
spanning at least ``fit_min_efolds`` e-foldings; otherwise λ is NaN and
``tail_fit`` says why.

**Tail rate of a lightly damped shape.** The samples the fit takes also feed
window sums (the inverse-inertia differences a, b, the pumping κ̇ cos 2φ, the
damping ratio's range), from which :func:`tail_rate_theory` gives
``tail_rate_theory`` and ``tail_theory`` at the end (docs/physics.md, "Tail
rate of a lightly damped shape").
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from ._compiled import inline_kernel, kernel
from .dop853 import MAX_STEPS
from .equations import (
    body_angular_momentum,
    current_moments,
    derived,
    lane_moments,
    lane_quaternion_norm,
    principal_inertia,
)
from .layout import (
    D_K_DIL,
    D_K_ROT,
    D_V_EL,
    E_DIFFUSION,
    E_FRICTION,
    N_OBSERVER,
    O_BELOW,
    O_FIRST_FLIP,
    O_FIT,
    O_FLIPS,
    O_HAS_BELOW,
    O_HAS_LAST,
    O_HAS_ZC,
    O_LAST_FLIP,
    O_LAST_T,
    O_LAST_X,
    O_N,
    O_POLE,
    O_RELAXED,
    O_ST,
    O_STT,
    O_STX,
    O_SX,
    O_T0,
    O_TH_N2,
    O_TH_N3,
    O_TH_RMAX,
    O_TH_RMIN,
    O_TH_SA,
    O_TH_SB,
    O_TH_SQ,
    O_TH_TAU,
    O_X_FIRST,
    O_X_LAST,
    O_ZC,
    P_D,
    P_S,
    P_TEMPERATURE,
    S_E_DIFFUSION,
    S_E_FRICTION,
    S_FALLBACKS,
    S_FIRST_FLIP,
    S_FLIPS,
    S_INERTIA_0,
    S_K_DIL,
    S_K_ROT,
    S_LAST_FLIP,
    S_MOMENTS_0,
    S_NFEV,
    S_PRECESSION_AMPLITUDE,
    S_PRECESSION_ANGLE,
    S_RELAXATION_TIME,
    S_STATUS,
    S_STEPS,
    S_T_FINAL,
    S_TAIL_FIT,
    S_TAIL_RATE,
    S_TAIL_RATE_THEORY,
    S_TAIL_THEORY,
    S_TEMPERATURE,
    S_V_EL,
    S_VERDICT,
    SHAPE_0,
    SHAPE_RATE_0,
)


class Verdict(enum.IntEnum):
    """Outcome of a run, judged at its end (README, "Verdicts")."""

    FLIPPING = 0       # last flip in the final third of the run (or 2 mean intervals, hold_time), or will flip
    RELAXED = 1        # e₁ within relaxed_angle of ±S for hold_time
    PRECESSING = 2     # flips over (or none), precessing about the major axis, not within relaxed_angle
    INTERMEDIATE = 3   # never flipped and still near the intermediate axis
    MINOR_AXIS = 4     # precessing about the minor axis (stable for a rigid body)
    BLEW_UP = 5        # the solution left the physical domain (status 1–3)
    UNFINISHED = 6     # the step limit stopped the run before t_end (status 4)
    NO_SPIN = 7        # S = 0 (T > 0): flips, precession and relaxation are undefined
    THERMAL = 8        # the thermal spread reaches the separatrix (A_T ≥ 1): e₁ reverses thermally

    @property
    def label(self) -> str:
        """Lower-case name, as printed and stored in flag_meanings."""
        return self.name.lower()


class TailFit(enum.IntEnum):
    """Why a tail relaxation rate is (or is not) given."""

    OK = 0
    NOT_REACHED = 1    # ended inside or below [fit_min, fit_max] without a sample inside it
    TOO_SHORT = 2      # fitted, but too few samples or less than fit_min_efolds e-foldings
    NOT_RELAXING = 3   # ended above fit_max or off the major axis: not in the linear regime

    @property
    def label(self) -> str:
        """Lower-case name."""
        return self.name.lower()


class TailTheory(enum.IntEnum):
    """Whether ``tail_rate_theory`` applies (docs/physics.md, "Tail rate of a lightly damped shape")."""

    OK = 0
    PARAMETRIC = 1          # the shape pumps the precession: |P_w| > PARAMETRIC_LIMIT·Λ_ext
    EXCEPTIONAL_POINT = 2   # the damping ratio r(t) crosses 1 inside the fit's window
    NO_FIT = 3              # tail_fit is not ok: no window to predict
    THERMAL = 4             # a run with thermal noise (T > 0 or adiabatic): the theory is deterministic

    @property
    def label(self) -> str:
        """Lower-case name."""
        return self.name.lower()


#: pumping P_w allowed, as a fraction of the predicted rate (docs/physics.md, "Validity criterion")
PARAMETRIC_LIMIT = 0.02


@dataclasses.dataclass
class DetectorSettings:
    """Thresholds of the flip, relaxation and tail-fit criteria."""

    flip_threshold: float = 0.5
    relaxed_angle: float = math.radians(5.0)
    hold_time: float = 20.0
    fit_max: float = 0.1
    fit_min: float = 1e-6
    fit_min_samples: int = 10
    fit_min_efolds: float = 1.0
    #: at T > 0, excursions with probability below this do not count (docs/physics.md, "Relaxed" and
    #: flips at T > 0): the thresholds become max(·, A_T) with the thermal spread A_T of this level
    thermal_level: float = 1e-4

    def as_array(self) -> np.ndarray:
        """The layout the kernels read (``G_*``: the fields in order)."""
        return np.array([float(getattr(self, f.name)) for f in dataclasses.fields(self)])


G_FLIP, G_RELAXED_ANGLE, G_HOLD, G_FIT_MAX, G_FIT_MIN, G_FIT_SAMPLES, G_FIT_EFOLDS, G_LEVEL = (
    [f.name for f in dataclasses.fields(DetectorSettings)].index(name) for name in (
        "flip_threshold", "relaxed_angle", "hold_time", "fit_max", "fit_min", "fit_min_samples", "fit_min_efolds",
        "thermal_level"))
FIT_IDLE, FIT_RUNNING, FIT_FROZEN = 0.0, 1.0, 2.0

(_V_FLIPPING, _V_RELAXED, _V_PRECESSING, _V_INTERMEDIATE, _V_MINOR, _V_BLEW_UP, _V_UNFINISHED, V_NO_SPIN,
 V_THERMAL) = (int(v) for v in Verdict)
_F_OK, _F_NOT_REACHED, _F_TOO_SHORT, _F_NOT_RELAXING = (int(v) for v in TailFit)
_T_OK, _T_PARAMETRIC, _T_EXCEPTIONAL_POINT, _T_NO_FIT, T_THERMAL = (int(v) for v in TailTheory)


def new_observer() -> np.ndarray:
    """A fresh observer state."""
    return init_observer(np.empty(N_OBSERVER))


@kernel
def init_observer(o):  # pragma: no cover - compiled
    """Reset an observer state in place; returns it."""
    for k in range(o.size):
        o[k] = 0.0
    o[O_FIRST_FLIP] = np.nan
    o[O_LAST_FLIP] = np.nan
    return o


#: margin of the cheap relaxed-angle test |e₁·Ŝ| vs cos(relaxed_angle); arccos decides inside it
COS_MARGIN = 1e-12


@kernel
def angular_momentum_norm(p, S, lane):  # pragma: no cover - compiled
    """|S| of a lane's parameters (flat lane array p; S = 1, lane 0 for one parameter vector)."""
    s0, s1, s2 = p[P_S * S + lane], p[(P_S + 1) * S + lane], p[(P_S + 2) * S + lane]
    return np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)


@inline_kernel
def alignment(y, j, p, lane, S, s_norm):  # pragma: no cover - compiled
    """(e₁·Ŝ, e₂·Ŝ, e₃·Ŝ, I₁, I₂, I₃) of the state in slot j of y, with the parameters of ``lane``.

    Flat lane arrays [row·S + slot] (:mod:`.lanes`); a plain state vector is S = 1, j = lane = 0.
    ``s_norm`` is |S| (angular_momentum_norm: computed once per body, not per sample).
    """
    norm = lane_quaternion_norm(y, S, j)
    qw, qx, qy, qz = y[j] / norm, y[S + j] / norm, y[2 * S + j] / norm, y[3 * S + j] / norm
    n0, n1, n2 = body_angular_momentum(qw, qx, qy, qz, p[P_S * S + lane], p[(P_S + 1) * S + lane], p[(P_S + 2) * S + lane])
    m0, m1, m2 = lane_moments(y, j, p, lane, S)
    i0, i1, i2 = principal_inertia(m0, m1, m2)
    return n0 / s_norm, n1 / s_norm, n2 / s_norm, i0, i1, i2


@inline_kernel
def polhode(n0, n1, n2, i0, i1, i2):  # pragma: no cover - compiled
    """(precession amplitude a about e₁, amplitude of e₂·Ŝ, about_major) of the osculating polhode.

    The rigid-body polhode through unit angular momentum n with principal inertia I:
    circling e₁ when 2K_rot/S² < 1/I₂, else circling e₃. NaNs when the axes are not in
    the order I₁ > I₂ > I₃ (a soft body can reorder them). Branch-free (both circles are
    computed and one is selected), so a loop over the lanes' samples is vectorized.
    """
    u0, u1, u2 = 1.0 / i0, 1.0 / i1, 1.0 / i2
    ordered = (u0 < u1) & (u1 < u2)
    lam = u0 * n0 ** 2 + u1 * n1 ** 2 + u2 * n2 ** 2
    excess = max((u1 - u0) * n1 ** 2 + (u2 - u0) * n2 ** 2, 0.0)
    about_major = lam <= u1
    major = np.sqrt(min(excess / (u1 - u0), 1.0))
    minor = np.sqrt(min(max(u2 - lam, 0.0) / (u2 - u1), 1.0))
    major_circle = ordered & about_major
    return (major if major_circle else np.nan), ((major if about_major else minor) if ordered else np.nan), major_circle


@kernel
def relaxed_cosine(relaxed_angle):  # pragma: no cover - compiled
    """cos(relaxed_angle) for below_relaxed_angle; NaN (arccos decides) outside [0, π], where cos is not monotonic."""
    return np.cos(relaxed_angle) if 0.0 <= relaxed_angle <= np.pi else np.nan


@kernel
def below_relaxed_angle(c, cos_relaxed, relaxed_angle):  # pragma: no cover - compiled
    """arccos(c) < relaxed_angle for c = min(|e₁·Ŝ|, 1), mostly without the arccos.

    arccos is decreasing with slope ≤ −1, so outside a margin of COS_MARGIN around
    cos(relaxed_angle) (``cos_relaxed``, from relaxed_cosine) the comparison with it
    decides the same (libm rounds to ~1e-16); inside the margin, and for NaN, arccos
    decides, as it always did.
    """
    if c > cos_relaxed + COS_MARGIN:
        return True
    if c < cos_relaxed - COS_MARGIN:
        return False
    return np.arccos(c) < relaxed_angle


# The observer's state lives in flat lane arrays too: field F of a lane is o[F·S + lane]
# (S = 1, lane 0 for one run). observe, alignment and observe's three parts are inlined at
# numba-IR level: as calls, numba increfs and decrefs their array arguments (atomic
# operations) on every sample, which took the lane batch's observer from 0.30 to 0.71 ms
# per body (issue 15's set); the scalar batch's calls cost 0.9 % more instructions.

@inline_kernel
def _observe_flip(o, S, lane, t, x, threshold):  # pragma: no cover - compiled
    """Flips: hysteresis on x = e₂·Ŝ, timed at the last zero crossing (EventDetector.update)."""
    if o[O_HAS_LAST * S + lane] != 0.0:
        x0 = o[O_LAST_X * S + lane]
        if (x0 > 0) != (x > 0) and x0 != x:
            t0 = o[O_LAST_T * S + lane]
            o[O_ZC * S + lane] = t0 + (t - t0) * x0 / (x0 - x)
            o[O_HAS_ZC * S + lane] = 1.0
    o[O_HAS_LAST * S + lane] = 1.0
    o[O_LAST_T * S + lane] = t
    o[O_LAST_X * S + lane] = x
    pole = 1.0 if x > threshold else (-1.0 if x < -threshold else 0.0)
    if pole != 0.0:
        old = o[O_POLE * S + lane]
        if old != 0.0 and pole != old:
            when = o[O_ZC * S + lane] if o[O_HAS_ZC * S + lane] != 0.0 else t
            flips = o[O_FLIPS * S + lane] + 1.0
            o[O_FLIPS * S + lane] = flips
            if flips == 1.0:
                o[O_FIRST_FLIP * S + lane] = when
            o[O_LAST_FLIP * S + lane] = when
        o[O_POLE * S + lane] = pole


@inline_kernel
def _observe_relaxation(o, S, lane, t, below, hold):  # pragma: no cover - compiled
    """Relaxation: the precession angle below relaxed_angle (``below``), held for ``hold``."""
    if below:
        if o[O_HAS_BELOW * S + lane] == 0.0:
            o[O_BELOW * S + lane] = t
            o[O_HAS_BELOW * S + lane] = 1.0
        if o[O_RELAXED * S + lane] == 0.0 and t - o[O_BELOW * S + lane] >= hold:
            o[O_RELAXED * S + lane] = 1.0
    else:
        o[O_HAS_BELOW * S + lane] = 0.0
        o[O_RELAXED * S + lane] = 0.0


@inline_kernel
def theory_terms(y, j, p, lane, S, s_norm, n1, n2, i0, i1, i2):  # pragma: no cover - compiled
    """(a, b, q, r) of a sample for the tail-rate theory's window sums (docs/physics.md, "Tail rate of a
    lightly damped shape"): the inverse-inertia differences a, b, the pumping q = κ̇ cos 2φ and the damping
    ratio r, from slot j of y (e₂·Ŝ, e₃·Ŝ = n1, n2, inertia i0, i1, i2). About 40 flops, 7 divisions, no
    transcendental, no branch.
    """
    u0, u1, u2 = 1.0 / i0, 1.0 / i1, 1.0 / i2
    a, b = u1 - u0, u2 - u0
    # κ = ¼ ln(a/b): κ̇ from Ṁ_α = 2 r_α v_α, İ_α = 4 (ΣṀ − Ṁ_α), d(1/I_α)/dt = −İ_α/I_α²
    m0 = 2.0 * y[SHAPE_0 * S + j] * y[SHAPE_RATE_0 * S + j]
    m1 = 2.0 * y[(SHAPE_0 + 1) * S + j] * y[(SHAPE_RATE_0 + 1) * S + j]
    m2 = 2.0 * y[(SHAPE_0 + 2) * S + j] * y[(SHAPE_RATE_0 + 2) * S + j]
    mt = m0 + m1 + m2
    du0 = -4.0 * u0 * u0 * (mt - m0)
    kappa_dot = 0.25 * ((-4.0 * u1 * u1 * (mt - m1) - du0) / a - (-4.0 * u2 * u2 * (mt - m2) - du0) / b)
    ya, zb = a * n1 * n1, b * n2 * n2
    q = kappa_dot * (ya - zb) / (ya + zb)              # κ̇ cos 2φ
    d2, d3 = p[(P_D + 1) * S + lane], p[(P_D + 2) * S + lane]
    s2 = s_norm * s_norm
    half_trace = 0.5 * s2 * (a * d3 + b * d2)
    r = half_trace * half_trace / (s2 * a * b * (1.0 + d2 * d3 * s2))
    return a, b, q, r


@inline_kernel
def _observe_theory(o, S, lane, tau, n1, n2, a, b, q, r):  # pragma: no cover - compiled
    """The tail-rate theory's window sums at a sample the fit took (τ = t − t0), from its theory_terms.

    They restart with the fit (its first sample) and freeze with it.
    """
    if o[O_N * S + lane] == 1.0:   # the fit's first sample
        o[O_TH_N2 * S + lane] = n1
        o[O_TH_N3 * S + lane] = n2
        for k in range(3):
            o[(O_TH_SA + k) * S + lane] = 0.0
            o[(O_TH_SB + k) * S + lane] = 0.0
            o[(O_TH_SQ + k) * S + lane] = 0.0
        o[O_TH_RMIN * S + lane] = r
        o[O_TH_RMAX * S + lane] = r
    tt = tau * tau
    o[O_TH_TAU * S + lane] = tau
    o[O_TH_SA * S + lane] += a
    o[(O_TH_SA + 1) * S + lane] += a * tau
    o[(O_TH_SA + 2) * S + lane] += a * tt
    o[O_TH_SB * S + lane] += b
    o[(O_TH_SB + 1) * S + lane] += b * tau
    o[(O_TH_SB + 2) * S + lane] += b * tt
    o[O_TH_SQ * S + lane] += q
    o[(O_TH_SQ + 1) * S + lane] += q * tau
    o[(O_TH_SQ + 2) * S + lane] += q * tt
    o[O_TH_RMIN * S + lane] = min(o[O_TH_RMIN * S + lane], r)
    o[O_TH_RMAX * S + lane] = max(o[O_TH_RMAX * S + lane], r)


@inline_kernel
def _observe_tail(o, S, lane, t, amplitude, g):  # pragma: no cover - compiled
    """Tail fit: running least-squares sums of ln(amplitude) against t inside [fit_min, fit_max].

    Returns τ = t − t0 if the fit took the sample (its theory sums are due: _observe_theory), else −1.
    """
    fit = o[O_FIT * S + lane]
    tau = -1.0
    if not amplitude <= g[G_FIT_MAX]:          # above the window, or NaN: (re)start later
        o[O_FIT * S + lane] = FIT_IDLE
        o[O_N * S + lane] = 0.0
    elif amplitude >= g[G_FIT_MIN]:
        if fit != FIT_FROZEN:
            xl = np.log(amplitude)
            if o[O_N * S + lane] == 0.0:
                o[O_T0 * S + lane] = t
                o[O_ST * S + lane] = 0.0
                o[O_SX * S + lane] = 0.0
                o[O_STT * S + lane] = 0.0
                o[O_STX * S + lane] = 0.0
                o[O_X_FIRST * S + lane] = xl
            tau = t - o[O_T0 * S + lane]
            o[O_N * S + lane] += 1.0
            o[O_ST * S + lane] += tau
            o[O_SX * S + lane] += xl
            o[O_STT * S + lane] += tau * tau
            o[O_STX * S + lane] += tau * xl
            o[O_X_LAST * S + lane] = xl
            o[O_FIT * S + lane] = FIT_RUNNING
    elif fit == FIT_RUNNING:
        o[O_FIT * S + lane] = FIT_FROZEN           # at the round-off floor: keep what was fitted
    return tau


#: rows of the flat scratch (S numbers each) that sample_geometry writes and observe_geometry reads
N_TERMS = 7


@inline_kernel
def sample_geometry(terms, y, j, p, lane, S, s_norm):  # pragma: no cover - compiled
    """The arithmetic every sample needs, branch-free, into slot j of the N_TERMS rows of ``terms``:
    min(|e₁·Ŝ|, 1), e₂·Ŝ, e₃·Ŝ, the precession amplitude and I₁, I₂, I₃ of slot j of y (parameters of
    ``lane``).

    The lane batch computes these for a round of samples in one vector loop, then feeds each to
    observe_geometry (scalar: it branches): the same numbers as observe's, so the same state.
    """
    n0, n1, n2, i0, i1, i2 = alignment(y, j, p, lane, S, s_norm)
    amplitude, _, _ = polhode(n0, n1, n2, i0, i1, i2)
    terms[j] = min(abs(n0), 1.0)
    terms[S + j] = n1
    terms[2 * S + j] = n2
    terms[3 * S + j] = amplitude
    terms[4 * S + j] = i0
    terms[5 * S + j] = i1
    terms[6 * S + j] = i2


@inline_kernel
def _observe_sample(o, S, lane, t, c, n1, n2, amplitude, i0, i1, i2, y, j, p, s_norm, g,
                    cos_relaxed):  # pragma: no cover - compiled
    """Flips, relaxation, the tail fit and (where the fit takes the sample) the theory's sums of one
    sample, from its geometry (c = min(|e₁·Ŝ|, 1)) and its state (slot j of y)."""
    _observe_flip(o, S, lane, t, n1, g[G_FLIP])
    _observe_relaxation(o, S, lane, t, below_relaxed_angle(c, cos_relaxed, g[G_RELAXED_ANGLE]), g[G_HOLD])
    tau = _observe_tail(o, S, lane, t, amplitude, g)
    if tau >= 0.0:
        a, b, q, r = theory_terms(y, j, p, lane, S, s_norm, n1, n2, i0, i1, i2)
        _observe_theory(o, S, lane, tau, n1, n2, a, b, q, r)


@inline_kernel
def observe_geometry(o, S, lane, t, terms, y, j, p, s_norm, g, cos_relaxed):  # pragma: no cover - compiled
    """observe of the sample in slot j of y whose sample_geometry is in slot j of ``terms``."""
    _observe_sample(o, S, lane, t, terms[j], terms[S + j], terms[2 * S + j], terms[3 * S + j], terms[4 * S + j],
                    terms[5 * S + j], terms[6 * S + j], y, j, p, s_norm, g, cos_relaxed)


@inline_kernel
def observe(o, S, lane, t, y, j, p, s_norm, g, cos_relaxed):  # pragma: no cover - compiled
    """Feed the sample (t, slot j of y) to the observer state of ``lane`` in ``o`` (settings ``g``).

    ``s_norm`` = |S| of the body, ``cos_relaxed`` = relaxed_cosine(relaxed_angle): computed once per
    run, not per sample. One run: S = 1, j = lane = 0.
    """
    n0, n1, n2, i0, i1, i2 = alignment(y, j, p, lane, S, s_norm)
    amplitude, _, _ = polhode(n0, n1, n2, i0, i1, i2)
    _observe_sample(o, S, lane, t, min(abs(n0), 1.0), n1, n2, amplitude, i0, i1, i2, y, j, p, s_norm, g,
                    cos_relaxed)


@kernel
def observe_all(o, ts, ys, p, g):  # pragma: no cover - compiled
    """Feed every sample of a stored run."""
    s_norm = angular_momentum_norm(p, 1, 0)
    cos_relaxed = relaxed_cosine(g[G_RELAXED_ANGLE])
    for i in range(ts.size):
        observe(o, 1, 0, ts[i], ys[i], 0, p, s_norm, g, cos_relaxed)


@kernel
def _verdict(o, t, n0, n1, g, status, e2_amplitude, about_major):  # pragma: no cover - compiled
    """The Verdict (as int) of a run that ended at t with e₁·Ŝ = n0, e₂·Ŝ = n1 (README, "Verdicts")."""
    if status == MAX_STEPS:
        return _V_UNFINISHED
    if status != 0:
        return _V_BLEW_UP
    if o[O_RELAXED] != 0.0:
        return _V_RELAXED
    flips = o[O_FLIPS]
    if flips >= 2.0:
        interval = (o[O_LAST_FLIP] - o[O_FIRST_FLIP]) / (flips - 1.0)
    else:
        interval = o[O_FIRST_FLIP]
    recent = flips > 0 and t - o[O_LAST_FLIP] <= max(g[G_HOLD], 2.0 * interval, t / 3.0)
    if flips > 0 and (recent or e2_amplitude > g[G_FLIP]):
        return _V_FLIPPING
    if flips == 0 and (e2_amplitude > g[G_FLIP] or abs(n1) > g[G_FLIP]):
        return _V_INTERMEDIATE
    if about_major or (np.isnan(e2_amplitude) and abs(n0) > np.sqrt(0.5)):
        return _V_PRECESSING
    return _V_MINOR


@kernel
def _tail_rate(o, amplitude, g):  # pragma: no cover - compiled
    """(rate, TailFit as int): the slope of the least-squares fit, if it spans enough samples and e-foldings."""
    count = o[O_N]
    if count == 0.0:
        # ended above the window (or off the major axis), or never inside it
        return np.nan, (_F_NOT_RELAXING if not amplitude <= g[G_FIT_MAX] else _F_NOT_REACHED)
    if count < g[G_FIT_SAMPLES] or o[O_X_FIRST] - o[O_X_LAST] < g[G_FIT_EFOLDS]:
        return np.nan, _F_TOO_SHORT
    denom = count * o[O_STT] - o[O_ST] * o[O_ST]
    return -(count * o[O_STX] - o[O_ST] * o[O_SX]) / denom, _F_OK


@kernel
def _window_mean(o, field, tau_last):  # pragma: no cover - compiled
    """Mean of a theory sum over the fit's window with the least-squares-slope weights τ (T − τ)."""
    return (tau_last * o[field + 1] - o[field + 2]) / (tau_last * o[O_ST] - o[O_STT])


@kernel
def _precession_step(a, b, d2, d3, s, h):  # pragma: no cover - compiled
    """exp(Ā h) of the precession matrix Ā = [[−d₃ S² a, −S b], [S a, −d₂ S² b]] (Cayley–Hamilton)."""
    m00, m01, m10, m11 = -d3 * s * s * a, -s * b, s * a, -d2 * s * s * b
    mu = 0.5 * (m00 + m11)
    disc = 0.25 * (m00 - m11) ** 2 + m01 * m10
    if disc > 0.0:
        w = np.sqrt(disc)
        c, sh = np.cosh(w * h), np.sinh(w * h) / w
    elif disc < 0.0:
        w = np.sqrt(-disc)
        c, sh = np.cos(w * h), np.sin(w * h) / w
    else:
        c, sh = 1.0, h
    e = np.exp(mu * h)
    return e * (c + sh * (m00 - mu)), e * sh * m01, e * sh * m10, e * (c + sh * (m11 - mu))


@kernel
def tail_rate_theory(o, p, fit):  # pragma: no cover - compiled
    """(Λ_ext, TailTheory as int) of a run whose tail fit ended with reason ``fit`` (docs/physics.md,
    "Tail rate of a lightly damped shape").

    Λ_ext is the least-squares slope of ln A that the fit would measure on the averaged linear
    precession (window means ā, b̄) started from the window's first sample (n₂, n₃) and sampled like
    the fit: its count, evenly over its span (the batch and analyse sample every dt_out). NaN unless ok.
    """
    if fit != _F_OK:
        return np.nan, _T_NO_FIT
    count = o[O_N]
    tau_last = o[O_TH_TAU]
    a = _window_mean(o, O_TH_SA, tau_last)
    b = _window_mean(o, O_TH_SB, tau_last)
    d2, d3 = p[P_D + 1], p[P_D + 2]
    h = tau_last / (count - 1.0)
    m00, m01, m10, m11 = _precession_step(a, b, d2, d3, angular_momentum_norm(p, 1, 0), h)
    y, z = o[O_TH_N2], o[O_TH_N3]
    n = int(count)
    sx = 0.0
    sxt = 0.0
    for k in range(n):
        log_amplitude = 0.5 * np.log(a * y * y + b * z * z)
        sx += log_amplitude
        sxt += log_amplitude * (k * h)
        y, z = m00 * y + m01 * z, m10 * y + m11 * z
    st = h * n * (n - 1) / 2.0
    stt = h * h * (n - 1) * n * (2 * n - 1) / 6.0
    rate = -(n * sxt - st * sx) / (n * stt - st * st)
    if o[O_TH_RMIN] < 1.0 < o[O_TH_RMAX]:
        return np.nan, _T_EXCEPTIONAL_POINT
    if abs(_window_mean(o, O_TH_SQ, tau_last)) > PARAMETRIC_LIMIT * abs(rate):
        return np.nan, _T_PARAMETRIC
    return rate, _T_OK


@kernel
def finish(o, t, y, p, g, status, nsteps, nfev, out):  # pragma: no cover - compiled
    """The summary row of a run that ended at (t, y) with solver ``status``."""
    n0, n1, n2, i0, i1, i2 = alignment(y, 0, p, 0, 1, angular_momentum_norm(p, 1, 0))
    amplitude, e2_amplitude, about_major = polhode(n0, n1, n2, i0, i1, i2)
    out[S_VERDICT] = _verdict(o, t, n0, n1, g, status, e2_amplitude, about_major)
    out[S_STATUS] = status
    out[S_FLIPS] = o[O_FLIPS]
    out[S_FIRST_FLIP] = o[O_FIRST_FLIP]
    out[S_LAST_FLIP] = o[O_LAST_FLIP]
    out[S_RELAXATION_TIME] = o[O_BELOW] if o[O_RELAXED] != 0.0 else np.nan
    out[S_PRECESSION_ANGLE] = np.arccos(min(abs(n0), 1.0))
    out[S_PRECESSION_AMPLITUDE] = amplitude
    out[S_TAIL_RATE], out[S_TAIL_FIT] = _tail_rate(o, amplitude, g)
    out[S_TAIL_RATE_THEORY], out[S_TAIL_THEORY] = tail_rate_theory(o, p, out[S_TAIL_FIT])
    d = derived(np.ascontiguousarray(y).reshape(1, y.size), p)[0]
    out[S_MOMENTS_0], out[S_MOMENTS_0 + 1], out[S_MOMENTS_0 + 2] = current_moments(y, p)
    out[S_INERTIA_0], out[S_INERTIA_0 + 1], out[S_INERTIA_0 + 2] = i0, i1, i2
    out[S_K_ROT] = d[D_K_ROT]
    out[S_K_DIL] = d[D_K_DIL]
    out[S_V_EL] = d[D_V_EL]
    out[S_E_DIFFUSION] = y[E_DIFFUSION]
    out[S_E_FRICTION] = y[E_FRICTION]
    out[S_STEPS] = nsteps
    out[S_NFEV] = nfev
    out[S_T_FINAL] = t
    out[S_TEMPERATURE] = p[P_TEMPERATURE]   # the stochastic path (thermal.py) writes its own T and fallbacks
    out[S_FALLBACKS] = 0.0
