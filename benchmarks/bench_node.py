"""sim_node at 100 Hz: CPU share, inter-arrival jitter, largest real_time_factor; thread vs rclpy timer.

Starts sim_node as a subprocess (localhost discovery, a private domain) and
subscribes from this process. Prints measured numbers, side by side in one
run. Targets: < 10 % of one core and p99 jitter < 2 ms at 100 Hz, rtf 1.
The rclpy-timer comparison runs this script itself as the node
(``--rclpy-timer-node``: a SimNode subclass stepped by an rclpy timer).

    .venv/bin/python benchmarks/bench_node.py [--seconds 10] [--record]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(30 + os.getpid() % 60))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="bench-ros-log-"))

import numpy as np  # noqa: E402
import psutil  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import Quaternion  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from quasirigid_sim.nodes.sim_node import SimNode  # noqa: E402
from quasirigid_sim.ros.lifecycle import run_node  # noqa: E402

VENV_BIN = Path(sys.executable).parent
TIMER_NODE = "--rclpy-timer-node"


class TimerSteppedSimNode(SimNode):
    """sim_node stepped by an rclpy timer instead of its own thread (for the comparison only)."""

    def start_stepping(self) -> None:
        self._timer = self.create_timer(1.0 / self.get_parameter("publish_rate").value, self.guarded_tick)

    def stop_stepping(self) -> None:
        self._timer.cancel()


class Probe:
    def __init__(self) -> None:
        self.node = rclpy.create_node("bench_probe")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.arrivals: list[float] = []
        self.clock: list[tuple[float, float]] = []
        self.node.create_subscription(Quaternion, "/quasirigid_sim/orientation",
                                      lambda m: self.arrivals.append(time.perf_counter()), qos)
        self.node.create_subscription(
            Clock, "/clock",
            lambda m: self.clock.append((time.perf_counter(), m.clock.sec + 1e-9 * m.clock.nanosec)), qos)

    def spin(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_for_data(self, timeout: float = 15.0) -> None:
        end = time.perf_counter() + timeout
        while not self.arrivals and time.perf_counter() < end:
            self.executor.spin_once(timeout_sec=0.05)
        if not self.arrivals:
            raise RuntimeError("no data from sim_node")

    def set(self, name: str, value: float) -> None:
        client = AsyncParameterClient(self.node, "quasirigid_sim")
        client.wait_for_services(timeout_sec=10.0)
        future = client.set_parameters([Parameter(name, value=value)])
        end = time.perf_counter() + 10
        while not future.done() and time.perf_counter() < end:
            self.executor.spin_once(timeout_sec=0.05)
        result = future.result().results[0]
        if not result.successful:
            raise RuntimeError(result.reason)


def start(extra: list[str], stepping: str = "thread") -> subprocess.Popen:
    node = [str(VENV_BIN / "sim_node")] if stepping == "thread" else [sys.executable, __file__, TIMER_NODE]
    cmd = [*node, "--ros-args", "-p", "publish_rate:=100.0", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def measure(probe: Probe, proc: psutil.Process, seconds: float) -> dict[str, float]:
    probe.arrivals.clear()
    probe.clock.clear()
    cpu0 = proc.cpu_times()
    w0 = time.perf_counter()
    probe.spin(seconds)
    w1 = time.perf_counter()
    cpu1 = proc.cpu_times()
    cpu = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / (w1 - w0)
    gaps = np.diff(probe.arrivals) * 1e3
    (cw0, cs0), (cw1, cs1) = probe.clock[0], probe.clock[-1]
    return {
        "cpu": 100 * cpu,
        "rate": len(probe.arrivals) / (w1 - w0),
        "p50": float(np.percentile(gaps, 50)),
        "p99": float(np.percentile(gaps, 99)),
        "jitter_p99": float(np.percentile(np.abs(gaps - 10.0), 99)),
        "rtf": (cs1 - cs0) / (cw1 - cw0),
    }


def run(label: str, extra: list[str], seconds: float, probe: Probe, stepping: str = "thread") -> dict[str, float]:
    node = start(extra, stepping)
    try:
        probe.wait_for_data()
        probe.spin(1.0)  # let discovery and the first samples settle
        m = measure(probe, psutil.Process(node.pid), seconds)
        print(f"{label:<28} CPU {m['cpu']:5.1f} % of one core | rate {m['rate']:6.1f} Hz | "
              f"inter-arrival p50 {m['p50']:6.3f} ms p99 {m['p99']:6.3f} ms | "
              f"jitter p99 {m['jitter_p99']:5.3f} ms | sim/wall {m['rtf']:.3f}")
        return m
    finally:
        node.send_signal(2)
        node.wait(15)


def largest_rtf(probe: Probe, seconds: float) -> float:
    node = start([])
    best = 0.0
    try:
        probe.wait_for_data()
        for rtf in (1.0, 10.0, 100.0, 1000.0, 3000.0, 10000.0, 30000.0, 100000.0, 300000.0, 1e6):
            probe.set("real_time_factor", rtf)
            probe.spin(0.5)
            m = measure(probe, psutil.Process(node.pid), seconds)
            ok = m["rate"] >= 95.0 and m["rtf"] >= 0.95 * rtf
            print(f"  real_time_factor {rtf:7g}: rate {m['rate']:6.1f} Hz, sim/wall {m['rtf']:9.1f}, "
                  f"CPU {m['cpu']:5.1f} % -> {'sustained' if ok else 'NOT sustained'}")
            if not ok:
                break
            best = rtf
    finally:
        node.send_signal(2)
        node.wait(15)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--record", action="store_true", help="also measure with record_mcap on")
    args = parser.parse_args()
    rclpy.init()
    probe = Probe()
    print(f"sim_node, 100 Hz, real_time_factor 1, {args.seconds:g} s windows "
          f"(ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, localhost discovery):")
    base = run("recording off", [], args.seconds, probe)
    timer = run("rclpy timer instead (compare)", [], args.seconds, probe, stepping="rclpy_timer")
    print(f"stepping thread vs rclpy timer: CPU {base['cpu']:.1f} % vs {timer['cpu']:.1f} %, "
          f"jitter p99 {base['jitter_p99']:.2f} ms vs {timer['jitter_p99']:.2f} ms")
    if args.record:
        with tempfile.TemporaryDirectory() as tmp:
            rec = run("recording on (record_mcap)", ["-p", f"record_mcap:={tmp}/bench.mcap"],
                      args.seconds, probe)
        print(f"CPU with recording / without: {rec['cpu'] / base['cpu']:.2f}")
    print(f"targets: CPU < 10 % -> {'met' if base['cpu'] < 10 else 'MISSED'}; "
          f"p99 jitter < 2 ms -> {'met' if base['jitter_p99'] < 2 else 'MISSED'}")
    print("largest real_time_factor sustained at 100 Hz (rate ≥ 95 Hz and sim/wall ≥ 95 % of the factor):")
    best = largest_rtf(probe, min(args.seconds, 3.0))
    print(f"largest sustained real_time_factor: {best:g}")
    probe.node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    if sys.argv[1:2] == [TIMER_NODE]:
        sys.exit(run_node(TimerSteppedSimNode, "sim_node", [sys.argv[0], *sys.argv[2:]]))
    main()
