"""quasirigid-sim sweep: the Dataset contract, bad specs, resume after SIGKILL, Dask (local and real)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml
from sweep_support import free_port as _free_port
from sweep_support import open_store as _open
from sweep_support import write_spec as _write

from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.cli import main
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.dop853 import SolverStatus
from quasirigid_sim.core.integrator import failure_reason
from quasirigid_sim.core.layout import SUMMARY
from quasirigid_sim.core.summary import Verdict
from quasirigid_sim.sweep import SpecError, parse_spec, run_sweep

BIN = Path(sys.executable).parent
GRID = {"base": {"preset": "case_e", "t_end": 90.0}, "axes": {"d": [0.0, 0.1, 0.3], "gamma": [0.0, 0.5]},
        "chunk": 2}




#: a zarr (format 2) chunk file: not .zarray / .zattrs, nor a write in progress (<key>.<uuid>.partial)
CHUNK_KEY = re.compile(r"\d+(\.\d+)*")


def _written_flag_chunks(store: Path) -> list[str]:
    """Chunks of ``completed`` that are on disk whole: zarr renames a chunk into place once written,
    and the template stores no chunk of zeros (zarr skips chunks that hold only the fill value)."""
    folder = store / "completed"
    return [p.name for p in folder.iterdir() if CHUNK_KEY.fullmatch(p.name)] if folder.is_dir() else []


def _partial_writes(store: Path) -> list[Path]:
    return sorted(store.rglob("*.partial"))


def test_grid_dataset_follows_the_contract_and_matches_single_runs(tmp_path):
    out = tmp_path / "grid.zarr"
    assert main(["sweep", str(_write(tmp_path, GRID)), "--out", str(out), "--no-progress"]) == 0
    ds = _open(out)
    assert ds.sizes == {"d": 3, "gamma": 2, "axis": 3}
    for name in ("verdict", "flips", "first_flip_time", "last_flip_time", "relaxation_time",
                 "final_precession_angle", "tail_rate", "M_final", "I_final", "K_rot", "K_dil", "V_el",
                 "E_dissipated_diffusion", "E_dissipated_friction", "steps", "evaluations", "status",
                 "status_reason"):
        assert name in ds, name
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"], name
    assert ds["M_final"].dims == ("d", "gamma", "axis")
    # status_reason: a flag variable (the status codes) with its texts in attributes, no string per point
    assert all(ds[v].dtype.kind not in "USO" for v in ds.variables), {v: ds[v].dtype for v in ds.variables}
    reason = ds["status_reason"]
    assert reason.dtype == np.int8 and (reason == ds["status"]).all()
    assert list(reason.attrs["flag_values"]) == [int(s) for s in SolverStatus]
    assert reason.attrs["flag_meanings"].split() == [s.name.lower() for s in SolverStatus]
    assert reason.attrs["flag_texts"] == ["", *(failure_reason(s, None, None) for s in list(SolverStatus)[1:])]
    meanings = ds["verdict"].attrs["flag_meanings"].split()
    assert meanings[:2] == ["flipping", "relaxed"] and list(ds["verdict"].attrs["flag_values"]) == [int(v) for v in Verdict]
    assert ds.attrs["quasirigid_sim_version"]
    stored = json.loads(ds.attrs["spec"])   # the resolved spec: the preset read in, no name or path left
    assert "preset" not in stored["base"] and stored["base"]["sigma"] == 0.1 and stored["base"]["t_end"] == 90.0
    assert parse_spec(stored).parameters(5).as_mapping() == parse_spec(GRID).parameters(5).as_mapping()
    assert (ds["completed"] == 1).all() and (ds["status"] == 0).all()
    # one point against a single run with the same parameters
    params = SimParameters(d=0.3, gamma=0.5)
    single = simulate(params, 90.0, 0.05).summary()
    point = ds.sel(d=0.3, gamma=0.5)
    assert meanings[int(point.verdict)] == single.verdict
    assert float(point.K_rot) == single.final_energies["K_rot"]
    assert int(point.flips) == single.flip_count
    # no flip: NaN times, d = 0 points flip, d > 0 relax
    assert np.isnan(ds["first_flip_time"].sel(d=0.3)).all()
    assert (ds["verdict"].sel(d=0.0) == 0).all() and (ds["verdict"].sel(d=[0.1, 0.3]) == 1).all()


def test_random_design_has_a_sample_dimension_and_reproduces_with_its_seed(tmp_path):
    spec = {"base": {"preset": "case_e", "t_end": 20.0},
            "samples": {"n": 12, "seed": 7, "design": "lhs", "ranges": {"d2": [0.0, 0.4], "tilt": [1e-3, 0.1]}}}
    a, b = tmp_path / "a.zarr", tmp_path / "b.zarr"
    run_sweep(parse_spec(spec), a, progress=False)
    run_sweep(parse_spec(spec), b, progress=False)
    da, db = _open(a), _open(b)
    assert da.sizes["sample"] == 12 and da["d2"].dims == ("sample",)
    assert da.identical(db)
    values = np.sort(da["d2"].values)
    assert np.all((values >= 0) & (values <= 0.4))
    # Latin hypercube: one sample in each of the 12 strata of every range
    assert sorted(np.floor(values / 0.4 * 12).astype(int)) == list(range(12))


def test_a_thermal_point_has_its_own_path_whatever_the_chunking(tmp_path):
    # a point's random stream is its global index: chunk 1 used to give every point stream 0 (one path)
    base = {"base": {"preset": "case_e", "temperature": 0.05, "t_end": 20.0},
            "axes": {"d2": [0.1, 0.11, 0.12, 0.13]}}
    one, four = tmp_path / "one.zarr", tmp_path / "four.zarr"
    run_sweep(parse_spec({**base, "chunk": 1}), one, progress=False)
    run_sweep(parse_spec({**base, "chunk": 4}), four, progress=False)
    a, b = _open(one), _open(four)
    names = [n for n in a.data_vars if n != "completed"]
    for name in names:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=a[name].dtype.kind == "f"), name
    # and the points' paths differ: the last point's state is not the first's
    assert not np.array_equal(a["M_final"].values[0], a["M_final"].values[-1])


def test_temperature_and_seed_are_axes_and_each_point_is_its_own_run(tmp_path):
    spec = {"base": {"preset": "case_e", "t_end": 10.0}, "axes": {"temperature": [0.0, 0.02], "seed": [1, 2]}}
    out = tmp_path / "t.zarr"
    run_sweep(parse_spec(spec), out, progress=False)
    ds = _open(out)
    assert ds["temperature_final"].values.tolist() == [[0.0, 0.0], [0.02, 0.02]]
    angle = ds["final_precession_angle"].values
    assert angle[0, 0] == angle[0, 1] and angle[1, 0] != angle[1, 1]   # the seed matters at T > 0 only
    sweep = parse_spec(spec)
    params = [sweep.parameters(i) for i in range(4)]
    assert [p.seed for p in params] == [1, 2, 1, 2]
    rows = run_batch(Bodies.from_parameters(params, streams=np.arange(4)), sweep.t_end, sweep.dt_out, sweep.settings)
    assert np.array_equal(rows[:, SUMMARY.offset("final_precession_angle")], angle.ravel())
    refused = tmp_path / "bad.yaml"
    refused.write_text(yaml.safe_dump({**spec, "axes": {"seed": [1.5]}}))
    assert main(["sweep", str(refused), "--out", str(tmp_path / "bad.zarr")]) == 2


@pytest.mark.parametrize("spec, key", [
    ({"axes": {"dd": [0.1]}}, "axes.dd"),
    ({"axes": {"sigma": [0.0, 0.1]}}, "axes.sigma"),
    ({"axes": {"d": {"linspace": [0, 1]}}}, "axes.d"),
    ({"base": {"preset": "case_q"}, "axes": {"d": [0.1]}}, "base.preset"),
    ({"base": {"t_end": -1}, "axes": {"d": [0.1]}}, "base.t_end"),
    ({"axes": {"d": [0.1]}, "samples": {"n": 3, "ranges": {"d": [0, 1]}}}, "axes"),
    ({"samples": {"n": 0, "ranges": {"d": [0, 1]}}}, "samples.n"),
    ({"samples": {"n": 5, "design": "sobol", "ranges": {"d": [0, 1]}}}, "samples.design"),
    ({"samples": {"n": 5, "ranges": {"gamma": [0.5, 0.1]}}}, "samples.ranges.gamma"),
    ({"axes": {"d": [0.1]}, "thresholds": {"hold": 3}}, "thresholds.hold"),
    ({"axes": {"d": [0.1]}, "colour": 1}, "colour"),
    ({"axes": {"d": [10**400]}}, "axes.d"),
    ({"axes": {"d": [0.1]}, "chunk": 2.0}, "chunk"),
    ({"axes": {"d": [0.1]}, "thresholds": {"fit_min_samples": 2.5}}, "thresholds.fit_min_samples"),
    ({"samples": {"n": 5, "seed": -1, "ranges": {"d": [0, 1]}}}, "samples.seed"),
])
def test_bad_spec_is_one_line_naming_the_key_and_exit_2(tmp_path, capsys, spec, key):
    with pytest.raises(SpecError, match=f"'{key}'"):
        parse_spec(spec)
    assert main(["sweep", str(_write(tmp_path, spec)), "--out", str(tmp_path / "x.zarr")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"'{key}'" in err and "allowed" in err
    assert not (tmp_path / "x.zarr").exists()


def test_non_utf8_or_malformed_spec_and_existing_output_are_refused(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"axes: {d: [0.1]}\n\xff\xfe")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x.zarr")]) == 2
    bad.write_text("axes: {d: [0.1\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x.zarr")]) == 2
    taken = tmp_path / "taken.zarr"
    taken.mkdir()
    assert main(["sweep", str(_write(tmp_path, GRID)), "--out", str(taken)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and "UTF-8" in lines[0] and "YAML" in lines[1] and "--resume" in lines[2]


@pytest.mark.slow
def test_resume_after_sigkill_gives_the_same_dataset_bit_for_bit(tmp_path):
    spec = {"base": {"preset": "case_e", "t_end": 400.0},
            "axes": {"d": np.linspace(0.0, 0.4, 12).tolist(), "gamma": [0.0, 0.05, 0.5, 1.0]}, "chunk": 2}
    path = _write(tmp_path, spec)
    reference = tmp_path / "reference.zarr"
    run_sweep(parse_spec(yaml.safe_load(path.read_text())), reference, progress=False)
    crashed = tmp_path / "crashed.zarr"
    cmd = [str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", str(crashed), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    seen: list[str] = []
    while time.monotonic() < deadline and proc.poll() is None:
        seen = _written_flag_chunks(crashed)
        if len(seen) >= 3:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    partial = xr.open_zarr(crashed, consolidated=False).load()
    done = int(partial["completed"].sum())
    assert 2 * len(seen) <= done < 48        # chunks of 2 points: at least the flags seen on disk
    rc = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=120)
    assert rc.returncode == 0, rc.stderr
    assert _open(crashed).identical(_open(reference))


#: runs the CLI in a process that SIGKILLs itself at the N-th time zarr renames a finished
#: ``.partial`` write into place at a key matching a pattern: the crash leaves that write behind
KILL_AT_RENAME = """
import os, re, signal, sys
from pathlib import Path
n_kill, key, count = int(sys.argv[1]), re.compile(sys.argv[2]), [0]
def hook(event, args):
    if event == "os.rename" and str(args[0]).endswith(".partial") and key.fullmatch(Path(args[1]).as_posix()):
        count[0] += 1
        if count[0] == n_kill:
            os.kill(os.getpid(), signal.SIGKILL)
sys.addaudithook(hook)
from quasirigid_sim.cli import main
from quasirigid_sim.core.summary import Verdict
sys.exit(main(sys.argv[3:]))
"""
SMALL = {"base": {"preset": "case_e", "t_end": 40.0}, "axes": {"d": [0.0, 0.1, 0.2, 0.3], "gamma": [0.0, 0.5]},
         "chunk": 2}


@pytest.mark.slow
@pytest.mark.parametrize("n_kill, key, debris_in", [
    (3, r".*/completed/\d+\.\d+", "completed"),   # the third chunk's flags: data written, flags not
    (3, r".*/drift_fallbacks/\d+\.\d+", "drift_fallbacks"),   # the third chunk's data, its flags not written
])
def test_sigkill_mid_write_leaves_debris_that_readers_ignore_and_resume_removes(tmp_path, n_kill, key, debris_in):
    path = _write(tmp_path, SMALL)
    reference = tmp_path / "reference.zarr"
    run_sweep(parse_spec(SMALL), reference, progress=False)
    crashed = tmp_path / "crashed.zarr"
    args = ["sweep", str(path), "--out", str(crashed), "--no-progress"]
    killed = subprocess.run([sys.executable, "-c", KILL_AT_RENAME, str(n_kill), key, *args], capture_output=True,
                            timeout=120)
    assert killed.returncode == -signal.SIGKILL
    debris = _partial_writes(crashed)   # zarr writes keys concurrently: the one killed, maybe others
    folders = {p.parent.resolve() for p in debris}
    if debris_in == "completed":
        assert folders == {(crashed / debris_in).resolve()}, debris
    else:   # a block's data arrays are written together, its flags after them
        assert (crashed / debris_in).resolve() in folders and (crashed / "completed").resolve() not in folders
    # readers: the consolidated metadata and every chunk are whole; the debris is never opened
    assert int(_open(crashed)["completed"].sum()) == 4
    assert main(["sweep-plot", str(crashed), "--x", "d", "--y", "gamma", "--out", str(tmp_path / "p.png")]) == 0
    rc = subprocess.run([str(BIN / "quasirigid-sim"), *args, "--resume"], capture_output=True, text=True,
                        timeout=120)
    assert rc.returncode == 0, rc.stderr
    assert f"removed {len(debris)} half-written keys" in rc.stdout
    assert _partial_writes(crashed) == []
    assert _open(crashed).identical(_open(reference))
    with warnings.catch_warnings():   # nothing left that an unconsolidated listing would warn about
        warnings.simplefilter("error")
        assert xr.open_zarr(crashed, consolidated=False).load().identical(_open(reference))


@pytest.mark.slow
def test_local_cluster_of_two_worker_processes_gives_the_same_dataset(tmp_path):
    local, dask = tmp_path / "local.zarr", tmp_path / "dask.zarr"
    run_sweep(parse_spec(GRID), local, progress=False)
    assert main(["sweep", str(_write(tmp_path, GRID)), "--out", str(dask), "--workers", "2",
                 "--no-progress"]) == 0
    assert _open(dask).identical(_open(local))



@pytest.fixture
def dask_cluster(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1, ended by their pids."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    procs = {"scheduler": subprocess.Popen(
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
         "--dashboard-address", "127.0.0.1:0"], env=env,
        stdout=open(logs / "scheduler.log", "w"), stderr=subprocess.STDOUT)}
    for k in range(2):
        procs[f"worker{k}"] = subprocess.Popen(
            [str(BIN / "dask"), "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
             "--nworkers", "1", "--dashboard-address", "127.0.0.1:0", "--no-nanny"], env=env,
            stdout=open(logs / f"worker{k}.log", "w"), stderr=subprocess.STDOUT)
    from dask.distributed import Client

    client = Client(address, timeout="30s")
    client.wait_for_workers(2, timeout=60)
    yield address, client, procs
    client.close()
    for proc in procs.values():
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


@pytest.mark.slow
def test_real_dask_scheduler_and_workers_give_the_same_dataset(tmp_path, dask_cluster):
    address, _, _ = dask_cluster
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    run_sweep(parse_spec(GRID), local, progress=False)
    rc = subprocess.run([str(BIN / "quasirigid-sim"), "sweep", str(_write(tmp_path, GRID)), "--out", str(remote),
                         "--scheduler", address, "--no-progress"], capture_output=True, text=True, timeout=180)
    assert rc.returncode == 0, rc.stderr
    assert _open(remote).identical(_open(local))


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_is_retried_and_the_result_is_the_same(tmp_path, dask_cluster):
    address, client, procs = dask_cluster
    spec = {"base": {"preset": "case_e", "t_end": 300.0},
            "axes": {"d": np.linspace(0.0, 0.4, 8).tolist(), "gamma": [0.0, 0.05, 0.5]}, "chunk": 1}
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    run_sweep(parse_spec(spec), local, progress=False)
    killed = []

    def kill_one(written: int) -> None:
        if written == 3 and not killed:
            os.kill(procs["worker0"].pid, signal.SIGKILL)
            killed.append(written)

    run_sweep(parse_spec(spec), remote, client=client, progress=False, on_block=kill_one)
    assert killed and procs["worker0"].wait(10) == -signal.SIGKILL
    assert _open(remote).identical(_open(local))


@pytest.mark.slow
def test_sweep_plot_draws_the_maps(tmp_path):
    out = tmp_path / "grid.zarr"
    run_sweep(parse_spec(GRID), out, progress=False)
    png = tmp_path / "map.png"
    assert main(["sweep-plot", str(out), "--x", "d", "--y", "gamma", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert main(["sweep-plot", str(out), "--x", "sigma", "--y", "gamma", "--out", str(png)]) == 2
