"""How large a sweep the driver can hold: its memory per point, and the memory it may use.

The driver builds the store's template in memory (one summary row per point,
every variable, ``status_reason`` as text, ``completed``; a random design's
values and their coordinates), so a spec is refused before anything is
allocated when ``points × driver_bytes_per_point(k) > MEMORY_SHARE ×
available_memory()``.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path

import numpy as np

from ..core.layout import N_SUMMARY, SUMMARY

#: characters of a point's ``status_reason`` text (numpy ``<U``: 4 bytes each)
REASON_WIDTH = 120
#: share of the memory available at the start that the driver may take
MEMORY_SHARE = 0.5
#: bytes of the stored summary variables of one point
STORED_BYTES = sum(np.dtype(f.dtype).itemsize * f.width for f in SUMMARY.fields if f.stored)
#: bytes per point per dimension of a random design (the design, its coordinate and the sampler's copies)
DESIGN_BYTES = 32


def driver_bytes_per_point(design_dims: int = 0) -> int:
    """Memory the driver holds per point: the summary row (8·N_SUMMARY), the variables and their
    converted copies (2·STORED_BYTES), ``status_reason`` (4·REASON_WIDTH) with its reference (8),
    ``completed`` (1), and for a random design 8 (``sample``) + DESIGN_BYTES per dimension."""
    design = 8 + DESIGN_BYTES * design_dims if design_dims else 0
    return 8 * N_SUMMARY + 2 * STORED_BYTES + 4 * REASON_WIDTH + 8 + 1 + design


def formula_text(design_dims: int = 0) -> str:
    """The per-point figure as the error and the README write it."""
    text = f"8·{N_SUMMARY} (summary row) + 2·{STORED_BYTES} (variables) + 4·{REASON_WIDTH} + 8 (status_reason) + 1"
    if design_dims:
        text += f" + 8 + {DESIGN_BYTES}·{design_dims} (design)"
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


def max_points(design_dims: int = 0) -> int:
    """Most points a sweep may have on this machine now."""
    return int(MEMORY_SHARE * available_memory()) // driver_bytes_per_point(design_dims)


def limit_text(design_dims: int = 0) -> str:
    """The limit with its derivation, for an error message."""
    share = MEMORY_SHARE * available_memory()
    return (f"at most {max_points(design_dims):,} points: the driver holds {driver_bytes_per_point(design_dims)} "
            f"bytes per point ({formula_text(design_dims)}) and may use {MEMORY_SHARE:g} of the memory available "
            f"({share / 2**30:.1f} GiB)")
