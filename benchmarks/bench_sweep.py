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
2. Start-up: `quasirigid-sim --help` beside `python -c pass` and `import numpy`
   [< 0.3 s], and a whole 1-point sweep process [< 1 s]; best and median of repeats, wall and CPU.
3. Whole process: `quasirigid-sim sweep` on issue 15's box as a 3000-point random design
   (t_end 300) against the in-process run_batch of the same bodies on every core, alternated
   [≥ 90 %, start-up included].
4. Per-point overhead: a random design at t_end 0.1 (a few steps per body), the whole
   run_sweep (parse, pack, run, write) against run_batch alone on the same bodies [≤ 10 µs
   per point].
5. 10⁷ points of a random design at t_end 0.1 (child processes, so the figures are their own):
   the driver's peak RSS locally, and the driver's and each worker's on a 2-worker
   LocalCluster [≤ 500 MB each]; time per point.
6. 10⁶ points at t_end 0.1: local vs a 2-worker Dask LocalCluster, alternated [within 10 %]: a cluster
   already running (run_sweep(client=...)), and `quasirigid-sim sweep --workers 2` against the local CLI
   (whole processes, the cluster's start included); what the fixed cost is made of.

    .venv/bin/python benchmarks/bench_sweep.py [--quick] [--only 2,3,...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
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
from quasirigid_sim.core.layout import N_SUMMARY, SUMMARY  # noqa: E402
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
            if dt == dt_out and kw.get("observe", True):   # the old commit's columns of today's row
                same &= _digest(rows[:, columns]) == reference

        for _ in range(reps):
            got = old.call("batch", path=path, t_end=t_end, dt_out=dt_out, workers=1)
            reference = got["digest"]
            columns = np.concatenate([np.arange(N_SUMMARY)[SUMMARY.slice(name)] for name in got["fields"]])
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


BIN = Path(sys.executable).parent
#: the issue's box (d ~ U[0.02, 0.4], γ ~ U[0, 0.5], case (e)) as a random design
BOX = {"d": [0.02, 0.4], "gamma": [0.0, 0.5]}


def _design(n: int, t_end: float, chunk: int, seed: int = 3) -> dict:
    return {"base": {"preset": "case_e", "t_end": t_end}, "chunk": chunk,
            "samples": {"n": n, "seed": seed, "design": "random", "ranges": BOX}}


def _wall(argv: list[str]) -> float:
    return _run(argv)[0]


def _run(argv: list[str]) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system) of a child process."""
    before = os.times()
    start = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True)
    wall, after = time.perf_counter() - start, os.times()
    return wall, (after.children_user - before.children_user) + (after.children_system - before.children_system)


def bench_startup(reps: int) -> None:
    """[2] --help and a 1-point sweep, each a fresh process: wall and CPU (user + system) seconds."""
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "one.yaml"
        spec.write_text(json.dumps(_design(1, 1.0, 1)))
        _wall([str(BIN / "quasirigid-sim"), "sweep", str(spec), "--out", f"{tmp}/warm.zarr", "--no-progress"])
        times: dict[str, list[tuple[float, float]]] = {}
        for k in range(reps):
            for key, argv in (("python -c pass", [py, "-c", "pass"]), ("python -c 'import numpy'", [py, "-c", "import numpy"]),
                              ("quasirigid-sim --help", [str(BIN / "quasirigid-sim"), "--help"]),
                              ("quasirigid-sim sweep (1 point)", [str(BIN / "quasirigid-sim"), "sweep", str(spec), "--out",
                                                                  f"{tmp}/one{k}.zarr", "--no-progress"])):
                times.setdefault(key, []).append(_run(argv))
    print(f"[2] start-up, {reps} fresh processes each, wall best / median, CPU (user + system) best / median; "
          f"load average {os.getloadavg()[0]:.1f}")
    for key, target in (("python -c pass", ""), ("python -c 'import numpy'", ""), ("quasirigid-sim --help", "[< 0.3 s]"),
                        ("quasirigid-sim sweep (1 point)", "[< 1 s]")):
        wall, cpu = (np.array([t[i] for t in times[key]]) for i in (0, 1))
        print(f"    {key:32s} {wall.min():6.3f} s / {np.median(wall):6.3f} s   CPU {cpu.min():6.3f} s / "
              f"{np.median(cpu):6.3f} s   {target}")


def bench_whole_process(n: int, reps: int, t_end: float = 300.0) -> None:
    """[3] the CLI's sweep against run_batch of the same bodies in this process; between them run_sweep in
    this process (the chunks' pipeline and writes, without the start-up)."""
    raw = _design(n, t_end, 256)
    spec = parse_spec(raw)
    bodies = spec.bodies(np.arange(spec.size))
    run_batch(bodies.subset(np.arange(16)), 2.0, spec.dt_out)
    inproc, sweep, cli = [], [], []   # (wall, CPU) seconds
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "spec.yaml"
        path.write_text(json.dumps(raw))
        for k in range(reps):
            wall, cpu = time.perf_counter(), time.process_time()
            run_batch(bodies, spec.t_end, spec.dt_out, spec.settings)
            inproc.append((time.perf_counter() - wall, time.process_time() - cpu))
            wall, cpu = time.perf_counter(), time.process_time()
            run_sweep(parse_spec(raw), Path(tmp) / f"r{k}.zarr", progress=False)
            sweep.append((time.perf_counter() - wall, time.process_time() - cpu))
            cli.append(_run([str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", f"{tmp}/s{k}.zarr",
                             "--no-progress"]))
    wall = {k: np.array([t[0] for t in v]) for k, v in (("batch", inproc), ("sweep", sweep), ("cli", cli))}
    cpu = {k: np.array([t[1] for t in v]) for k, v in (("batch", inproc), ("sweep", sweep), ("cli", cli))}
    print(f"[3] whole process: {n} points (issue 15's box, random design), t_end {t_end:g}, {default_workers()} cores, "
          f"chunk 256, {reps} alternated repetitions, wall and CPU (user + system) seconds; load average "
          f"{os.getloadavg()[0]:.1f}")
    for key, label, what in (("batch", "run_batch in process", ""), ("sweep", "run_sweep in process", ": chunks and writes"),
                             ("cli", "quasirigid-sim sweep", ", start-up and writes included")):
        print(f"    {label}   {n / np.median(wall[key]):7.0f} runs/s   ({_spread(list(wall[key]))} s{what}; CPU "
              f"{_spread(list(cpu[key]))} s)")
    print(f"    run_sweep / run_batch  {_spread(list(wall['batch'] / wall['sweep']))}   (CPU seconds "
          f"{_spread(list(cpu['batch'] / cpu['sweep']))})")
    print(f"    sweep / run_batch      {_spread(list(wall['batch'] / wall['cli']))}   [≥ 0.9]   (CPU seconds "
          f"{_spread(list(cpu['batch'] / cpu['cli']))})")


def bench_overhead(n: int, reps: int, chunk: int = 50_000) -> None:
    """[4] µs per point of a t_end 0.1 sweep, and of run_batch alone on the same bodies."""
    raw = _design(n, 0.1, chunk)
    spec = parse_spec(raw)
    run_batch(spec.bodies(np.arange(16)), 0.1, spec.dt_out)
    whole, kernel, pack = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(reps):
            start = time.perf_counter()
            run_sweep(parse_spec(raw), Path(tmp) / f"s{k}.zarr", progress=False)
            whole.append(time.perf_counter() - start)
            start = time.perf_counter()
            bodies = spec.bodies(np.arange(spec.size))
            pack.append(time.perf_counter() - start)
            start = time.perf_counter()
            run_batch(bodies, spec.t_end, spec.dt_out, spec.settings)
            kernel.append(time.perf_counter() - start)
    us = 1e6 / n
    print(f"[4] per-point overhead: {n} points of a random design, t_end 0.1 (dt_out 0.05), chunk {chunk}, "
          f"{default_workers()} cores, {reps} alternated repetitions, µs per point (wall)")
    print(f"    run_sweep (parse, pack, run, write)   {_spread([w * us for w in whole])}   [≤ 10]")
    print(f"    run_batch alone (the same bodies)     {_spread([w * us for w in kernel])}")
    print(f"    packing the bodies (spec.bodies)      {_spread([w * us for w in pack])}")
    print(f"    sweep less run_batch                  {_spread([(w - k) * us for w, k in zip(whole, kernel, strict=True)])}")


RSS_CHILD = """
import json, resource, sys, time
from quasirigid_sim.sweep import parse_spec, run_sweep
from quasirigid_sim.sweep.runner import local_cluster
def peak():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
start = time.perf_counter()
spec = parse_spec(json.loads(sys.argv[1]))
if sys.argv[3] == "dask":
    from dask.distributed import Client
    cluster = local_cluster(2)
    client = Client(cluster)
    t0 = time.perf_counter()
    run_sweep(spec, sys.argv[2], client=client, progress=False)
    seconds = time.perf_counter() - t0
    workers = sorted(client.run(peak).values())
    client.close(); cluster.close()
else:
    t0 = time.perf_counter()
    run_sweep(spec, sys.argv[2], progress=False)
    seconds, workers = time.perf_counter() - t0, []
print(json.dumps({"seconds": seconds, "total": time.perf_counter() - start, "driver_mb": peak(),
                  "workers_mb": workers}))
"""


def _child(raw: dict, out: str, mode: str) -> dict:
    done = subprocess.run([sys.executable, "-c", RSS_CHILD, json.dumps(raw), out, mode], capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_memory(n: int, chunk: int = 50_000) -> None:
    """[5] peak RSS of the driver (and the workers) for n points at t_end 0.1."""
    raw = _design(n, 0.1, chunk)
    with tempfile.TemporaryDirectory() as tmp:
        local = _child(raw, f"{tmp}/local.zarr", "local")
        shutil.rmtree(f"{tmp}/local.zarr")
        dask = _child(raw, f"{tmp}/dask.zarr", "dask")
    print(f"[5] {n:.0e} points, random design, t_end 0.1, chunk {chunk}: peak RSS [≤ 500 MB each]")
    print(f"    local ({default_workers()} threads): driver {local['driver_mb']:.0f} MB; "
          f"{local['seconds'] / n * 1e6:.2f} µs per point ({local['seconds']:.0f} s)")
    print(f"    2-worker LocalCluster: driver {dask['driver_mb']:.0f} MB, workers "
          f"{', '.join(f'{w:.0f}' for w in dask['workers_mb'])} MB; {dask['seconds'] / n * 1e6:.2f} µs per point "
          f"({dask['seconds']:.0f} s, cluster start excluded)")


def bench_dask(n: int, reps: int, chunk: int = 50_000) -> None:
    """[6] local vs a 2-worker LocalCluster, alternated: started by ``quasirigid-sim sweep --workers 2`` (whole
    processes, against the local one: start-ups included), and already running (``run_sweep(client=...)`` in
    this process against the local run_sweep here: a long-lived cluster, as in the README's HPC example)."""
    from dask.distributed import Client

    from quasirigid_sim.sweep.runner import local_cluster

    raw = _design(n, 0.1, chunk)
    spec = parse_spec(raw)
    local, running, local_cli, started = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "spec.yaml"
        path.write_text(json.dumps(raw))

        def sweep(name: str, **kw: object) -> float:
            seconds = run_sweep(spec, Path(tmp) / name, progress=False, **kw)["seconds"]
            shutil.rmtree(Path(tmp) / name)
            return seconds

        def cli(name: str, *flags: str) -> float:
            seconds = _wall([str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", f"{tmp}/{name}",
                             "--no-progress", *flags])
            shutil.rmtree(Path(tmp) / name)
            return seconds

        sweep("warm.zarr")   # this process's kernels loaded, as a running cluster's are after its first sweep
        start = time.perf_counter()
        cluster = local_cluster(2)   # (its workers also import this script's modules: spawn re-imports __main__)
        client = Client(cluster)
        cluster_start = time.perf_counter() - start
        try:
            first = sweep("first.zarr", client=client)   # the workers import the core and load its kernels
            for k in range(reps):
                local.append(sweep(f"local{k}.zarr"))
                running.append(sweep(f"running{k}.zarr", client=client))
                local_cli.append(cli(f"cli{k}.zarr"))
                started.append(cli(f"workers{k}.zarr", "--workers", "2"))
        finally:
            client.close()
            cluster.close()
    print(f"[6] {n:.0e} points, t_end 0.1, chunk {chunk}, {reps} alternated repetitions; load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"    cluster already running: run_sweep local {_spread(local)} s, on the cluster {_spread(running)} s; "
          f"cluster / local {_spread(list(np.array(running) / np.array(local)))}   [≤ 1.1]")
    print(f"    quasirigid-sim sweep: local {_spread(local_cli)} s, --workers 2 {_spread(started)} s (the cluster's "
          f"start included); --workers 2 / local {_spread(list(np.array(started) / np.array(local_cli)))}   [≤ 1.1]")
    print(f"    fixed cost: --workers 2 takes {np.median(started) - np.median(local_cli):.2f} s more than local; "
          f"starting a cluster here {cluster_start:.2f} s (scheduler, 2 nannies spawning their workers), its first "
          f"sweep {first - np.median(running):.2f} s more than the next ones (the workers import the core and load "
          "its kernels)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    parser.add_argument("--only", default="0,1,2,3,4,5,6", help="the sections to run (comma-separated numbers)")
    args = parser.parse_args()
    only = {int(k) for k in args.only.split(",")}
    quick = args.quick
    sections = {
        0: lambda: bench_lanes(300, 3) if quick else bench_lanes(3000, 5),
        1: lambda: bench_throughput(200 if quick else 2_000, 300.0),
        2: lambda: bench_startup(3 if quick else 7),
        3: lambda: bench_whole_process(300 if quick else 3000, 2 if quick else 3),
        4: lambda: bench_overhead(20_000 if quick else 1_000_000, 2 if quick else 3, 5_000 if quick else 50_000),
        5: lambda: bench_memory(100_000 if quick else 10_000_000, 10_000 if quick else 20_000),
        6: lambda: bench_dask(100_000 if quick else 1_000_000, 1 if quick else 2, 10_000 if quick else 20_000),
    }
    for key in sorted(only):
        sections[key]()


if __name__ == "__main__":
    main()
