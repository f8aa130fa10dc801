"""Helpers the sweep tests share: spec files, reading a store back, a free loopback port."""

from __future__ import annotations

import socket
from pathlib import Path

import xarray as xr
import yaml


def write_spec(folder: Path, spec: dict, name: str = "spec.yaml") -> Path:
    """A spec written as YAML into ``folder``."""
    path = folder / name
    path.write_text(yaml.safe_dump(spec))
    return path


def open_store(path: Path) -> xr.Dataset:
    """A sweep store read back whole."""
    return xr.open_zarr(path).load()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
