"""The lanes themselves: how many, the override, the workspace layout, progress, the vectorized hot loop."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from golden_runs import issue_points

from quasirigid_sim.core import batch, lanes
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.layout import N_PARAMS, N_STATE
from quasirigid_sim.core.parameters import ParameterError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("features, count", [("+avx512f,+avx2", 8), ("-avx512f,+avx2", 4), ("-avx512f,-avx2", 2)])
def test_lane_count_follows_the_vector_width_numba_compiles_for(monkeypatch, features, count):
    monkeypatch.setattr(lanes.numba_config, "CPU_FEATURES", features)
    assert lanes.default_lanes() == count
    monkeypatch.delenv("QUASIRIGID_LANES", raising=False)
    assert lanes.lane_count() == count


def test_lane_count_override_by_argument_then_environment(monkeypatch):
    monkeypatch.setenv("QUASIRIGID_LANES", "3")
    assert lanes.lane_count() == 3
    assert lanes.lane_count(5) == 5


@pytest.mark.parametrize("value", [0, 65, 2.5, True, "4"])
def test_a_bad_lane_count_names_the_argument_and_the_range(value):
    with pytest.raises(ParameterError, match=r"'lanes'.*an integer in \[1, 64\]"):
        run_batch(Bodies.from_parameters(issue_points(1)), 1.0, 0.5, lanes=value)


@pytest.mark.parametrize("value", ["0", "eight", "1e3"])
def test_a_bad_lane_override_names_the_variable(monkeypatch, value):
    monkeypatch.setenv("QUASIRIGID_LANES", value)
    with pytest.raises(ParameterError, match=r"'QUASIRIGID_LANES'.*an integer in \[1, 64\]"):
        lanes.lane_count()


def test_the_environment_override_reaches_the_batch(monkeypatch):
    counts = []

    class Recording(lanes.Lanes):
        def __init__(self, count: int) -> None:
            counts.append(count)
            super().__init__(count)

    monkeypatch.setattr(batch, "Lanes", Recording)
    monkeypatch.setenv("QUASIRIGID_LANES", "4")
    bodies = Bodies.from_parameters(issue_points(12))
    rows = run_batch(bodies, 2.0, 0.05, workers=2)
    assert counts == [4, 4]
    assert np.array_equal(rows, run_batch(bodies, 2.0, 0.05, lanes=1), equal_nan=True)


@pytest.mark.parametrize("count", [1, 4, 8])
def test_the_workspace_views_tile_its_buffers_without_overlap(count):
    work = lanes.Lanes(count)
    for buffer, kind in ((work.floats, np.floating), (work.ints, np.integer)):
        buffer[:] = -1
        views = [v for v in work.work[1:] if np.issubdtype(v.dtype, kind)]
        for k, view in enumerate(views):
            view[...] = k
        assert (buffer >= 0).all(), "a part of the buffer belongs to no view"
        assert all((view == k).all() for k, view in enumerate(views)), "two views overlap"
    assert work.work.K.shape == (lanes.N_K_ROWS, lanes.N_STATE * count)


def test_progress_counts_finished_bodies_from_the_calling_thread():
    seen = []
    caller = threading.get_ident()
    n = 40
    bodies = Bodies.from_parameters(issue_points(n))
    run_batch(bodies, 5.0, 0.05, workers=2, lanes=4, progress=lambda done: seen.append((done, threading.get_ident())))
    counts = [done for done, _ in seen]
    # with 2 threads the calling one reports after its own blocks: how many it takes is the scheduler's
    # (it may take one while the other thread takes the rest), so only order, the end and the thread
    assert counts == sorted(set(counts)) and counts[-1] == n
    assert {thread for _, thread in seen} == {caller}
    alone = []
    run_batch(bodies, 5.0, 0.05, workers=1, lanes=4, progress=alone.append)   # every block reported
    assert alone == sorted(set(alone)) and alone[-1] == n and len(alone) > 1


def test_an_empty_batch_has_no_rows():
    assert run_batch(Bodies(np.empty((0, N_STATE)), np.empty((0, N_PARAMS)), np.empty(0), np.empty(0)), 1.0,
                     0.5).shape[0] == 0


@pytest.mark.slow
def test_the_hot_loop_is_vectorized_without_fma():
    # scripts/check_vectorized.py compiles the lane kernels in an empty cache and counts packed instructions
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_vectorized.py"), "8"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "VECTORIZED, no FMA" in proc.stdout
    stages = next(line for line in proc.stdout.splitlines() if line.strip().startswith("stages"))
    assert "vmulpd ymm" in stages or "vmulpd zmm" in stages


@pytest.mark.slow
def test_ctrl_c_in_a_threaded_batch_returns_after_a_block_not_the_whole_batch():
    # the other threads used to take block after block until the batch was done before the
    # KeyboardInterrupt reached the caller
    import os
    import signal
    import threading
    import time

    from quasirigid_sim import SimParameters

    rng = np.random.default_rng(5)
    bodies = Bodies.from_parameters([SimParameters(d=float(d), gamma=0.05) for d in rng.uniform(0.02, 0.4, 960)])
    run_batch(bodies.subset(np.arange(8)), 1.0, 0.5, workers=2, lanes=4)   # compiled before it is timed
    start = time.monotonic()
    run_batch(bodies, 300.0, 0.05, workers=2, lanes=4)
    whole = time.monotonic() - start
    timer = threading.Timer(0.1 * whole, os.kill, (os.getpid(), signal.SIGINT))
    start = time.monotonic()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        run_batch(bodies, 300.0, 0.05, workers=2, lanes=4)
    interrupted = time.monotonic() - start
    timer.join()
    print(f"\nwhole batch {whole:.2f} s, interrupted at {0.1 * whole:.2f} s, returned at {interrupted:.2f} s")
    assert interrupted < 0.5 * whole
