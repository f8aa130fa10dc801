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
import enum

import numpy as np

from . import summary as kernels
from . import thermal
from .dop853 import SolverStatus
from .equations import pack_parameters, principal_inertia
from .layout import N_SUMMARY, P_WELL, SUMMARY
from .relaxed_state import centrifugal_moments
from .summary import DetectorSettings, TailFit, Verdict
from .trajectory import Trajectory


class EventKind(str, enum.Enum):
    """Kinds of event on ``~/events`` and in a run's event list."""

    FLIP = "flip"
    RELAXED = "relaxed"
    BLOW_UP = "blow_up"
    STEP_LIMIT = "step_limit"
    FALLING_BEHIND = "falling_behind"
    RESET = "reset"
    RECORDING_STOPPED = "recording_stopped"   # a recording failed (a full disk): the simulation goes on


@dataclasses.dataclass(frozen=True)
class Event:
    """Something that happened at simulation time ``t``.

    ``kind`` is ``flip`` (``direction`` +1: e₂·Ŝ went from − to +, −1: the
    reverse), ``relaxed`` or ``blow_up`` (with ``reason``); the node adds
    ``falling_behind``, ``reset`` and ``recording_stopped`` (with ``reason``).
    """

    kind: EventKind
    t: float
    direction: int = 0
    reason: str = ""

    def as_dict(self) -> dict:
        """JSON-ready form, as published on ``~/events``."""
        out: dict = {"event": EventKind(self.kind).value, "time": self.t}
        if self.kind == EventKind.FLIP:
            out["direction"] = "+" if self.direction > 0 else "-"
        if self.reason:
            out["reason"] = self.reason
        return out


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

    def update(self, t: float, e2_dot_s: float, precession_angle: float, flip_threshold: float | None = None,
               relaxed_angle: float | None = None) -> list[Event]:
        """Feed one sample; return the events it completes.

        ``flip_threshold`` / ``relaxed_angle`` override the settings for this sample (at T > 0
        they follow the thermal spread: :func:`.thermal.detector_settings`).
        """
        events: list[Event] = []
        thr = self.settings.flip_threshold if flip_threshold is None else flip_threshold
        relaxed = self.settings.relaxed_angle if relaxed_angle is None else relaxed_angle
        if self._last is not None:
            t0, x0 = self._last
            if (x0 > 0) != (e2_dot_s > 0) and x0 != e2_dot_s:
                self._zero_crossing = t0 + (t - t0) * x0 / (x0 - e2_dot_s)
        self._last = (t, e2_dot_s)
        pole = 1 if e2_dot_s > thr else (-1 if e2_dot_s < -thr else 0)
        if pole:
            if self._pole and pole != self._pole:
                when = self._zero_crossing if self._zero_crossing is not None else t
                events.append(Event(EventKind.FLIP, when, direction=pole))
            self._pole = pole
        if precession_angle < relaxed:
            if self.below_since is None:
                self.below_since = t
            if not self.relaxed and t - self.below_since >= self.settings.hold_time:
                self.relaxed = True
                events.append(Event(EventKind.RELAXED, self.below_since))
        else:
            self.below_since = None
            self.relaxed = False
        return events


@dataclasses.dataclass
class RunSummary:
    """What a run did: verdict, flips, relaxation, tail rate, final state.

    ``row`` is the summary row of :mod:`.summary` (the same numbers a sweep
    stores for one point); the fields below are read from it by the names of
    :data:`.layout.SUMMARY`.
    """

    row: np.ndarray
    flip_times: list[float]
    events: list[Event]
    blow_up: str | None = None

    def _get(self, name: str) -> float:
        return float(self.row[SUMMARY.offset(name)])

    @property
    def verdict(self) -> str:
        """flipping | relaxed | precessing | intermediate | minor_axis | blew_up | unfinished."""
        return Verdict(int(self._get("verdict"))).label

    @property
    def flip_count(self) -> int:
        """Number of flips."""
        return int(self._get("flips"))

    @property
    def relaxation_time(self) -> float | None:
        """When the precession angle went below the threshold for good (None if not relaxed)."""
        value = self._get("relaxation_time")
        return None if np.isnan(value) else value

    @property
    def tail_rate(self) -> float:
        """Fitted tail relaxation rate (1/time), NaN unless :attr:`tail_fit` is OK."""
        return self._get("tail_rate")

    @property
    def tail_fit(self) -> TailFit:
        """Whether the tail rate was fitted, and if not why."""
        return TailFit(int(self._get("tail_fit")))

    @property
    def temperature_final(self) -> float:
        """T at the end: the bath's, or an adiabatic body's ℰ/C (0 for the deterministic model)."""
        return self._get("temperature_final")

    @property
    def t_end(self) -> float:
        """Time of the last sample."""
        return self._get("t_final")

    @property
    def final_moments(self) -> np.ndarray:
        """M at the end."""
        return self.row[SUMMARY.slice("M_final")]

    @property
    def final_inertia(self) -> np.ndarray:
        """I at the end."""
        return self.row[SUMMARY.slice("I_final")]

    @property
    def final_energies(self) -> dict[str, float]:
        """K_rot, K_dil, V_el, E_mech and E_dissipated at the end."""
        k_rot, k_dil, v_el = (self._get(name) for name in ("K_rot", "K_dil", "V_el"))
        dissipated = self._get("E_dissipated_diffusion") + self._get("E_dissipated_friction")
        return {"K_rot": k_rot, "K_dil": k_dil, "V_el": v_el, "E_mech": k_rot + k_dil + v_el,
                "E_dissipated": dissipated}

    def as_text(self) -> str:
        """Multi-line human summary, as printed by the CLI."""
        lines = [f"verdict: {self.verdict}" + (f" ({self.blow_up})" if self.blow_up else "")]
        shown = ", ".join(f"{t:.2f}" for t in self.flip_times[:12])
        more = f", … ({self.flip_count - 12} more)" if self.flip_count > 12 else ""
        lines.append(f"flips: {self.flip_count}" + (f" at t = {shown}{more}" if self.flip_times else ""))
        lines.append("relaxation time: " + ("-" if self.relaxation_time is None
                                            else f"{self.relaxation_time:.2f}"))
        rate = (f"{self.tail_rate:.6g} /time" if self.tail_fit == TailFit.OK
                else f"- ({self.tail_fit.label})")
        lines.append(f"tail relaxation rate: {rate}; final precession angle "
                     f"{np.degrees(self._get('final_precession_angle')):.4g} deg")
        e = self.final_energies
        lines.append(f"final (t = {self.t_end:g}): " + ", ".join(f"{k} = {v:.10g}" for k, v in e.items()))
        if self.temperature_final > 0:
            lines.append(f"final temperature T = {self.temperature_final:.6g}")
        lines.append("final moments M = " + np.array2string(self.final_moments, precision=6)
                     + ", inertia I = " + np.array2string(self.final_inertia, precision=6))
        return "\n".join(lines)


def detect_events(traj: Trajectory, settings: DetectorSettings | None = None) -> tuple[list[Event], EventDetector]:
    """Run :class:`EventDetector` over every sample of a trajectory."""
    detector = EventDetector(settings)
    events: list[Event] = []
    e2 = traj.axis_alignment[:, 1]
    angle = traj.precession_angle
    if traj.params.thermal_noise:   # the thresholds of each sample's T
        limits = thermal.sample_thresholds(detector.settings.as_array(), np.ascontiguousarray(traj.temperature),
                                           pack_parameters(traj.params)[P_WELL])
        for t, x, a, flip, relaxed in zip(traj.t.tolist(), e2.tolist(), angle.tolist(), limits[:, 0].tolist(),
                                          limits[:, 1].tolist(), strict=False):
            events.extend(detector.update(t, x, a, flip, relaxed))
        return events, detector
    for t, x, a in zip(traj.t.tolist(), e2.tolist(), angle.tolist(), strict=False):
        events.extend(detector.update(t, x, a))
    return events, detector


def summary_row(traj: Trajectory, settings: DetectorSettings | None = None,
                status: SolverStatus = SolverStatus.OK, nsteps: int = 0, nfev: int = 0,
                fallbacks: int = 0) -> np.ndarray:
    """The summary row of a stored run (the numbers a sweep gives for it)."""
    if traj.params.thermal_noise:
        return thermal.summary_row(traj, settings, int(status), nsteps, nfev, fallbacks)
    g = (settings or DetectorSettings()).as_array()
    p = pack_parameters(traj.params)
    ys = np.ascontiguousarray(traj.y, dtype=float)
    observer = kernels.new_observer()
    kernels.observe_all(observer, np.ascontiguousarray(traj.t, dtype=float), ys, p, g)
    row = np.empty(N_SUMMARY)
    kernels.finish(observer, float(traj.t[-1]), ys[-1], p, g, int(status), nsteps, nfev, row)
    return row


def analyse(traj: Trajectory, settings: DetectorSettings | None = None,
            blow_up: str | None = None, status: SolverStatus | None = None,
            nsteps: int = 0, nfev: int = 0, fallbacks: int = 0) -> RunSummary:
    """Verdict, flip times, relaxation time and tail rate of a sampled run.

    ``blow_up`` is the reason a run stopped early; ``status`` the solver's
    (NONFINITE if a reason is given without one).
    """
    if status is None:
        status = SolverStatus.NONFINITE if blow_up else SolverStatus.OK
    events, _ = detect_events(traj, settings)
    flips = [ev.t for ev in events if ev.kind == EventKind.FLIP]
    if blow_up:
        kind = EventKind.STEP_LIMIT if status == SolverStatus.MAX_STEPS else EventKind.BLOW_UP
        events.append(Event(kind, float(traj.t[-1]), reason=blow_up))
    row = summary_row(traj, settings, status, nsteps, nfev, fallbacks)
    return RunSummary(row, flips, events, blow_up)


def centrifugal_equilibrium(params, tol: float = 1e-14) -> tuple[np.ndarray, float]:
    """Final state of a relaxed run: spin about e₁ ∥ S at the elastic equilibrium.

    Solves M₁ = M₁^rest, M_α = M_α^rest + 2 Σ_α Ω² (α = 2, 3) with
    Ω = |S| / I₁(M) by fixed-point iteration; returns (M, Ω).
    """
    relaxed = centrifugal_moments(params.rest_moments, params.sigma,
                                  float(np.linalg.norm(params.angular_momentum)), tol=tol)
    if relaxed is None:
        raise RuntimeError("centrifugal fixed point did not converge")
    return relaxed


def linear_tail_rate(params) -> float:
    """Decay rate of the precession amplitude near steady spin about e₁ (docs/physics.md).

    Linearising the orientation equation about s = (|S|, 0, 0) with the
    relaxed inertia I (:func:`centrifugal_equilibrium`), a = 1/I₂ − 1/I₁ and
    b = 1/I₃ − 1/I₁, the small components (s₂, s₃) obey
    d/dt (s₂, s₃) = [[−d₃ S² a, −S b], [S a, −d₂ S² b]] (s₂, s₃);
    the rate is −(largest real part of its eigenvalues). It depends on |S|,
    I and d₂, d₃ only: not on d₁, γ, nor (but through I) Σ.
    """
    moments, _ = centrifugal_equilibrium(params)
    inertia = np.array(principal_inertia(*moments))
    s = float(np.linalg.norm(params.angular_momentum))
    d = np.zeros(3) if params.rigid else params.d
    a = 1.0 / inertia[1] - 1.0 / inertia[0]
    b = 1.0 / inertia[2] - 1.0 / inertia[0]
    matrix = np.array([[-d[2] * s * s * a, -s * b], [s * a, -d[1] * s * s * b]])
    return float(-np.max(np.linalg.eigvals(matrix).real))
