"""Live rerun logging from sim_node (parameter ``rerun`` = ``save:PATH`` | ``connect:ADDRESS``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .mcap_read import RunData
from .rerun_layout import send_run
from .rerun_viewer import DEFAULT_GRPC, new_recording

#: ticks the live sink keeps for the traces (12 time units at 100 Hz and rtf ≥ 1.25)
TRACE_HISTORY = 960


RERUN_SPECS = "off | save:PATH.rrd | connect:ADDRESS"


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
        self._rows: dict[str, list] = {"t": [], "q": [], "m": [], "i": [], "e": []}
        self._history: list[tuple] = []
        self._static_sent = False
        self._events: list[tuple[float, dict]] = []

    def tick(self, sample: Any, messages: Any) -> None:
        """One tick, from its numbers (the TelemetrySink interface; the messages are not read)."""
        self._rows["t"].append(sample.t)
        self._rows["q"].append(tuple(sample.quaternion))
        self._rows["m"].append(tuple(sample.moments))
        self._rows["i"].append(tuple(sample.inertia))
        self._rows["e"].append(tuple(sample.energies))
        if len(self._rows["t"]) >= self.flush_every:
            self.flush()

    def event(self, event: Any, message: Any, t: float) -> None:
        """An event (the TelemetrySink interface)."""
        self._events.append((t, event.as_dict()))

    def flush(self) -> None:
        """Send the buffered ticks (with enough history for the traces)."""
        rows = self._rows
        if not rows["t"] and not self._events:
            return
        history = self._history
        t = np.array([h[0] for h in history] + rows["t"])
        q = np.array([h[1] for h in history] + rows["q"]).reshape(-1, 4)
        new = len(rows["t"])
        data = RunData(t, q, np.array([h[2] for h in history] + rows["m"]).reshape(-1, 3),
                       np.array([h[3] for h in history] + rows["i"]).reshape(-1, 3),
                       np.array([h[4] for h in history] + rows["e"]).reshape(-1, 5),
                       self.s_hat, self.mass, self._events)
        # ticks kept only to draw the traces of the next rows
        self._history = (history + list(zip(rows["t"], rows["q"], rows["m"], rows["i"], rows["e"],
                                            strict=True)))[-TRACE_HISTORY:]
        send_run(self.rec, data, static=not self._static_sent, log_from=len(t) - new)
        self._static_sent = True
        self._rows = {k: [] for k in rows}
        self._events = []

    def close(self) -> None:
        """Flush the buffered ticks to the stream (the node's exit then finishes the .rrd).

        Not ``disconnect()`` here: under load it was seen to keep sim_node from exiting (once,
        cause not found), while a flush and the process exit have always completed the file.
        """
        self.flush()
        self.rec.flush()
