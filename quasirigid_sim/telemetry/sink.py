"""What the simulation node hands its telemetry writers, and how a writer fails without harm.

A sink that fails (a full disk, a quota, an I/O error) is the recording that failed, not the
physics: the node stops that sink (:meth:`TelemetrySink.abandon`), says so once, and goes on.
The file sinks write through :class:`WholeFile`, so what they leave is whole up to their last
commit and never ends in a record torn in half.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from ..core.analysis import Event
from ..core.outputs import open_output
from ..ros.messages import Sample


class TelemetrySink(Protocol):
    """A writer fed by sim_node (MCAP recorder, live rerun), in the stepping thread."""

    #: what it writes to, for people: ``record_mcap run.mcap``, ``rerun save:live.rrd``
    target: str

    def tick(self, sample: Sample, messages: Mapping[str, Any]) -> None:
        """One simulation tick: its numbers and the messages just published (relative topic names)."""

    def event(self, event: Event, message: Any, t: float) -> None:
        """An event, its ``~/events`` message, published at simulation time ``t``."""

    def close(self) -> None:
        """Flush and finish the output (called once, after the last tick)."""

    def abandon(self) -> str:
        """Stop after a failure (of any call above): keep what is whole, never raise; what was kept, in words."""


def failure_text(err: BaseException) -> str:
    """A writer's failure in words: an OSError's own (``No space left on device``), else type and text."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return f"{type(err).__name__}: {err}"


class WholeFile:
    """A binary output file that is whole up to its last :meth:`commit`, whatever happens after.

    :meth:`abandon` (after a failed write) cuts the file back to the end of the last commit
    and closes it without writing what is still buffered, so the file never ends in a torn
    record. Thread-safe.
    """

    def __init__(self, name: str, path: str | os.PathLike, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.stream = open_output(name, self.path, overwrite)   # ParameterError names ``name``
        self.committed = 0          # bytes known to be on disk, ending on a record boundary
        self.abandoned = False
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        """Append ``data`` (buffered until the next commit)."""
        with self._lock:
            if not self.abandoned:
                self.stream.write(data)

    def commit(self) -> None:
        """Write out everything so far: the file is whole up to here (OSError if it cannot be)."""
        with self._lock:
            if not self.abandoned:
                self.stream.flush()
                self.committed = self.stream.tell()

    def close(self) -> None:
        """Write out the rest and close the file (OSError if it cannot: then :meth:`abandon`)."""
        with self._lock:
            if not self.abandoned:
                self.stream.close()

    def abandon(self) -> int:
        """Cut the file back to its last commit and close it, dropping the buffer; the bytes kept.

        Idempotent, never raises: a file that cannot be cut is left as it is (readers stop at
        its first broken record).
        """
        with self._lock:
            if not self.abandoned:
                self.abandoned = True
                raw = getattr(self.stream, "raw", self.stream)
                try:
                    if raw.closed:   # closed by a failed close(): cut it by its path
                        os.truncate(self.path, self.committed)
                    else:
                        os.ftruncate(raw.fileno(), self.committed)
                except OSError:
                    pass
                try:
                    raw.close()      # the raw file, so the buffered stream never writes its buffer
                except OSError:
                    pass
            return self.committed
