"""The node's parameter rules in-process: what the ROS tools' spellings mean, hints, ranges and the README."""

from __future__ import annotations

import re
from array import array
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter, get_parameter_value

from quasirigid_sim import ParameterError
from quasirigid_sim.core import parameters as core
from quasirigid_sim.ros.parameters import (
    DECLARATION_BY_NAME,
    DECLARATIONS,
    check_type,
    ros_meaning,
    unchanged,
)

README = Path(__file__).resolve().parents[1] / "README.md"
NOT_SET, DOUBLE, DOUBLE_ARRAY = Parameter.Type.NOT_SET, Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY


@pytest.mark.parametrize("name, text, kind, value", [
    ("rtol", "1e-10", DOUBLE, 1e-10),                 # what ros2 param load makes of a dump's 1.0e-10
    ("rtol", "1.0e-10", DOUBLE, 1e-10),
    ("d", "0.5", DOUBLE, 0.5),
    ("d_axes", "[1e-10, 0.1, 0.1]", DOUBLE_ARRAY, [1e-10, 0.1, 0.1]),
    ("d_axes", "None", NOT_SET, None),                # ros2 param load's re-reading of a dump's null
    ("gamma_axes", "null", NOT_SET, None),            # rcl's reading of a dump's null
    ("box_sides", "~", NOT_SET, None),
    ("heat_capacity", "None", NOT_SET, None),         # an optional double: its null is "not set" too
    ("sde_dt", "null", NOT_SET, None),
    ("sde_dt", "1e-3", DOUBLE, 1e-3),
])
def test_a_string_is_taken_for_what_ros_reads_in_it(name, text, kind, value):
    meant = ros_meaning(DECLARATION_BY_NAME[name], Parameter(name, value=text))
    assert meant.type_ == kind and meant.value == value


@pytest.mark.parametrize("name, text", [
    ("rtol", "3"),                 # an integer by ROS's rules: refused like an integer
    ("rtol", "abc"),
    ("rtol", "nan"),               # not a YAML float (that is .nan)
    ("rtol", "None"),              # a double cannot be unset
    ("angular_momentum", "null"),  # nor can S
    ("d_axes", ""),                # an empty string is a string, not a null
    ("d_axes", "[1e-10, 0.1]"),
    ("d_axes", "[1, 2, 3]"),
    ("model", "1e-10"),            # strings stay strings
    ("temperature", "None"),       # a double that cannot be unset
    ("seed", "12"),                # an integer parameter takes integers, not text
])
def test_other_strings_are_left_for_the_type_check_to_refuse(name, text):
    decl = DECLARATION_BY_NAME[name]
    param = Parameter(name, value=text)
    meant = ros_meaning(decl, param)
    assert meant is param
    if decl.kind != "string":
        with pytest.raises(ParameterError, match=f"'{name}'"):
            check_type(decl, meant)


@pytest.mark.parametrize("current, sent, same", [
    (Parameter("rerun", value="off"), Parameter("rerun", value=False), True),   # YAML 1.1: off is false
    (Parameter("rerun", value="off"), Parameter("rerun", value="off"), True),
    (Parameter("rerun", value="off"), Parameter("rerun", value=True), False),
    (Parameter("record_mcap", value=""), Parameter("record_mcap", value=""), True),
    (Parameter("publish_rate", value=100.0), Parameter("publish_rate", value=100.0), True),
    (Parameter("publish_rate", value=100.0), Parameter("publish_rate", value=100), False),
    (Parameter("use_sim_time", value=False), Parameter("use_sim_time", value=True), False),
    (Parameter("d_axes", NOT_SET), Parameter("d_axes", value="None"), False),   # a string; ros_meaning reads nulls
    (Parameter("d_axes", NOT_SET), Parameter("d_axes", NOT_SET), False),          # a deletion
    (Parameter("d_axes", DOUBLE_ARRAY, array("d", [0.1, 0.2, 0.3])), Parameter("d_axes", value=[0.1, 0.2, 0.3]),
     True),                                                                      # as stored, as sent
    (Parameter("frame_id", value="a: b: c"), Parameter("frame_id", value="a: b: c"), True),   # YAML cannot read it
    (Parameter("frame_id", value="a: b: c"), Parameter("frame_id", value="world"), False),
])
def test_unchanged_is_the_same_value_as_sent_or_as_ros2param_re_reads_it(current, sent, same):
    assert unchanged(current, sent) is same


def test_the_hint_to_send_doubles_comes_only_with_integers():
    def reason(name, param):
        with pytest.raises(ParameterError) as err:
            check_type(DECLARATION_BY_NAME[name], param)
        return str(err.value)

    assert "(send 5.0, not 5)" in reason("d", Parameter("d", value=5))
    assert "send [1.0, 2.0, 3.0], not [1, 2, 3]" in reason("d_axes", Parameter("d_axes", value=[1, 2, 3]))
    for name, value in (("d", "abc"), ("d", [0.1, 0.2, 0.3]), ("d", True), ("d_axes", [0.1, 0.2]),
                        ("d_axes", ["a", "b", "c"])):
        text = reason(name, Parameter(name, value=value))
        assert "send" not in text and f"'{name}'" in text


def test_the_declarations_take_their_ranges_from_the_core():
    assert (DECLARATION_BY_NAME["rtol"].low, DECLARATION_BY_NAME["rtol"].high) == core.RTOL_RANGE
    assert (DECLARATION_BY_NAME["atol"].low, DECLARATION_BY_NAME["atol"].high) == core.ATOL_RANGE
    assert DECLARATION_BY_NAME["sigma"].low == DECLARATION_BY_NAME["sigma_axes"].low == core.SIGMA_MIN
    low, high = (core.number_text(x) for x in core.S_NORM_RANGE)
    assert f"{low} <= |S| <= {high}" in DECLARATION_BY_NAME["angular_momentum"].description
    # every declared lower bound is one the core enforces too: the core refuses what lies below it
    for decl in DECLARATIONS:
        if decl.kind == "double" and decl.low is not None and decl.name in core.SimParameters.KEYS:
            below = decl.low - max(abs(decl.low), 1e-300) * 0.5 if decl.low else -1e-3
            with pytest.raises(ParameterError, match=f"'{decl.name}'"):
                core.SimParameters.from_mapping({decl.name: below})


def _readme_rows() -> dict[str, str]:
    """Parameter name → its row of the README's parameter table (the node section's)."""
    lines = README.read_text().splitlines()
    start = lines.index("| parameter | default | allowed | takes effect |")
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        for name in re.findall(r"`(\w+)`", line.split("|")[1]):
            rows[name] = line
    return rows


def test_readme_parameter_table_states_every_declared_range():
    rows = _readme_rows()
    for decl in DECLARATIONS:
        assert decl.name in rows, decl.name
        assert decl.bounds_text() in rows[decl.name], (decl.name, decl.bounds_text())
    low, high = (core.number_text(x) for x in core.S_NORM_RANGE)
    assert f"{low} ≤ \\|S\\| ≤ {high}" in rows["angular_momentum"]


def test_rclpy_re_reads_a_double_without_a_dot_as_a_string():
    # the premise of ros_meaning: ros2 param load sends str(value) through PyYAML (YAML 1.1)
    assert get_parameter_value(str(1e-10)).string_value == "1e-10"
    assert get_parameter_value(str(None)).string_value == "None"
    assert get_parameter_value(str(0.5)).double_value == 0.5


def _node_values(**changes) -> dict:
    from quasirigid_sim.ros.parameters import DECLARATIONS

    return {**{d.name: d.default for d in DECLARATIONS}, **changes}


@pytest.mark.parametrize("rate", [0.1, 1.0, 7.0, 30.0, 50.0, 100.0, 1000.0])
def test_the_smallest_real_time_factor_advances_every_stamp_and_the_next_double_down_is_refused(rate):
    import math

    from quasirigid_sim.ros.messages import stamp_ns
    from quasirigid_sim.ros.parameters import smallest_real_time_factor, validate_values

    edge = smallest_real_time_factor(rate)
    assert edge == float(f"{rate * 1e-9:.6g}")           # the decimal value publish_rate x 1 ns itself
    validate_values(_node_values(publish_rate=rate, real_time_factor=edge))
    # ticks as the node steps them (t + real_time_factor / publish_rate): every stamp 1 ns on
    t, stamps = 0.0, []
    for _ in range(20_000):
        t = t + edge / rate
        stamps.append(stamp_ns(t))
    assert set(np.diff(stamps)) == {1} and stamps[0] == 1
    for below in (math.nextafter(edge, 0.0), 1e-300):
        with pytest.raises(ParameterError, match="'real_time_factor'.*0 \\(as fast as possible\\) or"):
            validate_values(_node_values(publish_rate=rate, real_time_factor=below))
    validate_values(_node_values(publish_rate=rate, real_time_factor=0.0))   # as fast as possible


def test_far_out_in_simulation_time_a_tick_must_also_be_a_step_of_a_double():
    from quasirigid_sim.ros.parameters import smallest_real_time_factor, validate_values

    t = 2e7   # reached in 20 s at real_time_factor 1e6; a double's step there is 3.7 ns
    assert t + 1e-7 / 100.0 == t                        # 1 ns per tick would stop the clock here
    edge = smallest_real_time_factor(100.0, t)
    assert t + edge / 100.0 > t
    with pytest.raises(ParameterError, match="t = 2e\\+07 s"):
        validate_values(_node_values(real_time_factor=1e-7), t)
    validate_values(_node_values(real_time_factor=1e-7))   # fine again after ~/reset (t = 0)


def test_the_descriptor_and_readme_state_the_smallest_real_time_factor():
    from quasirigid_sim.ros.parameters import DECLARATION_BY_NAME, smallest_real_time_factor

    text = core.number_text(smallest_real_time_factor(100.0))
    assert f"publish_rate x 1 ns ({text} at 100 Hz)" in DECLARATION_BY_NAME["real_time_factor"].descriptor().description
    assert f"publish_rate × 1 ns ({text} at 100 Hz" in _readme_rows()["real_time_factor"]


def test_the_thermal_parameters_types_ranges_and_when_they_apply():
    from quasirigid_sim.ros.parameters import INTEGER_MAX, validate_values

    seed, capacity = DECLARATION_BY_NAME["seed"], DECLARATION_BY_NAME["heat_capacity"]
    with pytest.raises(ParameterError, match=r"'seed'.*an integer ≥ 0 \(send 3, not 3.0\)"):
        check_type(seed, Parameter("seed", value=3.0))
    with pytest.raises(ParameterError, match="'seed'"):
        check_type(seed, Parameter("seed", value=-1))
    assert check_type(seed, Parameter("seed", value=INTEGER_MAX)) == INTEGER_MAX
    (integers,) = seed.descriptor().integer_range
    assert (integers.from_value, integers.to_value) == (0, 2**63 - 1)
    # an optional double: not set, or [] (what a null on a set one becomes), is None
    assert check_type(capacity, Parameter("heat_capacity", NOT_SET)) is None
    assert check_type(capacity, Parameter("heat_capacity", DOUBLE_ARRAY, [])) is None
    with pytest.raises(ParameterError, match=r"'heat_capacity'.*a double in \(0, 1e9\] \(or \[\] for not set\)"):
        check_type(capacity, Parameter("heat_capacity", value=0.0))
    (doubles,) = DECLARATION_BY_NAME["temperature"].descriptor().floating_point_range
    assert (doubles.from_value, doubles.to_value) == (0.0, 1e3)
    # temperature at once; what defines a thermal run at ~/reset, and the descriptions say so
    assert "takes effect: runtime" in DECLARATION_BY_NAME["temperature"].descriptor().description
    for name in ("thermal", "heat_capacity", "seed", "sde_dt"):
        assert "takes effect: reset" in DECLARATION_BY_NAME[name].descriptor().description, name
    values = {d.name: d.default for d in DECLARATIONS}
    with pytest.raises(ParameterError, match="'heat_capacity'.*required with thermal = adiabatic"):
        validate_values({**values, "thermal": "adiabatic"})
    params = validate_values({**values, "thermal": "adiabatic", "heat_capacity": 50.0, "temperature": 0.01,
                              "seed": 9})
    assert params.adiabatic and params.heat_capacity == 50.0 and params.seed == 9 and params.thermal_noise
