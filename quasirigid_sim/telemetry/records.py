"""What the telemetry writers and readers hand each other: a run's ticks, its events, a bag's topics.

Shared by the MCAP reader (:mod:`.mcap_read`), the rerun layout and the live
rerun sink, and the MCAP writer's rosbag2 metadata, so none of them has to
import another to get at a record.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from ..core.analysis import Event
from ..ros.messages import ENERGY_LABELS

#: metadata record of the run's parameters, written by the node's and the CLI's recordings
PARAMETERS_METADATA = "quasirigid_sim"


class RecordedEvent(NamedTuple):
    """An event where a run's timeline puts it: ``t`` on the timeline, ``run`` (0, then one per reset)."""

    t: float
    event: Event
    run: int = 0


class BagTopic(NamedTuple):
    """One topic of rosbag2's bag metadata: name, ``pkg/msg/Type``, offered QoS YAML, message count."""

    name: str
    type_name: str
    offered_qos: str
    message_count: int


@dataclasses.dataclass
class RunData:
    """A run's ticks as arrays (all runs of a recording, one after the other), and its events.

    ``energies`` holds the columns of ``~/energy`` (:data:`ENERGY_LABELS`, read
    them by name with :meth:`energy`); ``temperature`` and ``thermal_energy`` those of
    ``~/temperature`` (NaN where a tick has none: a recording from before that topic, or ℰ of a bath).
    """

    t: np.ndarray
    quaternion: np.ndarray          # (n, 4) w, x, y, z
    moments: np.ndarray             # (n, 3)
    inertia: np.ndarray             # (n, 3)
    energies: np.ndarray            # (n, len(ENERGY_LABELS))
    s_hat: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    mass: float = 1.0
    events: list[RecordedEvent] = dataclasses.field(default_factory=list)
    temperature: np.ndarray | None = None      # (n,); None: NaN throughout
    thermal_energy: np.ndarray | None = None   # (n,); None: NaN throughout

    def __post_init__(self) -> None:
        for name in ("temperature", "thermal_energy"):
            if getattr(self, name) is None:
                setattr(self, name, np.full(self.t.size, np.nan))

    def __len__(self) -> int:
        return self.t.size

    def energy(self, label: str) -> np.ndarray:
        """The energy column named ``label`` (``K_rot``, ``K_dil``, … as on ``~/energy``)."""
        return self.energies[:, ENERGY_LABELS.index(label)]

    def select(self, rows: Any, events: list[RecordedEvent] | None = None) -> RunData:
        """The ticks ``rows`` (a slice or mask), with ``events`` (default: all)."""
        return dataclasses.replace(self, t=self.t[rows], quaternion=self.quaternion[rows],
                                   moments=self.moments[rows], inertia=self.inertia[rows],
                                   energies=self.energies[rows], temperature=self.temperature[rows],
                                   thermal_energy=self.thermal_energy[rows],
                                   events=self.events if events is None else events)

    @property
    def principal_axes(self) -> np.ndarray:
        """(n, 3 axes, 3 components): columns of Q."""
        from ..core.equations import quaternion_to_matrix

        return np.swapaxes(quaternion_to_matrix(self.quaternion), 1, 2)
