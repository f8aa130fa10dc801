"""Run a sweep chunk by chunk into a Zarr store: locally on every core, or on Dask.

The results are an xarray Dataset (one dimension per grid axis, or ``sample``;
``axis`` for per-axis results) written to Zarr (format 2) with one Zarr chunk
per task. A task is a block of points run by the batched core
(:func:`..core.batch.run_batch`) where it runs: here, or on a Dask worker
(``--workers N`` starts a LocalCluster on 127.0.0.1, ``--scheduler`` joins an
existing cluster). The driver alone writes to the store: the data of a chunk
first, then its ``completed`` flags, so ``--resume`` after a crash redoes
exactly the chunks whose flags are missing and ends with the same Dataset.

A SIGKILL can also leave half-written keys: zarr's LocalStore writes every key
to ``<key>.<uuid hex>.partial`` and then renames it into place. Readers never
open those files (a chunk or metadata key is either there whole or missing),
but an unconsolidated listing of the store warns about one at its top level,
so ``--resume`` deletes them (:func:`remove_partial_writes`) once it has
checked that the store is this spec's sweep.
"""

from __future__ import annotations

import itertools
import json
import re
import time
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
from ..core.summary import TailFit, Verdict
from ..progress import Progress
from .spec import SweepSpec, parse_spec

#: the Dataset's summary variables: the summary row's stored fields (scalars, and vectors along ``axis``)
VARIABLES = tuple(f for f in SUMMARY.fields if f.stored)
FLAGS = {"verdict": Verdict, "tail_fit": TailFit, "status": SolverStatus}
REASON_WIDTH = 120
#: name of a key zarr's LocalStore was still writing (``Path.with_suffix(f".{uuid4().hex}.partial")``)
PARTIAL_WRITE = re.compile(r".*\.[0-9a-f]{32}\.partial")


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


def run_points(spec_source: dict[str, Any], indices: np.ndarray, workers: int | None = None) -> np.ndarray:
    """Summary rows of the points ``indices`` of a spec (what one task computes)."""
    spec = parse_spec(spec_source)
    bodies = Bodies.from_parameters([spec.parameters(int(i)) for i in indices])
    return run_batch(bodies, spec.t_end, spec.dt_out, spec.settings, workers=workers)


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


def create_store(spec: SweepSpec, out: Path) -> None:
    """Write the template (metadata and coordinates) of a new store."""
    ds = template(spec)
    chunks, _ = _layout(spec)
    encoding = {}
    for name, var in ds.data_vars.items():
        encoding[name] = {"chunks": chunks + ((3,) if "axis" in var.dims else ())}
    ds.to_zarr(out, mode="w-", compute=True, encoding=encoding, zarr_format=2, consolidated=True)


def spec_attribute(spec: SweepSpec) -> str:
    """The ``spec`` attribute of a store: the spec as given, as sorted JSON."""
    return json.dumps(spec.source, sort_keys=True, default=_jsonable)


def _pending(spec: SweepSpec, out: Path) -> list[tuple[slice, ...]]:
    """The chunks of an existing store whose points are not all completed."""
    import xarray as xr

    # the consolidated metadata is the last key create_store writes: without it no point was run
    if not (out / ".zmetadata").is_file():
        raise ParameterError("out", str(out), "a sweep store to --resume (this one was cut short while it "
                             "was being created, or is not a sweep store: remove it and run without --resume)")
    stored = xr.open_zarr(out, consolidated=True)
    if stored.attrs.get("spec") != spec_attribute(spec):
        raise ParameterError("out", str(out), "a sweep store of the same spec to --resume")
    completed = stored["completed"].values
    return [b for b in _layout(spec)[1] if not completed[b].all()]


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
    _block_dataset(spec, rows, shape).to_zarr(out, region=region, mode="r+", consolidated=False)
    done = xr.Dataset({"completed": (spec.dims, np.ones(shape, dtype="int8"))})
    done.to_zarr(out, region=region, mode="r+", consolidated=False)


def _local_results(spec: SweepSpec, pending: list[tuple[slice, ...]]
                   ) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
    for block in pending:   # each block on every local core
        yield block, run_points(spec.source, block_indices(spec.shape, block))


def _dask_results(spec: SweepSpec, pending: list[tuple[slice, ...]], client: Any
                  ) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
    from dask.distributed import as_completed

    futures = {}
    for block in pending:
        # one thread per task on the worker: Dask's worker threads give the parallelism
        fut = client.submit(run_points, spec.source, block_indices(spec.shape, block), 1, pure=False, retries=3)
        futures[fut] = block
    for fut in as_completed(futures):
        yield futures[fut], fut.result()


def local_cluster(workers: int) -> Any:
    """A LocalCluster of worker processes, every server on 127.0.0.1."""
    from dask.distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address="127.0.0.1:0", silence_logs=40)


def run_sweep(spec: SweepSpec, out: Path, *, resume: bool = False, workers: int | None = None,
              scheduler: str | None = None, client: Any = None, progress: bool | None = None,
              on_block: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run every (pending) chunk of ``spec`` into the Zarr store ``out``; returns run figures
    (points, chunks_run, seconds, workers, partial_writes_removed by ``resume``).

    No ``workers``/``scheduler``/``client``: threads on every local core.
    ``workers``: a LocalCluster of that many processes. ``scheduler``: an
    existing cluster's address. ``on_block(n_written)`` is called after each
    chunk is stored (tests use it to crash on purpose).
    """
    out = Path(out)
    removed = 0
    if resume and out.exists():
        pending = _pending(spec, out)
        removed = remove_partial_writes(out)
    else:
        if out.exists():
            raise FileExistsError(f"{out} exists: pass --resume to continue it, or choose another path")
        create_store(spec, out)
        pending = _layout(spec)[1]
    bar = Progress(sum(int(np.prod([s.stop - s.start for s in b])) for b in pending), "points", progress)
    start = time.monotonic()
    cluster = None
    own_client = client is None and bool(workers or scheduler)
    try:
        if own_client:
            from dask.distributed import Client

            if scheduler:
                client = Client(scheduler, timeout="30s")
            else:
                cluster = local_cluster(workers)
                client = Client(cluster)
        results = (_dask_results(spec, pending, client) if client is not None
                   else _local_results(spec, pending))
        written = 0
        for block, rows in results:
            _write_block(spec, out, block, rows)
            written += 1
            bar.add(rows.shape[0])
            if on_block is not None:
                on_block(written)
    finally:
        if own_client and client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    import zarr

    zarr.consolidate_metadata(str(out))
    return {"points": spec.size, "chunks_run": len(pending), "seconds": time.monotonic() - start,
            "workers": workers or (None if scheduler else default_workers()), "partial_writes_removed": removed}
