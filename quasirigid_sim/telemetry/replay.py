"""MCAP recording → rerun recording (``quasirigid-sim replay``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mcap_read import McapScan, read_run
from .rerun_layout import send_run
from .rerun_sink import CLOSE_TIMEOUT, PipedFile
from .rerun_viewer import DEFAULT_GRPC, new_recording, spawn_viewer
from .sink import failure_text


def replay(mcap: Path, rrd: Path | None = None, spawn: bool = False, until: float | None = None,
           overwrite: bool = False) -> tuple[Path | None, McapScan]:
    """MCAP → rerun: write ``rrd`` (default next to the MCAP) and/or show it in a local viewer.

    Reads a file cut short by a crash up to its last complete record, and of a damaged file only
    what verifies; the scan says how much, and what was left out (``scan.lost``).
    """
    from ..core.outputs import check_output

    target = None if spawn and rrd is None else (rrd or mcap.with_suffix(".rrd"))
    if target is not None:
        check_output("rrd", target, overwrite)
    data, scan = read_run(mcap)
    if until is not None:
        data = data.select(data.t <= until, [e for e in data.events if e.t <= until])
    if spawn:
        spawn_viewer()
    recs = []
    piped = None
    if target is not None:
        # through our pipe, not rerun's file writer: on a full disk that one hangs or raises mid-flush
        piped = PipedFile(target, overwrite)
        recs.append(new_recording(rrd=piped.rerun_path))
        piped.opened()
    if spawn:
        recs.append(new_recording(connect=DEFAULT_GRPC))
    dt = float(np.median(np.diff(data.t))) if len(data.t) > 1 else 1.0
    for rec in recs:
        send_run(rec, data, trace_every=max(1, round(0.1 / dt)))
        rec.flush()
        rec.disconnect()   # the .rrd is complete when replay returns, not only at process exit
    if piped is not None:
        _finished(piped)
    return target, scan


def _finished(piped: PipedFile) -> None:
    """Wait for the .rrd to be written; a failed write is ParameterError naming ``rrd`` and what was kept."""
    from ..core.parameters import ParameterError

    if not piped.finished(CLOSE_TIMEOUT):
        raise ParameterError("rrd", str(piped.file.path), f"a file rerun finishes within {CLOSE_TIMEOUT:g} s")
    if piped.failure is not None:
        kept = piped.file.abandon()
        raise ParameterError("rrd", str(piped.file.path),
                             f"a writable place with room for the recording ({failure_text(piped.failure)}; "
                             f"its first {kept} bytes were kept, without a footer)")
