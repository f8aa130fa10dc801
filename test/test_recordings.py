"""Reading recordings back (in-process): runs across ~/reset, metadata, foreign and broken files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.writer import Writer

from quasirigid_sim import Integrator, ParameterError, SimParameters
from quasirigid_sim.cli import main
from quasirigid_sim.core.analysis import Event, EventKind
from quasirigid_sim.ros import messages
from quasirigid_sim.telemetry.mcap_read import McapScan, read_run, recover
from quasirigid_sim.telemetry.recording import TopicRecorder

TILT = [np.pi / 2, 0.0, 0.01]


def _record_two_runs(path, params: SimParameters, ticks=(150, 80)) -> None:
    """What sim_node writes around a ~/reset: stamps go back to 0 after a reset event."""
    recorder = TopicRecorder(path, params=params)
    builder = messages.MessageBuilder()
    for run, n in enumerate(ticks):
        integ = Integrator(params)
        if run:
            recorder.write(messages.EVENTS.name, messages.event_message(Event(EventKind.RESET, 0.0)), 0.0)
        for k in range(n):
            if k:
                integ.advance(0.01 * k)
            sample = messages.Sample.from_trajectory(integ.current(), 0)
            for name, msg in builder.build(sample, with_markers=k % 4 == 0).items():
                recorder.write(name, msg, sample.t)
    recorder.close()


def test_runs_across_a_reset_stay_apart_and_follow_each_other(tmp_path):
    path = tmp_path / "two_runs.mcap"
    params = SimParameters(initial_rotvec=np.array(TILT), mass=2.0, angular_momentum=[0.0, 3.0, 0.0])
    _record_two_runs(path, params)
    data, scan = read_run(path)
    assert scan.complete and len(data) == 150 + 80      # no tick of the second run merged into the first
    assert np.all(np.diff(data.t) > 0)
    assert data.t[150] == pytest.approx(data.t[149] + 0.01)   # the second run starts where the first ended
    np.testing.assert_allclose(data.quaternion[150], data.quaternion[0])   # from the initial state again
    resets = [e for e in data.events if e.event.kind == EventKind.RESET]
    assert len(resets) == 1 and resets[0].t == pytest.approx(data.t[150]) and resets[0].run == 1
    assert data.mass == 2.0 and np.allclose(data.s_hat, [0, 1, 0])   # from the parameters metadata


def test_foreign_channels_are_skipped_and_a_foreign_file_is_one_clear_error(tmp_path, capsys):
    ours = tmp_path / "ours.mcap"
    _record_two_runs(ours, SimParameters(initial_rotvec=np.array(TILT)), ticks=(40,))
    mixed = tmp_path / "mixed.mcap"
    foreign = tmp_path / "foreign.mcap"
    for path, with_ours in ((mixed, True), (foreign, False)):
        with open(path, "wb") as fh:
            w = Writer(fh)
            w.start(profile="", library="test")
            js = w.register_schema("Pose", "jsonschema", b"{}")
            json_channel = w.register_channel("/quasirigid_sim/pose", "json", js)
            raw_channel = w.register_channel("/quasirigid_sim/energy", "cdr", 0)   # schemaless
            for k in range(10):
                w.add_message(json_channel, k, json.dumps({"x": k}).encode(), k)
                w.add_message(raw_channel, k, b"\x00\x01\x00\x00garbage", k)
            if with_ours:
                scan = McapScan(ours)
                records = list(scan.iter_messages())
                schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in scan.schemas.items()}
                channels = {}
                for _, channel, message in records:
                    if channel.id not in channels:
                        channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                                  schema_ids[channel.schema_id], channel.metadata)
                    w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
            w.finish()
    data, _ = read_run(mixed)
    assert len(data) == 40
    with pytest.raises(ParameterError, match="a recording of sim_node's topics"):
        read_run(foreign)
    assert main(["replay", str(foreign), "--rrd", str(tmp_path / "f.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sim_node's topics" in err and not (tmp_path / "f.rrd").exists()


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n", bytes(range(256)) * 20])
def test_empty_cut_or_random_files_are_one_line_exit_2_for_replay_and_recover(tmp_path, capsys, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    assert main(["replay", str(bad), "--rrd", str(tmp_path / "bad.rrd")]) == 2
    assert main(["recover", str(bad), str(tmp_path / "out.mcap")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all("'mcap'" in line for line in lines)
    assert not (tmp_path / "out.mcap").exists()


def test_a_file_cut_anywhere_replays_what_it_has_and_recovers_it_whole(tmp_path, capsys):
    full = tmp_path / "full.mcap"
    _record_two_runs(full, SimParameters(initial_rotvec=np.array(TILT)), ticks=(300,))
    blob = full.read_bytes()
    complete, _ = read_run(full)
    for cut in (len(blob) // 3, len(blob) // 2, len(blob) - 100):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(blob[:cut])
        try:
            data, scan = read_run(part)
        except ParameterError:   # cut before the first complete tick of every topic
            continue
        assert not scan.complete and len(data) <= len(complete)
        np.testing.assert_array_equal(data.t, complete.t[:len(data)])
        out = tmp_path / f"rec{cut}.mcap"
        assert recover(part, out).messages == scan.messages
        again, rescan = read_run(out)
        assert rescan.complete and np.array_equal(again.t, data.t)
    assert main(["replay", str(full), "--until", "nan"]) == 2


def test_schema_dependencies_follow_rosbag2s_depth_first_sorted_rule():
    from quasirigid_sim.telemetry.schemas import SEPARATOR, msg_text, schema_text

    text = schema_text("visualization_msgs/msg/MarkerArray")
    blocks = text.split("\n" + SEPARATOR + "\n")
    assert blocks[0] == msg_text("visualization_msgs/MarkerArray")
    names = [b.split("\n", 1)[0].removeprefix("MSG: ") for b in blocks[1:]]
    # MarkerArray → {Marker}; Marker's set in order, each followed at once by its own unseen dependencies
    assert names == ["visualization_msgs/Marker", "builtin_interfaces/Duration", "geometry_msgs/Point",
                     "geometry_msgs/Pose", "geometry_msgs/Quaternion", "geometry_msgs/Vector3",
                     "sensor_msgs/CompressedImage", "std_msgs/Header", "builtin_interfaces/Time",
                     "std_msgs/ColorRGBA", "visualization_msgs/MeshFile", "visualization_msgs/UVCoordinate"]
    for block, name in zip(blocks[1:], names, strict=True):
        assert block == f"MSG: {name}\n" + msg_text(name)


def _bag_info(path):
    import yaml
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        stats = reader.get_summary().statistics
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    return yaml.safe_load(records["rosbag2"]["serialized_metadata"]), stats, records


def test_recordings_carry_rosbag2s_metadata_record_and_recover_adds_it(tmp_path):
    path = tmp_path / "bag.mcap"
    _record_two_runs(path, SimParameters(initial_rotvec=np.array(TILT)), ticks=(60,))
    info, stats, records = _bag_info(path)
    assert info["version"] == 9 and info["ros_distro"] == "jazzy" and info["storage_identifier"] == "mcap"
    assert info["message_count"] == stats.message_count
    assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert by_topic["/quasirigid_sim/pose"]["topic_metadata"]["type"] == "geometry_msgs/msg/PoseStamped"
    assert by_topic["/quasirigid_sim/pose"]["message_count"] == 60
    assert by_topic["/quasirigid_sim/events"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] \
        == "transient_local"
    assert json.loads(records["quasirigid_sim"]["parameters"])["mass"] == 1.0
    # cut it before its summary (no rosbag2 record yet), recover: the record is there again
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    recovered = tmp_path / "recovered.mcap"
    scan = recover(cut, recovered)
    info2, stats2, _ = _bag_info(recovered)
    assert info2["message_count"] == stats2.message_count == scan.messages > 0


def test_replay_spawn_without_a_display_is_refused_before_anything_starts(tmp_path, capsys, monkeypatch):
    path = tmp_path / "ok.mcap"
    _record_two_runs(path, SimParameters(initial_rotvec=np.array(TILT)), ticks=(20,))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["replay", str(path), "--spawn"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'spawn'" in err and "display" in err


def test_a_chunk_that_fails_its_crc_is_left_out_and_recover_says_damaged(tmp_path, capsys):
    """The quick check of issue 13 item 8 (test_damaged_recordings has the rest): a flipped bit that
    zstd still decompresses is caught by the chunk's CRC, not passed off as a complete file."""
    import random

    from test_damaged_recordings import _flip_that_decompresses, _layout

    path = tmp_path / "one.mcap"
    _record_two_runs(path, SimParameters(initial_rotvec=np.array(TILT)), ticks=(100,))
    layout = _layout(path)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(_flip_that_decompresses(layout.blob, layout.chunks[-1], random.Random(1), 1)))
    lost = len(layout.per_chunk[-1])
    # 1: the other chunks' messages written; 2 (one line, nothing written): the only chunk is gone
    rc = main(["recover", str(bad), str(tmp_path / "out.mcap")])
    assert rc == (1 if len(layout.chunks) > 1 else 2) and (tmp_path / "out.mcap").exists() == (rc == 1)
    out = capsys.readouterr()
    assert "complete" not in out.out + out.err and "CRC mismatch" in out.out + out.err
    scan = McapScan(bad)
    kept = list(scan.iter_messages())
    assert scan.lost and not scan.complete and len(kept) == len(layout.messages) - lost
    assert {(c.topic, m.sequence, m.log_time, m.data) for _, c, m in kept} <= layout.messages


def test_unchunked_files_read_alike_and_recovered_files_guard_their_metadata_with_a_data_crc(tmp_path):
    """Messages outside chunks (another writer's layout) read as the chunked original does; recover's
    output carries a data-section CRC, so a flipped digit in the (CRC-less) parameters record shows."""
    chunked = tmp_path / "chunked.mcap"
    _record_two_runs(chunked, SimParameters(initial_rotvec=np.array(TILT)), ticks=(60,))
    scan = McapScan(chunked)
    records = list(scan.iter_messages())
    flat = tmp_path / "flat.mcap"
    with open(flat, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start(profile="ros2", library="test")
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in scan.schemas.items()}
        channel_ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
                       for cid, c in scan.channels.items()}
        for _, channel, m in records:
            w.add_message(channel_ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    original, _ = read_run(chunked)
    data, flat_scan = read_run(flat)
    assert flat_scan.complete and flat_scan.messages == len(records)
    np.testing.assert_array_equal(data.t, original.t)
    np.testing.assert_array_equal(data.quaternion, original.quaternion)

    recovered = tmp_path / "recovered.mcap"
    assert recover(chunked, recovered).complete
    _, again = read_run(recovered)
    assert again.complete                                       # its data-section CRC verifies
    blob = bytearray(recovered.read_bytes())
    at = blob.index(b'"mass": 1.0') + len(b'"mass": ')
    blob[at] = ord("7")                                         # mass 7.0: still valid JSON
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    data, scan = read_run(damaged)
    assert not scan.complete and not scan.lost and len(data) == 60
    assert any("data section fails its CRC" in line for line in scan.damage), scan.damage


def _blueprint_views(item) -> list:
    """Every view of a rerun blueprint (containers searched depth first)."""
    import rerun.blueprint as rrb

    if isinstance(item, rrb.Blueprint):
        return _blueprint_views(item.root_container)
    if isinstance(item, rrb.View):
        return [item]
    return [v for child in getattr(item, "contents", []) for v in _blueprint_views(child)]


@pytest.mark.parametrize("thermal", ["adiabatic", "isothermal"])
def test_temperature_is_recorded_read_back_and_replayed_as_a_time_series(tmp_path, thermal):
    from test_telemetry import cli, entity_columns, rerun_cli

    from quasirigid_sim.telemetry.rerun_layout import blueprint

    mcap, csv, rrd = tmp_path / "run.mcap", tmp_path / "run.csv", tmp_path / "run.rrd"
    extra = ["--thermal", "adiabatic", "--heat-capacity", 50] if thermal == "adiabatic" else []
    proc = cli("run", "--preset", "case_e", "--t-end", 10, "--dt-out", 0.05, "--temperature", 0.01, "--seed", 3,
               *extra, "--mcap", mcap, "--csv", csv)
    assert proc.returncode == 0, proc.stderr
    table = np.genfromtxt(csv, delimiter=",", names=True)
    data, _ = read_run(mcap)
    assert np.array_equal(data.temperature, table["T"])          # the CSV's T, tick by tick
    if thermal == "adiabatic":
        assert np.array_equal(data.thermal_energy, table["E_thermal"])
        assert data.temperature[-1] > data.temperature[0]        # the body heats while it flips
    else:
        assert np.all(data.temperature == 0.01) and np.all(np.isnan(data.thermal_energy))
    assert cli("replay", mcap, "--rrd", rrd).returncode == 0
    verify = rerun_cli("rrd", "verify", rrd)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    entities = entity_columns(rrd)
    assert "Scalars:scalars" in entities.get("/plots/temperature/T", set())
    # ℰ only where there is one: a bath's thermal energy is not the body's
    assert ("Scalars:scalars" in entities.get("/plots/energy/E_thermal", set())) == (thermal == "adiabatic")
    origins = {str(view.origin) for view in _blueprint_views(blueprint())}
    assert "plots/temperature" in {o.strip("/") for o in origins}, origins


def test_a_recording_without_the_temperature_topic_reads_as_nan(tmp_path):
    path = tmp_path / "old.mcap"
    recorder = TopicRecorder(path)
    builder = messages.MessageBuilder()
    integ = Integrator(SimParameters())
    for k in range(5):
        integ.advance(0.01 * k)
        sample = messages.Sample.from_trajectory(integ.current(), 0)
        for name, msg in builder.build(sample).items():
            if name != messages.TEMPERATURE.name:   # as the node wrote before the topic existed
                recorder.write(name, msg, sample.t)
    recorder.close()
    data, _ = read_run(path)
    assert len(data) == 5 and np.all(np.isnan(data.temperature)) and np.all(np.isnan(data.thermal_energy))
