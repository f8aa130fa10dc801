"""Run a sweep chunk by chunk into a Zarr store: locally on every core, or on Dask.

The results are an xarray Dataset (one dimension per grid axis, or ``sample``;
``axis`` for per-axis results) written to Zarr (format 2) with one Zarr chunk
per task. A task is a block of points, carried as their packed parameters
(:class:`..core.batch.Bodies`, resolved by the driver: never a path), run by the
batched core (:func:`..core.batch.run_batch`) where it runs: here, or on a Dask
worker (``--workers N`` starts a LocalCluster on 127.0.0.1, ``--scheduler``
joins an existing cluster). The driver alone writes to the store.

What makes a resumed store the store an uninterrupted run writes:

* **Identity.** The store's ``spec`` attribute is the resolved spec (the base's
  preset or file read in) and ``quasirigid_sim_version`` the package's version;
  ``--resume`` refuses any difference, naming it.
* **Whole or absent.** The template (metadata, coordinates) is written into a
  hidden sibling ``.<name>.<uuid hex>.creating`` and renamed into place once its
  consolidated metadata is written: a crash while creating leaves no store
  (a later run removes the sibling once no process holds its lock).
* **Chunks proven.** Every array has numcodecs' CRC32 filter: the checksum of a
  chunk's bytes is stored in the chunk and verified on every read. A block's
  data are written first, every chunk even if it holds only the fill value,
  then its ``completed`` flags. ``--resume`` reads each block marked completed,
  chunk by chunk (memory O(chunk)): a chunk missing, truncated or failing its
  checksum in any variable, or in ``completed``, has its block run again.

A SIGKILL can also leave half-written keys: zarr's LocalStore writes every key
to ``<key>.<uuid hex>.partial`` and then renames it into place. Readers never
open those files (a chunk or metadata key is either there whole or missing),
but an unconsolidated listing of the store warns about one at its top level,
so ``--resume`` deletes them (:func:`remove_partial_writes`) once it has
checked that the store is this spec's sweep.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import itertools
import json
import logging
import os
import re
import shutil
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..core.batch import Bodies, default_workers, run_batch
from ..core.dop853 import SolverStatus
from ..core.integrator import failure_reason
from ..core.layout import N_SUMMARY, S_STATUS, SUMMARY
from ..core.parameters import ParameterError
from ..core.summary import DetectorSettings, TailFit, TailTheory, Verdict
from ..progress import Progress
from .limits import REASON_WIDTH
from .spec import SweepSpec

#: the Dataset's summary variables: the summary row's stored fields (scalars, and vectors along ``axis``)
VARIABLES = tuple(f for f in SUMMARY.fields if f.stored)
FLAGS = {"verdict": Verdict, "tail_fit": TailFit, "tail_theory": TailTheory, "status": SolverStatus}
#: name of a key zarr's LocalStore was still writing (``Path.with_suffix(f".{uuid4().hex}.partial")``)
PARTIAL_WRITE = re.compile(r".*\.[0-9a-f]{32}\.partial")
#: the checksum every array of a store carries (a zarr v2 filter: verified whenever a chunk is read)
CHECKSUM = {"id": "crc32"}
#: seconds to wait for a --scheduler to answer
SCHEDULER_TIMEOUT = 10


class SweepStopped(Exception):
    """A sweep stopped before its end; what is stored is kept and ``--resume`` continues it."""

    def __init__(self, cause: str, out: Path, chunks_done: int, chunks: int, points_done: int) -> None:
        self.cause, self.out, self.chunks_done, self.chunks, self.points_done = (
            cause, out, chunks_done, chunks, points_done)
        super().__init__(f"sweep stopped: {cause}; {chunks_done} of {chunks} chunks run now "
                         f"({points_done} points) are stored in {out}: run again with --resume to "
                         "continue, which ends with the store an uninterrupted run writes")


class SweepInterrupted(SweepStopped):
    """Ctrl-C (SIGINT): the chunks stored so far are kept."""


def _reasons(status: np.ndarray) -> np.ndarray:
    texts = {int(s): failure_reason(s, None, None) if s != SolverStatus.OK else "" for s in SolverStatus}
    return np.array([texts[int(s)] for s in status.ravel()], dtype=f"<U{REASON_WIDTH}").reshape(status.shape)


def chunk_shape(shape: tuple[int, ...], target: int) -> tuple[int, ...]:
    """Zarr chunk of about ``target`` points: whole trailing dimensions first."""
    out: list[int] = []
    remaining = max(1, target)
    for n in reversed(shape):
        c = max(1, min(n, remaining))
        out.insert(0, c)
        remaining = max(1, remaining // c)
    return tuple(out)


def blocks(shape: tuple[int, ...], chunks: tuple[int, ...]) -> list[tuple[slice, ...]]:
    """Every chunk of the grid as a tuple of slices, in C order."""
    ranges = [[slice(lo, min(lo + c, n)) for lo in range(0, n, c)] for n, c in zip(shape, chunks, strict=True)]
    return list(itertools.product(*ranges))


def block_indices(shape: tuple[int, ...], block: tuple[slice, ...]) -> np.ndarray:
    """Flat (C-order) point indices of a block."""
    grids = np.meshgrid(*[np.arange(s.start, s.stop) for s in block], indexing="ij")
    return np.ravel_multi_index([g.ravel() for g in grids], shape)


def block_bodies(spec: SweepSpec, indices: np.ndarray) -> Bodies:
    """The packed parameters of the points ``indices`` (what a task carries)."""
    return Bodies.from_parameters([spec.parameters(int(i)) for i in indices])


def run_bodies(bodies: Bodies, t_end: float, dt_out: float, settings: DetectorSettings,
               threads: int | None = None) -> np.ndarray:
    """Summary rows of a task's bodies (what a task computes; ``threads`` None: every core)."""
    return run_batch(bodies, t_end, dt_out, settings, workers=threads)


def _block_dataset(spec: SweepSpec, rows: np.ndarray, shape: tuple[int, ...]) -> Any:
    import xarray as xr

    dims = spec.dims
    data = {}
    for field in VARIABLES:
        values = rows[:, SUMMARY.slice(field.name)]
        if field.dtype != "float64":
            values = np.where(np.isnan(values), 0, values)
        values = values.astype(field.dtype)
        data[field.name] = ((dims, values.reshape(shape)) if field.width == 1
                            else ((*dims, "axis"), values.reshape(*shape, field.width)))
    data["status_reason"] = (dims, _reasons(rows[:, S_STATUS].astype(int)).reshape(shape))
    return xr.Dataset(data)


def template(spec: SweepSpec) -> Any:
    """The empty Dataset of a sweep: coordinates, attributes, NaN/zero data."""

    shape = spec.shape
    rows = np.full((spec.size, N_SUMMARY), np.nan)
    rows[:, S_STATUS] = 0
    ds = _block_dataset(spec, rows, shape)
    ds["completed"] = (spec.dims, np.zeros(shape, dtype="int8"))
    ds["completed"].attrs.update(long_name="1 where the point has been computed", units="1")
    for field in VARIABLES:
        ds[field.name].attrs.update(units=field.units, long_name=field.long_name)
    ds["status_reason"].attrs.update(long_name="why the solver stopped early (empty if status = 0)")
    for name, enum_type in FLAGS.items():
        ds[name].attrs.update(flag_values=np.array([int(v) for v in enum_type], dtype="int8"),
                              flag_meanings=" ".join(v.name.lower() for v in enum_type))
    if spec.is_grid:
        for name, values in spec.axes.items():
            ds = ds.assign_coords({name: (name, values)})
    else:
        ds = ds.assign_coords(sample=("sample", np.arange(spec.size)))
        for k, name in enumerate(spec.design_names):
            ds = ds.assign_coords({name: ("sample", spec.design[:, k])})
    ds = ds.assign_coords(axis=("axis", np.array([1, 2, 3], dtype="int8")))
    ds.attrs.update(
        title="quasirigid_sim sweep: dissipative Euler equations of a quasi-rigid free body",
        quasirigid_sim_version=__version__,
        spec=spec_attribute(spec),
        t_end=spec.t_end, dt_out=spec.dt_out,
        Conventions="CF-1.10",
    )
    return ds


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)


def _layout(spec: SweepSpec) -> tuple[tuple[int, ...], list[tuple[slice, ...]]]:
    chunks = chunk_shape(spec.shape, spec.chunk)
    return chunks, blocks(spec.shape, chunks)


#: a store being created: ``.<name>.<uuid hex>.creating`` beside it
CREATING = re.compile(r"\.(?P<name>.+)\.[0-9a-f]{32}\.creating")


def _remove_abandoned_creations(out: Path) -> None:
    """Delete the hidden siblings of ``out`` that a killed creator left (no process holds their lock)."""
    for path in out.parent.glob(f".{out.name}.*.creating"):
        match = CREATING.fullmatch(path.name)
        if not match or match["name"] != out.name or not path.is_dir():
            continue
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue   # its creator is still at work
        finally:
            os.close(fd)
        shutil.rmtree(path, ignore_errors=True)


def create_store(spec: SweepSpec, out: Path) -> None:
    """Write the template (metadata and coordinates) of a new store, whole or not at all.

    Written into a hidden sibling under an exclusive lock, consolidated, then renamed to ``out``:
    a crash (SIGKILL, a full disk) at any stage leaves no ``out``.
    """
    out = Path(out)
    _remove_abandoned_creations(out)
    ds = template(spec)
    chunks, _ = _layout(spec)
    encoding = {}
    for name, var in ds.variables.items():
        if name in ds.data_vars:
            encoding[name] = {"chunks": chunks + ((3,) if "axis" in var.dims else ()), "filters": [_crc32()]}
        else:
            encoding[name] = {"filters": [_crc32()]}
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex}.creating"
    try:
        tmp.mkdir()
        lock = os.open(tmp, os.O_RDONLY)
    except OSError as err:
        raise ParameterError("out", str(out), f"a path where the store can be written ({err.strerror})") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        ds.to_zarr(tmp, mode="w-", compute=True, encoding=encoding, zarr_format=2, consolidated=True)
        os.rename(tmp, out)
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, OSError) and err.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR) \
                and out.exists():
            raise ParameterError("out", str(out), "a path that does not exist yet (another sweep created "
                                 "it meanwhile)") from None
        if isinstance(err, OSError):
            raise ParameterError("out", str(out), f"a path where the store can be written ({err.strerror} while "
                                 "creating it; nothing was left behind)") from None
        raise
    finally:
        os.close(lock)


def _crc32() -> Any:
    import numcodecs

    return numcodecs.get_codec(CHECKSUM)


def spec_attribute(spec: SweepSpec) -> str:
    """The ``spec`` attribute of a store: the resolved spec (no file or preset name left), as sorted JSON."""
    return json.dumps(spec.source, sort_keys=True, default=_jsonable)


def _differences(stored: Any, wanted: Any, where: str = "") -> list[str]:
    """Where two resolved specs differ, as ``key: stored X, now Y``."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        out = []
        for key in sorted(set(stored) | set(wanted)):
            path = f"{where}.{key}" if where else key
            if key not in stored:
                out.append(f"{path}: not in the store, now {wanted[key]!r}")
            elif key not in wanted:
                out.append(f"{path}: stored {stored[key]!r}, now not given")
            else:
                out.extend(_differences(stored[key], wanted[key], path))
        return out
    return [] if stored == wanted else [f"{where}: stored {stored!r}, now {wanted!r}"]


def _not_a_store(out: Path, why: str) -> ParameterError:
    return ParameterError("out", str(out), f"a sweep store of this spec to --resume ({why}): choose another "
                          "path, or remove it and run without --resume")


def _expected_arrays(spec: SweepSpec) -> dict[str, tuple[tuple[int, ...], tuple[int, ...], str]]:
    """Shape, chunks and dtype of every data array a store of ``spec`` has."""
    chunks, _ = _layout(spec)
    arrays = {}
    for field in VARIABLES:
        vector = field.width > 1
        arrays[field.name] = (spec.shape + ((3,) if vector else ()), chunks + ((3,) if vector else ()),
                              np.dtype(field.dtype).str)
    arrays["status_reason"] = (spec.shape, chunks, np.dtype(f"<U{REASON_WIDTH}").str)
    arrays["completed"] = (spec.shape, chunks, np.dtype("int8").str)
    return arrays


class _ChunkReader:
    """Reads and verifies chunks of one array of a zarr v2 store on disk (CRC32 filter, compressor)."""

    def __init__(self, out: Path, name: str) -> None:
        import numcodecs

        self.folder = out / name
        try:
            meta = json.loads((self.folder / ".zarray").read_text())
            self.shape, self.chunks = tuple(meta["shape"]), tuple(meta["chunks"])
            self.dtype = np.dtype(meta["dtype"])
            self.filters = [numcodecs.get_codec(f) for f in meta.get("filters") or []]
            self.compressor = numcodecs.get_codec(meta["compressor"]) if meta.get("compressor") else None
            self.separator = meta.get("dimension_separator", ".")
            self.checksummed = CHECKSUM in (meta.get("filters") or [])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise _not_a_store(out, f"{name}/.zarray is missing or broken: {type(err).__name__}") from None

    def read(self, index: tuple[int, ...]) -> np.ndarray | None:
        """Chunk ``index`` decoded and verified, or None if it is missing, truncated or fails its checksum."""
        try:
            data = (self.folder / self.separator.join(map(str, index))).read_bytes()
            if self.compressor is not None:
                data = self.compressor.decode(data)
            for codec in reversed(self.filters):
                data = codec.decode(data)
            values = np.frombuffer(bytes(data), dtype=self.dtype)
            return values.reshape(self.chunks) if values.size == int(np.prod(self.chunks)) else None
        except Exception:   # blosc and the checksum raise RuntimeError or ValueError: a damaged chunk either way
            return None


def _check_store(spec: SweepSpec, out: Path) -> None:
    """Refuse (ParameterError naming 'out') anything but a whole store of ``spec`` by this version."""
    if not out.is_dir():
        raise _not_a_store(out, "it is not a directory")
    try:
        meta = json.loads((out / ".zmetadata").read_text())["metadata"]
        attrs = meta[".zattrs"]
    except FileNotFoundError:
        raise _not_a_store(out, "it has no .zmetadata: not a sweep store") from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise _not_a_store(out, f"its .zmetadata cannot be read: {type(err).__name__}") from None
    if not isinstance(attrs, dict) or "spec" not in attrs:
        raise _not_a_store(out, "it has no 'spec' attribute: not a sweep store")
    version = attrs.get("quasirigid_sim_version")
    if version != __version__:
        raise _not_a_store(out, f"written by quasirigid_sim {version}, this is {__version__}")
    try:
        stored = json.loads(attrs["spec"])
    except (TypeError, ValueError):
        raise _not_a_store(out, "its 'spec' attribute is not JSON") from None
    changed = _differences(stored, json.loads(spec_attribute(spec)))
    if changed:
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise _not_a_store(out, "the spec changed: " + "; ".join(changed[:3]) + more)
    for name, (shape, chunks, dtype) in _expected_arrays(spec).items():
        reader = _ChunkReader(out, name)
        if (reader.shape, reader.chunks, reader.dtype.str, reader.checksummed) != (shape, chunks, dtype, True):
            raise _not_a_store(out, f"{name} is not the array this spec writes")


def _pending(spec: SweepSpec, out: Path) -> list[tuple[slice, ...]]:
    """The blocks of a checked store not proven complete: a ``completed`` flag missing, or any chunk of the
    block missing or damaged in any variable. Reads one block at a time (memory O(chunk))."""
    chunks, layout = _layout(spec)
    readers = {name: _ChunkReader(out, name) for name in _expected_arrays(spec)}
    flags = readers.pop("completed")
    pending = []
    for block in layout:
        index = tuple(s.start // c for s, c in zip(block, chunks, strict=True))
        inside = tuple(slice(0, s.stop - s.start) for s in block)
        done = flags.read(index)
        if done is None or not (done[inside] == 1).all() or any(
                reader.read(index + (0,) * (len(reader.chunks) - len(index))) is None for reader in readers.values()):
            pending.append(block)
    return pending


def _repair_coordinates(spec: SweepSpec, out: Path) -> int:
    """Rewrite any coordinate of a checked store that is not the spec's (damaged); returns how many."""
    import zarr

    coords = dict(spec.axes) if spec.is_grid else {"sample": np.arange(spec.size),
                                                   **{n: spec.design[:, k] for k, n in enumerate(spec.design_names)}}
    coords["axis"] = np.array([1, 2, 3], dtype="int8")
    repaired = 0
    for name, values in coords.items():
        reader = _ChunkReader(out, name)
        stored = [reader.read((k,)) for k in range(-(-values.size // reader.chunks[0]))]
        whole = None if any(c is None for c in stored) else np.concatenate(stored)[:values.size]
        if whole is None or not np.array_equal(whole, values.astype(reader.dtype)):
            zarr.open_array(out / name, mode="r+", zarr_format=2)[:] = values
            repaired += 1
    return repaired


def remove_partial_writes(out: Path) -> int:
    """Delete the keys a killed writer left half-written in a store (see the module docstring); returns how many.

    Only for a store no one is writing to (a crashed sweep's, before it resumes).
    """
    debris = [p for p in Path(out).rglob("*.partial") if p.is_file() and PARTIAL_WRITE.fullmatch(p.name)]
    for path in debris:
        path.unlink()
    return len(debris)


def _write_block(spec: SweepSpec, out: Path, block: tuple[slice, ...], rows: np.ndarray) -> None:
    import xarray as xr

    shape = tuple(s.stop - s.start for s in block)
    region = dict(zip(spec.dims, block, strict=True))
    # every chunk written, fill values too: a chunk missing from a completed block is then damage
    _block_dataset(spec, rows, shape).to_zarr(out, region=region, mode="r+", consolidated=False,
                                              write_empty_chunks=True)
    done = xr.Dataset({"completed": (spec.dims, np.ones(shape, dtype="int8"))})
    done.to_zarr(out, region=region, mode="r+", consolidated=False, write_empty_chunks=True)


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """A SIGINT while a block is written takes effect once it is written (main thread; else nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received and previous is signal.default_int_handler:
            raise KeyboardInterrupt


def _local_results(spec: SweepSpec, pending: list[tuple[slice, ...]]
                   ) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
    for block in pending:   # each block on every local core
        yield block, run_bodies(block_bodies(spec, block_indices(spec.shape, block)), spec.t_end, spec.dt_out,
                                spec.settings)


def _dask_results(spec: SweepSpec, pending: list[tuple[slice, ...]], client: Any
                  ) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
    """Results as they finish; at most a few tasks per worker thread in flight (driver memory O(chunk))."""
    from dask.distributed import as_completed

    todo = iter(pending)
    futures: dict[Any, tuple[slice, ...]] = {}

    def submit() -> Any:
        block = next(todo, None)
        if block is None:
            return None
        # one thread per task on the worker: Dask's worker threads give the parallelism
        fut = client.submit(run_bodies, block_bodies(spec, block_indices(spec.shape, block)), spec.t_end,
                            spec.dt_out, spec.settings, 1, pure=False, retries=3)
        futures[fut] = block
        return fut

    window = 2 * max(1, sum(client.nthreads().values())) + 2
    running = as_completed([f for f in (submit() for _ in range(window)) if f is not None])
    try:
        for fut in running:
            block = futures.pop(fut)
            rows = fut.result()
            nxt = submit()
            if nxt is not None:
                running.add(nxt)
            yield block, rows
    finally:
        if futures:
            with contextlib.suppress(Exception):   # a client already closing
                client.cancel(list(futures))


def local_cluster(workers: int) -> Any:
    """A LocalCluster of worker processes, every server on 127.0.0.1.

    The workers ignore SIGINT (started while it is ignored; exec keeps that): a Ctrl-C at the terminal
    reaches the whole process group, and the driver alone decides how they stop. Meanwhile SIGINT is
    also blocked here (Linux keeps a blocked signal pending even while it is ignored), so a Ctrl-C during
    the start takes effect right after it.
    """
    from dask.distributed import LocalCluster

    main = threading.current_thread() is threading.main_thread()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def connect(scheduler: str) -> Any:
    """A Client of the Dask scheduler at ``scheduler``, or ParameterError naming --scheduler."""
    from dask.distributed import Client
    from distributed.comm import parse_address, parse_host_port

    allowed = "the address of a running Dask scheduler, tcp://HOST:PORT"
    try:
        protocol, location = parse_address(scheduler)
        if protocol not in ("tcp", "tls"):
            raise ValueError(protocol)
        parse_host_port(location)
    except (ValueError, TypeError):
        raise ParameterError("scheduler", scheduler, allowed) from None
    try:
        return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT}s")
    except (OSError, TimeoutError, ValueError) as err:
        raise ParameterError("scheduler", scheduler, f"{allowed} (none answered within {SCHEDULER_TIMEOUT} s: "
                             f"{type(err).__name__})") from None


@contextlib.contextmanager
def _executor(workers: int | None, scheduler: str | None, client: Any) -> Iterator[Any]:
    """The Dask client to run on (None: local threads), closed afterwards if it is ours."""
    if client is not None or not (workers or scheduler):
        yield client
        return
    cluster = None
    try:
        if scheduler:
            client = connect(scheduler)
        else:
            from dask.distributed import Client

            cluster = local_cluster(workers)
            client = Client(cluster)
        yield client
    finally:   # bounded: a cluster whose workers are dying must not hold the driver
        with contextlib.suppress(Exception):
            if client is not None:
                client.close(timeout=10)
        with contextlib.suppress(Exception):
            if cluster is not None:
                cluster.close(timeout=20)


def _points(block: tuple[slice, ...]) -> int:
    return int(np.prod([s.stop - s.start for s in block]))


def _run_pending(spec: SweepSpec, out: Path, pending: list[tuple[slice, ...]], client: Any, progress: bool | None,
                 on_block: Callable[[int], None] | None, done: dict[str, int]) -> None:
    """Run and store the pending blocks; ``done`` counts what is stored (chunks, points)."""
    bar = Progress(sum(_points(b) for b in pending), "points", progress)
    results = _dask_results(spec, pending, client) if client is not None else _local_results(spec, pending)
    try:
        with contextlib.closing(results):   # its futures cancelled here, while the client is open
            for block, rows in results:
                try:
                    with _sigint_deferred():
                        _write_block(spec, out, block, rows)
                except OSError as err:
                    raise SweepStopped(f"writing a chunk failed ({err.strerror or err})", out, done["chunks"],
                                       len(pending), done["points"]) from None
                done["chunks"] += 1
                done["points"] += rows.shape[0]
                bar.add(rows.shape[0])
                if on_block is not None:
                    on_block(done["chunks"])
    except Exception as err:
        if type(err).__name__ != "KilledWorker":   # distributed's, raised by a task's result
            raise
        raise SweepStopped("the workers running a chunk died too often (Dask's KilledWorker: see the workers' "
                           "logs)", out, done["chunks"], len(pending), done["points"]) from None


def run_sweep(spec: SweepSpec, out: Path, *, resume: bool = False, workers: int | None = None,
              scheduler: str | None = None, client: Any = None, progress: bool | None = None,
              on_block: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run every (pending) chunk of ``spec`` into the Zarr store ``out``; returns run figures
    (points, chunks_run, seconds, workers, partial_writes_removed and coordinates_repaired by ``resume``).

    No ``workers``/``scheduler``/``client``: threads on every local core.
    ``workers``: a LocalCluster of that many processes. ``scheduler``: an
    existing cluster's address. ``on_block(n_written)`` is called after each
    chunk is stored (tests use it to crash on purpose).

    Raises ParameterError ('out', 'scheduler') before anything is written when the
    store cannot be this spec's or the cluster cannot be reached; SweepInterrupted
    on Ctrl-C and SweepStopped when writing or a worker fails, both once what was
    done is stored (the store then resumes).
    """
    out = Path(out)
    removed = repaired = 0
    fresh = not (resume and (out.exists() or out.is_symlink()))
    if fresh and (out.exists() or out.is_symlink()):
        raise ParameterError("out", str(out), "a path that does not exist yet (or --resume to continue it)")
    start = time.monotonic()
    done = {"chunks": 0, "points": 0}
    pending: list[tuple[slice, ...]] = []
    try:
        if fresh:
            pending = _layout(spec)[1]
        else:
            _check_store(spec, out)
            pending = _pending(spec, out)
        with _executor(workers, scheduler, client) as client:
            if fresh:
                create_store(spec, out)
            else:
                repaired = _repair_coordinates(spec, out)
                removed = remove_partial_writes(out)
            _run_pending(spec, out, pending, client, progress, on_block, done)
    except KeyboardInterrupt:   # also while the cluster starts or the store is created
        raise SweepInterrupted("interrupted (Ctrl-C)", out, done["chunks"], len(pending), done["points"]) from None
    import zarr

    zarr.consolidate_metadata(str(out))
    return {"points": spec.size, "chunks_run": len(pending), "seconds": time.monotonic() - start,
            "workers": workers or (None if scheduler else default_workers()), "partial_writes_removed": removed,
            "coordinates_repaired": repaired}
