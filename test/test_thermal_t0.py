"""T = 0 is today's deterministic model bit for bit, and T → 0 converges to it (issue 14, test 7).

The golden numbers were written by test/data/make_t0_golden.py from main at f7f864d, before the
thermal model existed: summary rows reaching every verdict, sampled runs of the five cases and the
node's incremental path. docs/physics.md, "Thermal fluctuations".
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from data.make_t0_golden import node_ticks

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.equations import pack_parameters
from quasirigid_sim.core.layout import P_NOISE, SUMMARY

DATA = Path(__file__).resolve().parent / "data"
GOLDEN = np.load(DATA / "t0_golden.npz")
META = json.loads((DATA / "t0_golden.json").read_text())
CASES = {"a": dict(model="euler", d=0.0, gamma=0.0), "b": dict(d=0.0, gamma=0.0), "c": dict(d=0.0, gamma=0.05),
         "d": dict(d=0.1, gamma=0.0), "e": dict(d=0.1, gamma=0.05)}


def _old_fields(row: np.ndarray) -> np.ndarray:
    """The fields the summary row had at f7f864d, by name, in that order (the row has grown since)."""
    return np.concatenate([np.atleast_1d(row[..., SUMMARY.slice(name)]).reshape(*row.shape[:-1], -1)
                           for name in META["fields"]], axis=-1)


def test_t0_summary_rows_are_bit_identical_to_f7f864d_for_every_verdict():
    params = [SimParameters.from_mapping(m) for m in META["random_points"]]
    assert not any(pack_parameters(p)[P_NOISE] for p in params)
    rows = run_batch(Bodies.from_parameters(params), 40.0, 0.05)
    assert np.array_equal(_old_fields(rows), GOLDEN["rows_random"], equal_nan=True)
    assert (rows[:, SUMMARY.offset("temperature_final")] == 0).all()
    assert (rows[:, SUMMARY.offset("drift_fallbacks")] == 0).all()
    for name, mapping, t_end, max_steps in META["verdict_points"]:
        row = run_batch(Bodies.from_parameters([SimParameters.from_mapping(mapping)]), t_end, 0.05,
                        max_steps=max_steps)[0]
        assert np.array_equal(_old_fields(row), GOLDEN[f"row_{name}"], equal_nan=True), name


@pytest.mark.parametrize("case", sorted(CASES))
def test_t0_simulate_is_bit_identical_to_f7f864d(case):
    result = simulate(SimParameters(**CASES[case]), 60.0, 0.05)
    assert np.array_equal(result.trajectory.y, GOLDEN[f"simulate_{case}_y"])
    assert [result.stats.nsteps, result.stats.nfev] == GOLDEN[f"simulate_{case}_stats"].tolist()
    summary = result.summary()
    assert np.array_equal(_old_fields(summary.row), GOLDEN[f"simulate_{case}_row"], equal_nan=True)
    assert np.array_equal(np.array(summary.flip_times), GOLDEN[f"simulate_{case}_flips"])
    assert (result.trajectory.temperature == 0).all()


def test_t0_node_ticks_are_bit_identical_to_f7f864d():
    for key, value in node_ticks().items():
        assert np.array_equal(value, GOLDEN[f"ticks_{key}"]), key


def test_noise_needs_dissipation_and_a_temperature():
    # T does nothing without dissipation (the rigid model, d = γ = 0): those stay on DOP853, bit for bit
    for values in (dict(model="euler"), dict(d=0.0, gamma=0.0)):
        hot = simulate(SimParameters(temperature=0.05, **values), 20.0, 0.05)
        cold = simulate(SimParameters(**values), 20.0, 0.05)
        assert np.array_equal(hot.trajectory.y, cold.trajectory.y)
        assert (hot.trajectory.temperature == 0.05).all()
    assert not SimParameters().thermal_noise and SimParameters(temperature=1e-300).thermal_noise
    # an isolated body is stochastic even from T(0) = 0: its own losses heat it
    assert SimParameters(thermal="adiabatic", heat_capacity=10.0).thermal_noise


def test_t_to_0_converges_to_the_deterministic_path_like_sqrt_t():
    """docs/physics.md (test 7): the RMS over paths of max_t |R − R_det| falls like √T, down to the
    stochastic integrator's own (RK4) distance from DOP853 when the noise is negligible (T = 1e-300)."""
    reference = simulate(SimParameters(rtol=1e-12, atol=1e-14), 40.0, 1.0).trajectory.rotation
    temperatures = (1e-6, 1e-8, 1e-10, 1e-12, 1e-300)
    errors = []
    for temperature in temperatures:
        paths = [simulate(SimParameters(temperature=temperature, sde_dt=0.01), 40.0, 1.0, stream=(k, 0))
                 for k in range(12)]
        worst = [np.max(np.abs(p.trajectory.rotation - reference)) for p in paths]
        errors.append(math.sqrt(np.mean(np.square(worst))))
    slope = np.polyfit(np.log(temperatures[:4]), np.log(errors[:4]), 1)[0]
    print(f"RMS over 12 paths of max_t |R - R_det| at T = {temperatures}: {[f'{e:.3g}' for e in errors]}; "
          f"slope of log error vs log T {slope:.3f} (sqrt: 0.5)")
    assert abs(slope - 0.5) < 0.05
    assert errors[-1] < 1e-6 < errors[-2]
