"""MCAP recordings read back by independent readers; rerun replay and screenshots."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from quasirigid_sim import SimParameters, load_config, preset_path, quaternion_to_matrix, simulate
from quasirigid_sim.ros.messages import TOPICS

NS = "/quasirigid_sim/"
TYPES = {t.name.replace("~/", NS): t.type_name for t in TOPICS}


def cli(*args):
    return subprocess.run([sys.executable, "-m", "quasirigid_sim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def rosbags_read(path: Path) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    return out, types, qos


def mcap_ros2_read(path: Path) -> dict[str, list[tuple[int, object]]]:
    from mcap_ros2.reader import read_ros2_messages

    out: dict[str, list] = {}
    for m in read_ros2_messages(str(path)):
        out.setdefault(m.channel.topic, []).append((m.log_time_ns, m.ros_msg))
    return out


def check_file_format(path: Path) -> None:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert summary is not None and summary.statistics.message_count > 0
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    for schema in summary.schemas.values():
        if schema.name == "geometry_msgs/msg/PoseStamped":
            text = schema.data.decode()
            assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in text
            assert "MSG: geometry_msgs/Quaternion" in text


def stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


@pytest.mark.slow
def test_cli_recording_decodes_with_two_readers_and_matches_the_run(tmp_path):
    path = tmp_path / "run.mcap"
    proc = cli("run", "--preset", "case_e", "--t-end", 20, "--dt-out", 0.05, "--mcap", path)
    assert proc.returncode == 0, proc.stderr
    check_file_format(path)
    a, types, qos = rosbags_read(path)
    b = mcap_ros2_read(path)
    assert set(a) == set(b) == set(TYPES) - {NS + "events"}    # no event before t = 20
    assert types == TYPES
    assert qos[NS + "events"][0].durability.name == "TRANSIENT_LOCAL"
    for topic in a:
        assert len(a[topic]) == len(b[topic])
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]]
    for topic in TYPES:
        if topic.endswith(("events", "markers")):
            continue
        assert len(a[topic]) == 401, topic
    params, _, _ = load_config(preset_path("case_e"))
    traj = simulate(params, 20.0, 0.05).trajectory
    poses = [m for _, m in a[NS + "pose"]]
    q = np.array([[p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z]
                  for p in poses])
    assert np.allclose(q, traj.quaternion, atol=1e-15)
    assert np.allclose([stamp(p) for p in poses], traj.t, atol=1e-9)
    assert [t for t, _ in a[NS + "pose"]] == [round(stamp(p) * 1e9) for p in poses]   # log time = sim time
    energy = np.array([m.data for _, m in b[NS + "energy"]])
    assert np.allclose(energy[:, 0], traj.rotational_energy, rtol=1e-14)
    assert np.allclose(energy[:, 4], traj.dissipated_energy, rtol=1e-14)
    moments = np.array([m.data for _, m in a[NS + "principal_moments"]])
    assert np.allclose(moments, traj.moments, rtol=1e-14)


def node_params(path: Path, **extra) -> dict:
    return {"record_mcap": str(path), "real_time_factor": 5.0, **extra}


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_node_recording_is_complete_after_sigint_or_sigterm(probe, start_node, tmp_path, sig):
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    path = tmp_path / "node.mcap"
    node = start_node(node_params(path))
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: len(got) > 150, 20.0, probe.executor_for_test)
    assert node.stop(sig) == 0, node.log()
    check_file_format(path)
    a, types, _ = rosbags_read(path)
    b = mcap_ros2_read(path)
    assert types == TYPES and set(a) >= set(TYPES) - {NS + "events"}
    counts = Counter({k: len(v) for k, v in a.items()})
    assert counts == Counter({k: len(v) for k, v in b.items()})
    n = counts[NS + "orientation"]
    assert n > 150
    for topic in ("pose", "principal_moments", "inertia", "energy", "angular_velocity", "imu"):
        assert counts[NS + topic] == n
    assert counts["/clock"] == n
    # the recorded orientation is the core's trajectory at the recorded times
    poses = [m for _, m in a[NS + "pose"]]
    t = np.array([stamp(p) for p in poses])
    q = np.array([[p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z]
                  for p in poses])
    params = SimParameters(initial_rotvec=[math.pi / 2, 0, 0.01])
    tick = 5.0 / 100.0
    offline = simulate(params, float(t[-1]) + tick, tick).trajectory
    idx = np.round(t / tick).astype(int)
    assert np.max(np.abs(quaternion_to_matrix(q) - offline.rotation[idx])) < 1e-6


@pytest.mark.ros
def test_sigkill_leaves_a_file_decodable_up_to_the_last_second(probe, start_node, tmp_path):
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    path = tmp_path / "killed.mcap"
    rtf = 5.0
    node = start_node(node_params(path, real_time_factor=rtf))
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: len(got) > 300, 30.0, probe.executor_for_test)
    last_seen = got[-1].clock.sec + 1e-9 * got[-1].clock.nanosec
    node.proc.send_signal(signal.SIGKILL)
    node.proc.wait(10)
    decoded = 0
    last_log = 0.0
    with open(path, "rb") as fh:
        reader = NonSeekingReader(fh, decoder_factories=[DecoderFactory()])
        try:
            # in file order: a time-ordered merge would read to the (missing) end first
            for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
                decoded += 1
                last_log = max(last_log, message.log_time * 1e-9)
                if channel.topic == NS + "pose":
                    assert abs(stamp(msg) - message.log_time * 1e-9) < 1e-9
        except (McapError, EOFError, ValueError):
            pass   # the tail after the last flushed chunk is cut off: expected
    subprocess.run([str(Path(sys.executable).parent / "fastdds"), "shm", "clean"], capture_output=True, timeout=60)
    assert decoded > 1000
    # chunks are flushed every 0.5 s of wall time: at most ~1 s of wall time lost
    assert last_log >= last_seen - 1.0 * rtf, (last_log, last_seen)


@pytest.mark.ros
def test_recorder_node_matches_the_nodes_own_recording(probe, start_node, tmp_path):
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    own = tmp_path / "own.mcap"
    rec = tmp_path / "recorder.mcap"
    # an adiabatic body, so that ~/temperature changes from tick to tick (it heats) and its messages,
    # like every other topic's, tell the ticks apart
    node = start_node(node_params(own, temperature=0.01, thermal="adiabatic", heat_capacity=50.0))
    recorder = start_node({"output": str(rec)}, executable="recorder_node")
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: len(got) > 50, 20.0, probe.executor_for_test)
    # wait for the recorder to subscribe to every topic (it logs each one)
    assert spin_until(probe, lambda: recorder.log().count("recording /") >= len(TYPES), 20.0,
                      probe.executor_for_test), recorder.log()
    start = len(got)
    assert spin_until(probe, lambda: len(got) > start + 300, 30.0, probe.executor_for_test)
    assert recorder.stop() == 0, recorder.log()
    time.sleep(0.2)
    assert node.stop() == 0, node.log()
    check_file_format(rec)
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from quasirigid_sim.telemetry.mcap_read import message_class

    def raw(path):
        # decoded with rclpy, compared by value: CDR padding bytes are not content
        # (rclpy's serializer leaves them uninitialised, DDS zeroes them)
        out: dict[str, list] = {}
        with open(path, "rb") as fh:
            for schema, channel, message in make_reader(fh).iter_messages():
                msg = deserialize_message(message.data, message_class(schema.name))
                out.setdefault(channel.topic, []).append((message.log_time, msg))
        return out

    mine, theirs = raw(own), raw(rec)
    assert set(theirs) - {NS + "events"} == set(mine) - {NS + "events"} == set(TYPES) - {NS + "events"}
    for topic, recorded in theirs.items():
        payloads = [d for _, d in recorded]
        reference = [d for _, d in mine[topic]]
        if topic.endswith("events"):
            continue
        assert len(payloads) > (60 if topic.endswith("markers") else 250), topic
        first = reference.index(payloads[0])
        span = reference[first:first + len(payloads)]
        if topic == "/clock":
            # /clock is keep-last 1: a subscriber may miss one under load
            assert sum(p in span for p in payloads) >= 0.95 * len(payloads)
            continue
        assert payloads == span, topic            # same messages, same order, nothing dropped
        # log time: receive time on the simulation clock (from /clock), like rosbag2's
        # --use-sim-time; under load it trails the publisher's by a few ticks of 0.05
        node_times = [t for t, _ in mine[topic]][first:first + len(payloads)]
        lag = np.array([(t - t_node) * 1e-9 for (t, _), t_node in zip(recorded, node_times, strict=True)])
        assert np.all(np.abs(lag) <= 1.0), (topic, lag.min(), lag.max())    # 200 ms of wall time
        assert np.median(np.abs(lag)) <= 0.1 + 1e-9, (topic, np.median(lag))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "case_e.mcap"
    proc = cli("run", "--preset", "case_e", "--t-end", 100, "--dt-out", 0.05, "--mcap", path)
    assert proc.returncode == 0, proc.stderr
    return path


def rerun_cli(*args, timeout=120):
    from quasirigid_sim.telemetry.rerun_viewer import viewer_binary

    return subprocess.run([viewer_binary(), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def entity_columns(rrd: Path) -> dict[str, set[str]]:
    """Entity path → component columns, from `rerun rrd print` (both of its formats)."""
    import re

    out: dict[str, set[str]] = {}
    for line in rerun_cli("rrd", "print", rrd).stdout.splitlines():
        m = re.search(r" - (/\S*) - data columns: \[(.*)\]", line)
        if m:
            cols = {c.split("@", 1)[-1] for c in m.group(2).split()}
            out.setdefault(m.group(1), set()).update(cols)
    return out


@pytest.mark.slow
def test_replay_rrd_passes_rerun_verify_and_has_the_entities(recording, tmp_path):
    rrd = tmp_path / "replay.rrd"
    proc = cli("replay", recording, "--rrd", rrd)
    assert proc.returncode == 0, proc.stderr
    verify = rerun_cli("rrd", "verify", rrd)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    entities = entity_columns(rrd)
    expected = {
        "/world/body": "Transform3D:quaternion", "/world/body/box": "Boxes3D:half_sizes",
        "/world/axes/e1": "Arrows3D:vectors", "/world/traces/e2/new": "LineStrips3D:strips",
        "/world/angular_momentum": "Arrows3D:vectors", "/plots/e1/x": "Scalars:scalars",
        "/plots/e2/z": "Scalars:scalars", "/plots/energy/K_rot": "Scalars:scalars",
        "/plots/energy/K_dil": "Scalars:scalars", "/plots/moments/M3": "Scalars:scalars",
        "/plots/inertia/I1": "Scalars:scalars", "/events": "TextLog:text",
    }
    for entity, column in expected.items():
        assert column in entities.get(entity, set()), (entity, entities.get(entity))


def test_rerun_imports_the_raw_mcap_with_plots_and_pose(recording, tmp_path):
    out = tmp_path / "converted.rrd"
    proc = rerun_cli("mcap", "convert", recording, "-o", out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    entities = entity_columns(out)
    for topic in ("energy", "principal_moments", "inertia"):
        assert "Scalars:scalars" in entities.get(NS + topic, set()), topic    # plotted
    assert "InstancePoses3D:quaternions" in entities.get(NS + "pose", set())  # drawn as a pose


@pytest.mark.slow
def test_headless_screenshot_is_a_real_picture_that_changes_in_time(recording, tmp_path):
    from PIL import Image

    rrd = tmp_path / "replay.rrd"
    assert cli("replay", recording, "--rrd", rrd).returncode == 0
    shots = [tmp_path / "t10.png", tmp_path / "t90.png"]
    proc = cli("screenshot", rrd, "--at", 10, 90, "--out", *shots, "--window-size", "960x540")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    images = [np.asarray(Image.open(s).convert("RGB"), dtype=float) for s in shots]
    for img in images:
        assert img.shape[0] >= 540 and img.shape[1] >= 960
        assert img.std() > 10                                   # not blank
        colours = np.unique(img.reshape(-1, 3).astype(int) // 16, axis=0)
        assert len(colours) > 30                                # a picture, not a flat fill
        # the axis colours are drawn: strong red, green and blue pixels
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        assert np.sum((r > 150) & (g < 90) & (b < 90)) > 200
        assert np.sum((g > 140) & (r < 110) & (b < 110)) > 200
        assert np.sum((b > 170) & (r < 110)) > 200
    # the 3-D view (left half) differs between t = 10 (flipping) and t = 90 (relaxed)
    h, w, _ = images[0].shape
    left = (slice(int(0.1 * h), int(0.6 * h)), slice(0, int(0.55 * w)))
    assert np.mean(np.abs(images[0][left] - images[1][left])) > 1.0


@pytest.mark.ros
def test_node_logs_the_same_entities_live_to_rerun(probe, start_node, tmp_path):
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    rrd = tmp_path / "live.rrd"
    node = start_node({"rerun": f"save:{rrd}", "real_time_factor": 10.0})
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: len(got) > 150, 20.0, probe.executor_for_test)
    assert node.stop() == 0, node.log()
    verify = rerun_cli("rrd", "verify", rrd)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    entities = entity_columns(rrd)
    for entity, column in {"/world/body": "Transform3D:quaternion", "/world/body/box": "Boxes3D:half_sizes",
                           "/world/axes/e2": "Arrows3D:vectors", "/world/traces/e3/old": "LineStrips3D:strips",
                           "/plots/energy/K_dil": "Scalars:scalars", "/plots/inertia/I3": "Scalars:scalars"}.items():
        assert column in entities.get(entity, set()), (entity, entities.get(entity))


@pytest.mark.ros
def test_bad_rerun_spec_is_rejected_at_start(start_node, ros_domain):
    node = start_node({"rerun": "upload:somewhere"})
    node.proc.wait(30)
    assert node.proc.returncode == 2, node.log()
    assert "rerun" in node.log() and "save:PATH" in node.log()


def _recover_and_read_back(killed: Path, tmp_path: Path, last_seen: float, max_loss: float) -> None:
    """replay reads the cut-off file itself; recover makes a complete file two indexed readers read whole."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    out = cli("replay", killed, "--rrd", tmp_path / "killed.rrd")
    assert out.returncode == 0 and "salvaged" in out.stdout and "Traceback" not in out.stderr, out.stderr
    recovered = tmp_path / "recovered.mcap"
    out = cli("recover", killed, recovered)
    assert out.returncode == 0, out.stderr
    salvaged = int(out.stdout.split("salvaged ")[1].split()[0])
    with open(recovered, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count == salvaged > 100 and summary.chunk_indexes
    last_log = summary.statistics.message_end_time * 1e-9
    assert last_log >= last_seen - max_loss, (last_log, last_seen)
    with AnyReader([recovered]) as reader:
        assert sum(1 for _ in reader.messages()) == salvaged
        pose = [c for c in reader.connections if c.topic == NS + "pose"]
        assert pose and reader.deserialize(next(reader.messages(connections=pose))[2], pose[0].msgtype)
    assert cli("replay", recovered, "--rrd", tmp_path / "recovered.rrd").returncode == 0


@pytest.mark.ros
@pytest.mark.parametrize("executable", ["sim_node", "recorder_node"])
def test_sigkill_mid_recording_then_replay_and_recover_lose_at_most_half_a_second(
        probe, start_node, tmp_path, executable):
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    killed = tmp_path / "killed.mcap"
    if executable == "sim_node":
        writer = start_node(node_params(killed, real_time_factor=1.0))
        node = writer
    else:
        node = start_node({"real_time_factor": 1.0})
        writer = start_node({"output": str(killed)}, executable="recorder_node")
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: len(got) > 50, 30.0, probe.executor_for_test)
    if executable == "recorder_node":
        assert spin_until(probe, lambda: writer.log().count("recording /") >= len(TYPES), 20.0,
                          probe.executor_for_test), writer.log()
    start = len(got)
    assert spin_until(probe, lambda: len(got) > start + 250, 30.0, probe.executor_for_test)
    last_seen = got[-1].clock.sec + 1e-9 * got[-1].clock.nanosec
    writer.proc.send_signal(signal.SIGKILL)
    writer.proc.wait(10)
    if node is not writer:
        node.stop()
    subprocess.run([str(Path(sys.executable).parent / "fastdds"), "shm", "clean"], capture_output=True, timeout=60)
    # chunks are closed every 0.5 s of wall time; at real_time_factor 1 that is 0.5 s of simulation time
    _recover_and_read_back(killed, tmp_path, last_seen, max_loss=0.5 + 0.1)


@pytest.mark.ros
@pytest.mark.parametrize("attempt", [1, 2, 3])
def test_recorder_sigint_under_load_leaves_every_chunk_whole(probe, start_node, tmp_path, attempt):
    # SIGINT used to raise KeyboardInterrupt anywhere in recorder_node's main thread, which is the one
    # writing: a chunk torn mid-message, a file whose chunks fail to decode (seen once under load)
    from mcap.reader import make_reader
    from ros_support import spin_until
    from rosgraph_msgs.msg import Clock

    rec = tmp_path / "rec.mcap"
    node = start_node({"real_time_factor": 20.0, "publish_rate": 400.0})
    recorder = start_node({"output": str(rec)}, executable="recorder_node")
    got = []
    probe.create_subscription(Clock, "/clock", got.append, 10)
    assert spin_until(probe, lambda: recorder.log().count("recording /") >= len(TYPES), 20.0,
                      probe.executor_for_test), recorder.log()
    start = len(got)
    assert spin_until(probe, lambda: len(got) > start + 200 + 97 * attempt, 30.0, probe.executor_for_test)
    assert recorder.stop() == 0, recorder.log()
    node.stop()
    with open(rec, "rb") as fh:
        reader = make_reader(fh)
        count = sum(1 for _ in reader.iter_messages())
        assert count == reader.get_summary().statistics.message_count > 500
