"""Reading recordings back: complete files, files cut short by a crash, and recovery.

:class:`McapScan` reads an MCAP file record by record, front to back, so a
file without its summary (a SIGKILLed writer) is read up to its last complete
record; it says how much it salvaged. :func:`read_run` turns a recording of
the node's topics into :class:`RunData`, keeping the runs between ``~/reset``
calls apart; :func:`recover` writes what a scan salvaged into a complete file
(summary, statistics, chunk indexes, and rosbag2's metadata record if it is
missing), as ``mcap recover`` / ``ros2 bag reindex`` would.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..core.analysis import EventKind
from ..core.parameters import ParameterError, mass_of_box
from ..ros import messages
from .records import PARAMETERS_METADATA, BagTopic, RecordedEvent, RunData

#: the node's topics a run is read back from (relative names, from the topic table)
READ_TOPICS = tuple(t.name for t in (messages.POSE, messages.PRINCIPAL_MOMENTS, messages.INERTIA,
                                     messages.ENERGY, messages.EVENTS, messages.MARKERS))
ARRAY_TOPICS = (messages.PRINCIPAL_MOMENTS.name, messages.INERTIA.name, messages.ENERGY.name)

NOT_MCAP = "an MCAP file (ROS 2 profile, CDR messages)"


class McapScan:
    """Every complete record of an MCAP file, front to back; tolerant of a cut-off tail."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.header: Any = None
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: list[Any] = []
        self.messages = 0
        self.last_log_time: int | None = None
        self.complete = False       # the footer was reached
        self.stopped = ""           # why reading stopped early

    def iter_messages(self) -> Iterator[tuple[Any, Any, Any]]:
        """(schema or None, channel, message) of every complete message, in file order."""
        from mcap import records
        from mcap.stream_reader import StreamReader

        try:
            fh = open(self.path, "rb")
        except OSError as err:
            raise ParameterError("mcap", str(self.path), f"a readable file ({err.strerror})") from None
        with fh:
            stream = iter(StreamReader(fh, skip_magic=False).records)
            while True:
                try:
                    record = next(stream)
                except StopIteration:
                    break
                except Exception as err:   # a cut-off or corrupt tail: keep what came before
                    if self.header is None:
                        raise ParameterError("mcap", str(self.path), NOT_MCAP) from None
                    self.stopped = f"{type(err).__name__}: {err}".rstrip(": ")
                    break
                if isinstance(record, records.Header):
                    self.header = record
                elif isinstance(record, records.Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, records.Channel):
                    self.channels[record.id] = record
                elif isinstance(record, records.Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is None:
                        continue
                    self.messages += 1
                    self.last_log_time = max(self.last_log_time or 0, record.log_time)
                    yield self.schemas.get(channel.schema_id), channel, record
                elif isinstance(record, records.Metadata):
                    self.metadata.append(record)
                elif isinstance(record, records.Footer):
                    self.complete = True
        if self.header is None:
            raise ParameterError("mcap", str(self.path), NOT_MCAP)

    def salvage_text(self) -> str:
        """One line: complete, or how much of a cut-off file was read."""
        if self.complete:
            return f"{self.messages} messages (complete file)"
        last = "-" if self.last_log_time is None else f"{self.last_log_time * 1e-9:.3f}"
        return (f"salvaged {self.messages} messages up to log time {last} s from a file without its "
                f"summary (cut off: {self.stopped or 'no footer'})")


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``."""
    import importlib

    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _parameters(scan: McapScan) -> dict[str, Any] | None:
    for record in scan.metadata:
        if record.name == PARAMETERS_METADATA and "parameters" in record.metadata:
            return json.loads(record.metadata["parameters"])
    return None


class _RunCollector:
    """The node's topics of a scan, keyed by (run, log time); a run ends where the pose stamps go back
    or a ``reset`` event comes."""

    def __init__(self) -> None:
        self.series: dict[str, dict[tuple[int, int], Any]] = {name: {} for name in READ_TOPICS}
        self.events: list[tuple[int, int, Any]] = []   # (run, log time, Event)
        self.marker_geometry: tuple | None = None      # ((run, log time), box scale, tip of the S arrow)
        self._run, self._last_pose, self._reset_pending = 0, None, False

    def add(self, schema: Any, channel: Any, message: Any) -> None:
        """Take one message if it is one of ours (foreign channels and undecodable messages are skipped)."""
        name = "~/" + channel.topic.rsplit("/", 1)[-1]   # the relative name, whatever the namespace
        if name not in self.series or schema is None or channel.message_encoding != "cdr" \
                or schema.encoding != "ros2msg":
            return   # foreign channels (JSON, schemaless, other types) are not ours
        try:
            self._add(name, schema, message)
        except Exception:   # a message that does not decode as its type: skip it, keep the rest
            return

    def _add(self, name: str, schema: Any, message: Any) -> None:
        from rclpy.serialization import deserialize_message

        from .cdr import read_float64_multiarray, read_pose_stamped

        key = (self._run, message.log_time)
        if name == messages.POSE.name:
            if self._reset_pending or (self._last_pose is not None and message.log_time < self._last_pose):
                self._run += 1
                self._reset_pending = False
                key = (self._run, message.log_time)
            self._last_pose = message.log_time
            _, (_, _, _, qx, qy, qz, qw) = read_pose_stamped(message.data)
            self.series[name][key] = (qw, qx, qy, qz)
        elif name in ARRAY_TOPICS:
            self.series[name][key] = read_float64_multiarray(message.data)
        elif name == messages.EVENTS.name:
            event = messages.event_from_message(deserialize_message(message.data, message_class(schema.name)))
            if event.kind == EventKind.RESET:
                self._reset_pending = True
            self.events.append((self._run + (1 if self._reset_pending else 0), message.log_time, event))
        elif name == messages.MARKERS.name and self.marker_geometry is None:
            msg = deserialize_message(message.data, message_class(schema.name))
            if len(msg.markers) > 4:
                self.marker_geometry = (key, msg.markers[0].scale, msg.markers[4].points[1])


def _body(params: dict[str, Any] | None, collected: _RunCollector) -> tuple[np.ndarray, float]:
    """Ŝ and the mass: from the parameters metadata, else from the marker geometry, else (ẑ, 1)."""
    if params is not None:
        s = np.array(params["angular_momentum"], dtype=float)
        return s / np.linalg.norm(s), float(params["mass"])
    if collected.marker_geometry is None:
        return np.array([0.0, 0.0, 1.0]), 1.0
    key, scale, tip = collected.marker_geometry   # older recordings and recorder_node
    v = np.array([tip.x, tip.y, tip.z])
    moments = collected.series[messages.PRINCIPAL_MOMENTS.name]
    mass = mass_of_box(np.asarray(moments[key]), [scale.x, scale.y, scale.z]) if key in moments else 1.0
    return v / np.linalg.norm(v), mass


def _run_offsets(keys: list[tuple[int, int]]) -> tuple[np.ndarray, dict[int, float]]:
    """The timeline of the ticks ``keys`` and each run's offset: runs one after the other, each
    from the end of the previous one."""
    runs = np.array([k[0] for k in keys])
    stamps = np.array([k[1] for k in keys]) * 1e-9
    offset = {}
    start = 0.0
    for r in np.unique(runs):
        st = stamps[runs == r]
        offset[int(r)] = start - st[0]
        start += st[-1] - st[0] + (st[1] - st[0] if st.size > 1 else 0.0)
    return stamps + np.array([offset[int(r)] for r in runs]), offset


def read_run(path: str | Path) -> tuple[RunData, McapScan]:
    """The ticks of a recording of the node's topics (node, CLI or recorder_node) and its scan.

    Ticks are matched across topics by log time within a run; a run ends
    where the pose stamps go back (or a ``reset`` event comes), so runs
    between ``~/reset`` calls stay apart and follow each other on the timeline.
    """
    collected = _RunCollector()
    scan = McapScan(path)
    for schema, channel, message in scan.iter_messages():
        collected.add(schema, channel, message)
    pose, moments, inertia, energy = (collected.series[t.name] for t in (
        messages.POSE, messages.PRINCIPAL_MOMENTS, messages.INERTIA, messages.ENERGY))
    keys = sorted(set(pose) & set(moments) & set(inertia) & set(energy))
    if not keys:
        raise ParameterError("mcap", str(path), "a recording of sim_node's topics (pose, principal_moments, "
                             "inertia and energy at matching times); " + scan.salvage_text())
    s_hat, mass = _body(_parameters(scan), collected)
    timeline, offset = _run_offsets(keys)
    placed = sorted((RecordedEvent(t * 1e-9 + offset.get(r, 0.0), e, r) for r, t, e in collected.events),
                    key=lambda e: (e.t, e.run))
    data = RunData(
        t=timeline,
        quaternion=np.array([pose[k] for k in keys]),
        moments=np.array([moments[k] for k in keys]),
        inertia=np.array([inertia[k] for k in keys]),
        energies=np.array([energy[k] for k in keys]),
        s_hat=s_hat, mass=mass, events=placed,
    )
    return data, scan


def recover(source: str | Path, target: str | Path, overwrite: bool = False) -> McapScan:
    """Write every complete record of ``source`` into a complete MCAP file ``target``.

    Schemas, channels (with their metadata), messages and metadata records are
    kept as they were; the new file has a summary, statistics and chunk indexes.
    """
    from mcap.writer import CompressionType, Writer

    from ..core.outputs import open_output

    scan = McapScan(source)
    salvaged = list(scan.iter_messages())   # raises ParameterError for a file that is not MCAP
    with open_output("out", target, overwrite) as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile=scan.header.profile, library=scan.header.library or "quasirigid_sim recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in scan.schemas.items()}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
            for cid, c in scan.channels.items()}
        for _, channel, message in salvaged:
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        for record in scan.metadata:
            writer.add_metadata(record.name, record.metadata)
        if scan.header.profile == "ros2" and not any(r.name == "rosbag2" for r in scan.metadata):
            writer.add_metadata("rosbag2", {"serialized_metadata": _bag_metadata(scan, salvaged, Path(target))})
        writer.finish()
    return scan


def _bag_metadata(scan: McapScan, salvaged: list, target: Path) -> str:
    """rosbag2's metadata YAML for the salvaged messages (a killed writer never wrote it)."""
    from .mcap_writer import bag_metadata

    counts: dict[int, int] = {}
    for _, channel, _ in salvaged:
        counts[channel.id] = counts.get(channel.id, 0) + 1
    times = [m.log_time for _, _, m in salvaged] or [0]
    topics = [BagTopic(c.topic, scan.schemas[c.schema_id].name if c.schema_id in scan.schemas else "",
                       c.metadata.get("offered_qos_profiles", ""), counts.get(cid, 0))
              for cid, c in scan.channels.items()]
    return bag_metadata(target.name, topics, min(times), max(times))
