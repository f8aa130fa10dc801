"""One sim_node shared by the module: the content of each topic, and sets it refuses or reads for what they mean.

The node is only watched or sent sets that leave its state as it was (refusals, values put
back), so sharing it keeps each test about one behaviour without a node start per test.
No other node of the same name runs while this module's does.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_node import NS, Collector, energy_column, get_parameter, set_parameters, stamp_s

from quasirigid_sim import SimParameters, quaternion_to_matrix
from quasirigid_sim.ros.messages import ENERGY_LABELS

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def shared(module_probe, module_start_node):
    """One node at the defaults (real_time_factor 5) for the tests that only watch it or are refused.

    Returns the node and what arrived in its first second on every topic (a snapshot: later
    spins of the probe do not change it).
    """
    node = module_start_node({"real_time_factor": 5.0})
    c = Collector(module_probe)
    c.wait_matched()
    c.spin_for(1.0)
    return node, {name: [m for _, m in items] for name, items in c.messages.items()}


def test_energy_columns_add_up_and_mechanical_plus_dissipated_is_conserved(shared):
    _, got = shared
    energy = got[NS + "energy"]
    assert energy and all(len(m.data) == len(ENERGY_LABELS) for m in energy)
    assert all(label in energy[0].layout.dim[0].label for label in ENERGY_LABELS)
    parts = sum(energy_column(energy, label) for label in ("K_rot", "K_dil", "V_el"))
    assert np.allclose(energy_column(energy, "E_mech"), parts)
    e0 = SimParameters().angular_momentum[2] ** 2 / (2 * 4.25)      # K_rot(0) with e2 ≈ along S
    total = energy_column(energy, "E_mech") + energy_column(energy, "E_dissipated")
    assert np.allclose(total, e0, rtol=1e-4)


def test_inertia_is_four_times_the_other_two_moments(shared):
    _, got = shared
    moments = np.array([m.data for m in got[NS + "principal_moments"]])
    inertia = np.array([m.data for m in got[NS + "inertia"]])
    assert np.all(moments > 0)
    expected = 4 * (moments.sum(axis=1, keepdims=True) - moments)
    # the two subscriptions may match a tick or two apart (DDS matches each pair on its own): pair the
    # streams at the offset where they agree, a tick's inertia with the same tick's moments
    paired = []
    for offset in range(-5, 6):
        a, b = inertia[max(offset, 0):], expected[max(-offset, 0):]
        n = min(len(a), len(b))
        if n > 10 and np.allclose(a[:n], b[:n], atol=1e-12):
            paired.append(offset)
    assert len(paired) == 1, f"offsets where the streams agree: {paired}"


def test_markers_are_a_box_sized_by_the_moments_at_their_stamp_and_three_coloured_axes(shared):
    from quasirigid_sim import Integrator
    from quasirigid_sim.core.parameters import box_sides_of_moments

    _, got = shared
    markers = got[NS + "markers"][-5:]
    assert len(markers) == 5
    integ = Integrator(SimParameters())
    for arr in markers:
        box = arr.markers[0]
        assert box.type == box.CUBE and len(arr.markers) == 5
        integ.advance(stamp_s(box.header))      # M from the offline core at the marker's stamp
        sides = box_sides_of_moments(integ.current().moments[0], 1.0)
        assert np.allclose([box.scale.x, box.scale.y, box.scale.z], sides, rtol=1e-6)
        colours = [(m.color.r, m.color.g, m.color.b) for m in arr.markers[1:4]]
        assert colours[0][0] > 0.5 and colours[1][1] > 0.5 and colours[2][2] > 0.5


def test_imu_and_angular_velocity_are_one_vector_in_the_body_and_the_lab_frame(shared):
    _, got = shared
    lab_by_stamp = {stamp_s(m.header): m for m in got[NS + "angular_velocity"]}
    pose = {stamp_s(m.header): m.pose.orientation for m in got[NS + "pose"]}
    imu = [m for m in got[NS + "imu"] if stamp_s(m.header) in lab_by_stamp.keys() & pose.keys()][-1]
    omega = lab_by_stamp[stamp_s(imu.header)]
    assert imu.header.frame_id == "body" and omega.header.frame_id == "world"
    gyro = np.array([imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z])
    lab = np.array([omega.vector.x, omega.vector.y, omega.vector.z])
    assert np.linalg.norm(gyro) == pytest.approx(np.linalg.norm(lab), rel=1e-9)
    # the lab vector is the body one turned by the orientation at the same stamp
    q = pose[stamp_s(imu.header)]
    rotation = quaternion_to_matrix(np.array([[q.w, q.x, q.y, q.z]]))[0]
    assert np.allclose(rotation @ gyro, lab, atol=1e-9)
    assert imu.linear_acceleration.x == 0 and imu.orientation_covariance[0] > 0


def test_clock_only_advances(shared):
    _, got = shared
    clock = [m.clock.sec + 1e-9 * m.clock.nanosec for m in got["/clock"]]
    assert len(clock) > 10 and np.all(np.diff(clock) > 0)


@pytest.mark.parametrize("name, value, fragments, absent", [
    # rclpy's own range check answers first for out-of-range doubles
    ("d", -0.5, ("d", "Min: 0.0"), ()),
    ("d", ("INTEGER", 3), ("'d'", "send 3.0, not 3", "[0, 100]"), ()),
    ("d", "abc", ("'d'", "a double in [0, 100]"), ("send",)),
    ("d", ("DOUBLE_ARRAY", [0.1, 0.2, 0.3]), ("'d'", "a double in [0, 100]"), ("send",)),
    ("d_axes", ("DOUBLE_ARRAY", [0.1, 0.2]), ("'d_axes'", "3 doubles"), ("send",)),
    ("d_axes", ("INTEGER_ARRAY", [1, 2, 3]), ("'d_axes'", "send [1.0, 2.0, 3.0], not [1, 2, 3]"), ()),
    ("rtol", "3", ("'rtol'", "[1e-14, 1e-3]"), ("send",)),     # ROS reads an integer in "3"
    ("gamma", float("nan"), ("gamma",), ()),
    ("sigma", 0.0, ("sigma", "Min: 1e-09"), ()),
    ("temperature", -0.01, ("temperature", "Min: 0.0"), ()),
    ("temperature", float("inf"), ("temperature",), ()),
    ("temperature", ("INTEGER", 1), ("'temperature'", "send 1.0, not 1", "[0, 1e3]"), ()),
    ("seed", 3.0, ("'seed'", "send 3, not 3.0", "an integer ≥ 0"), ()),
    ("seed", "7", ("'seed'", "an integer ≥ 0"), ("send",)),
    ("thermal", "adiabatic", ("'heat_capacity'", "required with thermal = adiabatic"), ()),
    ("thermal", "hot", ("'thermal'", "isothermal | adiabatic"), ()),
    ("heat_capacity", 0.0, ("'heat_capacity'", "(0, 1e9]"), ()),
    ("sde_dt", -0.1, ("'sde_dt'", "> 0"), ()),
    ("publish_rate", 10.0, ("'publish_rate'", "start-up value 100.0", "read-only"), ()),
    ("rerun", "save:x.rrd", ("'rerun'", "read-only"), ()),
    ("use_sim_time", True, ("'use_sim_time'", "publishes /clock itself"), ()),
])
def test_a_refused_set_names_the_parameter_and_changes_nothing(shared, module_probe, name, value, fragments,
                                                               absent):
    from rclpy.parameter import Parameter

    node, _ = shared
    before = get_parameter(module_probe, name)
    param = Parameter(name, getattr(Parameter.Type, value[0]), value[1]) if isinstance(value, tuple) \
        else Parameter(name, value=value)
    (result,) = set_parameters(module_probe, {name: param})
    assert not result.successful
    for fragment in fragments:
        assert fragment in result.reason, result.reason
    for fragment in absent:
        assert fragment not in result.reason, result.reason
    assert get_parameter(module_probe, name) == before
    assert node.alive()


def test_the_per_axis_form_overrides_while_set_and_an_empty_array_goes_back(shared, module_probe):
    from rclpy.parameter import Parameter

    per_axis = Parameter("d_axes", Parameter.Type.DOUBLE_ARRAY, [0.1, 0.2, 0.3])
    (result,) = set_parameters(module_probe, {"d_axes": per_axis})
    assert result.successful, result.reason
    assert list(get_parameter(module_probe, "d_axes").double_array_value) == [0.1, 0.2, 0.3]
    (result,) = set_parameters(module_probe, {"d_axes": Parameter("d_axes", Parameter.Type.DOUBLE_ARRAY, [])})
    assert result.successful, result.reason
    assert list(get_parameter(module_probe, "d_axes").double_array_value) == []


def test_a_string_that_reads_as_a_ros_double_is_set_as_that_double(shared, module_probe):
    from rcl_interfaces.msg import ParameterType

    for text, value in (("1e-9", 1e-9), ("1.0e-10", 1e-10)):    # the second: back to the default
        (result,) = set_parameters(module_probe, {"rtol": text})
        assert result.successful, result.reason
        stored = get_parameter(module_probe, "rtol")
        assert stored.type == ParameterType.PARAMETER_DOUBLE and stored.double_value == value
    (result,) = set_parameters(module_probe, {"sigma_axes": "[1e-9, 0.1, 0.1]"})
    assert result.successful, result.reason
    assert list(get_parameter(module_probe, "sigma_axes").double_array_value) == [1e-9, 0.1, 0.1]
    (result,) = set_parameters(module_probe, {"sigma_axes": "null"})      # null: back to not set
    assert result.successful, result.reason
    assert list(get_parameter(module_probe, "sigma_axes").double_array_value) == []


def test_no_parameter_can_be_deleted_and_a_set_per_axis_form_stays(shared, module_probe):
    from rclpy.parameter import Parameter
    from ros_support import parameter_client, wait_for

    (result,) = set_parameters(module_probe, {"d_axes": Parameter("d_axes", Parameter.Type.DOUBLE_ARRAY,
                                                                    [0.1, 0.2, 0.3])})
    assert result.successful, result.reason
    client = parameter_client(module_probe)
    names = ["d_axes", "gamma_axes", "sigma_axes", "box_sides", "d"]
    results = wait_for(module_probe, client.delete_parameters(names)).results
    for name, result in zip(names, results, strict=True):
        assert not result.successful and name in result.reason and "not deletable" in result.reason
    assert list(get_parameter(module_probe, "d_axes").double_array_value) == [0.1, 0.2, 0.3]
    assert set(names) <= set(wait_for(module_probe, client.list_parameters()).result.names)
    (result,) = set_parameters(module_probe, {"d_axes": Parameter("d_axes", Parameter.Type.DOUBLE_ARRAY, [])})
    assert result.successful, result.reason


def test_an_undeclared_name_is_refused_naming_the_declared_ones(shared, module_probe):
    (result,) = set_parameters(module_probe, {"gama": 0.1})
    assert not result.successful and "'gama'" in result.reason and "gamma" in result.reason
