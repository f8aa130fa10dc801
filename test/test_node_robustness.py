"""sim_node never stops silently and never publishes a non-finite number (real DDS, real clients)."""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest
from test_node import NS, Collector, call, set_parameters

pytestmark = pytest.mark.ros


def all_finite(msg) -> bool:
    """Every float in every field of a ROS message (recursively) is finite."""
    if isinstance(msg, float):
        return math.isfinite(msg)
    if isinstance(msg, (int, str, bytes, bool)) or msg is None:
        return True
    if isinstance(msg, (list, tuple)) or hasattr(msg, "dtype"):
        return all(all_finite(float(v) if isinstance(v, np.floating) else v) for v in msg)
    if hasattr(msg, "get_fields_and_field_types"):
        return all(all_finite(getattr(msg, name)) for name in msg.get_fields_and_field_types())
    return True


def test_tiny_sigma_keeps_publishing_and_falling_behind_is_reported(probe, start_node):
    start_node({"sigma": 1e-9})
    c = Collector(probe, {NS + "energy", NS + "events"})
    c.wait_matched()
    n = c.count(NS + "energy")
    c.spin_for(2.0)
    assert c.count(NS + "energy") - n > 60     # ~100 Hz, not one tick and silence
    assert all(all_finite(m) for _, m in c.messages[NS + "energy"])


def test_an_unreachable_real_time_factor_is_an_event_and_a_warning(probe, start_node):
    node = start_node({"real_time_factor": 1e6})
    c = Collector(probe, {NS + "events", NS + "energy"})
    assert c.spin_until(lambda: any(e["event"] == "falling_behind" for e in c.events()), 20.0), c.events()
    event = [e for e in c.events() if e["event"] == "falling_behind"][0]
    assert "asked real_time_factor 1e+06" in event["reason"]
    assert "falling behind" in node.log() and node.alive()


def _fuzz_values(rng: random.Random):
    from rclpy.parameter import Parameter

    names = ["d", "gamma", "sigma", "d_axes", "gamma_axes", "sigma_axes", "rest_moments", "box_sides",
             "mass", "angular_momentum", "initial_rotvec", "rtol", "atol", "real_time_factor", "model",
             "publish_rate", "frame_id", "record_mcap", "overwrite", "temperature", "thermal", "heat_capacity",
             "seed", "sde_dt", "unknown_name"]
    scalars = [0.0, -0.0, 1e-300, 1e-9, 1e-21, 0.05, 0.1, 1.0, 3, -1.0, 99.9, 100.0, 100.1, 1e6, 1e300,
               float("nan"), float("inf"), -float("inf"), True, "euler", "dissipative", "euler\x00x", "",
               "adiabatic", "isothermal", 2**63 - 1, -7]
    for _ in range(300):
        name = rng.choice(names)
        kind = rng.random()
        if kind < 0.45:
            value = rng.choice(scalars)
        elif kind < 0.9:
            length = rng.choice([0, 1, 2, 3, 3, 3, 4])
            pick = rng.choice([lambda: rng.choice(scalars[:17]), lambda: rng.randint(-3, 3),
                               lambda: rng.uniform(0.0, 0.5)])
            value = [pick() for _ in range(length)]
            if value and len({type(v) for v in value}) > 1:
                value = [float(v) for v in value]
        else:
            yield Parameter(name, Parameter.Type.NOT_SET)
            continue
        try:
            yield Parameter(name, value=value)
        except Exception:   # a value rclpy itself cannot type (e.g. mixed list)
            continue


def test_parameter_fuzz_every_request_answered_rate_kept_only_finite_values(probe, start_node):
    from std_srvs.srv import Trigger

    node = start_node({"real_time_factor": 5.0})
    c = Collector(probe)
    c.wait_matched()
    rng = random.Random(20261214)
    answered = rejected = 0
    # ticks counted on ~/orientation (keep-last 10): /clock is keep-last 1 and a busy probe misses some
    start_wall, start_ticks = time.monotonic(), c.count(NS + "orientation")
    for param in _fuzz_values(rng):
        results = set_parameters(probe, {param.name: param})
        assert len(results) == 1
        result = results[0]
        answered += 1
        if not result.successful:
            rejected += 1
            assert result.reason, param
        if any(e["event"] == "blow_up" for e in c.events()[-3:]):
            assert call(probe, Trigger, NS + "reset", Trigger.Request()).success
    elapsed = time.monotonic() - start_wall
    assert answered >= 250 and rejected >= 100 and node.alive()
    ticks = c.count(NS + "orientation") - start_ticks
    # d = 100 or γ ≈ 100 (inside their ranges) make the equations stiff and ticks slow: allowed,
    # but never silently, and never a stall
    assert ticks >= 10.0 * elapsed, (ticks, elapsed)
    slowed = any(e["event"] == "falling_behind" for e in c.events())
    assert ticks >= 0.5 * 100.0 * elapsed or slowed, (ticks, elapsed, c.events()[-5:])
    # back to the defaults (every parameter the fuzz may have changed): back at the rate
    from quasirigid_sim.ros.parameters import DECLARATIONS, READ_ONLY

    defaults = {d.name: [] if d.default is None else d.default for d in DECLARATIONS if d.applies != READ_ONLY}
    # first what every other value goes with (S ≠ 0 also at T = 0, the drift's own sde_dt), run from them:
    # each set is checked against the others and the running body (S = 0 needs T > 0, sde_dt a slow drift)
    first = {name: defaults.pop(name) for name in ("angular_momentum", "sde_dt")}
    assert all(r.successful for r in set_parameters(probe, first))
    assert call(probe, Trigger, NS + "reset", Trigger.Request()).success
    results = set_parameters(probe, {**defaults, "real_time_factor": 5.0})
    assert all(r.successful for r in results), [r.reason for r in results if not r.successful]
    assert call(probe, Trigger, NS + "reset", Trigger.Request()).success
    for name, items in c.messages.items():
        assert all(all_finite(m) for _, m in items), name
    q = [m for _, m in c.messages[NS + "orientation"]]
    assert all(abs(m.w ** 2 + m.x ** 2 + m.y ** 2 + m.z ** 2 - 1.0) < 1e-9 for m in q)
    # the rate is the node's: measured on one topic, without this probe's backlog of ten (under load
    # the probe was seen seconds behind, still taking the ticks of the fuzz)
    c.close()
    light = Collector(probe, {NS + "orientation"})
    light.wait_matched()
    before, t0 = light.count(NS + "orientation"), time.monotonic()
    light.spin_for(2.0)
    assert light.count(NS + "orientation") - before >= 0.6 * 100.0 * (time.monotonic() - t0)


@pytest.mark.parametrize("factor", [1e-300, math.nextafter(1e-7, 0.0)])
def test_a_real_time_factor_too_small_to_advance_the_clock_is_refused_at_start(start_node, factor):
    node = start_node({"real_time_factor": factor})
    node.proc.wait(30)
    log = node.log()
    assert node.proc.returncode == 2, log
    assert len(log.strip().splitlines()) == 1 and "Traceback" not in log, log
    assert "'real_time_factor'" in log and "[1e-7, 1e6] at publish_rate 100 Hz" in log, log


def test_at_the_smallest_real_time_factor_every_tick_advances_the_stamps_by_1_ns(probe, start_node):
    from quasirigid_sim.ros.parameters import smallest_real_time_factor

    edge = smallest_real_time_factor(100.0)
    node = start_node({"real_time_factor": edge})
    c = Collector(probe, {NS + "pose"})
    c.wait_matched()
    c.spin_for(1.0)
    ns = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in c.messages[NS + "pose"]]
    steps = np.diff(ns)
    # keep-last 10: a busy probe may miss a tick (2 ns), never see one twice or out of order (0)
    assert len(ns) > 30 and steps.min() >= 1 and np.median(steps) == 1, steps
    # just past the edge, and the 1e-300, are refused while running; the node goes on
    for factor in (math.nextafter(edge, 0.0), 1e-300):
        (result,) = set_parameters(probe, {"real_time_factor": factor})
        assert not result.successful and "'real_time_factor'" in result.reason and "[1e-7, 1e6]" in result.reason
    (result,) = set_parameters(probe, {"real_time_factor": 2 * edge})
    assert result.successful, result.reason
    def doubled() -> bool:
        # ticks from before the set may still arrive after it (the probe's backlog): the latest 25 decide
        later = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in c.messages[NS + "pose"][-25:]]
        return len(later) == 25 and np.median(np.diff(later)) == 2

    assert c.spin_until(doubled, 15.0) and node.alive()
