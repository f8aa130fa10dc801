"""rerun entities and blueprint of a run: the tumbling body and the curves of Fig. 2.

One layout for both uses:

* :func:`replay` turns an MCAP recording into a rerun recording (``.rrd``,
  or a local viewer on 127.0.0.1);
* :class:`RerunSink` logs the same entities live from ``sim_node``
  (parameter ``rerun`` = ``save:PATH`` | ``connect:ADDRESS``).

Entities (timeline ``sim_time``, simulation seconds):

* ``world/body`` Transform3D (body→lab) and ``world/body/box`` Boxes3D sized
  by the current central moments (a_α = √(12 M_α / m), drawn at BOX_SCALE)
* ``world/axes/e1..e3`` Arrows3D, red / green / blue
* ``world/traces/eN/{old,mid,new}`` LineStrips3D: the recent path of the
  tips on the unit sphere, fading with age (as the source's Fig. 1)
* ``world/angular_momentum`` Arrows3D along Ŝ (static)
* ``plots/e1/{x,y,z}`` … ``plots/e3``; ``plots/energy/{K_rot,K_dil}``;
  ``plots/moments/M1..3``; ``plots/inertia/I1..3``: Scalars (Fig. 2)
* ``events``: TextLog of flips, relaxation, blow-ups
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core.parameters import box_sides_of_moments
from .mcap_read import McapScan, RunData, read_run

APP_ID = "quasirigid_sim"
TIMELINE = "sim_time"
AXIS_COLOURS = ((230, 40, 40), (40, 190, 40), (40, 90, 240))
S_COLOUR = (255, 200, 0)
# trace of each tip: the last TRACE_SPAN of simulation time in three fading parts
TRACE_SPAN = 12.0
TRACE_POINTS = 240
TRACE_ALPHAS = (50, 120, 255)
#: ticks the live sink keeps for the traces (12 time units at 100 Hz and rtf ≥ 1.25)
TRACE_HISTORY = 960
DEFAULT_GRPC = "rerun+http://127.0.0.1:9876/proxy"
#: the box is drawn at this fraction of its size (sides a_α = √(12 M_α/m))
BOX_SCALE = 0.3


def _disable_analytics() -> None:
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")


def blueprint() -> Any:
    """3-D view beside the time series of Fig. 2, events below."""
    import rerun.blueprint as rrb

    series = [rrb.TimeSeriesView(origin=f"plots/e{a}", name=f"e{a} components") for a in (1, 2, 3)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="body, principal axes and S"),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                *series,
                rrb.TimeSeriesView(origin="plots/energy", name="K_rot, K_dil"),
                rrb.TimeSeriesView(origin="plots/moments", name="central moments M"),
                rrb.TimeSeriesView(origin="plots/inertia", name="inertia I"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE, play_state="following"),
        collapse_panels=True,
    )


def _static(rec: Any, s_hat: np.ndarray) -> None:
    import rerun as rr

    rr.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, recording=rec)
    rr.log("world/angular_momentum", rr.Arrows3D(vectors=[2.0 * s_hat], colors=[S_COLOUR],
                                                 labels=["S"], radii=0.02), static=True, recording=rec)
    u = np.linspace(0, 2 * np.pi, 73)
    rings = [np.column_stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.full_like(u, np.cos(v))])
             for v in np.linspace(np.pi / 6, 5 * np.pi / 6, 5)]
    rings += [np.column_stack([np.cos(p) * np.sin(u), np.sin(p) * np.sin(u), np.cos(u)])
              for p in np.linspace(0, np.pi, 6, endpoint=False)]
    rr.log("world/unit_sphere", rr.LineStrips3D(rings, colors=[(150, 150, 150, 60)], radii=0.003),
           static=True, recording=rec)
    for a, colour in enumerate(AXIS_COLOURS):
        for comp, name in enumerate("xyz"):
            rr.log(f"plots/e{a + 1}/{name}", rr.SeriesLines(colors=[tuple(int(c * (1 - 0.3 * comp))
                                                                          for c in colour)],
                                                            names=[f"e{a + 1}.{name}"]),
                   static=True, recording=rec)
        rr.log(f"world/axes/e{a + 1}", rr.Arrows3D.from_fields(colors=[colour], radii=0.025,
                                                               labels=[f"e{a + 1}"]),
               static=True, recording=rec)
    for name, colour in (("K_rot", (230, 230, 230)), ("K_dil", (170, 80, 230))):
        rr.log(f"plots/energy/{name}", rr.SeriesLines(colors=[colour], names=[name]), static=True, recording=rec)
    for group, label in (("moments", "M"), ("inertia", "I")):
        for a, colour in enumerate(AXIS_COLOURS):
            rr.log(f"plots/{group}/{label}{a + 1}", rr.SeriesLines(colors=[colour], names=[f"{label}{a + 1}"]),
                   static=True, recording=rec)
    rr.log("world/body/box", rr.Boxes3D.from_fields(colors=[(200, 200, 200, 110)], fill_mode="solid"),
           static=True, recording=rec)


def _traces(t: np.ndarray, tips: np.ndarray, rows: np.ndarray) -> list[list[np.ndarray]]:
    """For each row index: three fading parts of the tip path over the last TRACE_SPAN."""
    parts: list[list[np.ndarray]] = [[], [], []]
    for i in rows:
        start = np.searchsorted(t, t[i] - TRACE_SPAN)
        idx = np.unique(np.linspace(start, i, TRACE_POINTS).astype(int))
        pts = tips[idx]
        cuts = np.array_split(np.arange(len(pts)), 3)
        for k, cut in enumerate(cuts):
            lo = max(cut[0] - 1, 0) if len(cut) else 0
            hi = cut[-1] + 1 if len(cut) else 1
            parts[k].append(pts[lo:hi] if hi - lo >= 2 else pts[-2:])
    return parts


def send_run(rec: Any, data: RunData, *, static: bool = True, trace_every: int = 1,
             log_from: int = 0) -> None:
    """Send ticks ``log_from:`` as columns (one call per entity); earlier ticks
    only feed the traces."""
    import rerun as rr

    if static:
        _static(rec, data.s_hat)
    full = data
    data = full.select(slice(log_from, None))
    times = rr.TimeColumn(TIMELINE, duration=data.t)
    q = data.quaternion
    rr.send_columns("world/body", indexes=[times],
                    columns=rr.Transform3D.columns(quaternion=np.column_stack([q[:, 1:], q[:, :1]])),
                    recording=rec)
    # drawn at BOX_SCALE of its size, so it sits inside the unit sphere of the traces
    sides = BOX_SCALE * box_sides_of_moments(data.moments, data.mass)
    rr.send_columns("world/body/box", indexes=[times], columns=rr.Boxes3D.columns(half_sizes=sides / 2),
                    recording=rec)
    axes = data.principal_axes
    full_axes = full.principal_axes
    rows = np.arange(log_from, len(full.t), max(1, trace_every))
    trace_times = rr.TimeColumn(TIMELINE, duration=full.t[rows])
    for a in range(3):
        rr.send_columns(f"world/axes/e{a + 1}", indexes=[times],
                        columns=rr.Arrows3D.columns(vectors=1.4 * axes[:, a, :]), recording=rec)
        for comp, name in enumerate("xyz"):
            rr.send_columns(f"plots/e{a + 1}/{name}", indexes=[times],
                            columns=rr.Scalars.columns(scalars=axes[:, a, comp]), recording=rec)
        for part, alpha, strips in zip(("old", "mid", "new"), TRACE_ALPHAS,
                                       _traces(full.t, full_axes[:, a, :], rows), strict=True):
            path = f"world/traces/e{a + 1}/{part}"
            rr.log(path, rr.LineStrips3D.from_fields(colors=[(*AXIS_COLOURS[a], alpha)], radii=0.008),
                   static=True, recording=rec)
            rr.send_columns(path, indexes=[trace_times], columns=rr.LineStrips3D.columns(strips=strips),
                            recording=rec)
    for k, name in ((0, "K_rot"), (1, "K_dil")):
        rr.send_columns(f"plots/energy/{name}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.energies[:, k]), recording=rec)
    for a in range(3):
        rr.send_columns(f"plots/moments/M{a + 1}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.moments[:, a]), recording=rec)
        rr.send_columns(f"plots/inertia/I{a + 1}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.inertia[:, a]), recording=rec)
    for t, event in data.events:
        rr.set_time(TIMELINE, duration=t, recording=rec)
        level = "ERROR" if event.get("event") == "blow_up" else "INFO"
        rr.log("events", rr.TextLog(_event_text(event), level=level), recording=rec)


def _event_text(event: dict) -> str:
    kind = event.get("event", "?")
    when = event.get("time", float("nan"))
    if kind == "flip":
        return f"flip of e2 ({event.get('direction', '')}) at t = {when:.2f}"
    if kind == "blow_up":
        return f"blow-up at t = {when:.3f}: {event.get('reason', '')}"
    return f"{kind} at t = {when:.2f}"


def viewer_binary() -> str:
    """The real rerun viewer binary (not the venv wrapper, which spawns a child)."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.is_file():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("rerun viewer binary not found (pip install rerun-sdk)")
    return found


def spawn_viewer(port: int = 9876) -> subprocess.Popen:
    """A local viewer bound to 127.0.0.1 only (rr.spawn would listen on every interface)."""
    _disable_analytics()
    proc = subprocess.Popen([viewer_binary(), "--bind", "127.0.0.1", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    return proc


def new_recording(rrd: Path | None = None, connect: str | None = None) -> Any:
    """A rerun recording stream with the blueprint, saving and/or connecting."""
    _disable_analytics()
    import rerun as rr

    rec = rr.RecordingStream(APP_ID)
    if rrd is not None:
        rec.save(str(rrd), default_blueprint=blueprint())
    elif connect is not None:
        rec.connect_grpc(connect, default_blueprint=blueprint())
    return rec


def replay(mcap: Path, rrd: Path | None = None, spawn: bool = False, until: float | None = None,
           overwrite: bool = False) -> tuple[Path | None, McapScan]:
    """MCAP → rerun: write ``rrd`` (default next to the MCAP) and/or show it in a local viewer.

    Reads a file cut short by a crash up to its last complete record; the scan says how much.
    """
    from ..core.outputs import check_output

    target = None if spawn and rrd is None else (rrd or mcap.with_suffix(".rrd"))
    if target is not None:
        check_output("rrd", target, overwrite)
    data, scan = read_run(mcap)
    if until is not None:
        data = data.select(data.t <= until, [e for e in data.events if e[0] <= until])
    if spawn:
        spawn_viewer()
    recs = []
    if target is not None:
        recs.append(new_recording(rrd=target))
    if spawn:
        recs.append(new_recording(connect=DEFAULT_GRPC))
    dt = float(np.median(np.diff(data.t))) if len(data.t) > 1 else 1.0
    for rec in recs:
        send_run(rec, data, trace_every=max(1, round(0.1 / dt)))
        rec.flush()
        rec.disconnect()   # the .rrd is complete when replay returns, not only at process exit
    return target, scan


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
        """Flush and end the recording (a saved .rrd gets its footer now, not at process exit)."""
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
