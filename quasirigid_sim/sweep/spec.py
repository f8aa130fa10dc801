"""Sweep specifications: a base run, thresholds and the axes of a grid or a random design.

A spec (YAML)::

    base: {preset: case_e, t_end: 300}     # or {file: my.yaml}; any parameter key overrides
    thresholds: {relaxed_angle_deg: 5}     # optional (see DetectorSettings)
    axes:                                  # a grid: the product of the axes
      d: [0.0, 0.05, 0.1, 0.2, 0.4]
      gamma: {linspace: [0.0, 0.5, 6]}     # start, stop, count (logspace: exponents)
    # or instead of axes: samples: {n: 1000, seed: 7, design: lhs, ranges: {d2: [0, 0.4]}}
    replicas: 100                          # optional, with thermal noise: independent paths per point

``replicas: N`` adds a last dimension ``replica``: run (point, r) draws its random numbers from the
stream (point index, r), so replica 0 is the path a spec without ``replicas`` runs at that point.

Axis names are the parameter-file names; ``d1 d2 d3`` (and ``gamma1..3``,
``sigma1..3``, ``rest_moments1..3``, ``box_sides1..3``) are one component of
a per-axis parameter, the others taken from the base; ``angular_momentum_norm``
scales S; ``tilt`` sets Λ(0) = (π/2, 0, tilt). Every error is a
:class:`SpecError` naming the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.config import NODE_KEYS, ConfigError, preset_dir, read_parameter_file, read_yaml, split_parameters
from ..core.parameters import (
    DEFAULT_DT_OUT,
    DEFAULT_T_END,
    S_NORM_RANGE,
    ParameterError,
    SimParameters,
    box_sides_of_moments,
    finite_number,
    number_text,
    range_text,
    rest_moments_of_box,
)
from .limits import axis_limit_text, limit_text, max_axis_values, max_points

if TYPE_CHECKING:   # the compiled core loads when a spec is parsed, not when the CLI starts
    from ..core.batch import Bodies
    from ..core.summary import DetectorSettings

PER_AXIS = ("d", "gamma", "sigma", "rest_moments", "box_sides")
SCALARS = ("d", "gamma", "sigma", "mass", "rtol", "atol", "angular_momentum_norm", "tilt", "temperature",
           "heat_capacity", "seed")
AXIS_NAMES = SCALARS + tuple(f"{k}{i}" for k in PER_AXIS for i in (1, 2, 3))
DESIGNS = ("lhs", "random")
#: thresholds a spec may set (degrees are converted; the others are DetectorSettings' names) and their
#: ranges: (low, high, low included, high included)
THRESHOLD_RANGES = {
    "flip_threshold": (0.0, 1.0, False, False),        # |Ŝ·e₂| hysteresis level: a fraction
    "relaxed_angle_deg": (0.0, 90.0, False, True),     # angle of e₁ from Ŝ
    "hold_time": (0.0, math.inf, False, False),
    "fit_max": (0.0, math.inf, False, False),
    "fit_min": (0.0, math.inf, False, False),          # and ≤ fit_max
    "fit_min_samples": (1, math.inf, True, False),     # an integer
    "fit_min_efolds": (0.0, math.inf, True, False),
}
THRESHOLDS = tuple(THRESHOLD_RANGES)
TOP_KEYS = ("base", "axes", "samples", "thresholds", "chunk", "replicas")
DEFAULT_CHUNK = 256
#: most samples per run: the sample times are dt_out·i with i exact in a double
MAX_SAMPLES = 2**53


class SpecError(ValueError):
    """A bad sweep spec: ``key`` and what it allows."""

    def __init__(self, key: str, allowed: str, value: Any = None) -> None:
        self.key = key
        shown = "" if value is None else f" = {value!r}"
        super().__init__(f"sweep spec: '{key}'{shown} is invalid: allowed {allowed}")


def _number(key: str, value: Any) -> float:
    try:
        return finite_number(key, value, "a finite number")
    except ParameterError:
        raise SpecError(key, "a finite number", value) from None


def _integer(key: str, value: Any, minimum: int, allowed: str | None = None) -> int:
    """``value`` if it is an integer ≥ ``minimum`` (not a bool, not 3.0), else SpecError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SpecError(key, allowed or f"an integer ≥ {minimum}", value)
    return value


def _axis_values(name: str, value: Any) -> np.ndarray:
    key = f"axes.{name}"
    if isinstance(value, list):
        if not value:
            raise SpecError(key, "a non-empty list of numbers, or {linspace|logspace: [start, stop, count]}")
        return np.array([_number(key, v) for v in value])
    if isinstance(value, Mapping) and len(value) == 1:
        (kind, args), = value.items()
        if kind in ("linspace", "logspace") and isinstance(args, list) and len(args) == 3:
            start, stop = _number(key, args[0]), _number(key, args[1])
            count = _integer(f"{key}.{kind}", args[2], 1, "[start, stop, count] with an integer count ≥ 1")
            if count > max_axis_values():
                raise SpecError(f"{key}.{kind}", axis_limit_text(), count)
            with np.errstate(over="ignore"):   # refused below
                values = (np.linspace if kind == "linspace" else np.logspace)(start, stop, count)
            if not np.isfinite(values).all():
                raise SpecError(f"{key}.{kind}", "exponents whose powers of ten are finite doubles", args)
            return values
    raise SpecError(key, "a list of numbers, or {linspace: [start, stop, count]} or "
                    "{logspace: [start_exponent, stop_exponent, count]}", value)


@dataclasses.dataclass
class SweepSpec:
    """A parsed, validated spec. ``axes`` for a grid, else ``design`` (n × k) for samples."""

    base_values: dict[str, Any]
    base: SimParameters
    t_end: float
    dt_out: float
    settings: DetectorSettings
    axes: dict[str, np.ndarray]
    #: a random design's values (drawn when asked for) or a Latin hypercube's (held), n × k
    design: StreamedDesign | np.ndarray | None
    design_names: tuple[str, ...]
    chunk: int
    #: the resolved spec: the base with its preset or file read in (no path left), the rest as given;
    #: parse_spec(source) is this spec again, anywhere
    source: dict[str, Any]

    #: ``replicas: N`` (a last dimension ``replica``), or None: one path per point and no such dimension
    replicas: int | None = None

    @property
    def is_grid(self) -> bool:
        """True for a grid (one dimension per axis), False for a random design (dimension ``sample``)."""
        return self.design is None

    @property
    def point_dims(self) -> tuple[str, ...]:
        """Dimension names of the parameter points: the grid's axes, or ``sample``."""
        return tuple(self.axes) if self.is_grid else ("sample",)

    @property
    def point_shape(self) -> tuple[int, ...]:
        """Shape of the parameter points."""
        return tuple(v.size for v in self.axes.values()) if self.is_grid else (self.design.shape[0],)

    @property
    def dims(self) -> tuple[str, ...]:
        """Dimension names of the results: the points', then ``replica`` if the spec has replicas."""
        return self.point_dims + (() if self.replicas is None else ("replica",))

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the results (without the ``axis`` dimension)."""
        return self.point_shape + (() if self.replicas is None else (self.replicas,))

    @property
    def paths(self) -> int:
        """Paths per point (the replicas; 1 without them)."""
        return 1 if self.replicas is None else self.replicas

    @property
    def points(self) -> int:
        """Number of parameter points."""
        return math.prod(self.point_shape)

    @property
    def size(self) -> int:
        """Number of runs: points × paths. A run's flat index (C order over :attr:`shape`) is
        ``point · paths + replica``."""
        return self.points * self.paths

    def point(self, flat: int) -> dict[str, float]:
        """Swept values of run ``flat``'s point (C order over the grid, or the sample index)."""
        return self._swept(int(flat) // self.paths)

    def _swept(self, point: int) -> dict[str, float]:
        if self.is_grid:
            index = np.unravel_index(point, self.point_shape)
            return {name: float(values[i]) for (name, values), i in zip(self.axes.items(), index, strict=True)}
        return {name: float(v) for name, v in zip(self.design_names, self.design[point], strict=True)}

    def parameters(self, flat: int) -> SimParameters:
        """The validated parameters of run ``flat`` (its point's: the replicas of a point share them)."""
        return self.point_parameters(int(flat) // self.paths)

    def point_parameters(self, point: int) -> SimParameters:
        """The validated parameters of parameter point ``point`` (an index over :attr:`point_shape`)."""
        return point_parameters(self.base_values, self.base, self._swept(point))

    def values(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """The swept values of the runs ``indices`` (flat), one array per swept name."""
        points = np.asarray(indices) // self.paths
        if self.is_grid:
            index = np.unravel_index(points, self.point_shape)
            return {name: values[i] for (name, values), i in zip(self.axes.items(), index, strict=True)}
        return {name: self.design[points, k] for k, name in enumerate(self.design_names)}

    def streams(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The random streams of the runs ``indices`` (flat): (the point's global index, the replica).

        A path depends on these and the seed only, not on the chunking or the worker that runs it.
        """
        indices = np.asarray(indices, dtype=np.int64)
        return indices // self.paths, indices % self.paths

    def bodies(self, indices: np.ndarray) -> Bodies:
        """The packed parameters of the runs ``indices`` (flat): what a task carries.

        Equal, bit for bit, to ``Bodies.from_parameters([self.parameters(i) for i in indices],
        *self.streams(indices))`` (tested). Without thermal noise and with every swept name one that
        sets a packed value directly (:data:`COLUMN_NAMES`), the block is packed as arrays (the spec's
        ranges were validated once, at parsing); otherwise point by point, each one validated once for
        all its replicas.
        """
        from ..core.batch import Bodies

        indices = np.asarray(indices, dtype=np.int64)
        streams, replicas = self.streams(indices)
        base = self.base
        if base.temperature > 0 or base.adiabatic or not set(self.point_dims if self.is_grid else self.design_names
                                                              ) <= set(COLUMN_NAMES):
            points, where = np.unique(streams, return_inverse=True)
            params = [self.point_parameters(int(p)) for p in points]
            return Bodies.from_parameters([params[w] for w in where.ravel()], streams=streams, replicas=replicas)
        return _column_bodies(base, self.values(indices), streams, replicas)


#: swept names whose points are packed as arrays (:meth:`SweepSpec.bodies`): each sets packed values
#: directly, the same whatever the base's other keys (``mass`` and ``box_sides*`` change the rest moments
#: through the base's mass or box: point by point)
COLUMN_NAMES = ("d", "gamma", "sigma", "rtol", "atol", "angular_momentum_norm", "tilt",
                *(f"{k}{i}" for k in ("d", "gamma", "sigma", "rest_moments") for i in (1, 2, 3)))


def _column_bodies(base: SimParameters, swept: Mapping[str, np.ndarray], streams: np.ndarray,
                   replicas: np.ndarray) -> Bodies:
    """Bodies of a block of deterministic points, packed as arrays by the core's row functions from the
    base's fields with the swept columns applied, as :func:`point_parameters` applies them one by one."""
    from ..core.batch import Bodies
    from ..core.equations import initial_states, pack_parameter_rows, pack_parameters, quaternion_from_rotvec
    from ..core.layout import P_HEAT_CAPACITY, P_NOISE, P_SDE_DT, P_TEMPERATURE, P_WELL
    from ..core.rng import stream_key_rows

    n = streams.size
    fields = {"d": base.d, "gamma": base.gamma, "sigma": base.sigma, "rest_moments": base.rest_moments,
              "angular_momentum": base.angular_momentum, "rtol": base.rtol, "atol": base.atol}
    fields = {k: np.broadcast_to(v, (n, 3) if np.ndim(v) else (n,)).copy() for k, v in fields.items()}
    rotvec = None
    for name, column in swept.items():
        if name in ("d", "gamma", "sigma"):
            fields[name][:] = column[:, None]
        elif name[:-1] in PER_AXIS and name[-1] in "123":
            fields[name[:-1]][:, int(name[-1]) - 1] = column
        elif name == "angular_momentum_norm":
            s = base.angular_momentum
            fields["angular_momentum"] = s / np.linalg.norm(s) * column[:, None]
        elif name == "tilt":
            rotvec = column
        else:
            fields[name][:] = column
    if rotvec is None:
        quaternions = quaternion_from_rotvec(base.initial_rotvec)
    else:   # the core's own rotation, once per distinct tilt (a grid has few)
        tilts, where = np.unique(rotvec, return_inverse=True)
        quaternions = np.array([quaternion_from_rotvec(np.array([math.pi / 2, 0.0, t])) for t in tilts])[where]
    given = base.initial_moments is not None and not base.rigid   # else M(0) = each point's rest moments
    start = base.start_moments if given else fields["rest_moments"]
    y0 = initial_states(np.broadcast_to(quaternions, (n, 4)), np.broadcast_to(start, (n, 3)),
                        base.start_dilational_momentum)
    row = pack_parameters(base)   # no point has thermal noise: the thermal values are the base's
    packed = pack_parameter_rows(
        n, d=fields["d"], gamma=fields["gamma"], sigma=fields["sigma"], rest_moments=fields["rest_moments"],
        angular_momentum=fields["angular_momentum"], rigid=base.rigid, temperature=row[P_TEMPERATURE],
        heat_capacity=row[P_HEAT_CAPACITY], noise=row[P_NOISE], sde_step=row[P_SDE_DT], well=row[P_WELL])
    return Bodies(y0, packed, fields["rtol"], fields["atol"], stream_key_rows(base.seed, streams, replicas))


def point_parameters(base_values: Mapping[str, Any], base: SimParameters,
                     swept: Mapping[str, float]) -> SimParameters:
    """Parameters of the base with the swept values applied (see the module docstring)."""
    values = dict(base_values)
    triples = {"d": base.d.copy(), "gamma": base.gamma.copy(), "sigma": base.sigma.copy(),
               "rest_moments": base.rest_moments.copy(),
               "box_sides": box_sides_of_moments(base.rest_moments, base.mass)}
    changed: set[str] = set()
    for name, value in swept.items():
        if name in ("d", "gamma", "sigma"):
            triples[name][:] = value
            changed.add(name)
        elif name[:-1] in PER_AXIS and name[-1] in "123":
            triples[name[:-1]][int(name[-1]) - 1] = value
            changed.add(name[:-1])
        elif name == "angular_momentum_norm":
            if not S_NORM_RANGE[0] <= value <= S_NORM_RANGE[1]:
                raise ParameterError(name, value, f"in {range_text(*S_NORM_RANGE)} (|S|)")
            s = base.angular_momentum
            values["angular_momentum"] = (s / np.linalg.norm(s) * value).tolist()
        elif name == "tilt":
            values["initial_rotvec"] = [math.pi / 2, 0.0, value]
        elif name == "seed":   # a coordinate is a float: an integral one is the seed (exact below 2^53)
            values[name] = int(value) if float(value).is_integer() and abs(value) < 2.0 ** 53 else value
        else:
            values[name] = value
    for key in ("d", "gamma", "sigma"):
        if key in changed:
            values.pop(f"{key}_axes", None)
            values[key] = triples[key].tolist()
    if "box_sides" in changed:
        values.pop("box_sides", None)
        values["rest_moments"] = rest_moments_of_box(triples["box_sides"], values.get("mass", base.mass)).tolist()
    elif "rest_moments" in changed:
        values.pop("box_sides", None)
        values["rest_moments"] = triples["rest_moments"].tolist()
    return SimParameters.from_mapping(values)


def _base_file(raw: dict[str, Any], folder: Path | None) -> dict[str, Any]:
    """The parameters of the base's preset or file (node-only keys dropped), or {} for neither."""
    if "preset" in raw and "file" in raw:
        raise SpecError("base", "either preset or file, not both")
    kind = "preset" if "preset" in raw else "file"
    if "preset" in raw:
        name = raw.pop("preset")
        names = sorted(p.stem for p in preset_dir().glob("*.yaml"))
        if not isinstance(name, str) or name not in names:
            raise SpecError("base.preset", "one of " + ", ".join(names) + " (a parameter file goes in base.file)",
                            name)
        path = preset_dir() / f"{name}.yaml"
    elif "file" in raw:
        given = raw.pop("file")
        if not isinstance(given, str) or not given:
            raise SpecError("base.file", "the path of a ROS 2 parameter file (relative: to the spec's folder)",
                            given)
        path = Path(given) if folder is None or Path(given).is_absolute() else folder / given
    else:
        return {}
    try:
        values = read_parameter_file(path)
    except ConfigError as err:
        raise SpecError(f"base.{kind}", err.allowed, str(path)) from None
    return {k: v for k, v in values.items() if k not in NODE_KEYS}   # a node's file: its node keys do not apply


def _base(raw: Any, folder: Path | None) -> tuple[dict[str, Any], float, float]:
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise SpecError("base", "a mapping {preset: NAME | file: PATH, t_end, dt_out, <parameter>: value}", raw)
    raw = dict(raw)
    for key in raw:
        if key in NODE_KEYS:
            raise SpecError(f"base.{key}", "a model or run key (" + ", ".join(NODE_KEYS) + " are the node's only)",
                            raw[key])
    for a, b in (("d", "d_axes"), ("gamma", "gamma_axes"), ("sigma", "sigma_axes"), ("rest_moments", "box_sides")):
        if a in raw and b in raw:
            raise SpecError(f"base.{b}", f"not together with base.{a} (both set {a})", raw[b])
    values = _base_file(raw, folder)
    for key in raw:   # the spec's value beats the file's other form of the same parameter, as a CLI flag does
        other = {"d": "d_axes", "gamma": "gamma_axes", "sigma": "sigma_axes", "rest_moments": "box_sides",
                 "box_sides": "rest_moments"}.get(key)
        values.pop(other, None)
    values.update(raw)
    from ..core.run import sample_count

    t_end = _number("base.t_end", values.pop("t_end", DEFAULT_T_END))
    dt_out = _number("base.dt_out", values.pop("dt_out", DEFAULT_DT_OUT))
    try:
        n = sample_count(t_end, dt_out)
    except ParameterError as err:
        raise SpecError(f"base.{err.name}", err.allowed, err.value) from None
    if n > MAX_SAMPLES:
        key = "base.dt_out" if "dt_out" in raw else "base.t_end"
        raise SpecError(key, f"t_end / dt_out ≤ 2^53 = {MAX_SAMPLES:.3g} (the sample times are dt_out·i with i "
                        "exact in a double)", t_end if key == "base.t_end" else dt_out)
    return values, t_end, dt_out


def _threshold(key: str, value: Any) -> float:
    low, high, low_in, high_in = THRESHOLD_RANGES[key]
    allowed = (("[" if low_in else "(") + f"{number_text(low)}, "
               + ("∞" if high == math.inf else number_text(high)) + ("]" if high_in else ")"))
    if key == "fit_min_samples":
        _integer(f"thresholds.{key}", value, 1)
    x = _number(f"thresholds.{key}", value)
    if not ((low <= x if low_in else low < x) and (x <= high if high_in else x < high)):
        raise SpecError(f"thresholds.{key}", "a number in " + allowed, value)
    return x


def _settings(raw: Any) -> DetectorSettings:
    from ..core.summary import DetectorSettings

    if raw is None:
        return DetectorSettings()
    if not isinstance(raw, Mapping):
        raise SpecError("thresholds", "a mapping of " + ", ".join(THRESHOLDS), raw)
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in THRESHOLDS:
            raise SpecError(f"thresholds.{key}", "one of " + ", ".join(THRESHOLDS))
        x = _threshold(key, value)
        if key == "relaxed_angle_deg":
            kwargs["relaxed_angle"] = math.radians(x)
        else:
            kwargs[key] = int(x) if key == "fit_min_samples" else x
    settings = DetectorSettings(**kwargs)
    if settings.fit_min > settings.fit_max:
        raise SpecError("thresholds.fit_min", f"≤ fit_max = {settings.fit_max:g}", settings.fit_min)
    return settings


#: swept names that set the same parameter: a per-axis parameter and its components, the moments and the box
def _sets(name: str) -> set[str]:
    if name in ("d", "gamma", "sigma"):
        return {f"{name}{i}" for i in (1, 2, 3)}
    if name[:-1] in ("rest_moments", "box_sides"):
        return {"moments"}   # the box's sides set the moments: one or the other, never both
    return {name}


def _check_overlaps(names: list[str], key: str) -> None:
    """Refuse two swept names that set the same value (the later one would win, by its order)."""
    for k, name in enumerate(names):
        for earlier in names[:k]:
            same_kind = name[:-1] == earlier[:-1] and name[-1] in "123" and earlier[-1] in "123"
            if _sets(name) & _sets(earlier) and not same_kind:
                raise SpecError(f"{key}.{name}", f"not together with {key}.{earlier} (both set "
                                + ("the rest moments" if _sets(name) == {"moments"} else
                                   ", ".join(sorted(_sets(name) & _sets(earlier)))) + ")")


def _check_axis_name(key: str, name: Any) -> str:
    if name not in AXIS_NAMES:
        raise SpecError(key, "one of " + ", ".join(AXIS_NAMES), name)
    return name


def parse_spec(raw: Any, folder: str | Path | None = None) -> SweepSpec:
    """Validate a spec mapping (as loaded from YAML); raises :class:`SpecError`.

    A relative ``base.file`` is read from ``folder`` (the spec file's folder; the
    working directory if None).
    """
    if not isinstance(raw, Mapping):
        raise SpecError("spec", "a mapping with keys " + ", ".join(TOP_KEYS))
    for key in raw:
        if key not in TOP_KEYS:
            raise SpecError(str(key), "a top-level key: " + ", ".join(TOP_KEYS))
    base_values, t_end, dt_out = _base(raw.get("base"), None if folder is None else Path(folder))
    try:
        base = split_parameters(base_values)[0]
    except ParameterError as err:
        raise SpecError(f"base.{err.name}", err.allowed, err.value) from None
    base_values = {k: v for k, v in base_values.items() if k in SimParameters.KEYS}
    settings = _settings(raw.get("thresholds"))
    chunk = _integer("chunk", raw.get("chunk", DEFAULT_CHUNK), 1, "an integer ≥ 1 (points per task and per Zarr chunk)")
    has_axes, has_samples = "axes" in raw, "samples" in raw
    if has_axes == has_samples:
        raise SpecError("axes", "exactly one of 'axes' (a grid) or 'samples' (a random design)")
    axes: dict[str, np.ndarray] = {}
    design = None
    names: tuple[str, ...] = ()
    if has_axes:
        if not isinstance(raw["axes"], Mapping) or not raw["axes"]:
            raise SpecError("axes", "a mapping {parameter: values}", raw["axes"])
        _check_overlaps([_check_axis_name(f"axes.{name}", name) for name in raw["axes"]], "axes")
        for name, value in raw["axes"].items():
            axes[name] = _axis_values(name, value)
        size = math.prod(v.size for v in axes.values())
        if size > max_points(0, chunk):
            raise SpecError("axes", limit_text(0, chunk), " × ".join(str(v.size) for v in axes.values()))
        # each value on its own over the base: without thermal noise every swept name's allowed values are
        # an interval (a bound or two), so an axis is valid if its extremes are; with noise, every value
        extremes = not (base.temperature > 0 or base.adiabatic)
        for name, values in axes.items():
            for v in (values.min(), values.max()) if extremes else values:
                _validate_point(base_values, base, {name: float(v)}, f"axes.{name}")
        points, swept = size, dict(axes)
    else:
        design, names = _design(raw["samples"], base_values, base, chunk)
        points, swept = design.shape[0], {name: np.array(raw["samples"]["ranges"][name], dtype=float) for name in names}
    noisy = _noisy(base, swept)
    where = "axes" if has_axes else "samples.ranges"
    if "seed" in swept and not noisy:
        raise SpecError(f"{where}.seed", "a seed only where a run has thermal noise (" + NOISE_TEXT + "): without it "
                        "no run draws a random number", swept["seed"].tolist())
    if "heat_capacity" in swept and not base.adiabatic:
        raise SpecError(f"{where}.heat_capacity", "a heat capacity only with base.thermal: adiabatic (an isothermal "
                        "body is held at T by its bath)", swept["heat_capacity"].tolist())
    replicas = _replicas(raw, noisy, points, len(names), chunk)
    source = {**dict(raw), "base": {**base_values, "t_end": t_end, "dt_out": dt_out}}
    return SweepSpec(base_values, base, t_end, dt_out, settings, axes, design, names, chunk, source, replicas)


#: what gives a run thermal noise (SimParameters.thermal_noise), for messages
NOISE_TEXT = ("T > 0 or thermal: adiabatic, on a body that dissipates: d or gamma above 0, not model: euler")


def _noisy(base: SimParameters, swept: Mapping[str, np.ndarray]) -> bool:
    """Whether some run of the spec has thermal noise (:attr:`SimParameters.thermal_noise` at some point):
    a temperature above 0 or adiabatic, on a body that dissipates. ``swept``: each swept name's values
    (a grid axis) or [low, high] (a range)."""
    def above_zero(*names: str) -> bool:
        return any(name in swept and float(np.max(swept[name])) > 0 for name in names)

    hot = base.temperature > 0 or base.adiabatic or above_zero("temperature")
    dissipates = not base.rigid and (bool(np.any(base.d > 0) or np.any(base.gamma > 0))
                                     or above_zero(*(f"{k}{i}" for k in ("d", "gamma") for i in ("", 1, 2, 3))))
    return hot and dissipates


def _replicas(raw: Mapping[str, Any], noisy: bool, points: int, design_dims: int, chunk: int) -> int | None:
    """``replicas`` (None if absent): an integer in [1, REPLICA_LIMIT], only where a run has thermal noise
    (``noisy``), the runs (points × replicas) within the driver's memory limit (their blocks: a design's
    own bytes are per point, checked with ``samples.n``)."""
    from ..core.layout import REPLICA_LIMIT

    if "replicas" not in raw:
        return None
    replicas = _integer("replicas", raw["replicas"], 1, f"an integer in [1, {REPLICA_LIMIT}] (paths per point)")
    if replicas > REPLICA_LIMIT:
        raise SpecError("replicas", f"an integer in [1, {REPLICA_LIMIT}] (the random streams' room)", replicas)
    if not noisy:
        raise SpecError("replicas", f"only where a run has thermal noise ({NOISE_TEXT}): without it every replica "
                        "is the same path", replicas)
    if points * replicas > max_points(design_dims, chunk, "random"):
        raise SpecError("replicas", limit_text(design_dims, chunk, "random").replace(" points:", " runs:", 1)
                        + f" ({points:,} points × replicas)", replicas)
    return replicas


def _validate_point(base_values: Mapping[str, Any], base: SimParameters, swept: Mapping[str, float],
                    key: str) -> None:
    try:
        point_parameters(base_values, base, swept)
    except ParameterError as err:
        if err.name in swept and key == "samples.ranges":   # a corner of the box: name the range at fault
            key = f"{key}.{err.name}"
        raise SpecError(key, f"values for which {err.name} is {err.allowed}", list(swept.values())) from None


def _design(raw: Any, base_values: Mapping[str, Any], base: SimParameters,
            chunk: int) -> tuple[np.ndarray, tuple[str, ...]]:
    if not isinstance(raw, Mapping):
        raise SpecError("samples", "{n: COUNT, seed: INT, design: lhs | random, ranges: {name: [low, high]}}", raw)
    for key in raw:
        if key not in ("n", "seed", "design", "ranges"):
            raise SpecError(f"samples.{key}", "one of n, seed, design, ranges")
    n = _integer("samples.n", raw.get("n"), 1)
    ranges = raw.get("ranges")
    kind = raw.get("design", "lhs")
    if kind not in DESIGNS:
        raise SpecError("samples.design", " | ".join(DESIGNS), kind)
    dims = len(ranges) if isinstance(ranges, Mapping) else 1
    if n > max_points(dims, chunk, kind):
        raise SpecError("samples.n", limit_text(dims, chunk, kind), n)
    seed = _integer("samples.seed", raw.get("seed", 0), 0)
    if not isinstance(ranges, Mapping) or not ranges:
        raise SpecError("samples.ranges", "a mapping {parameter: [low, high]}", ranges)
    names = tuple(_check_axis_name(f"samples.ranges.{k}", k) for k in ranges)
    _check_overlaps(list(names), "samples.ranges")
    bounds = []
    for name in names:
        pair = ranges[name]
        if not isinstance(pair, list) or len(pair) != 2:
            raise SpecError(f"samples.ranges.{name}", "[low, high]", pair)
        lo, hi = _number(f"samples.ranges.{name}", pair[0]), _number(f"samples.ranges.{name}", pair[1])
        if not lo <= hi:
            raise SpecError(f"samples.ranges.{name}", "[low, high] with low ≤ high", pair)
        bounds.append((lo, hi))
    for corner in itertools.product(*bounds):   # the box is valid if its corners are (ranges are boxes)
        _validate_point(base_values, base, dict(zip(names, corner, strict=True)), "samples.ranges")
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    if kind == "random":
        return StreamedDesign(n, seed, lo, hi), names
    from scipy.stats import qmc

    design = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(seed)).random(n)
    design *= hi - lo   # in place: lo + unit·(hi − lo) without a copy of the design (the same doubles)
    design += lo
    return design, names


class StreamedDesign:
    """A random design's n × k values, drawn when asked for: nothing is held per point.

    Row i is ``lo + u·(hi − lo)`` with u the draws i·k … i·k + k − 1 of ``default_rng(seed)``
    (PCG64 takes one 64-bit draw per double, so rows [a, b) start after advancing a·k draws): the
    same doubles as ``default_rng(seed).random((n, k))`` scaled in place (tested). Indexed like the
    (n, k) array: ``design[i]``, ``design[a:b, j]``, ``design[indices, j]``.
    """

    def __init__(self, n: int, seed: int, low: np.ndarray, high: np.ndarray) -> None:
        self.shape = (n, low.size)
        self.seed, self.low, self.high = seed, low, high

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) of the design."""
        rng = np.random.default_rng(self.seed)
        rng.bit_generator.advance(start * self.shape[1])
        values = rng.random((max(0, stop - start), self.shape[1]))
        values *= self.high - self.low
        values += self.low
        return values

    def __getitem__(self, key: Any) -> np.ndarray:
        rows, columns = key if isinstance(key, tuple) else (key, slice(None))
        if isinstance(rows, slice):
            start, stop, step = rows.indices(self.shape[0])
            return self.rows(start, stop)[::step, columns]
        index = np.asarray(rows)
        if index.ndim == 0:
            return self.rows(int(index), int(index) + 1)[0, columns]
        if index.size == 0:
            return np.empty((0, self.shape[1]))[:, columns]
        first = int(index.min())
        return self.rows(first, int(index.max()) + 1)[index - first][:, columns]


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file (YAML)."""
    try:
        raw = read_yaml(path, "spec")
    except ConfigError as err:
        raise SpecError("spec", err.allowed, str(path)) from None
    return parse_spec(raw, Path(path).parent)
