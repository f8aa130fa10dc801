"""The stochastic integrator against the deterministic core, side by side in one run (issue 14).

* Cost per right-hand-side evaluation: one stochastic step (4 evaluations, its 12 normals, the noise
  sub-flows and the energy check included) against one evaluation inside the core's DOP853, case (e),
  t = 0..300, one thread, CPU time, best of ROUNDS interleaved rounds (the machine is shared).
* Paths per second on all cores: run_batch of BODIES bodies, t_end 300, summaries every DT_OUT, at the
  step that gives 1 % error in the means of the presets (docs/physics.md: 0.1), with the evaluations
  per path; and the parallel efficiency of 2 workers against 1 (wall time, best of rounds).
* Lanes against the scalar thermal batch: paths per CPU-second of run_batch(workers=1) on the thermal lanes
  and of the scalar path (batch.run_thermal_scalar: thermal.run_block, one body at a time), LANE_BODIES
  bodies of each preset at h = STEP and COST_STEP, interleaved rounds, the rows compared bit for bit; and
  on 2S lanes (the override): what more lanes in lockstep gain.

    .venv/bin/python benchmarks/bench_thermal.py [ROUNDS]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.core import rng, sde
from quasirigid_sim.core.batch import Bodies, run_batch, run_thermal_scalar
from quasirigid_sim.core.equations import initial_state, pack_parameters
from quasirigid_sim.core.lanes import lane_count
from quasirigid_sim.core.layout import N_THERMAL_STATE, SUMMARY
from quasirigid_sim.core.thermal import start_state

ROUNDS = 11
T_END = 300.0
#: the step for 1 % in the means of the presets (docs/physics.md, "dt for 1 % in the means"); the
#: summaries every DT_OUT = that step, so the steps are not cut shorter by the samples
STEP = 0.1
DT_OUT = 0.1
BODIES = 64
DETERMINISTIC = SimParameters()                                             # case (e), rtol 1e-10
ISOTHERMAL = SimParameters(temperature=0.01, sde_dt=STEP)
ADIABATIC = SimParameters(temperature=0.01, thermal="adiabatic", heat_capacity=50.0, sde_dt=STEP)
COST_STEP = 0.05      # the per-evaluation comparison at the default step of the presets (no fallbacks)
LANE_BODIES = 128


def _path(params: SimParameters):
    p = pack_parameters(params)
    x = np.empty(N_THERMAL_STATE)
    start_state(initial_state(params), p, x)
    work = sde.workspace()
    sde.prepare(x, p, work[4])
    return x, p, work


def step_costs() -> None:
    key = rng.stream_key(1)
    cases = {"isothermal": ISOTHERMAL.replace(sde_dt=COST_STEP), "adiabatic": ADIABATIC.replace(sde_dt=COST_STEP)}
    for params in cases.values():                                 # compile / load outside the clock
        sde.advance(*_path(params)[:2], key, 0.0, 1.0, 0, 10**9, 1e-10, 1e-12, _path(params)[2])
    simulate(DETERMINISTIC, 1.0, 1.0)
    rng.normal_table(key, 0, 10, 12)
    best = {name: np.inf for name in [*cases, "dop853", "normals"]}
    counts: dict[str, tuple[int, int, int]] = {}
    for _ in range(ROUNDS):
        for name, params in cases.items():
            x, p, work = _path(params)
            t0 = time.process_time()
            status, _, steps, nfev, fallbacks, _ = sde.advance(x, p, key, 0.0, T_END, 0, 10**9, 1e-10, 1e-12, work)
            best[name] = min(best[name], (time.process_time() - t0) / steps)
            counts[name] = (steps, nfev, fallbacks)
        t0 = time.process_time()
        det = simulate(DETERMINISTIC, T_END, T_END)
        best["dop853"] = min(best["dop853"], (time.process_time() - t0) / det.stats.nfev)
        t0 = time.process_time()
        rng.normal_table(key, 0, 100_000, 12)
        best["normals"] = min(best["normals"], (time.process_time() - t0) / 100_000)
    per_eval = best["dop853"]
    print(f"cost per right-hand-side evaluation, case (e), t = 0..{T_END:g}, one thread, best of {ROUNDS} rounds:")
    print(f"  DOP853 (rtol 1e-10)      : {per_eval * 1e9:6.1f} ns per evaluation ({det.stats.nfev} evaluations)")
    for name in cases:
        steps, nfev, fallbacks = counts[name]
        ratio = best[name] / (nfev / steps) / per_eval
        print(f"  {name:10s} h = {COST_STEP}: {best[name] * 1e9:6.0f} ns per step, {nfev / steps:.2f} evaluations per "
              f"step, {best[name] / (nfev / steps) * 1e9:6.1f} ns per evaluation: {ratio:.2f}× DOP853's "
              f"(goal ≤ 1.5×; {fallbacks} drifts redone)")
    print(f"  12 ziggurat normals (one step's): {best['normals'] * 1e9:.0f} ns")


def _rate(params: SimParameters, workers: int) -> tuple[float, float, np.ndarray]:
    """(wall time, CPU time of the process, summary rows) of one batch."""
    bodies = Bodies.from_parameters([params] * BODIES)
    t0, c0 = time.perf_counter(), time.process_time()
    rows = run_batch(bodies, T_END, DT_OUT, workers=workers)
    return time.perf_counter() - t0, time.process_time() - c0, rows


def throughput() -> None:
    cores = len(os.sched_getaffinity(0))
    cases = {"deterministic (DOP853)": DETERMINISTIC, "isothermal T = 0.01": ISOTHERMAL,
             "adiabatic C = 50": ADIABATIC}
    for params in cases.values():
        run_batch(Bodies.from_parameters([params]), 1.0, 1.0)
    load = os.getloadavg()[0]
    print(f"\npaths per second, run_batch of {BODIES} bodies, t_end {T_END:g}, summaries every {DT_OUT}, "
          f"stochastic step {STEP}; {cores} cores, load average {load:.1f} before (other users' processes share "
          f"the cores); best of {max(3, ROUNDS // 3)} rounds:")
    for name, params in cases.items():
        wall = {1: np.inf, cores: np.inf}
        cpu = {1: np.inf, cores: np.inf}
        rows = None
        for _ in range(max(3, ROUNDS // 3)):
            for workers in wall:
                elapsed, used, rows = _rate(params, workers)
                wall[workers] = min(wall[workers], elapsed)
                cpu[workers] = min(cpu[workers], used)
        evaluations = rows[:, SUMMARY.offset("evaluations")].mean()
        steps = rows[:, SUMMARY.offset("steps")].mean()
        fallbacks = rows[:, SUMMARY.offset("drift_fallbacks")].mean()
        print(f"  {name:24s}: {BODIES / wall[cores]:7.1f} paths/s on {cores} workers, {BODIES / wall[1]:6.1f} on 1: "
              f"parallel efficiency {wall[1] / (cores * wall[cores]):.0%} of the wall time (goal ≥ 90 %); CPU time "
              f"with {cores} workers / with 1: {cpu[cores] / cpu[1]:.3f} (1: no parallel overhead); "
              f"per path {steps:.0f} steps, {evaluations:.0f} evaluations, {fallbacks:.2f} redone drifts")


def lanes_against_scalar() -> None:
    cases = {f"{name} h = {step}": params.replace(sde_dt=step) for step in (STEP, COST_STEP)
             for name, params in (("isothermal", ISOTHERMAL), ("adiabatic", ADIABATIC))}
    bodies = {name: Bodies.from_parameters([params] * LANE_BODIES) for name, params in cases.items()}
    wide = 2 * lane_count()
    for batch in bodies.values():                                  # compile / load outside the clock
        run_batch(batch.subset(np.arange(2)), 1.0, 1.0, workers=1)
        run_batch(batch.subset(np.arange(2)), 1.0, 1.0, workers=1, lanes=wide)
        run_thermal_scalar(batch.subset(np.arange(2)), 1.0, 1.0)
    rounds = max(3, ROUNDS // 2)
    cpu = {(name, kind): [] for name in cases for kind in ("lanes", "scalar", "wide")}
    same = dict.fromkeys(cases, True)
    load = os.getloadavg()
    for _ in range(rounds):
        for name, batch in bodies.items():
            c0 = time.process_time()
            lanes = run_batch(batch, T_END, DT_OUT, workers=1)
            c1 = time.process_time()
            scalar = run_thermal_scalar(batch, T_END, DT_OUT)
            c2 = time.process_time()
            wide_rows = run_batch(batch, T_END, DT_OUT, workers=1, lanes=wide)
            c3 = time.process_time()
            cpu[name, "lanes"].append(c1 - c0)
            cpu[name, "scalar"].append(c2 - c1)
            cpu[name, "wide"].append(c3 - c2)
            same[name] &= bool(np.array_equal(lanes, scalar, equal_nan=True)
                               and np.array_equal(wide_rows, scalar, equal_nan=True))
    print(f"\nthermal lanes against the scalar thermal batch: paths per CPU-second, run_batch(workers=1) on "
          f"{lane_count()} lanes vs batch.run_thermal_scalar, {LANE_BODIES} bodies, t_end {T_END:g}, summaries every "
          f"{DT_OUT}; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} before; median [min, max] of {rounds} "
          f"interleaved rounds:")
    for name in cases:
        lanes, scalar, wide_cpu = (np.array(cpu[name, kind]) for kind in ("lanes", "scalar", "wide"))
        ratios, wide_ratios = scalar / lanes, scalar / wide_cpu
        print(f"  {name:24s}: lanes {LANE_BODIES / np.median(lanes):7.1f}, scalar {LANE_BODIES / np.median(scalar):6.1f} "
              f"paths per CPU-s: {np.median(ratios):.2f}× [{ratios.min():.2f}, {ratios.max():.2f}]; on {wide} lanes "
              f"{LANE_BODIES / np.median(wide_cpu):6.1f}: {np.median(wide_ratios):.2f}× [{wide_ratios.min():.2f}, "
              f"{wide_ratios.max():.2f}]; rows {'bit-identical' if same[name] else 'DIFFER'}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rounds", nargs="?", type=int, default=ROUNDS, help=f"interleaved rounds (default {ROUNDS})")
    ROUNDS = parser.parse_args().rounds
    if ROUNDS < 1:
        parser.error(f"argument rounds: an integer ≥ 1, not {ROUNDS}")
    step_costs()
    lanes_against_scalar()
    throughput()
