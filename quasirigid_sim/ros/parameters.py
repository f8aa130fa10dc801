"""ROS parameters of ``sim_node``: declarations, descriptors and validation.

Every parameter is validated by the core's own rules (one source of truth)
plus the ROS-side type rules: a double parameter takes a double (send 3.0,
not 3), a list parameter a list of doubles. The reasons name the parameter
and its allowed range.

When a value takes effect (also in each descriptor's text):

* ``runtime``   on the very next integration step, no restart: d, gamma,
  sigma, their per-axis forms, temperature (an adiabatic body's thermal
  energy becomes C·T at once), real_time_factor
* ``reset``     at the next ``~/reset`` (the node keeps running with the
  old value until then): model, the body, S, Λ(0), tolerances, and what
  defines a thermal run: thermal, heat_capacity, seed, sde_dt
* ``read-only`` fixed at start-up: publish_rate, frame_id, record_mcap, rerun

Round trips with the ROS 2 tools (:func:`ros_meaning`, :func:`unchanged`):
``ros2 param dump`` writes an unset parameter as ``null``; rcl reads that
``null`` in a ``--params-file`` as the string ``"null"``, and ``ros2 param
load`` re-reads every value through PyYAML (YAML 1.1), which turns the
dump's ``null`` into the string ``"None"``, a double whose text has no dot
(``1e-10``) into a string and the string ``off`` into ``false``. So a string
sent to a double or per-axis parameter is taken for what ROS's parameter-file
rules read in it (a double, 3 doubles, or null = not set), and a parameter
the node cannot change accepts the value it already has, also as
``ros2 param load`` re-reads it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter, get_parameter_value

from ..core.config import load_yaml
from ..core.parameters import (
    ATOL_RANGE,
    EXACT_SOURCE_ROTVEC,
    RTOL_RANGE,
    S_NORM_RANGE,
    SIGMA_MIN,
    ParameterError,
    SimParameters,
    number_text,
    range_text,
)
from .messages import STAMPS_PER_SECOND


class Applies(str, enum.Enum):
    """When a new value of a parameter takes effect (module docstring)."""

    RUNTIME = "runtime"
    RESET = "reset"
    READ_ONLY = "read-only"


RUNTIME, RESET, READ_ONLY = Applies.RUNTIME, Applies.RESET, Applies.READ_ONLY


@dataclasses.dataclass(frozen=True)
class NodeParameter:
    """Declaration of one ROS parameter of the node."""

    name: str
    default: Any                    # None: declared but not set
    kind: str                       # "double", "double[3]", "integer", "string", "bool"
    applies: Applies
    description: str
    low: float | None = None
    high: float | None = None
    optional: bool = False          # may be unset / [] (per-axis forms, box_sides, heat_capacity, sde_dt)
    low_excluded: bool = False      # low itself is not allowed (moments, sides, mass: > 0)

    def descriptor(self) -> ParameterDescriptor:
        """Descriptor with description, range and read-only flag.

        Numbers are dynamically typed so that a wrong type reaches the node's
        own check, whose reason names the parameter and its range.
        """
        text = f"{self.description} [{self.kind}; takes effect: {self.applies.value}]"
        d = ParameterDescriptor(name=self.name, description=text,
                                read_only=self.applies == READ_ONLY,
                                dynamic_typing=self.kind not in ("string", "bool"))
        if self.kind == "double" and self.low is not None and self.high is not None:
            d.floating_point_range = [FloatingPointRange(from_value=self.low, to_value=self.high, step=0.0)]
        if self.kind == "integer" and self.low is not None:
            d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(
                INTEGER_MAX if self.high is None else self.high), step=1)]
        if self.kind == "string":
            d.type = ParameterType.PARAMETER_STRING
        if self.kind == "bool":
            d.type = ParameterType.PARAMETER_BOOL
        if self.low is not None:
            d.additional_constraints = f"allowed: {self.allowed()}"
        return d

    def contains(self, x: float) -> bool:
        """True if the number ``x`` is finite and inside the declared bounds."""
        if not math.isfinite(x):
            return False
        if self.low is not None and (x <= self.low if self.low_excluded else x < self.low):
            return False
        return self.high is None or x <= self.high

    def bounds_text(self) -> str:
        """The declared bounds as text: ``[0, 100]``, ``(0, 1e9]``, ``> 0``, or ``""``."""
        if self.low is not None and self.high is not None:
            return ("(" if self.low_excluded else "[") + range_text(self.low, self.high)[1:]
        if self.low is not None:
            return f"{'>' if self.low_excluded else '≥'} {number_text(self.low)}"
        return ""

    def allowed(self) -> str:
        """The allowed values as text."""
        if self.kind == "string":
            return "a string"
        if self.kind == "bool":
            return "true or false"
        bounds = self.bounds_text()
        rng = "" if not bounds else f" in {bounds}" if bounds[0] in "[(" else f" {bounds}"
        extra = " (or [] for not set)" if self.optional else ""
        if self.kind == "integer":
            return f"an integer{rng}"
        if self.kind == "double":
            return f"a double{rng}{extra}"
        return f"3 doubles{rng}{extra}"


_CORE = SimParameters()   # the one home of the model's defaults and ranges

# The node's own limits, beyond the core's (the CLI and sweeps have none of them). A ROS
# FloatingPointRange needs both ends (rqt_reconfigure draws it as a slider), so each double
# gets an upper end that a live node can still show:
#: d, γ, Σ: 1000–2000× the source's 0.1, 0.05, 0.1. At d = 100 and the default |S| the relaxation
#: is over in a few 10 ms ticks (slower tail rate −λ₊ = 64 per time unit, 0.57 at d = 0.1:
#: docs/physics.md, tail relaxation rate) and the integrator takes 311 steps per time unit (23 at
#: d = 0.1); at Σ = 100 the linear estimate of the centrifugal stretching, ΔM ≈ 2ΣΩ², is hundreds
#: of times M^rest
COEFFICIENT_MAX = 100.0
#: the mass only sizes the drawn box (a_α = √(12 M_α / m)): at 1e9 the default body is 1e-4 across
MASS_MAX = 1e9
#: 1000 Hz leaves a tick 1 ms for its ~135 µs of Python and the DDS delivery (bench_node.py)
PUBLISH_RATE_RANGE = (0.1, 1000.0)
#: 10× the largest factor sustained at 100 Hz (1e5, bench_node.py; 3e5 was not): a margin, reported
#: by falling_behind when not reached
REAL_TIME_FACTOR_MAX = 1e6
#: T: 500× the presets' E_mech ≈ 2.1 and 4500× the Arrhenius barrier 0.22 of case (e), far past the
#: `thermal` verdict (docs/physics.md); a 10 ms tick there costs what it costs at T = 0 (6.6 µs against
#: 7.1 µs per tick of case (e), measured): the energy check redoes the drifts of the stiff states
TEMPERATURE_MAX = 1e3
#: C: at 1e9 the adiabatic drift factor κ = 1 + 1/(2C) is 1 to 5e-10, the bath (isothermal) limit
HEAT_CAPACITY_MAX = 1e9
#: ROS integers are 64-bit signed: seeds up to 2^63 − 1 here (the CLI and sweeps take up to 2^64 − 1)
INTEGER_MAX = 2**63 - 1
#: the start-up default of publish_rate (the descriptor's example of the smallest real_time_factor)
DEFAULT_PUBLISH_RATE = 100.0


def smallest_real_time_factor(publish_rate: float, t: float = 0.0) -> float:
    """The smallest real_time_factor > 0 whose tick still advances the clock at simulation time ``t``.

    A tick advances simulation time by real_time_factor / publish_rate. The stamps count
    nanoseconds, so a tick needs at least 1 ns: publish_rate × 1 ns (1e-7 at 100 Hz; as a
    division, so that this is the decimal value itself). Past t ≈ 4.5e6 s a double's own step
    at t exceeds 1 ns, and a tick must be at least that step.
    """
    return max(publish_rate / STAMPS_PER_SECOND, publish_rate * math.ulp(t))


def _real_time_factor_text() -> str:
    return (f"simulation time per wall time; 0 = as fast as possible; otherwise at least publish_rate x 1 ns "
            f"({number_text(smallest_real_time_factor(DEFAULT_PUBLISH_RATE))} at "
            f"{DEFAULT_PUBLISH_RATE:g} Hz): a tick must advance the clock, whose stamps count nanoseconds")


def _triple(values) -> list[float]:
    return [float(v) for v in values]


DECLARATIONS = (
    NodeParameter("model", _CORE.model, "string", RESET,
                  "dissipative Euler equations or 'euler' (rigid limit: M fixed, d, gamma, sigma unused)"),
    NodeParameter("d", float(_CORE.d[0]), "double", RUNTIME, "orientational diffusion d (isotropic)",
                  0.0, COEFFICIENT_MAX),
    NodeParameter("gamma", float(_CORE.gamma[0]), "double", RUNTIME, "dilational friction gamma (isotropic)",
                  0.0, COEFFICIENT_MAX),
    NodeParameter("sigma", float(_CORE.sigma[0]), "double", RUNTIME,
                  "equilibrium covariance Sigma of the moments (inverse elastic constant, isotropic)",
                  SIGMA_MIN, COEFFICIENT_MAX),
    NodeParameter("d_axes", None, "double[3]", RUNTIME,
                  "d per principal axis; while set it overrides 'd'; set [] to go back to 'd'",
                  0.0, COEFFICIENT_MAX, optional=True),
    NodeParameter("gamma_axes", None, "double[3]", RUNTIME,
                  "gamma per principal axis; while set it overrides 'gamma'; [] to go back",
                  0.0, COEFFICIENT_MAX, optional=True),
    NodeParameter("sigma_axes", None, "double[3]", RUNTIME,
                  "sigma per principal axis; while set it overrides 'sigma'; [] to go back",
                  SIGMA_MIN, COEFFICIENT_MAX, optional=True),
    NodeParameter("rest_moments", _triple(_CORE.rest_moments), "double[3]", RESET,
                  "rest central moments M_rest (eigenvalues of the gyration tensor)", 0.0, None,
                  low_excluded=True),
    NodeParameter("box_sides", None, "double[3]", RESET,
                  "rest body as a box with these sides (M = m a^2/12); overrides rest_moments while set",
                  0.0, None, optional=True, low_excluded=True),
    NodeParameter("mass", _CORE.mass, "double", RESET, "body mass m (box sides, marker size)", 0.0, MASS_MAX,
                  low_excluded=True),
    NodeParameter("angular_momentum", _triple(_CORE.angular_momentum), "double[3]", RESET,
                  f"angular momentum S, lab frame, {number_text(S_NORM_RANGE[0])} <= |S| <= "
                  f"{number_text(S_NORM_RANGE[1])}"),
    NodeParameter("initial_rotvec", _triple(_CORE.initial_rotvec), "double[3]", RESET,
                  "initial rotation vector Lambda(0), body to lab; the source's exact state is "
                  f"{list(EXACT_SOURCE_ROTVEC)} (unstable: e2 exactly on S)"),
    NodeParameter("rtol", _CORE.rtol, "double", RESET, "integrator relative tolerance", *RTOL_RANGE),
    NodeParameter("atol", _CORE.atol, "double", RESET, "integrator absolute tolerance", *ATOL_RANGE),
    NodeParameter("temperature", _CORE.temperature, "double", RUNTIME,
                  "temperature T (k_B = 1: an energy); 0 is the deterministic model, T > 0 adds the thermal noise "
                  "(with d or gamma > 0); an adiabatic body's thermal energy becomes heat_capacity x T at once",
                  0.0, TEMPERATURE_MAX),
    NodeParameter("thermal", _CORE.thermal, "string", RESET,
                  "isothermal (a bath at temperature T) or adiabatic (an isolated body whose thermal energy, "
                  "heat_capacity x T, grows as it aligns; needs heat_capacity)"),
    NodeParameter("heat_capacity", _CORE.heat_capacity, "double", RESET,
                  "heat capacity C of an adiabatic body (thermal energy C x T); set [] to unset",
                  0.0, HEAT_CAPACITY_MAX, optional=True, low_excluded=True),
    NodeParameter("seed", _CORE.seed, "integer", RESET,
                  "key of the random stream at T > 0: the same parameters and seed give the same path", 0.0),
    NodeParameter("sde_dt", _CORE.sde_dt, "double", RESET,
                  "largest step of the stochastic integrator (T > 0); not set: 0.18 / the drift's fastest rate; "
                  "a step beyond 0.5 / that rate is refused; set [] to unset",
                  0.0, None, optional=True, low_excluded=True),
    NodeParameter("publish_rate", DEFAULT_PUBLISH_RATE, "double", READ_ONLY, "wall-clock ticks per second (Hz)",
                  *PUBLISH_RATE_RANGE),
    NodeParameter("real_time_factor", 1.0, "double", RUNTIME, _real_time_factor_text(), 0.0, REAL_TIME_FACTOR_MAX),
    NodeParameter("frame_id", "world", "string", READ_ONLY, "lab frame of pose, markers, angular velocity"),
    NodeParameter("record_mcap", "", "string", READ_ONLY,
                  "if not empty: write every published message to this MCAP file"),
    NodeParameter("overwrite", False, "bool", READ_ONLY,
                  "replace existing record_mcap / rerun save: files (default false: refuse them, exit 2)"),
    NodeParameter("rerun", "off", "string", READ_ONLY,
                  "rerun logging: off | save:PATH.rrd | connect:ADDRESS (default 127.0.0.1)"),
)
DECLARATION_BY_NAME = {p.name: p for p in DECLARATIONS}
MODEL_KEYS = tuple(p.name for p in DECLARATIONS if p.name in SimParameters.KEYS)
#: parameters rclpy declares on every node, and what the node accepts for them
RCLPY_PARAMETERS = {
    "use_sim_time": "false: sim_node publishes /clock itself, from its simulation; its own clock stays "
                    "the wall clock that paces the ticks",
    "start_type_description_service": "the value it started with (read-only, rclpy's)",
}


def _type_error(decl: NodeParameter, param: Parameter) -> ParameterError:
    """A wrong ROS type; the hint to send doubles only when integers were sent."""
    hint = ""
    if decl.kind == "double" and param.type_ == Parameter.Type.INTEGER:
        hint = f" (send {param.value}.0, not {param.value})"
    elif decl.kind == "integer" and param.type_ == Parameter.Type.DOUBLE and float(param.value).is_integer():
        hint = f" (send {int(param.value)}, not {param.value})"
    elif decl.kind == "double[3]" and param.type_ == Parameter.Type.INTEGER_ARRAY:
        values = list(param.value)
        hint = f" (send {[float(v) for v in values]}, not {values})"
    return ParameterError(decl.name, param.value, decl.allowed() + hint)


def check_type(decl: NodeParameter, param: Parameter) -> Any:
    """The parameter's value if its ROS type fits the declaration, else ParameterError."""
    t = param.type_
    if decl.kind == "string":
        if t != Parameter.Type.STRING:
            raise _type_error(decl, param)
        if "\x00" in param.value:   # rcl's C strings would cut it there ("euler\0x" → "euler")
            raise ParameterError(decl.name, param.value, decl.allowed() + " without NUL characters")
        return param.value
    if decl.kind == "bool":
        if t != Parameter.Type.BOOL:
            raise _type_error(decl, param)
        return bool(param.value)
    if decl.optional and (t == Parameter.Type.NOT_SET or (t in _ARRAYS and len(param.value) == 0)):
        return None
    if decl.kind == "integer":
        if t != Parameter.Type.INTEGER:
            raise _type_error(decl, param)
        if not decl.contains(param.value):
            raise ParameterError(decl.name, param.value, decl.allowed())
        return int(param.value)
    if decl.kind == "double":
        if t != Parameter.Type.DOUBLE:
            raise _type_error(decl, param)
        if not decl.contains(param.value):
            raise ParameterError(decl.name, param.value, decl.allowed())
        return param.value
    # double[3]
    if t != Parameter.Type.DOUBLE_ARRAY or len(param.value) != 3:
        raise _type_error(decl, param)
    values = [float(v) for v in param.value]
    if not all(decl.contains(v) for v in values):
        raise ParameterError(decl.name, values, decl.allowed())
    return values


# `ros2 param set … "[]"` sends an empty array of bools: an empty array of any type is "not set"
_ARRAYS = (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.BYTE_ARRAY, Parameter.Type.INTEGER_ARRAY,
           Parameter.Type.STRING_ARRAY, Parameter.Type.BOOL_ARRAY)
#: what ``ros2 param load`` makes of a dump's ``null``: ``str(None)``, re-read by PyYAML
_NONE_TEXT = "None"


def ros_meaning(decl: NodeParameter, param: Parameter) -> Parameter:
    """``param``, or what its string means by ROS's parameter-file rules (module docstring).

    A string sent to a double is that double if ROS reads one in it (``"1e-10"``,
    ``"0.5"``; not ``"3"``, an integer, nor ``"abc"``); to a per-axis parameter, 3
    such doubles (``"[1e-10, 0.1, 0.1]"``); to either, where it may be unset, a YAML null
    (``"null"``, ``"~"``) or ``"None"``, returned as NOT_SET. An empty string is a
    string, not a null. Anything else comes back unchanged, for :func:`check_type` to judge.
    """
    if param.type_ != Parameter.Type.STRING or decl.kind not in ("double", "double[3]") or not param.value:
        return param
    text = param.value
    try:
        value = None if text == _NONE_TEXT else load_yaml(text)
    except yaml.YAMLError:
        return param
    if decl.optional and value is None:
        return Parameter(param.name, Parameter.Type.NOT_SET)
    if decl.kind == "double":
        return Parameter(param.name, Parameter.Type.DOUBLE, value) if _is_double(value) else param
    if isinstance(value, list) and len(value) == 3 and all(_is_double(v) for v in value):
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, value)
    return param


def _is_double(value: Any) -> bool:
    return isinstance(value, float)


def unchanged(current: Parameter, sent: Parameter) -> bool:
    """True if ``sent`` is the value ``current`` has, as sent or as ``ros2 param load`` re-reads it.

    The re-reading is of a scalar's ``str()`` by PyYAML (``'off'`` → false); text PyYAML
    cannot read (``"a: b: c"``) is only ever the same as itself.
    """
    if sent.type_ == Parameter.Type.NOT_SET:
        return False    # a deletion, never "the same value"
    if sent.get_parameter_value() == current.get_parameter_value():   # message fields: lists == arrays
        return True
    if not isinstance(current.value, (str, bool, int, float)):
        return False
    try:
        return sent.get_parameter_value() == get_parameter_value(str(current.value))
    except yaml.YAMLError:
        return False


def model_mapping(values: dict[str, Any]) -> dict[str, Any]:
    """The core's parameter mapping from node parameter values (unset ones dropped)."""
    return {k: values[k] for k in MODEL_KEYS if values.get(k) is not None}


def validate_values(values: dict[str, Any], t: float = 0.0) -> SimParameters:
    """Validate a complete set of node parameter values (the core's rules, the clock's at time ``t``)."""
    check_real_time_factor(values, t)
    return SimParameters.from_mapping(model_mapping(values))


def check_real_time_factor(values: dict[str, Any], t: float = 0.0) -> None:
    """ParameterError if real_time_factor > 0 is too small for a tick to advance the clock at ``t``."""
    factor, rate = float(values["real_time_factor"]), float(values["publish_rate"])
    smallest = smallest_real_time_factor(rate, t)
    if 0.0 < factor < smallest:
        at = f" and t = {t:g} s (a double's step there)" if smallest > rate / STAMPS_PER_SECOND else ""
        raise ParameterError("real_time_factor", factor, (
            f"0 (as fast as possible) or a double in {range_text(smallest, REAL_TIME_FACTOR_MAX)} at publish_rate "
            f"{rate:g} Hz{at}: a tick, real_time_factor / publish_rate of simulation time, must advance "
            "the clock, whose stamps count nanoseconds"))
