"""A resumed sweep store is the store an uninterrupted run writes (issue 13 items 1, 2, 3, 5, 6): its identity
is the resolved spec and the version, every chunk it skips is proven, creation is whole or absent, a store
that is not this sweep's is one line, and SIGINT, a full disk or an unreachable scheduler stop in one line
with the store resumable."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import xarray as xr
from sweep_support import free_port as _free_port
from sweep_support import open_store as _open
from sweep_support import write_spec as _write

from quasirigid_sim.cli import main
from quasirigid_sim.core.parameters import ParameterError
from quasirigid_sim.sweep import load_spec, parse_spec, run_sweep
from quasirigid_sim.sweep.runner import create_store

BIN = Path(sys.executable).parent
SMALL = {"base": {"preset": "case_e", "t_end": 40.0}, "axes": {"d": [0.0, 0.1, 0.2, 0.3], "gamma": [0.0, 0.5]},
         "chunk": 2}   # 4 blocks of (1 d × 2 γ): chunk keys 0.0 … 3.0
LONG = {"base": {"preset": "case_e", "t_end": 4000.0},   # long enough that a Ctrl-C lands mid-run
        "axes": {"d": np.linspace(0.0, 0.4, 12).tolist(), "gamma": [0.0, 0.05, 0.5, 1.0]}, "chunk": 2}




@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """SMALL run once, uninterrupted."""
    out = tmp_path_factory.mktemp("reference") / "reference.zarr"
    run_sweep(parse_spec(SMALL), out, progress=False)
    return out


def _listing(path: Path) -> list[tuple[str, int]]:
    if path.is_file():
        return [(path.name, path.stat().st_size)]
    return sorted((str(p.relative_to(path)), p.stat().st_size if p.is_file() else -1) for p in path.rglob("*"))


def _one_line(capsys, rc: int, argv: list[str], *fragments: str) -> str:
    assert main(argv) == rc
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and all(f in err for f in fragments), err
    return err


# --- item 3: creation is whole or absent ------------------------------------------------------------------

#: the CLI in a process that SIGKILLs itself at the N-th os.rename (zarr renames each key into place; the
#: store's folder is renamed last): every stage of creating a store
KILL_AT_RENAME = """
import os, signal, sys
count = [0]
def hook(event, args):
    if event == "os.rename":
        count[0] += 1
        if count[0] == int(sys.argv[1]):
            os.kill(os.getpid(), signal.SIGKILL)
sys.addaudithook(hook)
from quasirigid_sim.cli import main
sys.exit(main(sys.argv[2:]))
"""
#: creating SMALL's store renames 61 keys (metadata and coordinates only, no data chunk): the first .zgroup,
#: .zattrs, then the arrays' and coordinates' keys (created concurrently: in no fixed order), the consolidated
#: metadata (59), the last group key (60), the folder itself (61)
CREATION_RENAMES = 61


@pytest.mark.slow
@pytest.mark.parametrize("n_kill", [1, 2, 10, 50, CREATION_RENAMES - 2, CREATION_RENAMES - 1, CREATION_RENAMES])
def test_a_kill_at_any_stage_of_creation_leaves_no_store_and_the_next_run_completes(tmp_path, reference, n_kill):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "crashed.zarr"
    args = ["sweep", str(path), "--out", str(out), "--no-progress"]
    killed = subprocess.run([sys.executable, "-c", KILL_AT_RENAME, str(n_kill), *args], capture_output=True,
                            timeout=120)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".creating")]   # the hidden sibling
    resume = ["--resume"] if n_kill % 2 else []   # either way: there is no store to resume
    assert main([*args, *resume]) == 0
    assert _open(out).identical(_open(reference))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".creating")]


def test_a_creation_that_fails_leaves_nothing_once_its_other_writes_have_ended(tmp_path, monkeypatch):
    """One key's write fails (a full disk) while the template's other keys are written concurrently: the
    error is raised once they have all ended, so the clean-up is not undone by a write still under way."""
    import errno

    import zarr.storage._local as local

    real = local._put

    def put(path, value, exclusive=False):
        if path.parent.name == "verdict" and path.name == ".zarray":
            raise OSError(errno.ENOSPC, "No space left on device")
        time.sleep(0.05)   # the others are still writing when that one fails
        return real(path, value, exclusive)

    monkeypatch.setattr(local, "_put", put)
    out = tmp_path / "s.zarr"
    with pytest.raises(ParameterError, match="nothing was left behind"):
        create_store(parse_spec(SMALL), out)
    time.sleep(0.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_resumed_store_with_a_coordinate_of_fill_values_has_nothing_to_repair(tmp_path, capsys):
    # replicas: 1 makes the coordinate replica = [0], int64's fill value: its chunk was not written, and
    # every --resume "rewrote 1 damaged coordinates"
    spec = {"base": {"preset": "case_e", "t_end": 2.0, "temperature": 0.01}, "axes": {"d": [0.1, 0.2]},
            "replicas": 1}
    path = _write(tmp_path, spec)
    out = tmp_path / "s.zarr"
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    assert (out / "replica" / "0").is_file()
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--no-progress", "--resume"]) == 0
    assert "rewrote" not in capsys.readouterr().out


def test_a_store_whose_creation_completed_has_every_array_checksummed(reference):
    for zarray in reference.glob("*/.zarray"):
        assert {"id": "crc32"} in json.loads(zarray.read_text())["filters"], zarray


# --- item 2: --resume proves what it skips ----------------------------------------------------------------

def _damage(chunk: Path, how: str) -> None:
    data = chunk.read_bytes()
    if how == "deleted":
        chunk.unlink()
    elif how == "bit_flipped":
        flipped = bytearray(data)
        flipped[len(data) // 2] ^= 0x10
        chunk.write_bytes(bytes(flipped))
    else:
        chunk.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("key", ["verdict/0.0", "K_rot/1.0", "M_final/2.0.0", "status_reason/3.0", "flips/1.0",
                                 "completed/2.0"])
@pytest.mark.parametrize("how", ["deleted", "bit_flipped", "truncated"])
def test_resume_runs_again_every_block_with_a_damaged_chunk(tmp_path, capsys, reference, key, how):
    out = tmp_path / "damaged.zarr"
    shutil.copytree(reference, out)
    _damage(out / key, how)
    argv = ["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--resume", "--no-progress"]
    assert main(argv) == 0
    assert "1 chunks run" in capsys.readouterr().out
    assert _open(out).identical(_open(reference))
    assert main(argv) == 0 and "0 chunks run" in capsys.readouterr().out


def test_a_damaged_coordinate_is_rewritten(tmp_path, capsys, reference):
    out = tmp_path / "damaged.zarr"
    shutil.copytree(reference, out)
    _damage(out / "d" / "0", "bit_flipped")
    assert main(["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--resume", "--no-progress"]) == 0
    assert "rewrote 1 damaged coordinates" in capsys.readouterr().out
    assert _open(out).identical(_open(reference))


# --- item 1: the store's identity is its resolved inputs -------------------------------------------------

def _stop_after(blocks: int):
    def stop(written: int) -> None:
        if written == blocks:
            raise RuntimeError("stopped on purpose")
    return stop


def _with_file(folder: Path, sigma: float) -> Path:
    (folder / "body.yaml").write_text(f"/**:\n  ros__parameters:\n    sigma: {sigma}\n")
    return _write(folder, {**SMALL, "base": {"file": "body.yaml", "t_end": 40.0}})


def test_resume_refuses_an_edited_base_file_naming_what_changed(tmp_path, capsys):
    spec = _with_file(tmp_path, 0.1)
    out = tmp_path / "s.zarr"
    with pytest.raises(RuntimeError, match="on purpose"):
        run_sweep(load_spec(spec), out, progress=False, on_block=_stop_after(1))
    _with_file(tmp_path, 0.02)
    before = _listing(out)
    _one_line(capsys, 2, ["sweep", str(spec), "--out", str(out), "--resume"], "'out'", "base.sigma: stored 0.1, now 0.02")
    assert _listing(out) == before


def test_resume_refuses_a_store_of_another_version(tmp_path, capsys, reference):
    out = tmp_path / "old.zarr"
    shutil.copytree(reference, out)
    meta = json.loads((out / ".zmetadata").read_text())
    meta["metadata"][".zattrs"]["quasirigid_sim_version"] = "0.0.1"
    (out / ".zmetadata").write_text(json.dumps(meta))
    _one_line(capsys, 2, ["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--resume"],
              "written by quasirigid_sim 0.0.1")


def test_a_base_file_edited_during_a_run_changes_nothing_it_writes(tmp_path, reference):
    spec = _with_file(tmp_path, 0.1)   # case_e's sigma: the reference's points
    (tmp_path / "body.yaml").write_text((Path(__file__).parents[1] / "config" / "case_e.yaml").read_text())
    out = tmp_path / "s.zarr"

    def edit(written: int) -> None:
        if written == 1:
            _with_file(tmp_path, 0.02)

    run_sweep(load_spec(spec), out, progress=False, on_block=edit)
    ds, ref = _open(out), _open(reference)
    assert ds.drop_attrs().identical(ref.drop_attrs())   # the spec attribute names no preset, the points agree


# --- item 5: what is not this sweep's store is one line, and left as it was --------------------------------

def _foreign(out: Path) -> None:
    xr.Dataset({"x": ("i", np.arange(4.0))}).to_zarr(out, zarr_format=2, consolidated=False)


def _foreign_consolidated(out: Path) -> None:
    xr.Dataset({"x": ("i", np.arange(4.0))}).to_zarr(out, zarr_format=2, consolidated=True)


def _garbage_metadata(out: Path, reference: Path) -> None:
    shutil.copytree(reference, out)
    (out / ".zmetadata").write_bytes(b"{not json")


def _no_completed(out: Path, reference: Path) -> None:
    shutil.copytree(reference, out)
    shutil.rmtree(out / "completed")


@pytest.mark.parametrize("make, fragment", [
    (lambda out, ref: out.write_text("a file"), "not a directory"),
    (lambda out, ref: out.mkdir(), "no .zmetadata"),
    (lambda out, ref: (out.mkdir(), (out / "notes.txt").write_text("mine")), "no .zmetadata"),
    (lambda out, ref: _foreign(out), "no .zmetadata"),
    (lambda out, ref: _foreign_consolidated(out), "no 'spec' attribute"),
    (_garbage_metadata, ".zmetadata cannot be read"),
    (_no_completed, "completed/.zarray is missing"),
    (lambda out, ref: run_sweep(parse_spec({**SMALL, "chunk": 4}), out, progress=False), "chunk: stored 4, now 2"),
])
def test_resume_of_what_is_not_this_sweeps_store_is_one_line_and_leaves_it(tmp_path, capsys, reference, make,
                                                                          fragment):
    out = tmp_path / "target"
    make(out, reference)
    before = _listing(out)
    _one_line(capsys, 2, ["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--resume", "--no-progress"],
              "'out'", fragment)
    assert _listing(out) == before



@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line_before_anything_is_created(tmp_path, capsys):
    out = tmp_path / "x.zarr"
    t0 = time.monotonic()
    _one_line(capsys, 2, ["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--no-progress",
                          "--scheduler", f"tcp://127.0.0.1:{_free_port()}"], "'scheduler'", "none answered")
    assert time.monotonic() - t0 < 30 and not out.exists() and list(tmp_path.iterdir()) == [tmp_path / "spec.yaml"]


@pytest.mark.slow
def test_two_fresh_sweeps_on_one_out_give_one_store_and_one_line(tmp_path, reference):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "both.zarr"
    cmd = [str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", str(out), "--no-progress"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = sorted((p.wait(120), p.stderr.read()) for p in procs)
    assert [rc for rc, _ in results] == [0, 2], results
    loser = results[1][1].strip()
    assert loser.count("\n") == 0 and "'out'" in loser and "does not exist yet" in loser
    assert _open(out).identical(_open(reference))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".creating")]


# --- item 5: a full disk mid-sweep -------------------------------------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs mounted on a folder (root only), unmounted afterwards; resize(bytes) remounts it."""
    folder = tmp_path / "disk"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(folder)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")

    def resize(size: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={size}", str(folder)], check=True)

    try:
        yield folder, resize
    finally:
        subprocess.run(["umount", str(folder)], check=False)


def _used(folder: Path) -> int:
    st = os.statvfs(folder)
    return (st.f_blocks - st.f_bfree) * st.f_frsize


@pytest.mark.slow
def test_a_full_disk_mid_sweep_is_one_line_and_the_store_resumes_identically(tmp_path, capsys, small_disk):
    folder, resize = small_disk
    spec = {**SMALL, "axes": {"d": [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35], "gamma": [0.0, 0.5]}}
    path = _write(tmp_path, spec)
    reference = tmp_path / "reference.zarr"
    run_sweep(parse_spec(spec), reference, progress=False)
    empty = _used(folder)
    probe = folder / "probe.zarr"
    create_store(parse_spec(spec), probe)
    template = _used(folder) - empty
    shutil.rmtree(probe)
    per_block = sum(1 for _ in reference.glob("*/0.0*")) * 4096   # one page per chunk file
    resize(empty + template + 2 * per_block + per_block // 2)
    out = folder / "s.zarr"
    argv = ["sweep", str(path), "--out", str(out), "--no-progress"]
    err = _one_line(capsys, 2, argv, "No space left on device", "--resume", "uninterrupted")
    assert "2 of 8 chunks" in err or "1 of 8 chunks" in err or "3 of 8 chunks" in err, err
    resize(16 << 20)
    assert main([*argv, "--resume"]) == 0
    assert _open(out).identical(_open(reference))


@pytest.mark.slow
def test_a_disk_full_while_the_store_is_created_is_one_line_and_leaves_nothing(tmp_path, capsys, small_disk):
    folder, resize = small_disk
    resize(64 << 10)   # room for a few of the template's 78 keys
    out = folder / "s.zarr"
    _one_line(capsys, 2, ["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--no-progress"], "'out'",
              "No space left on device", "nothing was left behind")
    assert list(folder.iterdir()) == []


# --- item 6: Ctrl-C -------------------------------------------------------------------------------------------

def _flag_chunks(store: Path) -> int:
    folder = store / "completed"
    return sum(1 for p in folder.iterdir() if p.name[0].isdigit() and not p.name.endswith(".partial")) \
        if folder.is_dir() else 0


def test_a_ctrl_c_just_after_a_block_is_flagged_counts_that_block(tmp_path, monkeypatch):
    """A SIGINT that arrives once a block's flags are on disk but before the driver has counted it (the
    window the real-Ctrl-C test below polls into, wide on a loaded machine): the stop's message counts it."""
    from quasirigid_sim.sweep import SweepInterrupted, runner

    real = runner._BlockWriter.write
    writes = []

    def write(self, block, rows):
        real(self, block, rows)
        writes.append(block)
        if len(writes) == 2:
            os.kill(os.getpid(), signal.SIGINT)   # the second block is flagged

    monkeypatch.setattr(runner._BlockWriter, "write", write)
    out = tmp_path / "s.zarr"
    with pytest.raises(SweepInterrupted) as stop:
        run_sweep(parse_spec(SMALL), out, progress=False)
    assert stop.value.chunks_done == 2 == int(_open(out)["completed"].sum()) // 2, str(stop.value)
    assert "2 of 4 chunks" in str(stop.value)


@pytest.mark.slow
@pytest.mark.parametrize("workers", [None, 2])
def test_ctrl_c_is_one_line_rc_130_no_process_left_and_the_store_resumes(tmp_path, workers):
    path = _write(tmp_path, LONG)
    reference = tmp_path / "reference.zarr"
    run_sweep(parse_spec(LONG), reference, progress=False)
    out = tmp_path / "s.zarr"
    cmd = [str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", str(out), "--no-progress",
           *(["--workers", str(workers)] if workers else [])]
    # its own process group, as a shell gives a job: Ctrl-C at a terminal signals the whole group
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None and _flag_chunks(out) < 2:
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before the interrupt"
    family = [proc.pid] + [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    born = {pid: psutil.Process(pid).create_time() for pid in family if psutil.pid_exists(pid)}
    assert len(born) >= (1 + workers if workers else 1)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and "--resume" in lines[0], stderr
    done = int(lines[0].split(" of ")[0].rsplit(" ", 1)[1])
    assert 2 <= done < 24
    time.sleep(1)
    alive = [pid for pid, t in born.items() if psutil.pid_exists(pid) and psutil.Process(pid).create_time() == t
             and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
    assert alive == [], alive
    assert int(xr.open_zarr(out).completed.sum()) >= 2 * done
    rc = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=180)
    assert rc.returncode == 0, rc.stderr
    assert _open(out).identical(_open(reference))


@pytest.mark.slow
def test_workers_killed_again_and_again_stop_in_one_line_and_the_store_resumes(tmp_path):
    path = _write(tmp_path, LONG)
    reference = tmp_path / "reference.zarr"
    run_sweep(parse_spec(LONG), reference, progress=False)
    out = tmp_path / "s.zarr"
    cmd = [str(BIN / "quasirigid-sim"), "sweep", str(path), "--out", str(out), "--no-progress", "--workers", "2"]
    env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}   # KilledWorker at the first death
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    killed: set[int] = set()
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if _flag_chunks(out) >= 2 and len(killed) < 3:   # then SIGKILL worker processes busy with tasks
            for child in psutil.Process(proc.pid).children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    if "spawn_main" in " ".join(child.cmdline()) and child.pid not in killed \
                            and time.time() - child.create_time() > 1.5:
                        child.kill()
                        killed.add(child.pid)
        time.sleep(0.2)
    stdout, stderr = proc.communicate(timeout=60)
    assert killed and proc.returncode == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "KilledWorker" in lines[0] and "--resume" in lines[0], stderr
    rc = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=180)
    assert rc.returncode == 0, rc.stderr
    assert _open(out).identical(_open(reference))
