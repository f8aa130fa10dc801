"""Live rerun logging from sim_node (parameter ``rerun`` = ``save:PATH`` | ``connect:ADDRESS``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..core.analysis import Event
from ..ros.messages import ENERGY_LABELS, Sample
from .records import RecordedEvent, RunData
from .rerun_layout import send_run
from .rerun_viewer import DEFAULT_GRPC, new_recording

#: ticks the live sink keeps for the traces (12 time units at 100 Hz and rtf ≥ 1.25)
TRACE_HISTORY = 960


RERUN_SPECS = "off | save:PATH.rrd | connect:ADDRESS"


class _Tick(NamedTuple):
    """The numbers of one tick the sink draws (fields named as the Sample's)."""

    t: float
    quaternion: np.ndarray
    moments: np.ndarray
    inertia: np.ndarray
    energies: np.ndarray


_WIDTHS = (4, 3, 3, len(ENERGY_LABELS))


def parse_rerun_spec(spec: str) -> tuple[str, str]:
    """(``off``|``save``|``connect``, path or address) of the ``rerun`` parameter; ParameterError if bad."""
    from ..core.parameters import ParameterError

    kind, _, arg = spec.partition(":")
    if spec in ("", "off"):
        return "off", ""
    if kind == "save" and arg:
        return "save", arg
    if kind == "connect":
        return "connect", arg or DEFAULT_GRPC
    raise ParameterError("rerun", spec, RERUN_SPECS)


class RerunSink:
    """Live rerun logging from sim_node: buffers ticks, sends them as columns."""

    def __init__(self, spec: str, mass: float, s_hat: np.ndarray, flush_every: int = 10) -> None:
        kind, arg = parse_rerun_spec(spec)
        self.rec = new_recording(rrd=Path(arg)) if kind == "save" else new_recording(connect=arg)
        self.mass = mass
        self.s_hat = s_hat
        self.flush_every = flush_every
        self._pending: list[_Tick] = []
        self._history: list[_Tick] = []     # ticks already sent, kept to draw the traces of the next ones
        self._static_sent = False
        self._events: list[RecordedEvent] = []

    def tick(self, sample: Sample, messages: Any) -> None:
        """One tick, from its numbers (the TelemetrySink interface; the messages are not read)."""
        # copies: the sample's arrays may be views of the integrator's state
        self._pending.append(_Tick(sample.t, *(np.array(getattr(sample, f), dtype=float) for f in _Tick._fields[1:])))
        if len(self._pending) >= self.flush_every:
            self.flush()

    def event(self, event: Event, message: Any, t: float) -> None:
        """An event (the TelemetrySink interface)."""
        self._events.append(RecordedEvent(t, event))

    def flush(self) -> None:
        """Send the buffered ticks (with enough history for the traces)."""
        if not self._pending and not self._events:
            return
        ticks = self._history + self._pending
        columns = [np.array([getattr(k, f) for k in ticks]).reshape(len(ticks), width)
                   for f, width in zip(_Tick._fields[1:], _WIDTHS, strict=True)]
        data = RunData(np.array([k.t for k in ticks]), *columns, self.s_hat, self.mass, self._events)
        send_run(self.rec, data, static=not self._static_sent, log_from=len(self._history))
        self._static_sent = True
        self._history = ticks[-TRACE_HISTORY:]
        self._pending = []
        self._events = []

    def close(self) -> None:
        """Flush the buffered ticks to the stream (the node's exit then finishes the .rrd).

        Not ``disconnect()`` here: under load it was seen to keep sim_node from exiting (once,
        cause not found), while a flush and the process exit have always completed the file.
        """
        self.flush()
        self.rec.flush()
