"""Telemetry: MCAP writer throughput, node CPU with recording on vs off, replay time.

Targets: ≥ 20 000 messages/s into MCAP; replay of a 300-time-unit recording
< 5 s. Prints measured numbers side by side in one run.

    .venv/bin/python benchmarks/bench_telemetry.py [--seconds 8]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RERUN_ANALYTICS", "0")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rclpy.serialization import serialize_message  # noqa: E402

from quasirigid_sim import SimParameters, simulate  # noqa: E402
from quasirigid_sim.ros import messages  # noqa: E402
from quasirigid_sim.telemetry.recording import TopicRecorder, write_trajectory  # noqa: E402
from quasirigid_sim.telemetry.replay import replay  # noqa: E402


def writer_throughput(tmp: Path) -> None:
    traj = simulate(SimParameters(), 60.0, 0.01).trajectory
    builder = messages.MessageBuilder()
    frames = []
    for i in range(len(traj)):
        sample = messages.Sample.from_trajectory(traj, i)
        frames.append([(name, serialize_message(msg)) for name, msg in builder.build(sample).items()])
    n = sum(len(f) for f in frames)
    rec = TopicRecorder(tmp / "raw.mcap")
    t0 = time.perf_counter()
    for i, frame in enumerate(frames):
        for name, data in frame:
            rec.writer.write_serialized(rec.resolved[name], data, int(i * 1e7))
    rec.close()
    raw_rate = n / (time.perf_counter() - t0)
    rec = TopicRecorder(tmp / "msgs.mcap")
    sample_msgs = []
    for i in range(0, len(traj)):
        sample_msgs.append(builder.build(messages.Sample.from_trajectory(traj, i)))
        if len(sample_msgs) >= 2000:
            break
    t0 = time.perf_counter()
    count = 0
    for i, built in enumerate(sample_msgs):
        for name, msg in built.items():
            rec.write(name, msg, i * 0.01)
            count += 1
    rec.close()
    msg_rate = count / (time.perf_counter() - t0)
    print("MCAP writer throughput (zstd chunks, flushed every 0.5 s):")
    print(f"  serialized messages (recorder_node's path): {raw_rate:9.0f} messages/s ({n} messages)")
    print(f"  ROS messages, serialize + write (sim_node's record_mcap path): {msg_rate:9.0f} messages/s")
    print(f"  target ≥ 20 000 messages/s -> {'met' if min(raw_rate, msg_rate) >= 20000 else 'MISSED'}")


def replay_time(tmp: Path) -> None:
    traj = simulate(SimParameters(), 300.0, 0.01).trajectory
    path = tmp / "case_e_300.mcap"
    t0 = time.perf_counter()
    count = write_trajectory(path, traj, [])
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    replay(path, rrd=tmp / "case_e_300.rrd")
    t_replay = time.perf_counter() - t0
    print(f"\nreplay of a 300-time-unit recording ({len(traj)} ticks at 100 Hz of sim time, {count} messages, "
          f"{path.stat().st_size / 1e6:.1f} MB; written offline in {t_write:.2f} s):")
    print(f"  MCAP -> .rrd with blueprint: {t_replay:.2f} s   (target < 5 s -> {'met' if t_replay < 5 else 'MISSED'})")


def node_cpu(seconds: float) -> None:
    import bench_node
    import rclpy

    rclpy.init()
    probe = bench_node.Probe()
    print(f"\nsim_node at 100 Hz, real_time_factor 1, {seconds:g} s windows:")
    off = bench_node.run("recording off", [], seconds, probe)
    with tempfile.TemporaryDirectory() as tmp:
        on = bench_node.run("recording on (record_mcap)", ["-p", f"record_mcap:={tmp}/bench.mcap"], seconds, probe)
    print(f"  CPU with recording / without: {on['cpu'] / off['cpu']:.2f}; simulation rate with recording "
          f"{on['rate']:.1f} Hz and sim/wall {on['rtf']:.3f} (without: {off['rate']:.1f} Hz, {off['rtf']:.3f})")
    probe.node.destroy_node()
    rclpy.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        writer_throughput(Path(tmp))
        replay_time(Path(tmp))
    node_cpu(args.seconds)


if __name__ == "__main__":
    main()
