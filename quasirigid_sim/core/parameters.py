"""Validated parameter set of the dissipative Euler equations.

Symbols follow the source (de la Torre & Español):

* ``d``      orientational diffusion coefficients d_α (principal frame), ≥ 0
* ``gamma``  dilational friction γ_α, ≥ 0
* ``sigma``  diagonal Σ_α of the equilibrium covariance of the central
  moments (inverse elastic constants), > 0
* ``rest_moments``  M^rest, the central moments (eigenvalues of the gyration
  tensor) of the undeformed body
* ``angular_momentum``  S, constant in the lab frame
* ``initial_rotvec``  Λ(0), rotation vector of the body→lab rotation
* ``temperature``  T ≥ 0 (k_B = 1: an energy); 0 is the deterministic model
* ``thermal``  ``isothermal`` (a bath at T) or ``adiabatic`` (an isolated body
  whose thermal energy ℰ = C T starts at C·temperature)
* ``heat_capacity``  C > 0 of an adiabatic body
* ``seed``  key of the random streams (an integer in [0, 2⁶⁴))
* ``sde_dt``  largest step of the stochastic integrator (None: chosen from
  the drift's fastest mode)

Every check raises :class:`ParameterError`, which names the parameter, the
value and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .relaxed_state import STEP_PER_RATE_DEFAULT, STEP_PER_RATE_LIMIT, drift_scales

MODELS = ("dissipative", "euler")
#: a bath at fixed T, or an isolated body that heats while it aligns (docs/physics.md, "Thermal fluctuations")
THERMAL_MODES = ("isothermal", "adiabatic")
#: seeds key Philox4x32-10 with 64 bits
SEED_LIMIT = 2**64
#: the presets' explicit tilt from the intermediate axis, Λ(0) = (π/2, 0, PRESET_TILT): the source's
#: exact state is an unstable equilibrium whose first flip depends on round-off (docs/physics.md, hazard 3)
PRESET_TILT = 0.01
#: the source's exact initial state, e₂ exactly on S
EXACT_SOURCE_ROTVEC = (math.pi / 2, 0.0, 0.0)
#: allowed |S|: the integrator works with S² and energies ∝ |S|², which must not under- or overflow
S_NORM_RANGE = (1e-100, 1e100)
#: allowed rtol: below 1e-14 the error test asks for less than round-off; above 1e-3 flips are not resolved
RTOL_RANGE = (1e-14, 1e-3)
#: allowed atol: below ~1e-20 the error scale of a component that starts at 0 is sub-round-off: no step passes
ATOL_RANGE = (1e-20, 1e-3)
#: default span and sample interval of an offline run (CLI, sweeps; presets set their own)
DEFAULT_T_END, DEFAULT_DT_OUT = 300.0, 0.05
#: smallest Σ_α: the shape oscillates at ~√(M^rest/Σ), so steps shrink like √Σ (1e-9 still runs, tested)
SIGMA_MIN = 1e-9


class ParameterError(ValueError):
    """A parameter is missing, of the wrong kind or out of its allowed range."""

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"parameter '{name}' = {value!r} is invalid: allowed {allowed}")


def number_text(x: float) -> str:
    """A bound as people write it: powers of ten as ``1e-3``, others as ``%g``."""
    exponent = math.log10(x) if x > 0 else math.nan
    if math.isfinite(exponent) and exponent == round(exponent) and abs(exponent) >= 3:
        return f"1e{int(round(exponent))}"
    return f"{x:g}"


def range_text(low: float, high: float) -> str:
    """``[low, high]`` as in every error message and help text."""
    return f"[{number_text(low)}, {number_text(high)}]"


def finite_number(name: str, value: Any, allowed: str) -> float:
    """``value`` as a float if it is a finite real number (not a bool), else ParameterError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(name, value, allowed)
    try:
        x = float(value)
    except OverflowError:   # an integer beyond the doubles (YAML reads 1 followed by 400 zeros as one)
        raise ParameterError(name, value, allowed) from None
    if not math.isfinite(x):
        raise ParameterError(name, value, allowed)
    return x


def axis_values(name: str, value: Any, *, minimum: float, strict: bool) -> np.ndarray:
    """Return a per-axis triple from a scalar (isotropic) or three numbers.

    ``strict`` makes ``minimum`` exclusive.
    """
    bound = f"> {number_text(minimum)}" if strict else f"≥ {number_text(minimum)}"
    allowed = f"a finite number {bound}, or 3 such numbers (one per principal axis)"
    if isinstance(value, (list, tuple, np.ndarray)):
        items = list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
        if len(items) != 3:
            raise ParameterError(name, value, allowed)
        out = np.array([finite_number(name, v, allowed) for v in items])
    else:
        out = np.full(3, finite_number(name, value, allowed))
    if np.any(out <= minimum) if strict else np.any(out < minimum):
        raise ParameterError(name, value, allowed)
    return out


def vector3(name: str, value: Any, *, nonzero: bool = False) -> np.ndarray:
    """Return a finite 3-vector; ``nonzero`` also forbids the zero vector."""
    allowed = "3 finite numbers" + (", not all zero" if nonzero else "")
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 3:
        raise ParameterError(name, value, allowed)
    out = np.array([finite_number(name, v, allowed) for v in value])
    if nonzero and not np.any(out):
        raise ParameterError(name, value, allowed)
    return out


def box_sides_of_moments(moments: Any, mass: float) -> np.ndarray:
    """Sides a_α = √(12 M_α / m) of the homogeneous box with central moments M_α (the inverse)."""
    return np.sqrt(12.0 * np.asarray(moments, dtype=float) / mass)


def mass_of_box(moments: Any, sides: Any) -> float:
    """m = 12 M_α / a_α² of a homogeneous box (mean over the axes), from its moments and sides."""
    return float(np.mean(12.0 * np.asarray(moments, dtype=float) / np.asarray(sides, dtype=float) ** 2))


def rest_moments_of_box(sides: Any, mass: Any) -> np.ndarray:
    """Central moments M_α = m a_α² / 12 of a homogeneous box with sides a_α."""
    mass_value = finite_number("mass", mass, "a finite number > 0")
    if mass_value <= 0:
        raise ParameterError("mass", mass, "a finite number > 0")
    if not isinstance(sides, (list, tuple, np.ndarray)):
        raise ParameterError("box_sides", sides, "3 finite numbers > 0")
    sides_value = axis_values("box_sides", sides, minimum=0.0, strict=True)
    return mass_value * sides_value**2 / 12.0


@dataclasses.dataclass(frozen=True)
class SimParameters:
    """Everything that defines one run of the model (see module docstring).

    The defaults are the source's case (e) with the presets' tilt: the one home of
    every default; the node's parameter declarations and the CLI's help derive from it.

    Build it with :meth:`from_mapping` (validated) or :meth:`replace`; arrays
    are per principal axis (index 0 ↔ e₁).
    """

    model: str = "dissipative"
    d: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.1))
    gamma: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.05))
    sigma: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.1))
    rest_moments: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([1 / 16, 1 / 4, 1.0])
    )
    mass: float = 1.0
    angular_momentum: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0.0, 0.0, 4.25])
    )
    initial_rotvec: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([math.pi / 2, 0.0, PRESET_TILT])
    )
    initial_moments: np.ndarray | None = None
    initial_dilational_momentum: np.ndarray | None = None
    rtol: float = 1e-10
    atol: float = 1e-12
    temperature: float = 0.0
    thermal: str = "isothermal"
    heat_capacity: float | None = None
    seed: int = 0
    sde_dt: float | None = None

    def __post_init__(self) -> None:
        validate(self)

    # Keys accepted by from_mapping, in the ROS parameter spelling.
    KEYS = (
        "model", "d", "gamma", "sigma", "d_axes", "gamma_axes", "sigma_axes",
        "rest_moments", "box_sides", "mass", "angular_momentum", "initial_rotvec",
        "initial_moments", "initial_dilational_momentum", "rtol", "atol",
        "temperature", "thermal", "heat_capacity", "seed", "sde_dt",
    )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> SimParameters:
        """Validate a flat mapping of parameters (the ROS parameter names).

        ``d``/``gamma``/``sigma`` take a number (isotropic) or 3 numbers; the
        per-axis keys ``d_axes``/``gamma_axes``/``sigma_axes``, when given and
        non-empty, override the isotropic value. ``box_sides`` (with ``mass``),
        when given and non-empty, overrides ``rest_moments``. Empty lists mean
        "not given", as in a ROS parameter file. Unknown keys are errors.
        """
        unknown = sorted(set(values) - set(cls.KEYS))
        if unknown:
            raise ParameterError(unknown[0], values[unknown[0]], "one of: " + ", ".join(cls.KEYS))
        kwargs: dict[str, Any] = {}
        for key in ("model", "mass", "rtol", "atol", "angular_momentum", "initial_rotvec", "temperature",
                    "thermal", "seed"):
            if key in values:
                kwargs[key] = values[key]
        for key in ("heat_capacity", "sde_dt"):   # None: not given
            if values.get(key) is not None:
                kwargs[key] = values[key]
        for key in ("d", "gamma", "sigma"):
            per_axis = values.get(key + "_axes")
            if per_axis is not None and not _is_empty(per_axis):
                kwargs[key] = _checked_axes(key + "_axes", key, per_axis)
            elif key in values:
                kwargs[key] = _checked_axes(key, key, values[key])
        sides = values.get("box_sides")
        if sides is not None and not _is_empty(sides):
            kwargs["rest_moments"] = rest_moments_of_box(sides, values.get("mass", 1.0))
        elif "rest_moments" in values:
            kwargs["rest_moments"] = values["rest_moments"]
        for key in ("initial_moments", "initial_dilational_momentum"):
            if key in values and not _is_empty(values[key]):
                kwargs[key] = values[key]
        return cls(**kwargs)

    def replace(self, **changes: Any) -> SimParameters:
        """A validated copy with some fields changed (scalars broadcast)."""
        for key in ("d", "gamma", "sigma"):
            if key in changes:
                changes[key] = _checked_axes(key, key, changes[key])
        return dataclasses.replace(self, **changes)

    @property
    def rigid(self) -> bool:
        """True for Euler's rigid equations (M ≡ M^rest, Π ≡ 0, no diffusion)."""
        return self.model == "euler"

    @property
    def adiabatic(self) -> bool:
        """True for the isolated body (thermal energy in the state), False for a bath."""
        return self.thermal == "adiabatic"

    @property
    def thermal_noise(self) -> bool:
        """True when the run is stochastic (the SDE path): a dissipative body with d or γ > 0 at T > 0,
        or adiabatic (an isolated body heats up from its own losses even from T = 0). Noise needs
        dissipation: the rigid model and d = γ = 0 stay deterministic whatever T is."""
        dissipates = not self.rigid and bool(np.any(self.d > 0) or np.any(self.gamma > 0))
        return dissipates and (self.temperature > 0 or self.adiabatic)

    @property
    def drift_factor(self) -> float:
        """κ multiplying d and γ in the drift: 1 + 1/(2C) adiabatic (Stratonovich form), else 1."""
        return 1.0 + 0.5 / self.heat_capacity if self.adiabatic else 1.0

    @property
    def drift_scales(self) -> tuple[float, float]:
        """(|λ|_max, |S|² a) of the drift about the relaxed state (:func:`.relaxed_state.drift_scales`)."""
        kappa = self.drift_factor
        return drift_scales(self.rest_moments, self.sigma, kappa * self.d, kappa * self.gamma,
                            float(np.linalg.norm(self.angular_momentum)))

    @property
    def sde_step(self) -> float:
        """The stochastic step bound: ``sde_dt``, or STEP_PER_RATE_DEFAULT / |λ|_max if not given."""
        if self.sde_dt is not None:
            return self.sde_dt
        return STEP_PER_RATE_DEFAULT / self.drift_scales[0]

    @property
    def start_moments(self) -> np.ndarray:
        """M(0): the rest moments unless given (always the rest moments if rigid)."""
        if self.rigid or self.initial_moments is None:
            return self.rest_moments.copy()
        return self.initial_moments.copy()

    @property
    def start_dilational_momentum(self) -> np.ndarray:
        """Π(0): zero unless given (always zero if rigid)."""
        if self.rigid or self.initial_dilational_momentum is None:
            return np.zeros(3)
        return self.initial_dilational_momentum.copy()

    def as_mapping(self) -> dict[str, Any]:
        """The parameters as plain lists and numbers (the ROS parameter names)."""
        out: dict[str, Any] = {
            "model": self.model,
            "d_axes": self.d.tolist(),
            "gamma_axes": self.gamma.tolist(),
            "sigma_axes": self.sigma.tolist(),
            "rest_moments": self.rest_moments.tolist(),
            "mass": self.mass,
            "angular_momentum": self.angular_momentum.tolist(),
            "initial_rotvec": self.initial_rotvec.tolist(),
            "rtol": self.rtol,
            "atol": self.atol,
            "temperature": self.temperature,
            "thermal": self.thermal,
            "seed": self.seed,
        }
        for key in ("heat_capacity", "sde_dt"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.initial_moments is not None:
            out["initial_moments"] = self.initial_moments.tolist()
        if self.initial_dilational_momentum is not None:
            out["initial_dilational_momentum"] = self.initial_dilational_momentum.tolist()
        return out


def _is_empty(value: Any) -> bool:
    return isinstance(value, (list, tuple, np.ndarray)) and len(value) == 0


def _checked_axes(report_name: str, key: str, value: Any) -> np.ndarray:
    if key == "sigma":
        return axis_values(report_name, value, minimum=SIGMA_MIN, strict=False)
    return axis_values(report_name, value, minimum=0.0, strict=False)


def validate(p: SimParameters) -> None:
    """Check a parameter set in place; arrays are normalised to float arrays."""
    if p.model not in MODELS:
        raise ParameterError("model", p.model, "one of " + " | ".join(MODELS))
    setter = object.__setattr__
    setter(p, "d", _checked_axes("d", "d", p.d))
    setter(p, "gamma", _checked_axes("gamma", "gamma", p.gamma))
    setter(p, "sigma", _checked_axes("sigma", "sigma", p.sigma))
    rest = vector3("rest_moments", p.rest_moments)
    if np.any(rest <= 0):
        raise ParameterError(
            "rest_moments", p.rest_moments,
            "3 finite numbers > 0 (eigenvalues of the gyration tensor of a body)",
        )
    setter(p, "rest_moments", rest)
    mass = finite_number("mass", p.mass, "a finite number > 0")
    if mass <= 0:
        raise ParameterError("mass", p.mass, "a finite number > 0")
    setter(p, "mass", mass)
    _validate_thermal(p)
    s = vector3("angular_momentum", p.angular_momentum)
    # S² and the energies (∝ |S|²) must stay representable, or Ŝ and K_rot are 0/0. S = 0 has a
    # meaning only with thermal noise: at T = 0 (or without dissipation) the body never turns and
    # every Ŝ-based summary is undefined (docs/physics.md, "Thermal fluctuations")
    s_norm = math.sqrt(sum(float(v) ** 2 for v in s))
    if not (S_NORM_RANGE[0] <= s_norm <= S_NORM_RANGE[1] or (s_norm == 0 and p.thermal_noise)):
        raise ParameterError("angular_momentum", p.angular_momentum,
                             f"3 finite numbers with {number_text(S_NORM_RANGE[0])} ≤ |S| ≤ "
                             f"{number_text(S_NORM_RANGE[1])}, or S = 0 at temperature > 0 with d or gamma > 0 "
                             "(without thermal noise a body without spin never turns: every Ŝ summary is undefined)")
    setter(p, "angular_momentum", s)
    setter(p, "initial_rotvec", vector3("initial_rotvec", p.initial_rotvec))
    if p.initial_moments is not None:
        moments = vector3("initial_moments", p.initial_moments)
        if np.any(moments <= 0):
            raise ParameterError("initial_moments", p.initial_moments, "3 finite numbers > 0")
        setter(p, "initial_moments", moments)
    if p.initial_dilational_momentum is not None:
        setter(p, "initial_dilational_momentum",
               vector3("initial_dilational_momentum", p.initial_dilational_momentum))
    for name, (low, high) in (("rtol", RTOL_RANGE), ("atol", ATOL_RANGE)):
        allowed = f"a finite number in {range_text(low, high)}"
        value = finite_number(name, getattr(p, name), allowed)
        if not low <= value <= high:
            raise ParameterError(name, getattr(p, name), allowed)
        setter(p, name, value)
    if p.thermal_noise:
        _check_sde_step(p)


def seed_value(name: str, value: Any) -> int:
    """``value`` as a seed: an integer (not a bool, not 3.0) in [0, 2⁶⁴), else ParameterError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) < SEED_LIMIT:
        raise ParameterError(name, value, "an integer in [0, 2^64)")
    return int(value)


def _validate_thermal(p: SimParameters) -> None:
    setter = object.__setattr__
    allowed = "a finite number ≥ 0 (an energy: k_B = 1)"
    temperature = finite_number("temperature", p.temperature, allowed)
    if temperature < 0:
        raise ParameterError("temperature", p.temperature, allowed)
    setter(p, "temperature", temperature)
    if p.thermal not in THERMAL_MODES:
        raise ParameterError("thermal", p.thermal, "one of " + " | ".join(THERMAL_MODES))
    allowed = "a finite number > 0 (C = dℰ/dT of the body, k_B = 1)"
    if p.heat_capacity is not None:
        capacity = finite_number("heat_capacity", p.heat_capacity, allowed)
        if not capacity > 0 or not math.isfinite(capacity * temperature):
            raise ParameterError("heat_capacity", p.heat_capacity, allowed + " with C·temperature finite")
        setter(p, "heat_capacity", capacity)
    elif p.thermal == "adiabatic":
        raise ParameterError("heat_capacity", None, allowed + ", required with thermal = adiabatic")
    setter(p, "seed", seed_value("seed", p.seed))
    if p.sde_dt is not None:
        allowed = "a finite number > 0 (the largest stochastic step), or not given (chosen from the drift)"
        step = finite_number("sde_dt", p.sde_dt, allowed)
        if not step > 0:
            raise ParameterError("sde_dt", p.sde_dt, allowed)
        setter(p, "sde_dt", step)


def _check_sde_step(p: SimParameters) -> None:
    """Refuse a step the model's fastest mode does not allow (a priori; each step is also checked
    by its energy balance while it runs: docs/physics.md, "Thermal fluctuations", The integrator)."""
    fastest = p.drift_scales[0]
    if not p.sde_step * fastest <= STEP_PER_RATE_LIMIT:
        raise ParameterError("sde_dt", p.sde_dt, f"a finite number in (0, {STEP_PER_RATE_LIMIT / fastest:.3g}]: the "
                             f"drift's fastest mode has |λ| = {fastest:.4g} and a step needs "
                             f"h·|λ| ≤ {STEP_PER_RATE_LIMIT:g}")
