"""``recorder_node``: record topics of any running graph to MCAP (no rosbag2 needed).

Types are discovered from the graph, subscriptions take the publishers' QoS
(reliability, durability), messages are written serialized as they arrive
(no decode), and the file is the same format as ``sim_node``'s own
recording: ros2 profile, ros2msg schemas, CDR, ``offered_qos_profiles``,
zstd chunks flushed by time. Log time is the node's clock: simulation time
when ``use_sim_time`` is true (the default here), so a recording of
``sim_node`` lines up with its own.

    recorder_node --ros-args -p output:=run.mcap [-p topics:="['/quasirigid_sim/pose']"]

Parameters: ``output`` (path; an existing file is refused unless ``overwrite:=true``), ``topics`` (names; unset = every topic under
``/quasirigid_sim`` plus ``/clock``; topics that appear later are picked up
as they are discovered).

A failed write (a full disk) stops the recording, not the node: one error line, the file cut
back to its last whole chunk (``quasirigid-sim recover`` makes it whole), and the node stays
up, recording nothing, until Ctrl-C / SIGTERM (exit 0).
"""

from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..ros.lifecycle import run_node
from ..telemetry.mcap_read import message_class
from ..telemetry.mcap_writer import McapWriter, qos_yaml
from ..telemetry.sink import failure_text

DEFAULT_PREFIX = "/quasirigid_sim/"


class RecorderNode(Node):
    """Subscribes to discovered topics and writes them to one MCAP file."""

    def __init__(self, argv: list[str] | None = None) -> None:
        # simulation time by default; `-p use_sim_time:=false` keeps wall time
        user_set = any("use_sim_time" in a for a in (argv if argv is not None else sys.argv))
        overrides = [] if user_set else [Parameter("use_sim_time", value=True)]
        super().__init__("recorder", parameter_overrides=overrides)
        self.declare_parameter("output", "recording.mcap",
                               ParameterDescriptor(description="MCAP file to write", read_only=True))
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description="topics to record; unset = every /quasirigid_sim/* topic and /clock",
            read_only=True))
        self.declare_parameter("overwrite", False, ParameterDescriptor(
            description="replace an existing output file (default false: refuse it, exit 2)", read_only=True))
        output = self.get_parameter("output").value
        try:
            requested = self.get_parameter("topics").value
        except ParameterUninitializedException:
            requested = None
        self._requested = list(requested) if requested else None
        self._writer = McapWriter(output, overwrite=bool(self.get_parameter("overwrite").value), name="output")
        self._recorded: dict[str, Any] = {}
        # discovery runs on wall time: with use_sim_time the node clock waits for /clock
        self._discover_timer = self.create_timer(0.2, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording to {output}")

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._writer.message_count

    def _wanted(self, topic: str) -> bool:
        if self._requested is not None:
            return topic in self._requested
        return topic.startswith(DEFAULT_PREFIX) or topic == "/clock"

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not self._wanted(topic) or not types:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            self._subscribe(topic, types[0], [i.qos_profile for i in infos])
        if self._requested is not None and all(t in self._recorded for t in self._requested):
            self._discover_timer.cancel()

    def _subscribe(self, topic: str, type_name: str, offered: list[QoSProfile]) -> None:
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        transient = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
        )
        self._writer.add_channel(topic, type_name, qos_yaml(offered))
        self._recorded[topic] = self.create_subscription(
            message_class(type_name), topic, lambda data, t=topic: self._record(t, data), qos, raw=True)
        self.get_logger().info(f"recording {topic} [{type_name}]")

    def _record(self, topic: str, data: bytes) -> None:
        if self._writer.closed:
            return
        try:
            self._writer.write_serialized(topic, data, self.get_clock().now().nanoseconds)
        except Exception as err:
            self._stopped(err)

    def _stopped(self, err: Exception, running: bool = True) -> None:
        self._discover_timer.cancel()
        self.get_logger().error(f"recording stopped: {self._writer.target}: {failure_text(err)}; "
                                f"{self._writer.abandon()}" + ("; recording nothing until Ctrl-C" if running else ""))

    def close(self) -> None:
        """Finish the MCAP file (summary and index); a failure is logged, never raised."""
        if self._writer.closed:
            return
        try:
            self._writer.close()
        except Exception as err:
            self._stopped(err, running=False)


def main(args: list[str] | None = None) -> int:
    """Entry point; exit 0 on Ctrl-C / SIGTERM with a complete file."""
    return run_node(lambda: RecorderNode(args), "recorder_node", args)


if __name__ == "__main__":
    sys.exit(main())
