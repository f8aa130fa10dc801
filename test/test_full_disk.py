"""A full disk stops a recording, never the simulation (a real tmpfs, real DDS, real readers)."""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest
from test_node import NS, Collector, call

#: the small disk of the issue (tmpfs rounds up to whole 4 KiB pages)
SMALL_DISK = "300k"


@pytest.fixture
def small_disk(tmp_path):
    """A 300 KiB tmpfs at tmp_path/disk, unmounted at teardown (mounting needs root)."""
    where = tmp_path / "disk"
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL_DISK}", "tmpfs", str(where)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a {SMALL_DISK} tmpfs here (needs root): {proc.stderr.strip()}")
    try:
        yield where
    finally:
        if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)


def free_bytes(where: Path) -> int:
    st = os.statvfs(where)
    return st.f_bavail * st.f_frsize


def fill(where: Path, leave: int) -> None:
    """Take all but ``leave`` bytes of the disk with a file of zeros."""
    with open(where / "filler", "wb") as fh:
        fh.write(b"\0" * max(0, free_bytes(where) - leave))


def error_lines(log: str) -> list[str]:
    return [line for line in log.splitlines() if "[ERROR]" in line]


def stopped_events(c: Collector) -> list[dict]:
    return [e for e in c.events() if e["event"] == "recording_stopped"]


def kept(reason: str) -> tuple[int, int]:
    """(messages, bytes) the reason says the file kept."""
    found = re.search(r"kept (\d+) messages up to t = \S+ \((\d+) bytes", reason)
    assert found, reason
    return int(found.group(1)), int(found.group(2))


def read_without_summary(path: Path) -> int:
    """Messages of a file with no summary, read by mcap's own reader to its end, every one decoded.

    In file order: there is no summary, and a time-ordered merge would look for it first.
    """
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    count = 0
    with open(path, "rb") as fh:
        reader = NonSeekingReader(fh, decoder_factories=[DecoderFactory()])
        try:
            for _, _, _, decoded in reader.iter_decoded_messages(log_time_order=False):
                assert decoded is not None
                count += 1
        except EndOfFile:   # the file ends after a whole chunk, where the summary would begin
            assert fh.tell() == path.stat().st_size
    return count


@pytest.mark.ros
def test_a_full_disk_stops_the_mcap_recording_and_the_simulation_goes_on(probe, start_node, small_disk, tmp_path):
    from std_srvs.srv import SetBool, Trigger
    from test_telemetry import _recover_and_read_back

    path = small_disk / "run.mcap"
    fill(small_disk, leave=150_000)     # a few seconds of recording at 100 Hz
    node = start_node({"record_mcap": str(path)})
    c = Collector(probe, {NS + "events", NS + "energy"})
    assert c.spin_until(lambda: stopped_events(c), 60.0), (c.events(), node.log())
    (stopped,) = stopped_events(c)
    assert str(path) in stopped["reason"] and "No space left on device" in stopped["reason"], stopped
    # the simulation and publishing go on: no blow-up, the energy still at ~100 Hz
    before = c.count(NS + "energy")
    c.spin_for(2.0)
    assert c.count(NS + "energy") - before > 60
    assert not [e for e in c.events() if e["event"] == "blow_up"], c.events()
    for paused in (True, False):
        assert call(probe, SetBool, NS + "pause", SetBool.Request(data=paused)).success
    reply = call(probe, Trigger, NS + "reset", Trigger.Request())
    assert reply.success, reply.message
    assert c.spin_until(lambda: any(e["event"] == "reset" for e in c.events()), 10.0)
    assert node.stop() == 0, node.log()
    log = node.log()
    assert "Traceback" not in log and "blew up" not in log, log
    (line,) = error_lines(log)
    assert str(path) in line and "No space left on device" in line, log
    # the file keeps every message up to its last whole chunk: mcap's own reader decodes each
    messages, size = kept(stopped["reason"])
    assert path.stat().st_size == size
    assert read_without_summary(path) == messages > 1000
    # chunks are closed every 0.5 s of wall time (real_time_factor 1: 0.5 s of simulation time)
    _recover_and_read_back(path, tmp_path, stopped["time"], max_loss=0.5 + 0.1)


@pytest.mark.ros
def test_a_full_disk_stops_the_rerun_recording_and_the_mcap_recording_goes_on(probe, start_node, small_disk,
                                                                               tmp_path):
    from test_telemetry import entity_columns, rerun_cli, rosbags_read

    rrd = small_disk / "live.rrd"
    mcap = tmp_path / "run.mcap"   # on the big disk
    fill(small_disk, leave=150_000)
    node = start_node({"rerun": f"save:{rrd}", "record_mcap": str(mcap)})
    c = Collector(probe, {NS + "events", NS + "energy"})
    assert c.spin_until(lambda: stopped_events(c), 60.0), (c.events(), node.log())
    (stopped,) = stopped_events(c)
    assert f"save:{rrd}" in stopped["reason"] and "No space left on device" in stopped["reason"], stopped
    before = c.count(NS + "energy")
    c.spin_for(2.0)
    assert c.count(NS + "energy") - before > 60
    assert node.stop() == 0, node.log()
    log = node.log()
    assert "Traceback" not in log and "blew up" not in log and "re_log_encoding" not in log, log
    (line,) = error_lines(log)
    assert str(rrd) in line and "No space left on device" in line, log
    # the .rrd is whole up to its last write: rerun reads it, and optimize gives it the footer verify wants
    found = re.search(r"kept its first (\d+) bytes", stopped["reason"])
    assert found and rrd.stat().st_size == int(found.group(1)) > 0, stopped
    whole = tmp_path / "whole.rrd"
    optimized = rerun_cli("rrd", "optimize", rrd, "-o", whole)
    assert optimized.returncode == 0, optimized.stderr
    assert rerun_cli("rrd", "verify", whole).returncode == 0
    assert {"/world/body", "/plots/energy/K_rot"} <= set(entity_columns(whole))
    # the MCAP recording went on to the end, with the event in it
    topics, _, _ = rosbags_read(mcap)
    recorded = [json.loads(m.data) for _, m in topics[NS + "events"]]
    assert [e["reason"] for e in recorded if e["event"] == "recording_stopped"] == [stopped["reason"]]
    assert max(t for t, _ in topics[NS + "pose"]) * 1e-9 > stopped["time"] + 1.0


@pytest.mark.ros
def test_recorder_node_on_a_full_disk_stops_recording_says_so_and_exits_0(probe, start_node, small_disk):
    from ros_support import spin_until

    path = small_disk / "rec.mcap"
    fill(small_disk, leave=150_000)
    sim = start_node({"real_time_factor": 1.0})
    recorder = start_node({"output": str(path)}, executable="recorder_node")
    assert spin_until(probe, lambda: "recording stopped" in recorder.log(), 60.0, probe.executor_for_test), \
        recorder.log()
    probe_wait = spin_until(probe, lambda: not recorder.alive(), 2.0, probe.executor_for_test)
    assert not probe_wait and sim.alive()      # both still up
    assert recorder.stop() == 0, recorder.log()
    log = recorder.log()
    assert "Traceback" not in log, log
    (line,) = error_lines(log)
    assert str(path) in line and "No space left on device" in line, log
    messages, size = kept(line)
    assert path.stat().st_size == size
    assert read_without_summary(path) == messages > 1000


def test_a_summary_with_no_room_leaves_the_file_whole_up_to_its_last_chunk(small_disk):
    from std_msgs.msg import String

    from quasirigid_sim.telemetry.mcap_writer import McapWriter

    path = small_disk / "x.mcap"
    writer = McapWriter(path, flush_interval=0.0)    # every message closes a chunk
    writer.add_channel("/x", "std_msgs/msg/String", "")
    for k in range(200):
        writer.write_message("/x", String(data=f"message {k}"), 0.01 * k)
    fill(small_disk, leave=0)
    with pytest.raises(OSError) as failure:
        writer.close()
    assert failure.value.errno == 28                 # ENOSPC: no room for the summary
    said = writer.abandon()
    assert said.startswith("kept 200 messages up to t = 1.99 ("), said
    assert path.stat().st_size == kept(said)[1]
    assert read_without_summary(path) == 200
    writer.write_message("/x", String(data="after"), 2.0)   # ignored, never raised
    assert path.stat().st_size == kept(said)[1]


@pytest.mark.ros
def test_a_disk_full_at_start_up_is_one_line_and_exit_2(start_node, small_disk):
    path = small_disk / "run.mcap"
    fill(small_disk, leave=0)
    node = start_node({"record_mcap": str(path)})
    node.proc.wait(30)
    assert node.proc.returncode == 2, node.log()
    log = node.log()
    assert len(log.strip().splitlines()) == 1 and "'record_mcap'" in log and "No space left on device" in log, log
    assert not path.exists()    # nothing left behind to refuse the next start


@pytest.mark.ros
def test_sigint_as_the_disk_fills_exits_0_with_the_file_whole(probe, start_node, small_disk):
    # the disk fills just before Ctrl-C: the summary written at close has no room (or the next chunk
    # had none, if it came first): either way one error line, exit 0, the file whole to its last chunk
    path = small_disk / "run.mcap"
    node = start_node({"record_mcap": str(path)})
    c = Collector(probe, {"/clock"})
    c.wait_matched()
    assert c.spin_until(lambda: c.clock()[-1] > 1.0, 20.0)
    fill(small_disk, leave=0)
    assert node.stop() == 0, node.log()
    log = node.log()
    assert "Traceback" not in log, log
    (line,) = error_lines(log)
    assert "No space left on device" in line, log
    messages, size = kept(line)
    assert path.stat().st_size == size
    assert read_without_summary(path) == messages > 500


@pytest.mark.ros
def test_both_recordings_on_one_full_disk_stop_each_once(probe, start_node, small_disk):
    rrd, mcap = small_disk / "live.rrd", small_disk / "run.mcap"
    fill(small_disk, leave=150_000)
    node = start_node({"rerun": f"save:{rrd}", "record_mcap": str(mcap)})
    c = Collector(probe, {NS + "events", NS + "energy"})
    assert c.spin_until(lambda: len(stopped_events(c)) == 2, 60.0), (c.events(), node.log())
    reasons = sorted(e["reason"] for e in stopped_events(c))
    assert reasons[0].startswith(f"record_mcap {mcap}: ") and reasons[1].startswith(f"rerun save:{rrd}: "), reasons
    before = c.count(NS + "energy")
    c.spin_for(2.0)
    assert c.count(NS + "energy") - before > 60 and len(stopped_events(c)) == 2
    assert node.stop() == 0, node.log()
    log = node.log()
    assert "Traceback" not in log and "blew up" not in log, log
    assert len(error_lines(log)) == 2, log
    assert read_without_summary(mcap) == kept(reasons[0])[0]
    assert f"kept its first {rrd.stat().st_size} bytes" in reasons[1]


@pytest.mark.slow
def test_replay_onto_a_full_disk_is_one_line_and_keeps_the_rrd_whole_to_its_last_write(small_disk, tmp_path):
    # rerun's own file writer raised "File-writer thread shut down prematurely" from flush(): a traceback
    import sys

    mcap = tmp_path / "e.mcap"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    run = [sys.executable, "-m", "quasirigid_sim.cli"]
    made = subprocess.run([*run, "run", "--t-end", "100", "--mcap", str(mcap), "--no-progress"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr
    rrd = small_disk / "e.rrd"
    proc = subprocess.run([*run, "replay", str(mcap), "--rrd", str(rrd)], env=env, capture_output=True, text=True,
                          timeout=120)
    ours = [line for line in proc.stderr.splitlines() if line.startswith("quasirigid-sim")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(ours) == 1 and "'rrd'" in ours[0] and "No space left on device" in ours[0], proc.stderr
    found = re.search(r"its first (\d+) bytes were kept", ours[0])
    assert found and int(found.group(1)) == rrd.stat().st_size > 100_000
