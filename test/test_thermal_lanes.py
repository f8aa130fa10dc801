"""The thermal batch on SIMD lanes: every row bit for bit the scalar thermal path's (thermal.run_body).

The scalar block (batch.run_thermal_scalar: thermal.run_block, one body at a time) is the reference: the lanes advance S bodies in
lockstep, each with its own random stream, step size and step count, refilled as bodies finish, and a
lane whose RK4 drift misses its energy balance is redone alone by DOP853. None of that may change a row.
"""

from __future__ import annotations

import numpy as np
import pytest

from quasirigid_sim import SimParameters
from quasirigid_sim.core import rng
from quasirigid_sim.core.batch import Bodies, run_batch, run_thermal_scalar
from quasirigid_sim.core.layout import SUMMARY
from quasirigid_sim.core.parameters import ParameterError

T_END, DT_OUT = 3.0, 0.25
#: the needle state of test_thermal_numerics (M₁, M₂ near 0): RK4 misses its energy balance, DOP853 redoes it
NEEDLE = {"initial_moments": [1e-4, 2e-4, 1.0], "initial_rotvec": [0.3, 0.2, 0.1]}


def thermal_points(n: int, seed: int = 11) -> list[SimParameters]:
    """n thermal bodies: isothermal and adiabatic, T, d, γ and the step spread, some at S = 0, some needles."""
    rng = np.random.default_rng(seed)
    points = []
    for k in range(n):
        kind = k % 10
        common = {"d": float(rng.uniform(0.0, 0.4)), "gamma": float(rng.uniform(0.0, 0.5)),
                  "seed": int(rng.integers(0, 2**40)), "sde_dt": float(rng.choice([0.01, 0.03, 0.05, 0.1, 0.13]))}
        temperature = float(10.0 ** rng.uniform(-3.0, -0.5))
        if kind == 9:
            common["angular_momentum"] = [0.0, 0.0, 0.0]
        elif kind in (7, 8):
            common.update(NEEDLE, sde_dt=0.05)
            temperature = 0.1
        model = {"thermal": "adiabatic", "heat_capacity": float(10.0 ** rng.uniform(0.5, 2.5))} if kind % 2 else {}
        try:
            points.append(SimParameters(temperature=temperature, **model, **common))
        except ParameterError:    # a step beyond the drift's stability bound for this body: a smaller one
            points.append(SimParameters(temperature=temperature, **model, **dict(common, sde_dt=0.02)))
    return points


@pytest.fixture(scope="module")
def bodies() -> Bodies:
    return Bodies.from_parameters(thermal_points(300))


@pytest.mark.parametrize("lanes", [8, 3, 1])
def test_lane_rows_are_the_scalar_thermal_rows_bit_for_bit(bodies, lanes):
    reference = run_thermal_scalar(bodies, T_END, DT_OUT)
    rows = run_batch(bodies, T_END, DT_OUT, workers=1, lanes=lanes)
    column = {name: SUMMARY.offset(name) for name in ("status", "verdict", "drift_fallbacks", "steps")}
    # the set is what it claims: redone drifts, S = 0, both models, every body ran
    assert (reference[:, column["drift_fallbacks"]] > 0).sum() >= 20
    assert (reference[:, column["status"]] == 0).all()
    assert len(np.unique(reference[:, column["verdict"]])) >= 3
    assert len(np.unique(reference[:, column["steps"]])) >= 5
    differ = ~((rows == reference) | (np.isnan(rows) & np.isnan(reference)))
    assert not differ.any(), f"{differ.any(axis=1).sum()} rows differ, first {np.flatnonzero(differ.any(axis=1))[:5]}"


def test_lane_rows_match_with_two_workers_and_a_step_limit(bodies):
    # a step limit stops bodies (status MAX_STEPS, at the sample whose interval would pass it) while their
    # neighbours run on
    reference = run_thermal_scalar(bodies, T_END, DT_OUT, max_steps=40)
    rows = run_batch(bodies, T_END, DT_OUT, workers=2, max_steps=40, lanes=4)
    assert (reference[:, SUMMARY.offset("status")] != 0).sum() >= 20
    assert np.array_equal(rows, reference, equal_nan=True)


def test_mixed_batch_sends_thermal_bodies_to_the_thermal_lanes_and_keeps_the_others():
    noisy = thermal_points(20, seed=4)
    quiet = [SimParameters(d=float(d)) for d in np.linspace(0.05, 0.3, 7)]
    mixed = Bodies.from_parameters(noisy[:10] + quiet + noisy[10:])
    rows = run_batch(mixed, T_END, DT_OUT, workers=1, lanes=4)
    loud = np.r_[0:10, 17:27]
    assert np.array_equal(rows[loud], run_thermal_scalar(mixed.subset(loud), T_END, DT_OUT), equal_nan=True)
    assert np.array_equal(rows[10:17], run_batch(mixed.subset(np.arange(10, 17)), T_END, DT_OUT, lanes=1),
                          equal_nan=True)


def test_lane_normals_are_each_lanes_own_scalar_draws():
    # every lane draws its own stream's normals of its own step and slots, the rectangles across the lanes and
    # the draws outside them completed per lane: what rng.normals gives that body alone
    S, steps = 8, 400
    keys = rng.stream_key_rows(2**40 + 17, np.arange(S) * 7919, np.arange(S) % 3)
    lane_keys = np.ascontiguousarray(keys.T).ravel()
    slots = [(0, 12), (0, 6), (6, 12), (0, 0), (0, 12), (6, 12), (0, 12), (0, 6)]
    first = np.array([lo for lo, _ in slots], dtype=np.int64)
    last = np.array([hi for _, hi in slots], dtype=np.int64)
    out, pending = np.zeros(rng.SLOTS_PER_STEP * S), np.zeros(rng.SLOTS_PER_STEP * S)
    completed = 0
    for k in range(steps):
        step = np.arange(S, dtype=np.int64) * 1000 + k
        out[:] = 0.0
        rng.lane_normals((0,) * S, S, lane_keys, step, first, last, out, pending)
        for lane, (lo, hi) in enumerate(slots):
            alone = np.zeros(rng.SLOTS_PER_STEP)
            rng.normals(keys[lane], step[lane], lo, hi - lo, alone)
            drawn = out[lane::S].copy()
            for j in np.flatnonzero(pending[lane::S]):
                drawn[j] = rng.slot_normal(lane_keys, S, lane, step[lane], j)
                completed += 1
            assert np.array_equal(drawn, alone), (k, lane)
    assert completed > 0.005 * steps * (last - first).sum()    # draws outside the rectangles (1.1 %) were met


@pytest.mark.parametrize("lanes", [8, 3])
def test_bodies_that_fail_mid_interval_keep_their_rows_bit_for_bit(lanes):
    """A step that fails ends its body where the step began, and the lane takes the next body: the rows,
    times and counts included, are the scalar path's. Valid bodies do not fail (their step is checked
    against the drift's fastest mode, which grows as 1/C), so the adiabatic bodies get C = 0.01 in their
    packed parameters past that check: their thermal energy goes negative (NONFINITE) after a random
    number of steps."""
    from quasirigid_sim.core.dop853 import NONFINITE
    from quasirigid_sim.core.layout import P_HEAT_CAPACITY

    bodies = Bodies.from_parameters(thermal_points(90, seed=12))
    packed = bodies.packed.copy()
    packed[np.isfinite(packed[:, P_HEAT_CAPACITY]), P_HEAT_CAPACITY] = 0.01
    bodies = Bodies(bodies.y0, packed, bodies.rtol, bodies.atol, bodies.keys)
    reference = run_thermal_scalar(bodies, T_END, DT_OUT)
    status = reference[:, SUMMARY.offset("status")]
    failed = status == NONFINITE
    steps = reference[:, SUMMARY.offset("steps")]
    print(f"\n{failed.sum()} of {len(bodies)} failed, after {np.unique(steps[failed])} steps")
    assert failed.sum() >= 10 and (status == 0).sum() >= 45   # both kinds, failures at many step counts
    assert len(np.unique(steps[failed])) >= 5
    rows = run_batch(bodies, T_END, DT_OUT, workers=1, lanes=lanes)
    differ = ~((rows == reference) | (np.isnan(rows) & np.isnan(reference)))
    assert not differ.any(), f"{differ.any(axis=1).sum()} rows differ, first {np.flatnonzero(differ.any(axis=1))[:5]}"
