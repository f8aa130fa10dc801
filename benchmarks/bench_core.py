"""Core vs a plain scipy solve_ivp implementation, side by side in one run.

Case (e) of the source, t = 0..300, rtol 1e-10 (atol 1e-12) for both. Prints
both times, their ratio, the largest deviation of e1 e2 e3 and M over
t = 0..30, the first call (compilation) apart from steady runs, and the
throughput of many small advances (the ROS node's pattern), and the node's tick and a
single run side by side with the scalar core before the SIMD lanes (f7f864d, a child
process from a git snapshot: benchmarks/baseline.py).

    .venv/bin/python benchmarks/bench_core.py
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
from plain_reference import principal_axes, solve_reference  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import Baseline  # noqa: E402

from quasirigid_sim import Integrator, SimParameters, simulate  # noqa: E402

T_END, DT_OUT = 300.0, 0.05
PARAMS = SimParameters(rtol=1e-10, atol=1e-12)   # case (e) with the presets' tilt: the defaults

FIRST_CALL = """
import time
t0 = time.perf_counter()
from quasirigid_sim import SimParameters, simulate
t1 = time.perf_counter()
simulate(SimParameters(), 300.0, 0.05)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def first_call(cache_dir: str) -> tuple[float, float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        import_cold, run_cold = first_call(cache)
        import_warm, run_warm = first_call(cache)
    print("first call in a fresh process (import, then first 300-unit run):")
    print(f"  empty numba cache (compiles): import {import_cold:.2f} s, run {run_cold:.2f} s")
    print(f"  warm numba cache (loads)    : import {import_warm:.2f} s, run {run_warm:.2f} s")

    simulate(PARAMS, 1.0, 0.5)  # compiled already: exclude from the steady runs
    core_times = []
    for _ in range(7):
        t0 = time.perf_counter()
        core = simulate(PARAMS, T_END, DT_OUT)
        core_times.append(time.perf_counter() - t0)
    t_eval = np.arange(int(round(T_END / DT_OUT)) + 1) * DT_OUT
    p = PARAMS
    ref_times = []
    for _ in range(2):
        t0 = time.perf_counter()
        ref = solve_reference(p.d, p.gamma, p.sigma, p.rest_moments, p.angular_momentum,
                              p.initial_rotvec, t_eval, rtol=p.rtol, atol=p.atol)
        ref_times.append(time.perf_counter() - t0)
    t_core, t_ref = statistics.median(core_times), statistics.median(ref_times)
    window = t_eval <= 30.0 + 1e-9
    traj = core.trajectory
    dev_axes = np.abs(principal_axes(ref[window, 0:3]) - traj.principal_axes[window]).max()
    dev_m = np.abs(ref[window, 3:6] - traj.moments[window]).max()
    print(f"\ncase (e), t = 0..{T_END:g}, rtol {p.rtol:g}, samples every {DT_OUT:g}:")
    print(f"  plain scipy solve_ivp DOP853 (Python rhs): {t_ref:8.3f} s (median of {len(ref_times)})")
    print(f"  quasirigid_sim core (compiled DOP853)    : {t_core:8.4f} s (median of {len(core_times)}, "
          f"{core.stats.nsteps} steps, {core.stats.nfev} rhs evaluations)")
    print(f"  ratio plain / core                       : {t_ref / t_core:8.1f}   (target ≥ 100)")
    print(f"  max deviation over t = 0..30: e1 e2 e3 {dev_axes:.2e}, M {dev_m:.2e}   (target ≤ 1e-6)")

    for tick, label in ((0.01, "100 Hz at real_time_factor 1"), (0.1, "100 Hz at real_time_factor 10")):
        integ = Integrator(PARAMS)
        n = int(round(100.0 / tick))
        t0 = time.perf_counter()
        for k in range(1, n + 1):
            integ.advance(k * tick)
        elapsed = time.perf_counter() - t0
        print(f"\nincremental advances of {tick:g} ({label}): {n} advances in {elapsed:.3f} s, "
              f"{elapsed / n * 1e6:.1f} µs per advance, {100.0 / elapsed:.0f} time units per second")
    side_by_side()


def _ticks(n: int, tick: float) -> float:
    integ = Integrator(SimParameters())
    cpu = time.process_time()
    for k in range(1, n + 1):
        integ.advance(k * tick)
    return time.process_time() - cpu


def side_by_side(reps: int = 5, n: int = 5000, tick: float = 0.02) -> None:
    """The node's tick and a 300-unit simulate, today vs the scalar core before the lanes (CPU time, paired)."""
    with Baseline() as old:
        old.call("ticks", n=100, tick=tick)
        old.call("single", t_end=1.0, dt_out=DT_OUT)
        _ticks(100, tick)
        simulate(SimParameters(), 1.0, DT_OUT)
        ticks, runs = [], []
        for _ in range(reps):
            before = old.call("ticks", n=n, tick=tick)["cpu"]
            ticks.append((before, _ticks(n, tick)))
            before = old.call("single", t_end=T_END, dt_out=DT_OUT)["cpu"]
            cpu = time.process_time()
            simulate(SimParameters(), T_END, DT_OUT)
            runs.append((before, time.process_time() - cpu))
    t = np.array(ticks) / n * 1e6
    r = np.array(runs)
    print(f"\nside by side with {old.commit} (the scalar core before the SIMD lanes), CPU time, {reps} paired "
          f"repetitions, median [min, max]:")
    print(f"  node tick (advance by {tick:g}, case (e)): {np.median(t[:, 1]):.2f} µs now vs "
          f"{np.median(t[:, 0]):.2f} µs before; now / before {np.median(t[:, 1] / t[:, 0]):.2f} "
          f"[{(t[:, 1] / t[:, 0]).min():.2f}, {(t[:, 1] / t[:, 0]).max():.2f}]")
    print(f"  simulate(case (e), 0..{T_END:g}, dt_out {DT_OUT:g}): {np.median(r[:, 1]) * 1e3:.2f} ms now vs "
          f"{np.median(r[:, 0]) * 1e3:.2f} ms before; now / before {np.median(r[:, 1] / r[:, 0]):.2f} "
          f"[{(r[:, 1] / r[:, 0]).min():.2f}, {(r[:, 1] / r[:, 0]).max():.2f}]")


if __name__ == "__main__":
    main()
