"""MCAP files in the ROS 2 profile, as rosbag2 writes them.

Schemas ``ros2msg`` (installed .msg files, rosbag2's concatenation), messages
CDR (``rclpy.serialization``), channel metadata ``offered_qos_profiles``,
zstd chunks, log and publish time = simulation time in nanoseconds.

Crash safety: the current chunk is closed and written out at least every
``flush_interval`` seconds of wall time (not only when it is full), so a
SIGKILLed writer leaves a file an MCAP reader decodes up to the last flush;
:meth:`McapWriter.close` (SIGINT/SIGTERM paths) writes rosbag2's ``rosbag2`` metadata record
(``serialized_metadata``: the bag's metadata YAML, so ``ros2 bag info`` shows the distro and
the per-topic counts), then the summary and index.

A failed write (a full disk) stops the file, not its writer's caller for good: the file is
cut back to the end of its last whole chunk (:class:`~quasirigid_sim.telemetry.sink.WholeFile`),
the error goes to the caller once, and later writes are ignored. Such a file is what a SIGKILL
leaves (no summary: there is no room for one): `quasirigid-sim replay` reads it and
`quasirigid-sim recover` makes it whole.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message

from ..core.parameters import ParameterError
from ..ros.messages import stamp_ns
from .records import BagTopic
from .schemas import schema_text
from .sink import WholeFile

#: rosbag2's "infinite" duration in offered_qos_profiles
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
LIBRARY = "quasirigid_sim"
#: the rosbag2 metadata record (name "rosbag2", key "serialized_metadata") jazzy's `ros2 bag info` reads
BAG_METADATA_VERSION = 9
ROS_DISTRO = "jazzy"


def _duration_yaml(d: Any) -> dict[str, int]:
    ns = getattr(d, "nanoseconds", 0)
    if not ns:
        return dict(_INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_yaml(profiles: list[QoSProfile]) -> str:
    """``offered_qos_profiles`` metadata: rosbag2's YAML list of QoS profiles."""
    lines = []
    for q in profiles:
        lines += [
            f"- history: {q.history.name.lower()}",
            f"  depth: {q.depth}",
            f"  reliability: {q.reliability.name.lower()}",
            f"  durability: {q.durability.name.lower()}",
        ]
        for key, value in (("deadline", q.deadline), ("lifespan", q.lifespan),
                           ("liveliness_lease_duration", q.liveliness_lease_duration)):
            d = _duration_yaml(value)
            if key == "liveliness_lease_duration":
                lines.append(f"  liveliness: {q.liveliness.name.lower()}")
            lines += [f"  {key}:", f"    sec: {d['sec']}", f"    nsec: {d['nsec']}"]
        lines.append(f"  avoid_ros_namespace_conventions: {str(q.avoid_ros_namespace_conventions).lower()}")
    return "\n".join(lines)


def bag_metadata(file_name: str, topics: list[BagTopic], start: int, end: int) -> str:
    """rosbag2's BagMetadata YAML (version 9, as jazzy's mcap storage writes it); times in ns."""
    import yaml

    count = sum(t.message_count for t in topics)
    info = {
        "version": BAG_METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": yaml.safe_load(t.offered_qos) or [],
                                "type_description_hash": ""},
             "message_count": t.message_count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": end - start}, "message_count": count}],
        "custom_data": None,
        "ros_distro": ROS_DISTRO,
    }
    return yaml.safe_dump(info, default_flow_style=False, sort_keys=False).strip()


class McapWriter:
    """Writes ROS 2 messages to one MCAP file; thread-safe."""

    def __init__(self, path: str | Path, flush_interval: float = 0.5, chunk_size: int = 1024 * 1024,
                 overwrite: bool = False, name: str = "mcap") -> None:
        self.path = Path(path)
        self.target = f"{name} {path}"
        self._file = WholeFile(name, self.path, overwrite)   # ParameterError names ``name``
        # the data-section CRC also covers the metadata records (the run's parameters): a flipped digit is caught
        self._writer = Writer(self._file.stream, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile="ros2", library=LIBRARY)
        try:   # a disk already full is a refused start, like an unwritable path
            self._file.commit()
        except OSError as err:
            self._file.abandon()
            self.path.unlink(missing_ok=True)
            raise ParameterError(name, str(path), f"a writable path ({err.strerror})") from None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._topics: dict[str, tuple[str, str]] = {}     # topic → (type, offered QoS YAML)
        self._times: list[int] = []                       # first and last log time
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()
        self.message_count = 0
        self.closed = False
        self._kept = (0, 0)   # messages and last log time (ns) up to the last whole chunk on disk

    def add_channel(self, topic: str, type_name: str, qos: list[QoSProfile] | str) -> None:
        """Register ``topic`` of ``pkg/msg/Type`` with its offered QoS profiles."""
        with self._lock:
            if topic in self._channels:
                return
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding="ros2msg", data=schema_text(type_name).encode())
            metadata = {"offered_qos_profiles": qos if isinstance(qos, str) else qos_yaml(qos)}
            self._topics[topic] = (type_name, metadata["offered_qos_profiles"])
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata)
            self._sequence[topic] = 0

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record (string → string), e.g. the run's parameters."""
        with self._lock:
            self._writer.add_metadata(name, values)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message of a registered topic."""
        with self._lock:
            if self.closed:
                return
            try:
                self._add_locked(topic, data, log_time_ns, publish_time_ns)
            except Exception:
                self._abandon_locked()
                raise

    def _add_locked(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None) -> None:
        seq = self._sequence[topic]
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel_id=self._channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                                 sequence=seq)
        self.message_count += 1
        if not self._times:
            self._times = [log_time_ns, log_time_ns]
        else:
            self._times[0] = min(self._times[0], log_time_ns)
            self._times[1] = max(self._times[1], log_time_ns)
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval:
            self._writer.flush()   # closes the chunk: readable even after SIGKILL
            self._file.commit()
            self._kept = (self.message_count, self._times[1])
            self._last_flush = now

    def write_message(self, topic: str, msg: Any, t: float) -> None:
        """Serialize and append a message at simulation time ``t`` (seconds)."""
        self.write_serialized(topic, serialize_message(msg), stamp_ns(t))

    def close(self) -> None:
        """Write the summary and index and close the file (idempotent)."""
        with self._lock:
            if self.closed:
                return
            try:
                self._writer.add_metadata("rosbag2", {"serialized_metadata": self._bag_metadata()})
                self._writer.finish()
                self._file.close()
            except Exception:
                self._abandon_locked()
                raise
            self.closed = True
            self._kept = (self.message_count, self._times[1] if self._times else 0)

    def abandon(self) -> str:
        """Stop after a failure: the file cut back to its last whole chunk; what it kept, in words."""
        with self._lock:
            if not self.closed:
                self._abandon_locked()
            messages, last_ns = self._kept
            if self._file.abandoned:
                return (f"kept {messages} messages up to t = {last_ns * 1e-9:.6g} ({self._file.committed} bytes, "
                        "no summary: `quasirigid-sim replay` reads it, `quasirigid-sim recover` makes it whole)")
            return f"complete with {messages} messages"

    def _abandon_locked(self) -> None:
        self.closed = True
        self._file.abandon()

    def _bag_metadata(self) -> str:
        start, end = self._times or [0, 0]
        topics = [BagTopic(topic, type_name, qos, self._sequence[topic])
                  for topic, (type_name, qos) in self._topics.items()]
        return bag_metadata(self.path.name, topics, start, end)

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
