"""quasirigid_sim: dissipative Euler equations of a quasi-rigid free body.

The physics core (re-exported here) imports no ROS; the ROS 2 node lives in
:mod:`quasirigid_sim.nodes` (above the ROS adapter :mod:`quasirigid_sim.ros` and the
MCAP / rerun telemetry :mod:`quasirigid_sim.telemetry`); sweeps in :mod:`quasirigid_sim.sweep`.
"""

__version__ = "0.1.0"

from .core import *  # noqa: E402,F403
from .core import __all__ as _core_all  # noqa: E402

__all__ = ["__version__", *_core_all]
