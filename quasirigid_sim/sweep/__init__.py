"""Sweeps over parameter space: specs, the chunked Zarr runner (local or Dask), plots.

Imports the core only; the CLI (``quasirigid-sim sweep`` / ``sweep-plot``) ties it in. The names
below load on first use: the CLI imports the spec's errors without the compiled core.
"""

from __future__ import annotations

from ..core._lazy import lazy_names

__all__, __getattr__ = lazy_names(__name__, {
    "runner": ("SweepInterrupted", "SweepStopped", "run_bodies", "run_sweep"),
    "spec": ("SpecError", "SweepSpec", "load_spec", "parse_spec"),
})
