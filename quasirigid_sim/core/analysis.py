"""Flips, precession relaxation and the verdict of a run.

A *flip* is e₂·Ŝ travelling from one pole to the other with hysteresis (from
above +``flip_threshold`` to below −``flip_threshold`` or back), timed at the
last zero crossing on the way. Bare sign changes are not flips: once relaxed,
e₂ lies across S and e₂·Ŝ hovers near 0.

*Relaxed* means the precession angle between e₁ (parallel or antiparallel) and
S has stayed below ``relaxed_angle`` for at least ``hold_time``; the
relaxation time is when it went below and stayed.

:class:`EventDetector` works sample by sample (the ROS node feeds it tick by
tick); :func:`analyse` runs the same detector over a whole trajectory.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .trajectory import Trajectory

VERDICT_FLIPPING = "flipping"
VERDICT_RELAXED = "relaxed"
VERDICT_BLEW_UP = "blew_up"
VERDICT_STEADY = "steady"  # neither flipping nor relaxed (e.g. a stable minor-axis spin)


@dataclasses.dataclass(frozen=True)
class Event:
    """Something that happened at simulation time ``t``.

    ``kind`` is ``flip`` (``direction`` +1: e₂·Ŝ went from − to +, −1: the
    reverse), ``relaxed`` or ``blow_up`` (with ``reason``).
    """

    kind: str
    t: float
    direction: int = 0
    reason: str = ""

    def as_dict(self) -> dict:
        """JSON-ready form, as published on ``~/events``."""
        out: dict = {"event": self.kind, "time": self.t}
        if self.kind == "flip":
            out["direction"] = "+" if self.direction > 0 else "-"
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclasses.dataclass
class DetectorSettings:
    """Thresholds of the flip and relaxation criteria."""

    flip_threshold: float = 0.5
    relaxed_angle: float = math.radians(5.0)
    hold_time: float = 20.0


class EventDetector:
    """Streaming flip / relaxation detector over samples in time order."""

    def __init__(self, settings: DetectorSettings | None = None) -> None:
        self.settings = settings or DetectorSettings()
        self.reset()

    def reset(self) -> None:
        """Forget the past (e.g. after a simulation reset)."""
        self._pole = 0
        self._last: tuple[float, float] | None = None
        self._zero_crossing: float | None = None
        self.below_since: float | None = None
        self.relaxed = False

    def update(self, t: float, e2_dot_s: float, precession_angle: float) -> list[Event]:
        """Feed one sample; return the events it completes."""
        events: list[Event] = []
        thr = self.settings.flip_threshold
        if self._last is not None:
            t0, x0 = self._last
            if (x0 > 0) != (e2_dot_s > 0) and x0 != e2_dot_s:
                self._zero_crossing = t0 + (t - t0) * x0 / (x0 - e2_dot_s)
        self._last = (t, e2_dot_s)
        pole = 1 if e2_dot_s > thr else (-1 if e2_dot_s < -thr else 0)
        if pole:
            if self._pole and pole != self._pole:
                when = self._zero_crossing if self._zero_crossing is not None else t
                events.append(Event("flip", when, direction=pole))
            self._pole = pole
        if precession_angle < self.settings.relaxed_angle:
            if self.below_since is None:
                self.below_since = t
            if not self.relaxed and t - self.below_since >= self.settings.hold_time:
                self.relaxed = True
                events.append(Event("relaxed", self.below_since))
        else:
            self.below_since = None
            self.relaxed = False
        return events


@dataclasses.dataclass
class RunSummary:
    """What a run did: verdict, flips, relaxation, final state."""

    verdict: str
    flip_times: list[float]
    relaxation_time: float | None
    events: list[Event]
    t_end: float
    final_moments: np.ndarray
    final_inertia: np.ndarray
    final_energies: dict[str, float]
    blow_up: str | None = None

    @property
    def flip_count(self) -> int:
        """Number of flips."""
        return len(self.flip_times)

    def as_text(self) -> str:
        """Multi-line human summary, as printed by the CLI."""
        lines = [f"verdict: {self.verdict}" + (f" ({self.blow_up})" if self.blow_up else "")]
        shown = ", ".join(f"{t:.2f}" for t in self.flip_times[:12])
        more = f", … ({self.flip_count - 12} more)" if self.flip_count > 12 else ""
        lines.append(f"flips: {self.flip_count}" + (f" at t = {shown}{more}" if self.flip_times else ""))
        lines.append("relaxation time: " + ("-" if self.relaxation_time is None
                                            else f"{self.relaxation_time:.2f}"))
        e = self.final_energies
        lines.append(f"final (t = {self.t_end:g}): " + ", ".join(f"{k} = {v:.10g}" for k, v in e.items()))
        lines.append("final moments M = " + np.array2string(self.final_moments, precision=6)
                     + ", inertia I = " + np.array2string(self.final_inertia, precision=6))
        return "\n".join(lines)


def detect_events(traj: Trajectory, settings: DetectorSettings | None = None) -> tuple[list[Event], EventDetector]:
    """Run :class:`EventDetector` over every sample of a trajectory."""
    detector = EventDetector(settings)
    events: list[Event] = []
    e2 = traj.axis_alignment[:, 1]
    angle = traj.precession_angle
    for t, x, a in zip(traj.t.tolist(), e2.tolist(), angle.tolist(), strict=False):
        events.extend(detector.update(t, x, a))
    return events, detector


def analyse(traj: Trajectory, settings: DetectorSettings | None = None,
            blow_up: str | None = None) -> RunSummary:
    """Verdict, flip times and relaxation time of a sampled run."""
    events, detector = detect_events(traj, settings)
    flips = [ev.t for ev in events if ev.kind == "flip"]
    relaxation = detector.below_since if detector.relaxed else None
    if blow_up:
        verdict = VERDICT_BLEW_UP
        events.append(Event("blow_up", float(traj.t[-1]), reason=blow_up))
    elif relaxation is not None:
        verdict = VERDICT_RELAXED
    elif flips:
        verdict = VERDICT_FLIPPING
    else:
        verdict = VERDICT_STEADY
    last = traj.last()
    energies = {
        "K_rot": float(last.rotational_energy[0]),
        "K_dil": float(last.dilational_energy[0]),
        "V_el": float(last.elastic_energy[0]),
        "E_mech": float(last.mechanical_energy[0]),
        "E_dissipated": float(last.dissipated_energy[0]),
    }
    return RunSummary(verdict, flips, relaxation, events, float(traj.t[-1]),
                      last.moments[0], last.inertia[0], energies, blow_up)


def centrifugal_equilibrium(params, tol: float = 1e-14) -> tuple[np.ndarray, float]:
    """Final state of a relaxed run: spin about e₁ ∥ S at the elastic equilibrium.

    Solves M₁ = M₁^rest, M_α = M_α^rest + 2 Σ_α Ω² (α = 2, 3) with
    Ω = |S| / I₁(M) by fixed-point iteration; returns (M, Ω).
    """
    rest = params.rest_moments
    s = float(np.linalg.norm(params.angular_momentum))
    moments = rest.copy()
    for _ in range(10_000):
        omega = s / (4.0 * (moments[1] + moments[2]))
        new = rest + 2.0 * params.sigma * omega**2 * np.array([0.0, 1.0, 1.0])
        if np.max(np.abs(new - moments)) < tol:
            return new, s / (4.0 * (new[1] + new[2]))
        moments = new
    raise RuntimeError("centrifugal fixed point did not converge")
