"""quasirigid_sim: dissipative Euler equations of a quasi-rigid free body.

The physics core (re-exported here, imported on first use) imports no ROS; the ROS 2 node lives in
:mod:`quasirigid_sim.nodes` (above the ROS adapter :mod:`quasirigid_sim.ros` and the
MCAP / rerun telemetry :mod:`quasirigid_sim.telemetry`); sweeps in :mod:`quasirigid_sim.sweep`.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

from . import core as _core  # noqa: E402  (light: its names load on first use)

__all__ = ["__version__", *_core.__all__]


def __getattr__(name: str) -> Any:
    if name in _core.__all__:
        return getattr(_core, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
