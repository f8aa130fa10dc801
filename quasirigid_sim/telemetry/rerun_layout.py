"""What a run looks like in rerun: entities, their layout and the blueprint.

The same layout for a replay (:mod:`.replay`) and for live logging from
sim_node (:mod:`.rerun_sink`).

Entities (timeline ``sim_time``, simulation seconds):

* ``world/body`` Transform3D (body→lab) and ``world/body/box`` Boxes3D sized
  by the current central moments (a_α = √(12 M_α / m), drawn at BOX_SCALE)
* ``world/axes/e1..e3`` Arrows3D, red / green / blue
* ``world/traces/eN/{old,mid,new}`` LineStrips3D: the recent path of the
  tips on the unit sphere, fading with age (as the source's Fig. 1)
* ``world/angular_momentum`` Arrows3D along Ŝ (static)
* ``plots/e1/{x,y,z}`` … ``plots/e3``; ``plots/energy/{K_rot,K_dil}``;
  ``plots/moments/M1..3``; ``plots/inertia/I1..3``: Scalars (Fig. 2)
* ``plots/temperature/T`` and, for an adiabatic body, ``plots/energy/E_thermal``
  (ℰ = C T): Scalars of ``~/temperature``, where the recording has them
* ``events``: TextLog of flips, relaxation, blow-ups
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.analysis import EventKind
from ..core.parameters import box_sides_of_moments
from ..ros.messages import ADIABATIC_TEMPERATURE_LABELS, event_text
from .records import RunData

APP_ID = "quasirigid_sim"
TIMELINE = "sim_time"
AXIS_COLOURS = ((230, 40, 40), (40, 190, 40), (40, 90, 240))
S_COLOUR = (255, 200, 0)
# trace of each tip: the last TRACE_SPAN of simulation time in three fading parts
TRACE_SPAN = 12.0
TRACE_POINTS = 240
TRACE_ALPHAS = (50, 120, 255)
#: the box is drawn at this fraction of its size (sides a_α = √(12 M_α/m))
BOX_SCALE = 0.3
#: the energies plotted (Fig. 2), by their ~/energy labels
PLOTTED_ENERGIES = ("K_rot", "K_dil")
#: T and an adiabatic body's thermal energy, by their ~/temperature labels
TEMPERATURE_LABEL, THERMAL_ENERGY_LABEL = ADIABATIC_TEMPERATURE_LABELS
THERMAL_COLOURS = ((240, 120, 30), (240, 70, 70))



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
                rrb.TimeSeriesView(origin="plots/temperature", name="temperature T"),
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
    for name, colour in zip(PLOTTED_ENERGIES, ((230, 230, 230), (170, 80, 230)), strict=True):
        rr.log(f"plots/energy/{name}", rr.SeriesLines(colors=[colour], names=[name]), static=True, recording=rec)
    for path, name, colour in ((f"plots/temperature/{TEMPERATURE_LABEL}", TEMPERATURE_LABEL, THERMAL_COLOURS[0]),
                               (f"plots/energy/{THERMAL_ENERGY_LABEL}", THERMAL_ENERGY_LABEL, THERMAL_COLOURS[1])):
        rr.log(path, rr.SeriesLines(colors=[colour], names=[name]), static=True, recording=rec)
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
    for name in PLOTTED_ENERGIES:
        rr.send_columns(f"plots/energy/{name}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.energy(name)), recording=rec)
    for a in range(3):
        rr.send_columns(f"plots/moments/M{a + 1}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.moments[:, a]), recording=rec)
        rr.send_columns(f"plots/inertia/I{a + 1}", indexes=[times],
                        columns=rr.Scalars.columns(scalars=data.inertia[:, a]), recording=rec)
    for path, values in ((f"plots/temperature/{TEMPERATURE_LABEL}", data.temperature),
                         (f"plots/energy/{THERMAL_ENERGY_LABEL}", data.thermal_energy)):
        known = np.isfinite(values)   # NaN: not recorded (an older file), or ℰ of a bath
        if known.any():
            rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=data.t[known])],
                            columns=rr.Scalars.columns(scalars=values[known]), recording=rec)
    for recorded in data.events:
        rr.set_time(TIMELINE, duration=recorded.t, recording=rec)
        level = "ERROR" if recorded.event.kind == EventKind.BLOW_UP else "INFO"
        rr.log("events", rr.TextLog(event_text(recorded.event), level=level), recording=rec)
