"""What the simulation node hands its telemetry writers: each tick and each event."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from ..core.analysis import Event
from ..ros.messages import Sample


class TelemetrySink(Protocol):
    """A writer fed by sim_node (MCAP recorder, live rerun), in the stepping thread."""

    def tick(self, sample: Sample, messages: Mapping[str, Any]) -> None:
        """One simulation tick: its numbers and the messages just published (relative topic names)."""

    def event(self, event: Event, message: Any, t: float) -> None:
        """An event, its ``~/events`` message, published at simulation time ``t``."""

    def close(self) -> None:
        """Flush and finish the output (called once, after the last tick)."""
