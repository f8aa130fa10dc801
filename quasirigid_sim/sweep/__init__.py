"""Sweeps over parameter space: specs, the chunked Zarr runner (local or Dask), plots.

Imports the core only; the CLI (``quasirigid-sim sweep`` / ``sweep-plot``) ties it in. The names
below load on first use (PEP 562): the CLI imports the spec's errors without the compiled core.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "runner": ("SweepInterrupted", "SweepStopped", "run_bodies", "run_sweep"),
    "spec": ("SpecError", "SweepSpec", "load_spec", "parse_spec"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{module}", __name__), name)
