"""Run a sweep chunk by chunk into a Zarr store: locally on every core, or on Dask.

The results are an xarray Dataset (one dimension per grid axis, or ``sample``;
``axis`` for per-axis results) written to Zarr (format 2) with one Zarr chunk
per task. A task is a block of points, carried as their packed parameters
(:class:`..core.batch.Bodies`, resolved by the driver: never a path), run by the
batched core (:func:`..core.batch.run_batch`) where it runs: here, or on a Dask
worker (``--workers N`` starts a LocalCluster on 127.0.0.1, ``--scheduler``
joins an existing cluster). The driver alone writes to the store: its memory is
O(chunk). The template is metadata and coordinates only; each block is written
into its region of the store's arrays (xarray's region-writing pattern, on
zarr's arrays directly: no Dataset is built per block, and the store reads back
as the same xarray Dataset).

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
import dataclasses
import errno
import fcntl
import itertools
import json
import logging
import math
import os
import re
import shutil
import signal
import tempfile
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
from ..core.layout import SUMMARY
from ..core.parameters import ParameterError
from ..core.summary import DetectorSettings, TailFit, TailTheory, Verdict
from ..progress import Progress
from .spec import SweepSpec

#: the Dataset's summary variables: the summary row's stored fields (scalars, and vectors along ``axis``)
VARIABLES = tuple(f for f in SUMMARY.fields if f.stored)
FLAGS = {"verdict": Verdict, "tail_fit": TailFit, "tail_theory": TailTheory, "status": SolverStatus}
#: name of a key zarr's LocalStore was still writing (``Path.with_suffix(f".{uuid4().hex}.partial")``)
PARTIAL_WRITE = re.compile(r".*\.[0-9a-f]{32}\.partial")
#: the checksum every array of a store carries (a zarr v2 filter: verified whenever a chunk is read)
CHECKSUM = {"id": "crc32"}
#: the compressor of every array (what xarray's zarr v2 writer chose: blosc lz4 with byte shuffle)
COMPRESSOR = {"id": "blosc", "cname": "lz4", "clevel": 5, "shuffle": 1, "blocksize": 0}
#: the flag variable of why a solver stopped early
REASON = "status_reason"
#: points per chunk of a coordinate (a random design's: written and checked piece by piece)
COORD_CHUNK = 1 << 18
#: seconds to wait for a --scheduler to answer
SCHEDULER_TIMEOUT = 10


class SweepStopped(Exception):
    """A sweep stopped before its end; what is stored is kept and ``--resume`` continues it."""

    def __init__(self, cause: str, out: Path, chunks_done: int, chunks: int, points_done: int) -> None:
        self.cause, self.out, self.chunks_done, self.chunks, self.points_done = (
            cause, out, chunks_done, chunks, points_done)
        if chunks_done == 0 and not Path(out).exists():
            super().__init__(f"sweep stopped: {cause}; nothing was stored ({out} was not created yet)")
            return
        super().__init__(f"sweep stopped: {cause}; {chunks_done} of {chunks} chunks run now "
                         f"({points_done} points) are stored in {out}: run again with --resume to "
                         "continue, which ends with the store an uninterrupted run writes")


class SweepInterrupted(SweepStopped):
    """Ctrl-C (SIGINT): the chunks stored so far are kept."""


def reason_attributes() -> dict[str, Any]:
    """The attributes of ``status_reason``: a CF flag variable (its values are the solver status codes)
    whose texts are in ``flag_texts``, one per flag value: no per-point strings."""
    return {"long_name": "why the solver stopped early: flag_texts at the index of flag_values",
            "units": "1", "flag_values": [int(s) for s in SolverStatus],
            "flag_meanings": " ".join(s.name.lower() for s in SolverStatus),
            "flag_texts": [failure_reason(s, None, None) if s != SolverStatus.OK else "" for s in SolverStatus]}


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
    """The packed parameters of the points ``indices`` (what a task carries).

    A run's random stream at T > 0 is (its point's global index, its replica): its path does not depend
    on the chunking (:meth:`SweepSpec.streams`).
    """
    return spec.bodies(indices)


class CompactBodies:
    """A task's bodies as a Dask task carries them: each of their arrays as the columns that vary down it
    and one row for the rest. In a sweep most columns are the base's (a random design over d and γ
    varies 7 of the 42 numbers per body: 1.1 of 6.7 MB pickled for 20 000 bodies). Bit for bit: columns are
    compared as bits, so -0.0 and 0.0, or two NaNs of different payloads, stay what they were."""

    def __init__(self, bodies: Bodies) -> None:
        self.n = len(bodies)
        self.parts = {name: self._columns(getattr(bodies, name)) for name in Bodies.ARRAYS}

    def _columns(self, array: np.ndarray) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
        flat = np.ascontiguousarray(array).reshape(self.n, math.prod(array.shape[1:]))
        bits = flat.view(f"u{flat.itemsize}")
        varying = np.flatnonzero((bits != bits[:1]).any(axis=0))
        return array.shape, flat[:1].copy(), varying, flat[:, varying].copy()

    def bodies(self) -> Bodies:
        """The bodies, exactly."""
        arrays = {}
        for name, (shape, row, varying, values) in self.parts.items():
            flat = np.repeat(row, self.n, axis=0)
            flat[:, varying] = values
            arrays[name] = flat.reshape(shape)
        return Bodies(**arrays)


def run_bodies(bodies: Bodies | CompactBodies, t_end: float, dt_out: float, settings: DetectorSettings,
               threads: int | None = None) -> np.ndarray:
    """Summary rows of a task's bodies (what a task computes; ``threads`` None: every core)."""
    if isinstance(bodies, CompactBodies):
        bodies = bodies.bodies()
    return run_batch(bodies, t_end, dt_out, settings, workers=threads)


@dataclasses.dataclass(frozen=True)
class StoredArray:
    """One array of a store: its dimensions, shape, Zarr chunks, dtype and attributes."""

    name: str
    dims: tuple[str, ...]
    shape: tuple[int, ...]
    chunks: tuple[int, ...]
    dtype: str
    attrs: dict[str, Any]

    @property
    def fill_value(self) -> float | None:
        """NaN for floats (times without a value), none for integers (as xarray writes them)."""
        return math.nan if np.dtype(self.dtype).kind == "f" else None


def data_arrays(spec: SweepSpec) -> list[StoredArray]:
    """The data variables of a store of ``spec``: the summary row's stored fields, ``status_reason``
    and ``completed``."""
    chunks, _ = _layout(spec)
    dims, shape = spec.dims, spec.shape
    coordinates = {} if spec.is_grid else {"coordinates": " ".join(spec.design_names)}
    arrays = []
    for field in VARIABLES:
        attrs = {"units": field.units, "long_name": field.long_name}
        if field.name in FLAGS:
            attrs.update(flag_values=[int(v) for v in FLAGS[field.name]],
                         flag_meanings=" ".join(v.name.lower() for v in FLAGS[field.name]))
        vector = ((3,) if field.width > 1 else ())
        arrays.append(StoredArray(field.name, dims + (("axis",) if vector else ()), shape + vector, chunks + vector,
                                  np.dtype(field.dtype).str, {**attrs, **coordinates}))
    arrays.append(StoredArray(REASON, dims, shape, chunks, np.dtype("int8").str, {**reason_attributes(),
                                                                                 **coordinates}))
    arrays.append(StoredArray("completed", dims, shape, chunks, np.dtype("int8").str,
                              {"long_name": "1 where the point has been computed", "units": "1", **coordinates}))
    return arrays


def coordinates(spec: SweepSpec) -> dict[str, tuple[str, int, Callable[[int, int], np.ndarray]]]:
    """Each coordinate's dimension, length and values ``[lo, hi)`` (written and checked piece by piece)."""
    coords: dict[str, tuple[str, int, Callable[[int, int], np.ndarray]]] = {}
    if spec.is_grid:
        for name, values in spec.axes.items():
            coords[name] = (name, values.size, lambda lo, hi, v=values: v[lo:hi])
    else:
        coords["sample"] = ("sample", spec.points, lambda lo, hi: np.arange(lo, hi))
        for k, name in enumerate(spec.design_names):
            coords[name] = ("sample", spec.points, lambda lo, hi, k=k: spec.design[lo:hi, k].copy())
    if spec.replicas is not None:
        coords["replica"] = ("replica", spec.replicas, lambda lo, hi: np.arange(lo, hi, dtype=np.int64))
    coords["axis"] = ("axis", 3, lambda lo, hi: np.array([1, 2, 3], dtype="int8")[lo:hi])
    return coords


def _block_values(rows: np.ndarray, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """The data of a block of summary rows, per stored variable (``completed`` excepted)."""
    data = {}
    for field in VARIABLES:
        values = rows[:, SUMMARY.slice(field.name)]
        if field.dtype != "float64":
            values = np.where(np.isnan(values), 0, values)
        data[field.name] = values.astype(field.dtype).reshape(shape + ((field.width,) if field.width > 1 else ()))
    data[REASON] = data["status"]
    return data


def store_attributes(spec: SweepSpec) -> dict[str, Any]:
    """The store's (root group's) attributes: its identity and CF conventions."""
    return {"title": "quasirigid_sim sweep: dissipative Euler equations of a quasi-rigid free body",
            "quasirigid_sim_version": __version__, "spec": spec_attribute(spec), "t_end": spec.t_end,
            "dt_out": spec.dt_out, "Conventions": "CF-1.10"}


def _write_template(spec: SweepSpec, path: Path) -> None:
    """Metadata and coordinates only (the data chunks come with the blocks): memory O(COORD_CHUNK)."""
    import zarr
    from zarr.core.sync import sync

    sync(_write_template_async(spec, path))
    zarr.consolidate_metadata(path, zarr_format=2)


async def _write_template_async(spec: SweepSpec, path: Path) -> None:
    # the arrays are created concurrently on zarr's event loop: one by one through the synchronous API,
    # each a round trip to that loop's thread, they were ~0.14 s of a 1-point sweep's ~1 s
    import zarr.api.asynchronous as zarr_async

    group = await zarr_async.open_group(path, mode="w-", zarr_format=2, attributes=store_attributes(spec))
    coords = coordinates(spec)
    samples = {name: values(0, min(size, 1)) for name, (_, size, values) in coords.items()}
    created = await _all(
        *(_create(group, array.name, array.shape, array.chunks, array.dtype, array.fill_value,
                  {**array.attrs, "_ARRAY_DIMENSIONS": list(array.dims)}) for array in data_arrays(spec)),
        *(_create(group, name, (size,), (min(size, COORD_CHUNK),), samples[name].dtype.str,
                  math.nan if samples[name].dtype.kind == "f" else None, {"_ARRAY_DIMENSIONS": [dim]})
          for name, (dim, size, _) in coords.items()))
    for stored, (_, size, values) in zip(created[len(created) - len(coords):], coords.values(), strict=True):
        for lo in range(0, size, COORD_CHUNK):   # a piece at a time: memory O(COORD_CHUNK)
            hi = min(lo + COORD_CHUNK, size)
            await stored.setitem(slice(lo, hi), values(lo, hi))


async def _all(*writes: Any) -> list[Any]:
    """Await every write, then raise the first failure: with asyncio.gather's first-exception return the
    others would go on writing after the caller has cleaned up (a creation's hidden sibling made anew)."""
    import asyncio

    results = await asyncio.gather(*writes, return_exceptions=True)
    for result in results:
        if isinstance(result, BaseException):
            raise result
    return results


def _create(group: Any, name: str, shape: tuple[int, ...], chunks: tuple[int, ...], dtype: str,
            fill_value: float | None, attrs: dict[str, Any]) -> Any:
    """The coroutine creating array ``name`` of the (async) group, CRC32-checked and compressed; it writes
    every chunk, fill values too (a coordinate [0] of int64 is its fill value: unwritten, --resume found it
    missing and rewrote it every time)."""
    import numcodecs

    return group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=fill_value,
                              filters=[_crc32()], compressors=numcodecs.get_codec(COMPRESSOR), attributes=attrs,
                              chunk_key_encoding={"name": "v2", "separator": "."},
                              config={"write_empty_chunks": True})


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


def _check_writable(out: Path) -> None:
    """ParameterError naming 'out' unless a directory can be made beside ``out`` (made and removed)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".probe", dir=out.parent))
    except OSError as err:
        raise ParameterError("out", str(out), f"a path where the store can be written ({err.strerror})") from None


def create_store(spec: SweepSpec, out: Path) -> None:
    """Write the template (metadata and coordinates only) of a new store, whole or not at all.

    Written into a hidden sibling under an exclusive lock, consolidated, then renamed to ``out``:
    a crash (SIGKILL, a full disk) at any stage leaves no ``out``.
    """
    out = Path(out)
    _remove_abandoned_creations(out)
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex}.creating"
    try:
        tmp.mkdir()
        lock = os.open(tmp, os.O_RDONLY)
    except OSError as err:
        raise ParameterError("out", str(out), f"a path where the store can be written ({err.strerror})") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _write_template(spec, tmp)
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
    return {a.name: (a.shape, a.chunks, a.dtype) for a in data_arrays(spec)}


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
    """Rewrite any coordinate of a checked store that is not the spec's (damaged), chunk by chunk;
    returns how many coordinates were repaired."""
    import zarr

    repaired = 0
    for name, (_, size, values) in coordinates(spec).items():
        reader = _ChunkReader(out, name)
        piece = reader.chunks[0]
        damaged = False
        for k in range(-(-size // piece)):
            lo, hi = k * piece, min((k + 1) * piece, size)
            stored, wanted = reader.read((k,)), values(lo, hi).astype(reader.dtype)
            if stored is None or not np.array_equal(stored[:hi - lo], wanted):
                zarr.open_array(out / name, mode="r+", zarr_format=2)[lo:hi] = wanted
                damaged = True
        repaired += damaged
    return repaired


def remove_partial_writes(out: Path) -> int:
    """Delete the keys a killed writer left half-written in a store (see the module docstring); returns how many.

    Only for a store no one is writing to (a crashed sweep's, before it resumes).
    """
    debris = [p for p in Path(out).rglob("*.partial") if p.is_file() and PARTIAL_WRITE.fullmatch(p.name)]
    for path in debris:
        path.unlink()
    return len(debris)


class _BlockWriter:
    """Writes blocks into a store: xarray's region pattern on the store's zarr arrays, opened once."""

    def __init__(self, spec: SweepSpec, out: Path) -> None:
        import zarr

        # every chunk written, fill values too: a chunk missing from a completed block is then damage
        # (an array takes the setting when it is opened)
        with zarr.config.set({"array.write_empty_chunks": True}):
            self.arrays = {a.name: zarr.open_array(out / a.name, mode="r+", zarr_format=2)
                           for a in data_arrays(spec)}

    def write(self, block: tuple[slice, ...], rows: np.ndarray) -> None:
        from zarr.core.sync import sync

        shape = tuple(s.stop - s.start for s in block)
        sync(self._write_data(block, _block_values(rows, shape)))   # the data first, then the flags
        self.arrays["completed"][block] = np.ones(shape, dtype="int8")

    async def _write_data(self, block: tuple[slice, ...], data: dict[str, np.ndarray]) -> None:
        # concurrently on zarr's event loop: one round trip to its thread per block, not one per array
        await _all(*(self.arrays[name].async_array.setitem(block, values) for name, values in data.items()))


@contextlib.contextmanager
def _sigint_deferred(finishing: _SigintDroppedOnceStored | None = None) -> Iterator[None]:
    """A SIGINT while a block is written takes effect once it is written (main thread; else nothing).

    ``finishing`` (the last block): once it is written the store is whole, so a SIGINT received meanwhile
    is dropped and SIGINT stays ignored until ``finishing`` exits.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    except BaseException:
        signal.signal(signal.SIGINT, previous)
        if received and previous is signal.default_int_handler:
            raise KeyboardInterrupt from None
        raise
    if finishing is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        finishing.previous = previous
        return
    signal.signal(signal.SIGINT, previous)
    if received and previous is signal.default_int_handler:
        raise KeyboardInterrupt


class _SigintDroppedOnceStored:
    """From :meth:`arm` (every block stored) to the exit, SIGINT is ignored (main thread; else nothing): the
    store is whole then, and a Ctrl-C while the cluster shuts down (up to 30 s) would only report a
    complete store as interrupted."""

    def __enter__(self) -> _SigintDroppedOnceStored:
        self.previous: Any = None
        return self

    def arm(self) -> None:
        """Every block is stored (if the last one's write has not armed it: :func:`_sigint_deferred`)."""
        if self.previous is None and threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, signal.SIG_IGN)

    def __exit__(self, *exc: object) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)


def _local_results(spec: SweepSpec, pending: list[tuple[slice, ...]]
                   ) -> Iterator[tuple[tuple[slice, ...], np.ndarray] | None]:
    """None once the first chunks are submitted, then results as they finish, on threads of this process.

    Every chunk runs on every core (its bodies handed out block by block to the lanes of each thread), two
    chunks at a time: the second fills the cores while the first one's lanes drain and while the driver
    packs and writes, and the last chunk ends on every core, so no core idles between chunks or at the end
    (one chunk per core left a core idle for up to a chunk's time at the end). One chunk more is packed and
    waiting: memory O(chunk).
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    threads = default_workers()
    slots = 2 if len(pending) > 1 else 1
    pool = ThreadPoolExecutor(slots, thread_name_prefix="sweep")
    todo = iter(pending)
    running: dict[Any, tuple[slice, ...]] = {}

    def submit() -> None:
        block = next(todo, None)
        if block is not None:
            bodies = block_bodies(spec, block_indices(spec.shape, block))
            running[pool.submit(run_bodies, bodies, spec.t_end, spec.dt_out, spec.settings, threads)] = block

    try:
        for _ in range(slots + 1):
            submit()
        yield None   # started: the first chunks run (without the GIL) while the driver creates the store
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                block = running.pop(fut)
                rows = fut.result()
                submit()
                yield block, rows
    finally:   # chunks not started are dropped; a running one ends within its chunk's time
        pool.shutdown(wait=True, cancel_futures=True)


def _dask_results(spec: SweepSpec, pending: list[tuple[slice, ...]], client: Any
                  ) -> Iterator[tuple[tuple[slice, ...], np.ndarray] | None]:
    """None once the first tasks are submitted, then results as they finish; at most a few tasks per worker
    thread in flight (driver memory O(chunk))."""
    from dask.distributed import as_completed

    todo = iter(pending)
    futures: dict[Any, tuple[slice, ...]] = {}

    def submit() -> Any:
        block = next(todo, None)
        if block is None:
            return None
        # one thread per task on the worker: Dask's worker threads give the parallelism
        fut = client.submit(run_bodies, CompactBodies(block_bodies(spec, block_indices(spec.shape, block))), spec.t_end,
                            spec.dt_out, spec.settings, 1, pure=False, retries=3)
        futures[fut] = block
        return fut

    window = 2 * max(1, sum(client.nthreads().values())) + 2
    running = as_completed([f for f in (submit() for _ in range(window)) if f is not None])
    try:
        yield None   # started: the workers import the core and load its kernels while the driver creates the store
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
    also blocked in this thread (Linux keeps a signal blocked there pending even while it is ignored), but
    the kernel may hand a process-directed SIGINT to one of the threads the start creates, which do not
    block it, and there it is ignored: a Ctrl-C during the start (about a second) can be lost (the README
    says so: press it again).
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
                 on_block: Callable[[int], None] | None, done: dict[str, int], prepare: Callable[[], None],
                 finishing: _SigintDroppedOnceStored | None = None) -> None:
    """Run and store the pending blocks; ``done`` counts what is stored (chunks, points).

    ``prepare()`` (creating the store, or repairing a resumed one) runs once the first chunks are submitted:
    its single thread of zarr work overlaps their computation (kernels without the GIL, or on the workers,
    which load the core meanwhile; run_sweep has checked the path can be written first). Should it fail
    (a full disk), the chunks in flight are dropped once they end. ``finishing`` is armed by the last
    block's write.
    """
    results = _dask_results(spec, pending, client) if client is not None else _local_results(spec, pending)
    try:
        with contextlib.closing(results):   # its futures cancelled here, while the client is open
            next(results, None)
            prepare()
            writer = _BlockWriter(spec, out)
            bar = Progress(sum(_points(b) for b in pending), "points", progress)
            for block, rows in results:
                try:
                    with _sigint_deferred(finishing if done["chunks"] + 1 == len(pending) else None):
                        writer.write(block, rows)
                        # counted before a deferred Ctrl-C is raised: the stop's message counts every
                        # block whose flags are on disk
                        done["chunks"] += 1
                        done["points"] += rows.shape[0]
                except OSError as err:
                    raise SweepStopped(f"writing a chunk failed ({err.strerror or err})", out, done["chunks"],
                                       len(pending), done["points"]) from None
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
    (points: the runs, replicas: the spec's or None, chunks_run, seconds, workers, and
    partial_writes_removed and coordinates_repaired by ``resume``).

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

        if fresh:
            _check_writable(out)   # before any chunk runs: the store is created once they are submitted

        def prepare() -> None:
            nonlocal repaired, removed
            with _sigint_deferred():   # a Ctrl-C takes effect once the template is whole (or removed)
                if fresh:
                    create_store(spec, out)
                else:
                    repaired = _repair_coordinates(spec, out)
                    removed = remove_partial_writes(out)

        with _SigintDroppedOnceStored() as stored:
            with _executor(workers, scheduler, client) as client:
                _run_pending(spec, out, pending, client, progress, on_block, done, prepare, stored)
                stored.arm()
            # no consolidation here: the template's is the store's, as the blocks and a resume's repairs
            # (coordinates' values, debris) write no metadata
    except KeyboardInterrupt:   # also while the cluster starts or the store is created
        raise SweepInterrupted("interrupted (Ctrl-C)", out, done["chunks"], len(pending), done["points"]) from None
    return {"points": spec.size, "replicas": spec.replicas, "chunks_run": len(pending), "seconds": time.monotonic() - start,
            "workers": workers or (None if scheduler else default_workers()), "partial_writes_removed": removed,
            "coordinates_repaired": repaired}
