"""MCAP files in the ROS 2 profile, as rosbag2 writes them.

Schemas ``ros2msg`` (installed .msg files, rosbag2's concatenation), messages
CDR (``rclpy.serialization``), channel metadata ``offered_qos_profiles``,
zstd chunks, log and publish time = simulation time in nanoseconds.

Crash safety: the current chunk is closed and written out at least every
``flush_interval`` seconds of wall time (not only when it is full), so a
SIGKILLed writer leaves a file an MCAP reader decodes up to the last flush;
:meth:`McapWriter.close` (SIGINT/SIGTERM paths) writes the summary and index.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message

from ..core.outputs import open_output
from .schemas import schema_text

#: rosbag2's "infinite" duration in offered_qos_profiles
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
LIBRARY = "quasirigid_sim"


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


class McapWriter:
    """Writes ROS 2 messages to one MCAP file; thread-safe."""

    def __init__(self, path: str | Path, flush_interval: float = 0.5, chunk_size: int = 1024 * 1024,
                 overwrite: bool = False, name: str = "mcap") -> None:
        self.path = Path(path)
        self._stream = open_output(name, self.path, overwrite)   # ParameterError names ``name``
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()
        self.message_count = 0
        self.closed = False

    def add_channel(self, topic: str, type_name: str, qos: list[QoSProfile] | str) -> None:
        """Register ``topic`` of ``pkg/msg/Type`` with its offered QoS profiles."""
        with self._lock:
            if topic in self._channels:
                return
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding="ros2msg", data=schema_text(type_name).encode())
            metadata = {"offered_qos_profiles": qos if isinstance(qos, str) else qos_yaml(qos)}
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata)
            self._sequence[topic] = 0

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message of a registered topic."""
        with self._lock:
            if self.closed:
                return
            seq = self._sequence[topic]
            self._sequence[topic] = seq + 1
            self._writer.add_message(channel_id=self._channels[topic], log_time=log_time_ns, data=data,
                                     publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                                     sequence=seq)
            self.message_count += 1
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                self._writer.flush()   # closes the chunk: readable even after SIGKILL
                self._last_flush = now

    def write_message(self, topic: str, msg: Any, t: float) -> None:
        """Serialize and append a message at simulation time ``t`` (seconds)."""
        self.write_serialized(topic, serialize_message(msg), int(round(t * 1e9)))

    def close(self) -> None:
        """Write the summary and index and close the file (idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._writer.finish()
            self._stream.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
