"""Layouts of the flat arrays the compiled kernels share (one home for each offset).

State vector (``N_STATE`` numbers; see docs/physics.md, "State and coordinates"):

* ``QUAT``        unit quaternion (w, x, y, z) of Q, body → lab
* ``SHAPE``       r_α with M_α = r_α² (regular where M_α → 0)
* ``SHAPE_RATE``  v_α = dr_α/dt, so Π_α = 2 r_α v_α and K_dil = 2 Σ v_α²
* ``E_DIFFUSION`` energy dissipated by orientational diffusion so far
* ``E_FRICTION``  energy dissipated by dilational friction so far

Parameter vector (``N_PARAMS``): d, γ, Σ, M^rest, S (3 each), the rigid flag
and the per-axis moment bound of the blow-up check; then the thermal model
(docs/physics.md, "Thermal fluctuations"): the temperature T (the bath's, or
T(0) of an adiabatic body), the heat capacity C (inf: isothermal), the bound
on the stochastic step, the thermal-noise flag (1: the run takes the SDE
path) and the curvature |S|² (1/I₂ − 1/I₁) of the e₁ well at the relaxed shape.

The stochastic kernels (:mod:`.sde`) work on an extended state of
``N_THERMAL_STATE`` numbers: the state above plus ``THERMAL_ENERGY``, the
thermal energy ℰ = C T of an adiabatic body (unused when isothermal).

Integer offsets (``*_0``) are what compiled code indexes with (numba folds
module-level ints into constants); the slices are for numpy callers.

The summary row of a run and the state of its sample-by-sample observer
(:mod:`.summary`) are :class:`Record` tables: each field's name, width,
dtype, units and long name in one place, from which the ``S_*`` / ``O_*``
offsets, the sweep's Dataset variables and :class:`.analysis.RunSummary`'s
reads are derived.
"""

from __future__ import annotations

import dataclasses
import itertools

# --- state -------------------------------------------------------------------
QUAT_0, SHAPE_0, SHAPE_RATE_0, E_DIFFUSION, E_FRICTION = 0, 4, 7, 10, 11
N_STATE = 12
QUAT = slice(QUAT_0, QUAT_0 + 4)
SHAPE = slice(SHAPE_0, SHAPE_0 + 3)
SHAPE_RATE = slice(SHAPE_RATE_0, SHAPE_RATE_0 + 3)

# --- parameters --------------------------------------------------------------
P_D, P_GAMMA, P_SIGMA, P_REST, P_S, P_RIGID, P_MOMENT_LIMIT = 0, 3, 6, 9, 12, 15, 16
P_TEMPERATURE, P_HEAT_CAPACITY, P_SDE_DT, P_NOISE, P_WELL = 19, 20, 21, 22, 23
N_PARAMS = 24

# --- extended state of the stochastic kernels ----------------------------------
THERMAL_ENERGY = N_STATE
N_THERMAL_STATE = N_STATE + 1
#: streams (bodies) and replicas the random-number counter has room for (:mod:`.rng`: 32 bits of word 2
#: for the stream, the high 16 of word 3 for the replica)
STREAM_LIMIT, REPLICA_LIMIT = 2**32, 2**16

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


# --- records: flat arrays with named fields ------------------------------------

@dataclasses.dataclass(frozen=True)
class Field:
    """One field of a :class:`Record`: ``width`` numbers meaning ``long_name`` in ``units``.

    ``dtype`` is the type a sweep stores it as (the kernels work in float64);
    ``stored`` is False for a field the sweep's Dataset does not keep;
    ``constant`` names the module-level int of its offset (what kernels index with).
    """

    name: str
    long_name: str
    units: str = "1"
    dtype: str = "float64"
    width: int = 1
    stored: bool = True
    constant: str = ""


class Record:
    """A flat float64 array made of named fields, in order: offsets and slices by name."""

    def __init__(self, *fields: Field) -> None:
        self.fields = fields
        starts = itertools.accumulate((f.width for f in fields), initial=0)
        self._offsets = {f.name: start for f, start in zip(fields, starts, strict=False)}
        self._widths = {f.name: f.width for f in fields}
        if len(self._offsets) != len(fields):
            raise ValueError("Record: field names repeat")
        #: numbers in one record
        self.size = sum(f.width for f in fields)

    def offset(self, name: str) -> int:
        """Index of the field's first number (a module-level int of it is a constant for numba)."""
        return self._offsets[name]

    def slice(self, name: str) -> slice:
        """The field's numbers, for numpy callers."""
        return slice(self._offsets[name], self._offsets[name] + self._widths[name])

    def constants(self) -> dict[str, int]:
        """``{constant: offset}`` of the fields that name one."""
        return {f.constant: self._offsets[f.name] for f in self.fields if f.constant}


#: what a run did (:func:`.summary.finish`); the names are the sweep's Dataset variables
SUMMARY = Record(
    Field("verdict", "outcome of the run at t_end", dtype="int8", constant="S_VERDICT"),
    Field("status", "solver status (0 = ok; see status_reason)", dtype="int8", constant="S_STATUS"),
    Field("flips", "number of flips of e2 (hysteresis on e2.S_hat)", dtype="int64", constant="S_FLIPS"),
    Field("first_flip_time", "time of the first flip", "time", constant="S_FIRST_FLIP"),
    Field("last_flip_time", "time of the last flip", "time", constant="S_LAST_FLIP"),
    Field("relaxation_time", "time from which the precession angle stayed below the relaxed angle", "time",
          constant="S_RELAXATION_TIME"),
    Field("final_precession_angle", "angle between +-e1 and S at t_end", "rad", constant="S_PRECESSION_ANGLE"),
    Field("final_precession_amplitude",
          "sine of the largest e1-S angle on the osculating polhode at t_end (NaN off the major axis)",
          constant="S_PRECESSION_AMPLITUDE"),
    Field("tail_rate", "fitted exponential decay rate of the precession amplitude on the way to the major axis",
          "1/time", constant="S_TAIL_RATE"),
    Field("tail_fit", "whether tail_rate was fitted, and if not why", dtype="int8", constant="S_TAIL_FIT"),
    Field("M_final", "central moments M at t_end", "moment", width=3, constant="S_MOMENTS_0"),
    Field("I_final", "principal moments of inertia I at t_end", "moment", width=3, constant="S_INERTIA_0"),
    Field("K_rot", "rotational kinetic energy at t_end", "energy", constant="S_K_ROT"),
    Field("K_dil", "dilational kinetic energy at t_end", "energy", constant="S_K_DIL"),
    Field("V_el", "elastic energy at t_end", "energy", constant="S_V_EL"),
    Field("E_dissipated_diffusion", "energy dissipated by orientational diffusion, 0..t_end", "energy",
          constant="S_E_DIFFUSION"),
    Field("E_dissipated_friction", "energy dissipated by dilational friction, 0..t_end", "energy",
          constant="S_E_FRICTION"),
    Field("steps", "accepted integrator steps", dtype="int64", constant="S_STEPS"),
    Field("evaluations", "right-hand-side evaluations", dtype="int64", constant="S_NFEV"),
    Field("temperature_final", "temperature at t_end (the bath's, or the adiabatic body's)", "energy",
          constant="S_TEMPERATURE"),
    Field("drift_fallbacks", "stochastic steps whose drift was redone by DOP853 (energy check)", dtype="int64",
          constant="S_FALLBACKS"),
    Field("t_final", "time the run ended (t_end unless it stopped early)", "time", stored=False,
          constant="S_T_FINAL"),
    # appended, so that no earlier field moves (docs/physics.md, "Tail rate of a lightly damped shape")
    Field("tail_rate_theory", "tail rate the averaged linear theory of a lightly damped shape predicts for the "
          "fit's window (NaN unless tail_theory is ok)", "1/time", constant="S_TAIL_RATE_THEORY"),
    Field("tail_theory", "whether tail_rate_theory applies, and if not why", dtype="int8",
          constant="S_TAIL_THEORY"),
)
N_SUMMARY = SUMMARY.size

#: the state :func:`.summary.observe` keeps between samples (flags are 0.0 / 1.0)
OBSERVER = Record(
    Field("pole", "pole of e2.S_hat last beyond the flip threshold: +1, -1, 0 before any", constant="O_POLE"),
    Field("has_last", "a sample has been seen", constant="O_HAS_LAST"),
    Field("last_t", "time of the last sample", "time", constant="O_LAST_T"),
    Field("last_x", "e2.S_hat at the last sample", constant="O_LAST_X"),
    Field("has_zero_crossing", "e2.S_hat has changed sign", constant="O_HAS_ZC"),
    Field("zero_crossing", "time of its last sign change (linear interpolation)", "time", constant="O_ZC"),
    Field("has_below", "the precession angle is below the relaxed angle", constant="O_HAS_BELOW"),
    Field("below", "since when", "time", constant="O_BELOW"),
    Field("relaxed", "below for at least hold_time", constant="O_RELAXED"),
    Field("flips", "flips so far", constant="O_FLIPS"),
    Field("first_flip", "time of the first flip (NaN before)", "time", constant="O_FIRST_FLIP"),
    Field("last_flip", "time of the last flip (NaN before)", "time", constant="O_LAST_FLIP"),
    Field("fit", "tail fit: FIT_IDLE, FIT_RUNNING or FIT_FROZEN", constant="O_FIT"),
    Field("fit_count", "samples in the tail fit", constant="O_N"),
    Field("fit_t0", "time origin of the tail fit", "time", constant="O_T0"),
    Field("fit_st", "sum of (t - t0)", "time", constant="O_ST"),
    Field("fit_sx", "sum of ln(amplitude)", constant="O_SX"),
    Field("fit_stt", "sum of (t - t0)^2", "time^2", constant="O_STT"),
    Field("fit_stx", "sum of (t - t0) ln(amplitude)", "time", constant="O_STX"),
    Field("fit_x_first", "ln(amplitude) at the first sample of the fit", constant="O_X_FIRST"),
    Field("fit_x_last", "ln(amplitude) at the last sample of the fit", constant="O_X_LAST"),
    # the tail-rate theory's window sums, restarted with the fit (docs/physics.md, "Tail rate of a lightly
    # damped shape"): a = 1/I2 - 1/I1, b = 1/I3 - 1/I1, q = kappa_dot cos 2phi, r the damping ratio
    Field("theory_n2", "e2.S_hat at the first sample of the fit", constant="O_TH_N2"),
    Field("theory_n3", "e3.S_hat at the first sample of the fit", constant="O_TH_N3"),
    Field("theory_tau", "t - t0 at the last sample of the fit", "time", constant="O_TH_TAU"),
    Field("theory_sa", "sums of a, a (t - t0), a (t - t0)^2", "1/moment", width=3, constant="O_TH_SA"),
    Field("theory_sb", "sums of b, b (t - t0), b (t - t0)^2", "1/moment", width=3, constant="O_TH_SB"),
    Field("theory_sq", "sums of q, q (t - t0), q (t - t0)^2", "1/time", width=3, constant="O_TH_SQ"),
    Field("theory_r_min", "least damping ratio of the precession over the fit", constant="O_TH_RMIN"),
    Field("theory_r_max", "largest damping ratio of the precession over the fit", constant="O_TH_RMAX"),
)
N_OBSERVER = OBSERVER.size

# S_VERDICT = 0, S_STATUS = 1, …, O_POLE = 0, …: module-level ints made from the tables (numba
# folds them into the kernels as constants, as the hand-written offsets above)
globals().update(SUMMARY.constants(), **OBSERVER.constants())
