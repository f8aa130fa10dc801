"""What the simulation node hands every published message to."""

from __future__ import annotations

from typing import Any, Protocol


class TelemetrySink(Protocol):
    """A writer fed with each message the node publishes (MCAP recorder, live rerun)."""

    def write(self, name: str, msg: Any, t: float) -> None:
        """Take ``msg`` published on topic ``name`` (relative to the node) at simulation time ``t``."""

    def close(self) -> None:
        """Flush and finish the output (called once, after the last write)."""
