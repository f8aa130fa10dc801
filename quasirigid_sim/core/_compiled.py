"""The one decorator of every compiled kernel of the core, and where its machine code is cached.

numba keys a cached kernel by its own source file only. The kernels fold
constants and inline helpers from other modules of the core (the layouts of
:mod:`.layout`, the helpers of :mod:`.equations`), so an edit there would leave
stale machine code behind: a reordered summary table would be written at the
old offsets. The cache therefore lives in a directory named after a digest of
every source file of the core: any change to the core compiles afresh.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
from numba.core import config as numba_config

CORE_DIR = Path(__file__).resolve().parent


def core_digest() -> str:
    """A digest of the core's Python sources (file names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(CORE_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """Where the core's kernels are cached: ``<base>/quasirigid_sim-<digest>``.

    The base is ``NUMBA_CACHE_DIR`` if the user set one, else the core's own
    ``__pycache__`` if it is writable, else ``$XDG_CACHE_HOME/quasirigid_sim``
    (``~/.cache``) for installs in read-only places.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        base = Path(os.environ["NUMBA_CACHE_DIR"])
    elif os.access(CORE_DIR, os.W_OK):
        base = CORE_DIR / "__pycache__"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "quasirigid_sim"
    return base / f"numba-{core_digest()}"


CACHE_DIR = str(cache_dir())


@contextlib.contextmanager
def _cached_here() -> Iterator[None]:
    # numba picks a kernel's cache location when it is decorated (UserProvidedCacheLocator reads
    # config.CACHE_DIR then): point it at ours for our kernels only, not for other packages'
    previous = numba_config.CACHE_DIR
    numba_config.CACHE_DIR = CACHE_DIR
    try:
        yield
    finally:
        numba_config.CACHE_DIR = previous


def _decorator(**options: Any) -> Callable[[Callable], Any]:
    def compile_cached(function: Callable) -> Any:
        with _cached_here():
            return numba.njit(cache=True, nogil=True, error_model="numpy", **options)(function)

    return compile_cached


#: cached on disk (in CACHE_DIR); releases the GIL (the batch runs bodies on threads); division by
#: zero gives inf/NaN as in numpy instead of raising, so a trial stage that leaves the
#: domain is caught by the step control and the finiteness checks, never by an exception
kernel = _decorator()

#: the same, inlined into its callers at numba-IR level (small helpers of the step loop)
inline_kernel = _decorator(inline="always")


def default_workers() -> int:
    """Cores this process may run on (the kernels' threads)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
