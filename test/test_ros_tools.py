"""Round trips with the ROS 2 command-line tools' formats, over real DDS.

ros2cli is not on PyPI, so the tests do what ``ros2 param dump`` and ``ros2 param load``
do (test/ros_support.py: the same rclpy calls and PyYAML steps): a dump from the node's
own parameter services starts a second node via ``--params-file``, and loads into a
running node, parameter by parameter.
"""

from __future__ import annotations

import pytest
from ros_support import ros2param_dump, ros2param_load, write_dump

pytestmark = pytest.mark.ros

TARGET = "/quasirigid_sim"
#: what the first node runs with: every kind of value, none of them the default
FIRST = {"d_axes": [0.1, 0.2, 0.3], "gamma": 0.02, "sigma": 0.2, "rtol": 1e-9, "atol": 1e-13, "mass": 2.0,
         "model": "euler", "real_time_factor": 3.0, "temperature": 0.01, "thermal": "adiabatic",
         "heat_capacity": 50.0, "seed": 12345}
UNSET = ("box_sides", "gamma_axes", "sigma_axes", "sde_dt")


@pytest.fixture(scope="module")
def dumped(module_probe, module_start_node, tmp_path_factory):
    """The dump of a node started with FIRST (file and mapping); the node is stopped afterwards."""
    node = module_start_node(FIRST)
    dump = ros2param_dump(module_probe, TARGET)
    path = tmp_path_factory.mktemp("dump") / "p.yaml"
    text = write_dump(dump, path)
    assert node.stop() == 0, node.log()
    return path, text, dump[TARGET]["ros__parameters"]


def test_a_dump_writes_every_parameter_and_the_unset_ones_as_null(dumped):
    _, text, values = dumped
    from quasirigid_sim.ros.parameters import DECLARATIONS

    assert {d.name for d in DECLARATIONS} | {"use_sim_time"} <= set(values)
    for name in UNSET:
        assert f"    {name}: null\n" in text
    assert "    rtol: 1.0e-09\n" in text and "    atol: 1.0e-13\n" in text   # read back as strings by load
    assert values["d_axes"] == FIRST["d_axes"] and values["model"] == "euler"
    assert values["seed"] == 12345 and values["thermal"] == "adiabatic" and values["heat_capacity"] == 50.0


def test_a_second_node_started_from_the_dump_has_the_same_parameters(dumped, probe, start_node):
    path, _, values = dumped
    node = start_node(params_file=path)
    again = ros2param_dump(probe, TARGET)[TARGET]["ros__parameters"]
    assert node.alive(), node.log()
    assert again == values          # every parameter, the unset ones still unset (null)
    assert "error" not in node.log().lower()


def test_loading_the_dump_into_a_running_node_sets_every_parameter(dumped, probe, start_node):
    path, _, values = dumped
    # a node at the defaults, with one per-axis form and the optional double sde_dt set that the dump has unset
    node = start_node({"gamma_axes": [0.1, 0.1, 0.1], "sde_dt": 0.02})
    answers = ros2param_load(probe, path, TARGET)
    assert {name for name, _, _ in answers} == set(values)
    sent = {name: value for name, value, _ in answers}
    # what ros2param's re-reading does to the dump: the doubles without a dot and the nulls are strings
    assert sent["rtol"] == "1e-09" and sent["atol"] == "1e-13" and sent["gamma_axes"] == "None"
    assert sent["sde_dt"] == "None" and sent["seed"] == 12345
    assert sent["rerun"] is False                 # YAML 1.1 reads 'off' as false
    for name, value, result in answers:
        assert result.successful, (name, value, result.reason)
    after = ros2param_dump(probe, TARGET)[TARGET]["ros__parameters"]
    assert after["gamma_axes"] == after["sde_dt"] == []     # null on a set optional one: [] (not set)
    assert {k: v for k, v in after.items() if k not in ("gamma_axes", "sde_dt")} == \
        {k: v for k, v in values.items() if k not in ("gamma_axes", "sde_dt")}
    assert isinstance(after["rtol"], float) and after["rtol"] == 1e-9
    assert node.alive(), node.log()


def test_a_dump_of_other_read_only_values_is_refused_for_those_only(dumped, probe, start_node, tmp_path):
    import yaml

    path, _, values = dumped
    changed = {**values, "publish_rate": 50.0, "use_sim_time": True}
    other = tmp_path / "other.yaml"
    other.write_text(yaml.dump({TARGET: {"ros__parameters": changed}}, default_flow_style=False))
    node = start_node()
    answers = {name: result for name, _, result in ros2param_load(probe, other, TARGET)}
    assert not answers["publish_rate"].successful and "read-only" in answers["publish_rate"].reason
    assert not answers["use_sim_time"].successful and "/clock" in answers["use_sim_time"].reason
    refused = {name for name, result in answers.items() if not result.successful}
    assert refused == {"publish_rate", "use_sim_time"}, {n: answers[n].reason for n in refused}
    assert node.alive()
