"""Sweep throughput, side by side in one run (issue targets in brackets).

0. Issue 15's 3000 points (case (e), d ~ U[0.02, 0.4], γ ~ U[0, 0.5], t_end 300):
   run_batch(workers=1) on SIMD lanes vs today's scalar batch, the parent commit
   f7f864d's core run in a child process from a git snapshot (benchmarks/baseline.py),
   alternated and repeated [per core ≥ 2.5×, stretch 4×]; 2 workers vs 1 [≥ 1.9×];
   where the lanes' time goes (steps / dense output and samples / observer).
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
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline import Baseline  # noqa: E402
from golden_runs import issue_points  # noqa: E402
from plain_reference import solve_reference  # noqa: E402

from quasirigid_sim import SimParameters, simulate  # noqa: E402
from quasirigid_sim.core.batch import Bodies, default_workers, run_batch, run_lanes  # noqa: E402
from quasirigid_sim.core.lanes import lane_count  # noqa: E402
from quasirigid_sim.sweep import parse_spec, run_sweep  # noqa: E402


def points(n: int, seed: int = 1) -> list[SimParameters]:
    rng = np.random.default_rng(seed)
    return [SimParameters(d=rng.uniform(0.05, 0.2), gamma=rng.uniform(0.02, 0.1), sigma=rng.uniform(0.05, 0.15),
                          initial_rotvec=[np.pi / 2, 0.0, rng.uniform(0.005, 0.02)]) for _ in range(n)]


def _spread(values: list[float]) -> str:
    v = np.array(values)
    return f"{np.median(v):.2f} [{v.min():.2f}, {v.max():.2f}]"


def _digest(rows: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(rows).tobytes()).hexdigest()


def bench_lanes(n: int, reps: int, t_end: float = 300.0, dt_out: float = 0.05) -> None:
    """[0] run_batch on lanes vs the scalar batch of f7f864d, paired in each repetition."""
    bodies = Bodies.from_parameters(issue_points()[::3000 // n][:n])
    lanes = lane_count()
    with tempfile.TemporaryDirectory() as tmp, Baseline() as old:
        path, warm = f"{tmp}/bodies.npz", f"{tmp}/warm.npz"
        np.savez(path, y0=bodies.y0, packed=bodies.packed, rtol=bodies.rtol, atol=bodies.atol)
        np.savez(warm, y0=bodies.y0[:16], packed=bodies.packed[:16], rtol=bodies.rtol[:16], atol=bodies.atol[:16])
        small = Bodies(bodies.y0[:16], bodies.packed[:16], bodies.rtol[:16], bodies.atol[:16])
        for workers in (1, 2):   # compiled (or loaded) before anything is timed
            old.call("batch", path=warm, t_end=2.0, dt_out=dt_out, workers=workers)
            for count in (lanes, 1):
                run_batch(small, 2.0, dt_out, workers=workers, lanes=count)
        run_lanes(small, 2.0, dt_out, workers=1, observe=False)
        run_batch(small, 2.0, 2.0, workers=1)
        times: dict[str, list[tuple[float, float]]] = {}
        same = True

        def new(key: str, **kw: object) -> None:
            nonlocal same
            dt = kw.pop("dt", dt_out)
            wall, cpu = time.perf_counter(), time.process_time()
            rows = run_lanes(bodies, t_end, dt, **kw)
            times.setdefault(key, []).append((time.perf_counter() - wall, time.process_time() - cpu))
            if dt == dt_out and kw.get("observe", True):
                same &= _digest(rows) == reference

        for _ in range(reps):
            got = old.call("batch", path=path, t_end=t_end, dt_out=dt_out, workers=1)
            reference = got["digest"]
            times.setdefault("old1", []).append((got["wall"], got["cpu"]))
            new("new1", workers=1)
            new("new2", workers=2)
            new("one lane", workers=1, lanes=1)
            new("no observer", workers=1, observe=False)
            new("no samples", workers=1, dt=t_end)
            got = old.call("batch", path=path, t_end=t_end, dt_out=dt_out, workers=2)
            same &= got["digest"] == reference
            times.setdefault("old2", []).append((got["wall"], got["cpu"]))
    wall = {k: np.array([w for w, _ in v]) for k, v in times.items()}
    cpu = {k: np.array([c for _, c in v]) for k, v in times.items()}
    print(f"[0] issue 15's set: {n} points, t = 0..{t_end:g}, samples every {dt_out:g}; {lanes} lanes "
          f"(this CPU); {reps} paired repetitions, median [min, max]; load average {os.getloadavg()[0]:.1f}")
    print(f"    rows bit-identical to the scalar batch of {old.commit} (1 and 2 workers, 1 and {lanes} lanes): "
          f"{same}")
    for key, label in (("old1", f"scalar batch ({old.commit}), 1 worker"), ("new1", "lanes, 1 worker"),
                       ("one lane", "lanes=1 (the scalar path), 1 worker"), ("old2", "scalar batch, 2 workers"),
                       ("new2", "lanes, 2 workers")):
        print(f"    {label:38s} {n / np.median(cpu[key]):7.0f} runs per CPU-s, "
              f"{n / np.median(wall[key]):7.0f} runs/s wall")
    print(f"    per core, lanes / scalar (CPU time)      {_spread(list(cpu['old1'] / cpu['new1']))}   [≥ 2.5, stretch 4]")
    print(f"    per core, lanes / scalar (wall)          {_spread(list(wall['old1'] / wall['new1']))}")
    print(f"    per core, lanes=1 / scalar (CPU time)    {_spread(list(cpu['old1'] / cpu['one lane']))}")
    print(f"    all cores, lanes 2 workers / 1 (wall)    {_spread(list(wall['new1'] / wall['new2']))}   [≥ 1.9]")
    print(f"    CPU per run, lanes 2 workers / 1         {_spread(list(cpu['new2'] / cpu['new1']))}")
    print(f"    scalar batch, 2 workers / 1 (wall)       {_spread(list(wall['old1'] / wall['old2']))}")
    full, unobserved, unsampled = (float(np.median(cpu[k])) for k in ("new1", "no observer", "no samples"))
    print(f"    where the lanes' time goes (CPU, 1 worker; no observer {n / unobserved:.0f}, no samples "
          f"{n / unsampled:.0f} runs/s): steps {unsampled / full:.0%}, dense output and samples "
          f"{(unobserved - unsampled) / full:.0%}, observer {(full - unobserved) / full:.0%}")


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
        bench_lanes(300, 3)
        bench_throughput(200, 300.0)
        bench_memory(10_000)
        bench_dask(1_000, 100.0)
    else:
        bench_lanes(3000, 5)
        bench_throughput(2_000, 300.0)
        bench_memory(100_000)
        bench_dask(10_000, 100.0)


if __name__ == "__main__":
    main()
