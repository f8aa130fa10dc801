"""Compile (or load) every kernel a run takes, once: ``python -m quasirigid_sim.core.warmup``.

numba compiles a kernel on its first call and caches it on disk (:mod:`._compiled`). On a cold
cache that first call takes seconds to a minute; in the node it would stall the ticks and the
parameter services, e.g. on the first switch to T > 0. ``scripts/setup_venv.sh`` runs this
after installing, so the first real run finds every path compiled: the deterministic and the
stochastic (isothermal, adiabatic) single run, the node's incremental advances, the batch on
its default lanes and on one lane.
"""

from __future__ import annotations

import time

import numpy as np

from .batch import Bodies, run_batch
from .integrator import Integrator
from .lanes import lane_count
from .parameters import SimParameters
from .run import simulate

#: the kinds of run compiled: deterministic, isothermal, adiabatic
KINDS = ({}, {"temperature": 0.01}, {"temperature": 0.01, "thermal": "adiabatic", "heat_capacity": 50.0})


def warm_up() -> float:
    """Run every path briefly; returns the seconds it took."""
    start = time.monotonic()
    for kind in KINDS:
        params = SimParameters(**kind)
        simulate(params, 0.2, 0.1).summary()
        integ = Integrator(params)
        integ.advance(0.05)
        integ.advance(0.1, np.array([0.075, 0.1]))
        integ.current()
        bodies = Bodies.from_parameters([params, SimParameters(**kind, d=0.2)])
        for lanes in sorted({lane_count(), 1}):
            run_batch(bodies, 0.2, 0.1, workers=1, lanes=lanes)
    return time.monotonic() - start


if __name__ == "__main__":
    print(f"quasirigid_sim: kernels compiled or loaded in {warm_up():.0f} s")
