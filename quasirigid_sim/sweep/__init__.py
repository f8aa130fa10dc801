"""Sweeps over parameter space: specs, the chunked Zarr runner (local or Dask), plots.

Imports the core only; the CLI (``quasirigid-sim sweep`` / ``sweep-plot``) ties it in.
"""

from .runner import SweepInterrupted, SweepStopped, run_bodies, run_sweep, template
from .spec import SpecError, SweepSpec, load_spec, parse_spec

__all__ = ["SpecError", "SweepInterrupted", "SweepSpec", "SweepStopped", "load_spec", "parse_spec", "run_bodies",
           "run_sweep", "template"]
