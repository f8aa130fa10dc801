"""Sweep throughput, side by side in one run (issue targets in brackets).

1. 2 000 points around case (e), t = 0..300, rtol 1e-10: the batched core on
   every core vs a Python loop over the single-run core (simulate + analyse)
   vs a loop of plain solve_ivp(DOP853) on a subset, extrapolated
   [batched ≥ 1.8× the loop, ≥ 300 runs/s].
2. Peak RSS of a 10⁵-point sweep to Zarr (t_end 20: memory per body does not
   depend on t_end; a child process, so the figure is its own) [< 1 GB].
3. 10⁴ points: local run vs a 2-worker Dask LocalCluster [within 15 %].

    .venv/bin/python benchmarks/bench_sweep.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from plain_reference import solve_reference  # noqa: E402

from quasirigid_sim import SimParameters, simulate  # noqa: E402
from quasirigid_sim.core.batch import Bodies, default_workers, run_batch  # noqa: E402
from quasirigid_sim.sweep import parse_spec, run_sweep  # noqa: E402


def points(n: int, seed: int = 1) -> list[SimParameters]:
    rng = np.random.default_rng(seed)
    return [SimParameters(d=rng.uniform(0.05, 0.2), gamma=rng.uniform(0.02, 0.1), sigma=rng.uniform(0.05, 0.15),
                          initial_rotvec=[np.pi / 2, 0.0, rng.uniform(0.005, 0.02)]) for _ in range(n)]


def bench_throughput(n: int, t_end: float) -> None:
    params = points(n)
    run_batch(Bodies.from_parameters(params[:4]), 1.0, 0.05)   # compiled already
    start = time.perf_counter()
    run_batch(Bodies.from_parameters(params), t_end, 0.05)
    batched = time.perf_counter() - start
    start = time.perf_counter()
    for p in params:
        simulate(p, t_end, 0.05).summary()
    loop = time.perf_counter() - start
    subset = params[:3]
    start = time.perf_counter()
    for p in subset:
        solve_reference(p.d, p.gamma, p.sigma, p.rest_moments, p.angular_momentum, p.initial_rotvec,
                        np.arange(0.0, t_end, 0.05), rtol=p.rtol, atol=p.atol)
    plain = (time.perf_counter() - start) / len(subset) * n
    print(f"[1] {n} points, t = 0..{t_end:g}, rtol 1e-10, {default_workers()} cores")
    print(f"    batched core:          {batched:8.2f} s  {n / batched:8.1f} runs/s")
    print(f"    loop of single runs:   {loop:8.2f} s  {n / loop:8.1f} runs/s   batched/loop = {loop / batched:.2f}x")
    print(f"    loop of solve_ivp:     {plain:8.1f} s  (3 runs, extrapolated)  batched/solve_ivp = {plain / batched:.0f}x")


RSS_CHILD = """
import json, resource, sys, time
from quasirigid_sim.sweep import parse_spec, run_sweep
spec = parse_spec(json.loads(sys.argv[1]))
start = time.perf_counter()
run_sweep(spec, sys.argv[2], progress=False)
print(json.dumps({"seconds": time.perf_counter() - start,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def bench_memory(n: int) -> None:
    side = int(round(np.sqrt(n)))
    spec = {"base": {"preset": "case_e", "t_end": 20.0}, "chunk": 2048,
            "axes": {"d": np.linspace(0.0, 0.4, side).tolist(), "gamma": np.linspace(0.0, 0.5, side).tolist()}}
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", RSS_CHILD, json.dumps(spec), f"{tmp}/big.zarr"],
                             capture_output=True, text=True, check=True)
        figures = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"[2] {side * side} points to Zarr (t_end 20): peak RSS {figures['peak_rss_mb']:.0f} MB "
          f"in {figures['seconds']:.1f} s")


def bench_dask(n: int, t_end: float) -> None:
    side = int(round(np.sqrt(n)))
    spec = parse_spec({"base": {"preset": "case_e", "t_end": t_end}, "chunk": 250,
                       "axes": {"d": np.linspace(0.02, 0.4, side).tolist(),
                                "gamma": np.linspace(0.0, 0.5, side).tolist()}})
    with tempfile.TemporaryDirectory() as tmp:
        local = run_sweep(spec, Path(tmp) / "local.zarr", progress=False)["seconds"]
        dask = run_sweep(spec, Path(tmp) / "dask.zarr", workers=2, progress=False)["seconds"]
    print(f"[3] {side * side} points, t_end {t_end:g}: local {local:.1f} s, 2-worker LocalCluster {dask:.1f} s "
          f"(cluster start included): dask/local = {dask / local:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    args = parser.parse_args()
    if args.quick:
        bench_throughput(200, 300.0)
        bench_memory(10_000)
        bench_dask(1_000, 100.0)
    else:
        bench_throughput(2_000, 300.0)
        bench_memory(100_000)
        bench_dask(10_000, 100.0)


if __name__ == "__main__":
    main()
