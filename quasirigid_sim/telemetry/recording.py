"""Recording the node's topic table to MCAP, live (node) or offline (CLI)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..core.analysis import Event
from ..core.parameters import SimParameters
from ..core.trajectory import Trajectory
from ..ros import messages
from .mcap_writer import McapWriter
from .records import PARAMETERS_METADATA

DEFAULT_NAMESPACE = "/quasirigid_sim"


def default_resolution(namespace: str = DEFAULT_NAMESPACE) -> dict[str, str]:
    """Resolved names of the topic table for a node called ``namespace``."""
    return {t.name: t.name.replace("~", namespace, 1) if t.name.startswith("~") else t.name
            for t in messages.TOPICS}


class TopicRecorder:
    """A node sink: every published message of the topic table into MCAP."""

    def __init__(self, path: str | Path, resolved: dict[str, str] | None = None, overwrite: bool = False,
                 name: str = "mcap", params: SimParameters | None = None) -> None:
        self.resolved = resolved or default_resolution()
        self.writer = McapWriter(path, overwrite=overwrite, name=name)
        self.target = self.writer.target
        if params is not None:   # replay reads mass and S from here
            self.writer.add_metadata(PARAMETERS_METADATA, {"parameters": json.dumps(params.as_mapping())})
        for topic in messages.TOPICS:
            self.writer.add_channel(self.resolved[topic.name], topic.type_name, [topic.qos])

    def write(self, name: str, msg: Any, t: float) -> None:
        """Record ``msg`` published on ``name`` (relative name) at simulation time ``t``."""
        self.writer.write_message(self.resolved[name], msg, t)

    def tick(self, sample: messages.Sample, built: Mapping[str, Any]) -> None:
        """Every message of one tick (the TelemetrySink interface)."""
        for name, msg in built.items():
            self.write(name, msg, sample.t)

    def event(self, event: Event, msg: Any, t: float) -> None:
        """An ``~/events`` message (the TelemetrySink interface)."""
        self.write(messages.EVENTS.name, msg, t)

    def close(self) -> None:
        """Finish the file (summary and index)."""
        self.writer.close()

    def abandon(self) -> str:
        """Stop after a failure, the file whole up to its last chunk (the TelemetrySink interface)."""
        return self.writer.abandon()


def write_trajectory(path: str | Path, traj: Trajectory, events: list[Event],
                     namespace: str = DEFAULT_NAMESPACE, overwrite: bool = False) -> int:
    """Write an offline run as the node would have published it; returns the message count.

    Markers go out at most every 1/MARKER_RATE of simulation time, events at
    the first sample at or after their time.
    """
    recorder = TopicRecorder(path, default_resolution(namespace), overwrite=overwrite, params=traj.params)
    builder = messages.MessageBuilder()
    pending = sorted(events, key=lambda e: e.t)
    step = float(traj.t[1] - traj.t[0]) if len(traj) > 1 else 1.0
    marker_every = max(1, round(1.0 / messages.MARKER_RATE / step))
    try:
        for i in range(len(traj)):
            sample = messages.Sample.from_trajectory(traj, i)
            recorder.tick(sample, builder.build(sample, with_markers=i % marker_every == 0))
            while pending and pending[0].t <= sample.t:
                event = pending.pop(0)
                recorder.event(event, messages.event_message(event), sample.t)
        for event in pending:   # e.g. a blow-up after the last sample
            recorder.event(event, messages.event_message(event), float(traj.t[-1]))
    finally:
        recorder.close()
    return recorder.writer.message_count
