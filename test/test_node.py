"""sim_node over real DDS: a subprocess publishes, the test process subscribes."""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest
from ros_support import parameter_client, service_client, spin_until, wait_for

from quasirigid_sim import SimParameters, quaternion_to_matrix, simulate
from quasirigid_sim.ros.messages import ENERGY_LABELS

pytestmark = pytest.mark.ros

NS = "/quasirigid_sim/"


def msg_types():
    from geometry_msgs.msg import PoseStamped, Quaternion, Vector3Stamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64MultiArray, String
    from visualization_msgs.msg import MarkerArray

    return {
        NS + "orientation": Quaternion, NS + "pose": PoseStamped,
        NS + "principal_moments": Float64MultiArray, NS + "inertia": Float64MultiArray,
        NS + "energy": Float64MultiArray, NS + "temperature": Float64MultiArray,
        NS + "angular_velocity": Vector3Stamped,
        NS + "imu": Imu, NS + "markers": MarkerArray, NS + "events": String, "/clock": Clock,
    }


class Collector:
    """Subscribes the probe to topics; keeps (wall time, message) per topic."""

    def __init__(self, probe, topics=None):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.probe = probe
        self.messages: dict[str, list] = {}
        self._subscriptions = []
        for name, typ in msg_types().items():
            if topics is not None and name not in topics:
                continue
            self.messages[name] = []
            durability = DurabilityPolicy.TRANSIENT_LOCAL if name.endswith("events") else DurabilityPolicy.VOLATILE
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
            self._subscriptions.append(probe.create_subscription(typ, name, self._callback(name), qos))

    def close(self):
        """Unsubscribe (what is queued for this probe and not yet taken is dropped)."""
        for subscription in self._subscriptions:
            self.probe.destroy_subscription(subscription)
        self._subscriptions = []

    def _callback(self, name):
        def store(msg):
            self.messages[name].append((time.monotonic(), msg))
        return store

    def spin_until(self, predicate, timeout=15.0):
        return spin_until(self.probe, predicate, timeout, self.probe.executor_for_test)

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def count(self, name):
        return len(self.messages[name])

    def events(self):
        return [json.loads(m.data) for _, m in self.messages[NS + "events"]]

    def clock(self):
        return [m.clock.sec + 1e-9 * m.clock.nanosec for _, m in self.messages["/clock"]]

    def wait_matched(self, timeout=10.0):
        names = list(self.messages)
        ok = self.spin_until(lambda: all(self.count(n) > 0 for n in names if not n.endswith("events")),
                             timeout)
        assert ok, {n: self.count(n) for n in names}


def stamp_s(header):
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def test_orientation_at_the_configured_rate_matches_the_offline_core(probe, start_node):
    node = start_node({"publish_rate": 50.0})
    c = Collector(probe, {NS + "orientation", NS + "pose", "/clock"})
    c.wait_matched()
    start = c.count(NS + "orientation")
    t0 = time.monotonic()
    c.spin_for(3.0)
    rate = (c.count(NS + "orientation") - start) / (time.monotonic() - t0)
    # wall-clock rate: a loaded 2-core machine may drop ticks, never add them (precise: bench_node.py)
    assert 25 <= rate <= 55, rate
    quats = np.array([[m.w, m.x, m.y, m.z] for _, m in c.messages[NS + "orientation"]])
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-12)
    # compare with the core, offline, at the stamped simulation times
    poses = [m for _, m in c.messages[NS + "pose"]]
    times = np.array([stamp_s(p.header) for p in poses])
    q_node = np.array([[p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y,
                        p.pose.orientation.z] for p in poses])
    assert np.all(np.diff(times) > 0)
    assert np.allclose(np.diff(times), 1.0 / 50.0, atol=1e-6)   # rtf 1 at 50 Hz
    params = SimParameters(initial_rotvec=[math.pi / 2, 0.0, 0.01])   # the node's defaults (case e)
    ticks = np.round(times * 50.0).astype(int)
    offline = simulate(params, float(times[-1]) + 0.02, 0.02).trajectory
    expected = quaternion_to_matrix(offline.quaternion[ticks])
    # stamps are ns-rounded (≤ 5e-10 s), both runs are DOP853 at rtol 1e-10 and
    # agree to ~1e-9; 1e-6 leaves room for neither to be a different solution
    assert np.max(np.abs(quaternion_to_matrix(q_node) - expected)) < 1e-6
    assert node.alive()


def energy_column(messages, label):
    return np.array([m.data[ENERGY_LABELS.index(label)] for m in messages])


def set_parameters(probe, values):
    from rclpy.parameter import Parameter

    params = [v if isinstance(v, Parameter) else Parameter(k, value=v) for k, v in values.items()]
    return wait_for(probe, parameter_client(probe).set_parameters(params)).results


def get_parameter(probe, name):
    return wait_for(probe, parameter_client(probe).get_parameters([name])).values[0]


def test_setting_d_while_running_turns_flips_into_relaxation_and_the_log_says_so_in_words(probe, start_node):
    node = start_node({"d": 0.0, "gamma": 0.05, "real_time_factor": 20.0})
    c = Collector(probe, {NS + "events", NS + "energy", "/clock"})
    c.wait_matched()
    assert c.spin_until(lambda: any(e["event"] == "flip" for e in c.events()), 30.0), c.events()
    assert not any(e["event"] == "relaxed" for e in c.events())
    (result,) = set_parameters(probe, {"d": 0.1})
    assert result.successful, result.reason
    t_set = c.clock()[-1]
    assert c.spin_until(lambda: any(e["event"] == "relaxed" for e in c.events()), 40.0), c.events()
    relaxed = [e for e in c.events() if e["event"] == "relaxed"][0]
    assert relaxed["time"] > t_set - 25.0        # relaxation began after the change (hold 20)
    diss = energy_column([m for _, m in c.messages[NS + "energy"]], "E_dissipated")
    assert diss[-1] > diss[0]
    # the log has the words of ~/events, not enum reprs
    log = node.log()
    assert f"relaxed at t = {relaxed['time']:.3f}" in log, log
    assert "flip of e2 (" in log and "EventKind" not in log
    assert node.alive()


def call(probe, srv_type, name, request):
    return wait_for(probe, service_client(probe, srv_type, name).call_async(request))


def test_pause_stops_the_clock_and_reset_goes_back_to_zero(probe, start_node):
    from std_srvs.srv import SetBool, Trigger

    start_node({"real_time_factor": 2.0})
    c = Collector(probe, {"/clock", NS + "events"})
    c.wait_matched()
    c.spin_for(1.0)
    reply = call(probe, SetBool, NS + "pause", SetBool.Request(data=True))
    assert reply.success and "paused" in reply.message
    c.spin_for(0.3)
    n_paused = len(c.clock())
    frozen = c.clock()[-1]
    c.spin_for(1.0)
    assert len(c.clock()) == n_paused and c.clock()[-1] == frozen
    reply = call(probe, SetBool, NS + "pause", SetBool.Request(data=False))
    assert reply.success
    assert c.spin_until(lambda: c.clock()[-1] > frozen, 5.0)
    reply = call(probe, Trigger, NS + "reset", Trigger.Request())
    assert reply.success and "reset" in reply.message
    assert c.spin_until(lambda: any(e["event"] == "reset" for e in c.events()), 5.0)
    after = [t for t in c.clock() if t < frozen]
    assert after and min(after) < 0.1


def test_clock_advances_at_the_real_time_factor(probe, start_node):
    start_node({"real_time_factor": 3.0})
    c = Collector(probe, {"/clock"})
    c.wait_matched()
    c.spin_for(0.5)
    w0, s0 = c.messages["/clock"][-1][0], c.clock()[-1]
    c.spin_for(3.0)
    w1, s1 = c.messages["/clock"][-1][0], c.clock()[-1]
    # exact: each tick advances real_time_factor / publish_rate of simulation time
    steps = np.diff(c.clock())
    assert np.median(steps) == pytest.approx(3.0 / 100.0, abs=1e-9)
    # wall clock: never faster than asked; under load it may lag (precise figures: bench_node.py)
    assert 0.6 * 3.0 <= (s1 - s0) / (w1 - w0) <= 1.05 * 3.0


def test_blow_up_is_an_event_and_the_node_stays_alive_without_nan(probe, start_node):
    from std_srvs.srv import Trigger

    node = start_node({"angular_momentum": [0.0, 0.0, 1e8]})
    c = Collector(probe, {NS + "events", NS + "energy"})
    assert c.spin_until(lambda: any(e["event"] == "blow_up" for e in c.events()), 20.0), c.events()
    event = [e for e in c.events() if e["event"] == "blow_up"][0]
    assert event["reason"]
    n = c.count(NS + "energy")
    c.spin_for(1.0)
    assert c.count(NS + "energy") == n            # stopped publishing
    assert all(np.all(np.isfinite(m.data)) for _, m in c.messages[NS + "energy"])
    reply = call(probe, Trigger, NS + "reset", Trigger.Request())
    assert reply.success and node.alive()
    assert "blew up" in node.log()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_and_sigterm_exit_0(probe, start_node, sig):
    node = start_node()
    c = Collector(probe, {"/clock"})
    c.wait_matched()
    assert node.stop(sig) == 0, node.log()
    assert "Traceback" not in node.log()


@pytest.mark.parametrize("params, fragment", [
    ({"sigma": -1.0}, "sigma"),
    ({"use_sim_time": True}, "sim_node publishes /clock itself"),
])
def test_bad_startup_parameter_is_one_line_and_exit_2(start_node, params, fragment):
    node = start_node(params)
    node.proc.wait(30)
    assert node.proc.returncode == 2, node.log()
    assert fragment in node.log() and "Traceback" not in node.log()
    assert len(node.log().strip().splitlines()) == 1, node.log()


def test_preset_file_loads_into_the_node(probe, start_node):
    from quasirigid_sim import preset_path

    start_node(params_file=preset_path("case_b"), params={"real_time_factor": 10.0})
    c = Collector(probe, {NS + "energy"})
    c.wait_matched()
    c.spin_for(1.0)
    assert all(m.data[4] == 0.0 for _, m in c.messages[NS + "energy"])   # case (b): no dissipation
    assert get_parameter(probe, "d").double_value == 0.0
