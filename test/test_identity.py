"""Bit for bit what the core computed before the SIMD lanes (golden results of f7f864d, golden_runs.py).

The batch's summary rows, simulate()'s trajectories and the node's tick-by-tick states
(with d/γ/Σ changed between ticks) are compared as bytes, NaN = NaN.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden_runs import (
    DT_OUT,
    GOLDEN,
    batch_groups,
    node_cases,
    node_failure,
    node_record,
    simulate_cases,
    simulate_record,
)

from quasirigid_sim.core import layout as L
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.summary import Verdict


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


#: what thermal fluctuations added after f7f864d: summary columns (0 at T = 0, held by test_thermal_t0)
#: and parameters appended to the packed vector
THERMAL_COLUMNS = ("temperature_final", "drift_fallbacks")
#: what issue 16 appended (docs/physics.md, "Tail rate of a lightly damped shape"; held by test_batch)
THEORY_COLUMNS = ("tail_rate_theory", "tail_theory")
GOLDEN_COLUMNS = np.concatenate([np.arange(L.N_SUMMARY)[L.SUMMARY.slice(f.name)] for f in L.SUMMARY.fields
                                 if f.name not in THERMAL_COLUMNS + THEORY_COLUMNS])


def _golden_columns(rows: np.ndarray) -> np.ndarray:
    """The columns of f7f864d's summary row, in its order."""
    return rows[:, GOLDEN_COLUMNS]


def _groups(golden):
    for k, (name, params, t_end, max_steps) in enumerate(batch_groups()):
        bodies = Bodies.from_parameters(params)
        # the inputs are those the golden rows were made from (else a parameter change, not the kernel, moved them)
        old = golden[f"batch{k}_packed"]
        assert np.array_equal(bodies.packed[:, :old.shape[1]], old), name
        assert (bodies.packed[:, L.P_NOISE] == 0).all(), name
        assert np.array_equal(bodies.y0, golden[f"batch{k}_y0"]), name
        yield name, bodies, t_end, max_steps, golden[f"batch{k}_rows"]


def _differing(rows: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Rows (of today's layout) that differ from the golden ones in f7f864d's columns; the thermal ones are 0."""
    assert (rows[:, np.r_[tuple(L.SUMMARY.slice(name) for name in THERMAL_COLUMNS)]] == 0).all()
    rows = _golden_columns(rows)
    same = (rows == ref) | (np.isnan(rows) & np.isnan(ref))
    return np.nonzero(~same.all(axis=1))[0]


def test_golden_sets_hold_every_verdict_and_the_reachable_solver_statuses(golden):
    rows = np.concatenate([golden[f"batch{k}_rows"] for k in range(len(batch_groups()))])
    assert len(rows) >= 400
    # every verdict of the deterministic model; NO_SPIN and THERMAL need T > 0
    assert set(rows[:, L.S_VERDICT].astype(int)) == {int(v) for v in Verdict} - {Verdict.NO_SPIN, Verdict.THERMAL}
    # NONFINITE (1) is not reached by a valid body: an accepted step is finite (test_physics checks the test)
    assert set(rows[:, L.S_STATUS].astype(int)) == {0, 2, 3, 4}


def test_batch_rows_are_the_golden_rows_bit_for_bit(golden):
    for name, bodies, t_end, max_steps, ref in _groups(golden):
        rows = run_batch(bodies, t_end, DT_OUT, max_steps=max_steps)
        bad = _differing(rows, ref)
        assert bad.size == 0, f"{name}: {bad.size} of {len(ref)} rows differ, e.g. body {bad[:5]}"


def test_simulate_trajectories_are_the_golden_ones_bit_for_bit(golden):
    for k, (params, t_end) in enumerate(simulate_cases()):
        got = simulate_record(params, t_end)
        assert got[0] == golden["simulate_digest"][k], f"case {k}: trajectory differs ({params})"
        assert got[1:] == list(golden["simulate_numbers"][k]), f"case {k}: steps, evaluations or blow-up differ"


def test_node_ticks_with_parameter_changes_are_the_golden_ones_bit_for_bit(golden):
    for k, params in enumerate(node_cases()):
        got = node_record(params)
        assert got[0] == golden["node_digest"][k, 0], f"body {k}: a state after some tick differs"
        assert got[1:3] == list(golden["node_numbers"][k]), f"body {k}: steps or evaluations differ"
        assert got[3] == golden["node_digest"][k, 1], f"body {k}: the sampled advance differs"
    assert node_failure() == list(golden["node_failure"])


def _shuffled_run(bodies: Bodies, t_end: float, max_steps: int, seed: int, **kw) -> np.ndarray:
    """run_batch on the bodies in a random order, rows put back in the original order."""
    perm = np.random.default_rng(seed).permutation(len(bodies))
    rows = run_batch(Bodies(bodies.y0[perm], bodies.packed[perm], bodies.rtol[perm], bodies.atol[perm]),
                     t_end, DT_OUT, max_steps=max_steps, **kw)
    back = np.empty_like(rows)
    back[perm] = rows
    return back


@pytest.mark.parametrize("lanes, workers", [(8, 2), (4, 1), (1, 1)])
def test_rows_do_not_depend_on_lanes_threads_or_order(golden, lanes, workers):
    # small groups run in blocks of one or two bodies: lanes refill mid-flight, bodies of different
    # groups' costs side by side; the shuffle changes which bodies share an attempt
    for seed, (name, bodies, t_end, max_steps, ref) in enumerate(_groups(golden)):
        rows = _shuffled_run(bodies, t_end, max_steps, seed, lanes=lanes, workers=workers)
        bad = _differing(rows, ref)
        assert bad.size == 0, f"{name}, {lanes} lanes, {workers} workers: {bad.size} rows differ, e.g. {bad[:5]}"
