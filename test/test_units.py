"""In-process unit tests of the pure pieces (no DDS, no subprocess): seconds to run."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from quasirigid_sim import Integrator, ParameterError, SimParameters
from quasirigid_sim.core.analysis import EventDetector, EventKind
from quasirigid_sim.ros import messages
from quasirigid_sim.ros.parameters import DECLARATION_BY_NAME, DECLARATIONS, check_type, validate_values
from quasirigid_sim.telemetry.cdr import read_float64_multiarray, read_pose_stamped
from quasirigid_sim.telemetry.mcap_writer import McapWriter
from quasirigid_sim.telemetry.recording import TopicRecorder, default_resolution


def _param(name, value, kind=None):
    return Parameter(name, kind, value) if kind is not None else Parameter(name, value=value)


@pytest.mark.parametrize("name, value, fragment", [
    ("d", 3, "send 3.0, not 3"),
    ("d", -1.0, "[0, 100]"),
    ("d", float("nan"), "[0, 100]"),
    ("sigma_axes", [0.1, 0.1], "3 doubles"),
    ("model", 3.0, "a string"),
    ("model", "euler\x00x", "without NUL"),
])
def test_node_parameter_checks_name_the_parameter_and_its_range(name, value, fragment):
    with pytest.raises(ParameterError, match=name) as err:
        check_type(DECLARATION_BY_NAME[name], _param(name, value))
    assert fragment in str(err.value)


def test_node_defaults_validate_and_unset_per_axis_forms_are_none():
    values = {d.name: d.default for d in DECLARATIONS}
    params = validate_values(values)
    assert params.as_mapping() == SimParameters().as_mapping()
    assert check_type(DECLARATION_BY_NAME["d_axes"], Parameter("d_axes", Parameter.Type.NOT_SET)) is None


@pytest.mark.parametrize("s", [[1e-300, 0.0, 0.0], [1e101, 0.0, 0.0]])
def test_angular_momentum_outside_the_representable_range_is_refused(s):
    with pytest.raises(ParameterError, match="angular_momentum.*1e-100 ≤ |S| ≤ 1e"):
        SimParameters(angular_momentum=s)
    values = {d.name: d.default for d in DECLARATIONS} | {"angular_momentum": s}
    with pytest.raises(ParameterError, match="angular_momentum"):
        validate_values(values)


def test_messages_of_a_sample_are_finite_unit_and_consistent():
    integ = Integrator(SimParameters())
    integ.advance(12.3)
    sample = messages.Sample.from_trajectory(integ.current(), 0)
    assert sample.is_finite()
    built = messages.MessageBuilder("world").build(sample, with_markers=True)
    q = built["~/orientation"]
    assert np.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, atol=1e-12)
    assert built["~/pose"].header.stamp.sec == 12 and built["~/pose"].header.stamp.nanosec == 300_000_000
    assert list(built["~/principal_moments"].data) == pytest.approx(sample.moments.tolist())
    box, e1, e2, e3, s_arrow = built["~/markers"].markers
    assert np.allclose([box.scale.x, box.scale.y, box.scale.z], np.sqrt(12 * sample.moments))
    tip = s_arrow.points[1]
    assert np.allclose([tip.x, tip.y, tip.z], [0.0, 0.0, 2.0])
    assert "~/markers" not in messages.MessageBuilder().build(sample, with_markers=False)


def test_event_detector_counts_flips_with_hysteresis_not_sign_changes():
    detector = EventDetector()
    t = np.linspace(0, 10, 1001)
    events = []
    # noise around 0 (no flip), then a real transit +0.9 → −0.9
    x = np.concatenate([0.1 * np.sin(40 * t[:500]), 0.9 * np.cos(np.pi * (t[500:] - 5) / 5)])
    for ti, xi in zip(t, x, strict=True):
        events += detector.update(float(ti), float(xi), 1.0)
    flips = [e for e in events if e.kind == EventKind.FLIP]
    assert len(flips) == 1 and flips[0].direction == -1
    assert flips[0].t == pytest.approx(7.5, abs=0.02)


def test_fast_cdr_readers_agree_with_rclpy():
    integ = Integrator(SimParameters())
    integ.advance(3.7)
    built = messages.MessageBuilder().build(messages.Sample.from_trajectory(integ.current(), 0))
    stamp, (px, py, pz, qx, qy, qz, qw) = read_pose_stamped(serialize_message(built["~/pose"]))
    o = built["~/pose"].pose.orientation
    assert stamp == pytest.approx(3.7) and (qx, qy, qz, qw) == (o.x, o.y, o.z, o.w) and px == py == pz == 0
    energy = read_float64_multiarray(serialize_message(built["~/energy"]))
    assert energy.tolist() == list(built["~/energy"].data)


def test_mcap_writer_writes_a_file_an_independent_reader_decodes(tmp_path):
    path = tmp_path / "unit.mcap"
    recorder = TopicRecorder(path)
    builder = messages.MessageBuilder()
    integ = Integrator(SimParameters())
    for k in range(1, 21):
        integ.advance(0.01 * k)
        sample = messages.Sample.from_trajectory(integ.current(), 0)
        for name, msg in builder.build(sample).items():
            recorder.write(name, msg, sample.t)
    recorder.close()
    names = default_resolution()
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        # every topic but ~/events, markers included (the first build of each builder: every tick here)
        assert summary.statistics.message_count == 20 * sum(t is not messages.EVENTS for t in messages.TOPICS)
        poses = [(m.log_time, msg) for _, c, m, msg in reader.iter_decoded_messages(topics=[names["~/pose"]])]
    assert len(poses) == 20 and poses[-1][0] == 200_000_000
    assert poses[-1][1].header.stamp.nanosec == 200_000_000
    with McapWriter(tmp_path / "again.mcap") as writer:
        writer.add_channel("/x", "std_msgs/msg/String", [messages.EVENTS_QOS])
        assert writer.message_count == 0


def test_rerun_sink_logs_ticks_and_events_from_the_samples(tmp_path):
    import os

    from test_telemetry import entity_columns, rerun_cli

    from quasirigid_sim.core.analysis import Event, EventKind
    from quasirigid_sim.telemetry.rerun_sink import RerunSink

    os.environ.setdefault("RERUN_ANALYTICS", "0")
    rrd = tmp_path / "live.rrd"
    sink = RerunSink(f"save:{rrd}", 1.0, np.array([0.0, 0.0, 1.0]), flush_every=7)
    integ = Integrator(SimParameters())
    builder = messages.MessageBuilder()
    for k in range(1, 31):
        integ.advance(0.05 * k)
        sample = messages.Sample.from_trajectory(integ.current(), 0)
        sink.tick(sample, builder.build(sample))       # no /clock-last ordering needed any more
    flip = Event(EventKind.FLIP, 1.2, direction=1)
    sink.event(flip, messages.event_message(flip), 1.2)
    sink.close()   # the .rrd is finished here, this process going on
    assert rerun_cli("rrd", "verify", rrd).returncode == 0
    columns = entity_columns(rrd)
    assert {"/world/body", "/plots/energy/K_rot", "/events"} <= set(columns)


def test_a_rerun_sink_that_fails_to_start_leaves_no_pipe_thread_or_file(tmp_path, monkeypatch):
    # new_recording raising after the pipe and its pump thread exist used to leave both file descriptors,
    # the thread and an empty .rrd behind (fault injected: rerun's start failing cannot be provoked here)
    import os
    import threading

    from quasirigid_sim.telemetry import rerun_sink

    def refuse(**_kw):
        raise RuntimeError("rerun could not start")

    monkeypatch.setattr(rerun_sink, "new_recording", refuse)
    fds = set(os.listdir("/proc/self/fd"))
    rrd = tmp_path / "never.rrd"
    with pytest.raises(RuntimeError, match="could not start"):
        rerun_sink.RerunSink(f"save:{rrd}", 1.0, np.array([0.0, 0.0, 1.0]))
    assert not rrd.exists()
    assert set(os.listdir("/proc/self/fd")) <= fds
    assert not [t for t in threading.enumerate() if t.name == "rerun_file"]
