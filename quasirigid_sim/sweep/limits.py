"""How large a sweep the driver can hold: its memory per point, and the memory it may use.

The driver holds no summary row, text or flag per point: the store's template is metadata
and coordinates only (written piece by piece), and a block's rows exist only while it runs and
is written (memory O(chunk)). What grows with the points is the list of the blocks (one tuple of
slices per chunk) and, for a Latin hypercube, the design itself (a random design is drawn from
its generator's stream block by block). A spec is refused before anything is
allocated when ``points × driver_bytes_per_point(k, chunk) > MEMORY_SHARE × available_memory()``;
an axis's values (8 bytes each) are checked against the same share before they are allocated.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path

#: share of the memory available at the start that the driver may take
MEMORY_SHARE = 0.5
#: bytes of one block in the list of blocks: its list slot and tuple (8 + 48) plus 8 per dimension
#: for the tuple's items and a slice with its two bounds (56 + 2·28) per dimension (sys.getsizeof)
BLOCK_BYTES, SLICE_BYTES = 56, 120
#: bytes per point per dimension of a design: a random design is drawn when a block asks for it (none
#: held); a Latin hypercube is held (8), and its sampler also holds its permutations and uniforms
DESIGN_BYTES = {"random": 0, "lhs": 32}
#: bytes of one value of a grid axis
AXIS_VALUE_BYTES = 8


def driver_bytes_per_point(design_dims: int = 0, chunk: int = 256, design: str = "random") -> float:
    """Memory the driver holds per point: the list of blocks ((BLOCK_BYTES + SLICE_BYTES·dims) per chunk
    of ``chunk`` points) and for a random design of ``design_dims`` ranges DESIGN_BYTES[design] per range."""
    dims = 1 if design_dims else None
    per_block = BLOCK_BYTES + SLICE_BYTES * (dims or 2)   # a grid: counted as 2-D (more dimensions: fewer points)
    return per_block / max(1, chunk) + (DESIGN_BYTES[design] * design_dims if design_dims else 0)


def formula_text(design_dims: int = 0, chunk: int = 256, design: str = "random") -> str:
    """The per-point figure as the error and the README write it."""
    dims = 1 if design_dims else 2
    text = f"({BLOCK_BYTES} + {SLICE_BYTES}·{dims}) / {chunk} (the list of blocks, per chunk of {chunk} points)"
    if design_dims and DESIGN_BYTES[design]:
        text += f" + {DESIGN_BYTES[design]}·{design_dims} (the {design} design)"
    return text


def available_memory() -> int:
    """Bytes this process can still allocate: the least of MemAvailable, the cgroup's limit less its use,
    and the address-space limit."""
    limits = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                limits.append(int(line.split()[1]) * 1024)
    except OSError:  # pragma: no cover - not Linux
        pass
    cgroup = Path("/sys/fs/cgroup")
    try:
        high = (cgroup / "memory.max").read_text().strip()
        if high != "max":
            limits.append(int(high) - int((cgroup / "memory.current").read_text()))
    except (OSError, ValueError):
        pass
    soft = resource.getrlimit(resource.RLIMIT_AS)[0]
    if soft != resource.RLIM_INFINITY:
        limits.append(soft)
    if not limits:  # pragma: no cover
        limits.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    return max(0, min(limits))


def max_points(design_dims: int = 0, chunk: int = 256, design: str = "random") -> int:
    """Most points a sweep may have on this machine now."""
    return int(MEMORY_SHARE * available_memory() / driver_bytes_per_point(design_dims, chunk, design))


def max_axis_values() -> int:
    """Most values one grid axis may have (they are allocated before the grid's size is known)."""
    return int(MEMORY_SHARE * available_memory()) // AXIS_VALUE_BYTES


def limit_text(design_dims: int = 0, chunk: int = 256, design: str = "random") -> str:
    """The limit with its derivation, for an error message."""
    share = MEMORY_SHARE * available_memory()
    per_point = driver_bytes_per_point(design_dims, chunk, design)
    return (f"at most {max_points(design_dims, chunk, design):,} points: the driver holds {per_point:.3g} "
            f"bytes per point ({formula_text(design_dims, chunk, design)}) and may use {MEMORY_SHARE:g} of the "
            f"memory available ({share / 2**30:.1f} GiB)")


def axis_limit_text() -> str:
    """The limit of an axis's count, for an error message."""
    share = MEMORY_SHARE * available_memory()
    return (f"at most {max_axis_values():,} values per axis: {AXIS_VALUE_BYTES} bytes each, and the driver may "
            f"use {MEMORY_SHARE:g} of the memory available ({share / 2**30:.1f} GiB)")
