"""Shared fixtures. Test modules that start ROS use the `ros_env` fixture."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from quasirigid_sim import SimParameters  # noqa: E402

TILTED = [math.pi / 2, 0.0, 0.01]


@pytest.fixture
def case_params():
    """Parameters of the source's cases with the presets' explicit tilt."""

    def make(case: str, **extra) -> SimParameters:
        base = {
            "a": dict(model="euler", d=0.0, gamma=0.0),
            "b": dict(d=0.0, gamma=0.0),
            "c": dict(d=0.0, gamma=0.05),
            "d": dict(d=0.1, gamma=0.0),
            "e": dict(d=0.1, gamma=0.05),
        }[case]
        return SimParameters(initial_rotvec=np.array(TILTED), **{**base, **extra})

    return make
