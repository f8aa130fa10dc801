"""sim_node at T > 0 over real DDS: ``temperature`` at once, the thermal run's parameters at ``~/reset``,
``~/temperature`` on the wire, in the node's MCAP (read back by mcap_ros2) and in its live rerun recording.

docs/physics.md, "Thermal fluctuations": an adiabatic body has ℰ = C·T and E_mech + ℰ constant on
every path (to RK4's error, < 1e-4 at the default step over t ≤ 300); a new temperature of an
adiabatic body sets ℰ = C·T at once.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_node import NS, Collector, call, set_parameters
from test_telemetry import entity_columns, rerun_cli

from quasirigid_sim.ros.messages import ENERGY_LABELS

pytestmark = pytest.mark.ros

BATH, ADIABATIC = "temperature: T", "temperature: T,E_thermal"
C = 50.0


def written(path) -> dict[str, list]:
    """Every message of an MCAP file by topic, in the order written, decoded by mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(msg)
    return out


def temperatures(c: Collector) -> list[tuple[str, list[float]]]:
    return [(m.layout.dim[0].label, list(m.data)) for _, m in c.messages[NS + "temperature"]]


def more(c: Collector, n: int = 20) -> list[tuple[str, list[float]]]:
    """The next n ~/temperature messages (after those in flight when called)."""
    start = c.count(NS + "temperature") + 5
    assert c.spin_until(lambda: c.count(NS + "temperature") >= start + n, 20.0)
    return temperatures(c)[start:]


def test_temperature_at_once_the_thermal_mode_at_reset_and_the_adiabatic_body_heats(probe, start_node, tmp_path):
    from std_srvs.srv import Trigger

    path = tmp_path / "thermal.mcap"
    node = start_node({"real_time_factor": 10.0, "record_mcap": str(path)})
    c = Collector(probe, {NS + "temperature", "/clock"})
    c.wait_matched()
    assert all(m == (BATH, [0.0]) for m in more(c))                                # the deterministic model
    (result,) = set_parameters(probe, {"temperature": 0.02})
    assert result.successful, result.reason
    assert all(m == (BATH, [0.02]) for m in more(c))                               # at once: the next ticks
    # refused with the reason, the node going on unchanged
    (result,) = set_parameters(probe, {"thermal": "adiabatic"})
    assert not result.successful and "'heat_capacity'" in result.reason
    assert "required with thermal = adiabatic" in result.reason
    for name, value, fragment in (("temperature", -0.5, "Min: 0.0"), ("temperature", 2e3, "Max: 1000.0"),
                                  ("thermal", "warm", "isothermal | adiabatic"), ("heat_capacity", 0.0, "(0, 1e9]")):
        (result,) = set_parameters(probe, {name: value})
        assert not result.successful and name in result.reason and fragment in result.reason, result.reason
    # the run-defining ones wait for ~/reset, and say so
    results = set_parameters(probe, {"heat_capacity": C, "seed": 7})
    assert all(r.successful for r in results), [r.reason for r in results]
    (result,) = set_parameters(probe, {"thermal": "adiabatic"})
    assert result.successful, result.reason
    assert all(m == (BATH, [0.02]) for m in more(c))
    assert "thermal will apply at the next ~/reset" in node.log()
    assert call(probe, Trigger, NS + "reset", Trigger.Request()).success
    c.spin_until(lambda: temperatures(c)[-1][0] == ADIABATIC, 10.0)
    c.spin_for(6.0)                                                  # 60 time units: the body aligns
    hot = [m for m in temperatures(c) if m[0] == ADIABATIC]
    assert hot[-1][1][0] > 0.02 + 0.002, hot[-1]                     # it heated up: ΔE_mech / C ≈ 0.009
    t_before = hot[-1][1][0]
    (result,) = set_parameters(probe, {"temperature": 0.05})         # adiabatic: ℰ = C·T at once
    assert result.successful, result.reason
    later = more(c)
    assert later[0][0] == ADIABATIC and abs(later[0][1][0] - 0.05) < 1e-3, later[0]
    assert node.alive() and node.stop() == 0, node.log()

    # the node's own recording, read back by mcap_ros2 in the order written (the run after the reset
    # starts again at t = 0): one ~/temperature message per tick
    recorded = written(path)
    temps = recorded[NS + "temperature"]
    energy = np.array([m.data for m in recorded[NS + "energy"]])
    assert len(temps) == len(energy) > 600
    labels = [m.layout.dim[0].label for m in temps]
    first = labels.index(ADIABATIC)
    assert set(labels[:first]) == {BATH} and set(labels[first:]) == {ADIABATIC}   # a reset changes the mode
    values = np.array([list(m.data) for m in temps[first:]])
    assert values[0, 0] == 0.02                                      # ℰ(0) = C·T(0)
    assert np.allclose(values[:, 1], C * values[:, 0], rtol=1e-14, atol=0.0)
    total = energy[first:, ENERGY_LABELS.index("E_mech")] + values[:, 1]
    jump = int(np.argmax(np.abs(values[:, 0] - 0.05) < 1e-3))        # the first tick at the new T
    assert values[jump - 1, 0] >= t_before - 1e-3                   # the tick before: still the hot body
    for part in (total[:jump], total[jump:]):   # E_mech + ℰ conserved on the path (RK4's error)
        assert np.max(np.abs(part - part[0])) < 1e-3, np.max(np.abs(part - part[0]))
    assert total[jump] - total[jump - 1] == pytest.approx(C * (0.05 - values[jump - 1, 0]), abs=1e-3)


def test_a_body_without_spin_at_t_above_0_publishes_finite_markers_and_draws_t_live(probe, start_node, tmp_path):
    rrd = tmp_path / "live.rrd"
    node = start_node({"angular_momentum": [0.0, 0.0, 0.0], "temperature": 0.05, "real_time_factor": 10.0,
                       "rerun": f"save:{rrd}"})
    c = Collector(probe, {NS + "temperature", NS + "markers", "/clock"})
    c.wait_matched()
    c.spin_until(lambda: c.count(NS + "markers") > 20, 20.0)
    for _, msg in c.messages[NS + "markers"]:
        points = [(p.x, p.y, p.z) for m in msg.markers for p in m.points]
        assert np.all(np.isfinite(points))
    assert [p.z for p in c.messages[NS + "markers"][-1][1].markers[4].points] == [0.0, 0.0]   # no S arrow
    # T = 0 would leave a body without spin that never turns: refused, also with a new S pending
    (result,) = set_parameters(probe, {"temperature": 0.0})
    assert not result.successful and "'angular_momentum'" in result.reason, result.reason
    (result,) = set_parameters(probe, {"angular_momentum": [0.0, 0.0, 4.25]})
    assert result.successful, result.reason
    (result,) = set_parameters(probe, {"temperature": 0.0})          # the running body still has S = 0
    assert not result.successful and "'angular_momentum'" in result.reason, result.reason
    assert all(m == (BATH, [0.05]) for m in more(c))
    assert node.stop() == 0, node.log()
    verify = rerun_cli("rrd", "verify", rrd)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "Scalars:scalars" in entity_columns(rrd).get("/plots/temperature/T", set())


def test_seed_takes_effect_at_reset_the_same_seed_the_same_path_and_a_too_large_step_is_refused(
        probe, start_node, tmp_path):
    from std_srvs.srv import Trigger

    path = tmp_path / "seeds.mcap"
    node = start_node({"temperature": 0.02, "seed": 7, "real_time_factor": 10.0, "record_mcap": str(path)})
    c = Collector(probe, {NS + "temperature", "/clock"})
    c.wait_matched()
    (result,) = set_parameters(probe, {"sde_dt": 1.0})      # case (e)'s fastest rate allows 0.5 / 9.6
    assert not result.successful and "'sde_dt'" in result.reason and "h·|λ| ≤ 0.5" in result.reason, result.reason
    for seed in (7, 8):          # the same seed again, then another one
        more(c, 120)
        if seed == 8:
            (result,) = set_parameters(probe, {"seed": 8})
            assert result.successful, result.reason
        assert call(probe, Trigger, NS + "reset", Trigger.Request()).success
    more(c, 120)
    assert node.stop() == 0, node.log()
    poses = [m.pose.orientation for m in written(path)[NS + "pose"]]
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in written(path)[NS + "pose"]]
    starts = [0] + [i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]]
    assert len(starts) == 3, starts
    runs = [np.array([[q.w, q.x, q.y, q.z] for q in poses[a:a + 100]]) for a in starts]
    assert all(len(r) == 100 for r in runs)
    assert np.array_equal(runs[0], runs[1])                  # seed 7 twice: the same path, bit for bit
    assert np.max(np.abs(runs[0] - runs[2])) > 1e-3          # seed 8: another path
