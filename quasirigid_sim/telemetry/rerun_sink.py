"""Live rerun logging from sim_node (parameter ``rerun`` = ``save:PATH`` | ``connect:ADDRESS``).

``save:`` goes through a pipe that this process writes to the file (:class:`PipedFile`),
not through rerun's own file writer: on a full disk rerun 0.41's writer only logs an error,
and a flush in flight at that moment never returns (a script flushing while it logs hung at
exit in 10 of 38 runs: rerun's forwarding thread waits for a writer thread that has died). Here the failure is ours to see: the file is cut back to its last whole
write, rerun keeps writing into the pipe (drained, never blocked), and the sink raises.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..core.analysis import Event
from ..ros.messages import ENERGY_LABELS, Sample
from .records import RecordedEvent, RunData
from .rerun_layout import send_run
from .rerun_viewer import DEFAULT_GRPC, new_recording
from .sink import WholeFile

#: ticks the live sink keeps for the traces (12 time units at 100 Hz and rtf ≥ 1.25)
TRACE_HISTORY = 960


RERUN_SPECS = "off | save:PATH.rrd | connect:ADDRESS"
#: wall seconds close() waits for rerun to finish the stream (never a hang at exit)
CLOSE_TIMEOUT = 10.0


class _Tick(NamedTuple):
    """The numbers of one tick the sink draws (fields named as the Sample's)."""

    t: float
    quaternion: np.ndarray
    moments: np.ndarray
    inertia: np.ndarray
    energies: np.ndarray
    temperature: np.ndarray
    thermal_energy: np.ndarray     # NaN in a bath (the Sample's None)


_WIDTHS = (4, 3, 3, len(ENERGY_LABELS), 1, 1)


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


class PipedFile:
    """An .rrd that rerun writes into a pipe and a thread of ours writes to the file, whole up to its last write.

    ``rerun_path`` is the pipe's writing end as a path for rerun to open (Linux's
    ``/proc/self/fd``). After a failed write the thread goes on draining the pipe, so rerun
    never blocks; ``failure`` holds the error.
    """

    def __init__(self, path: Path, overwrite: bool = False) -> None:
        self.file = WholeFile("rerun", path, overwrite)
        self.failure: Exception | None = None
        self._read_end, self._write_end = os.pipe()
        self.rerun_path = Path(f"/proc/self/fd/{self._write_end}")
        self._thread = threading.Thread(target=self._pump, name="rerun_file", daemon=True)
        self._thread.start()

    def opened(self) -> None:
        """rerun has opened the pipe: ours to close (the thread ends when rerun closes its end)."""
        os.close(self._write_end)

    def discard(self) -> None:
        """rerun never took the pipe (starting the recording failed): end the thread, close both ends and
        remove the file this created (nothing was written to it)."""
        self.failure = self.failure or RuntimeError("discarded before rerun opened the pipe")
        os.close(self._write_end)   # the pump's read sees the end of the stream and closes its end
        self._thread.join(CLOSE_TIMEOUT)
        if not self.file.abandon():
            self.file.path.unlink(missing_ok=True)

    def _pump(self) -> None:
        while data := os.read(self._read_end, 1 << 16):
            if self.failure is None:
                try:
                    self.file.write(data)
                    self.file.commit()
                except Exception as err:
                    self.failure = err
                    self.file.abandon()
        os.close(self._read_end)
        if self.failure is None:
            try:
                self.file.close()
            except Exception as err:
                self.failure = err
                self.file.abandon()

    def finished(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for rerun to close the stream and the file to be written."""
        self._thread.join(timeout)
        return not self._thread.is_alive()


class RerunSink:
    """Live rerun logging from sim_node: buffers ticks, sends them as columns."""

    def __init__(self, spec: str, mass: float, s_hat: np.ndarray, flush_every: int = 10,
                 overwrite: bool = False) -> None:
        kind, arg = parse_rerun_spec(spec)
        self.target = f"rerun {spec}"
        self.file: PipedFile | None = None
        if kind == "save":
            self.file = PipedFile(Path(arg), overwrite)
            try:
                self.rec = new_recording(rrd=self.file.rerun_path)
            except BaseException:
                self.file.discard()
                raise
            self.file.opened()
        else:
            self.rec = new_recording(connect=arg)
        self.mass = mass
        self.s_hat = s_hat
        self.flush_every = flush_every
        self._pending: list[_Tick] = []
        self._history: list[_Tick] = []     # ticks already sent, kept to draw the traces of the next ones
        self._static_sent = False
        self._events: list[RecordedEvent] = []

    def tick(self, sample: Sample, messages: Any) -> None:
        """One tick, from its numbers (the TelemetrySink interface; the messages are not read).

        Raises the file's failure (a full disk), once it has happened.
        """
        if self.file is not None and self.file.failure is not None:
            raise self.file.failure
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
        columns = {f: np.array([getattr(k, f) for k in ticks]).reshape((len(ticks), width) if width > 1 else -1)
                   for f, width in zip(_Tick._fields[1:], _WIDTHS, strict=True)}
        data = RunData(np.array([k.t for k in ticks]), **columns, s_hat=self.s_hat, mass=self.mass,
                       events=self._events)
        send_run(self.rec, data, static=not self._static_sent, log_from=len(self._history))
        self._static_sent = True
        self._history = ticks[-TRACE_HISTORY:]
        self._pending = []
        self._events = []

    def close(self) -> None:
        """Send the buffered ticks; ``save:`` then finishes the .rrd (footer) and raises its failure, if any.

        ``connect:`` only flushes: a ``disconnect()`` of rerun's own file writer was once seen
        to keep sim_node from exiting; into our pipe, rerun's calls let the draining thread run.
        """
        self.flush()
        if self.file is None:
            self.rec.flush()
            return
        self.rec.flush(timeout_sec=CLOSE_TIMEOUT)
        self.rec.disconnect()   # rerun writes the footer and closes its end of the pipe
        if not self.file.finished(CLOSE_TIMEOUT):
            raise TimeoutError(f"rerun did not finish the stream within {CLOSE_TIMEOUT:g} s")
        if self.file.failure is not None:
            raise self.file.failure

    def abandon(self) -> str:
        """Stop after a failure (the TelemetrySink interface): the .rrd is whole up to its last write."""
        if self.file is None:
            return "nothing kept on this machine"
        try:
            self.rec.disconnect()   # the thread drains what rerun still writes
        except Exception:
            pass
        kept = self.file.file.abandon()
        return (f"kept its first {kept} bytes (no footer: rerun opens it as it is, "
                f"`rerun rrd optimize {self.file.file.path} -o whole.rrd` adds one)")
