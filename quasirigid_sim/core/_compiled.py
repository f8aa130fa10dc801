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
import importlib.abc
import importlib.util
import os
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


class _Deferred(importlib.abc.MetaPathFinder):
    """Refuses to import ``names`` (ModuleNotFoundError) in the thread that installed it, while it is on
    ``sys.meta_path`` (which every thread shares: another thread's import goes on as usual)."""

    def __init__(self, names: set[str]) -> None:
        self.names = names
        self.thread = threading.get_ident()

    def find_spec(self, name: str, path: Any, target: Any = None) -> None:
        if name in self.names and threading.get_ident() == self.thread:
            raise ModuleNotFoundError(f"{name} is imported when it is used", name=name)
        return None


@contextlib.contextmanager
def _deferring(names: set[str]) -> Iterator[None]:
    finder = _Deferred(names - set(sys.modules))   # a module already imported stays what it is
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)


def _import_numba() -> None:
    """numba without the two imports it makes only to probe, which are most of a short process's start-up.

    * ``coverage``: numba imports it, if installed, to report the lines of compiled code to a running
      coverage measurement; none runs unless coverage was imported before (then it is kept).
    * ``scipy.linalg`` (0.25-0.4 s with the numpy.f2py it pulls in): numba's first kernel load imports its
      registries, and ``numba.np.arraymath`` imports ``scipy.linalg.cython_blas`` there only to set
      ``_HAVE_BLAS`` (whether np.correlate/np.convolve may call np.dot). The kernels of the core use no
      BLAS. The flag is set back to what it would have been (scipy is installed), so that other code's
      np.dot, np.linalg and np.correlate compile as before: numba imports scipy.linalg when it types them
      (``ensure_blas``), and its compiled code finds the BLAS functions at run time by importing it.
    """
    with _deferring({"coverage"}):
        import numba  # noqa: F401
    if "numba.np.arraymath" not in sys.modules:
        with _deferring({"scipy.linalg"}):
            import numba.np.arraymath as arraymath
        arraymath._HAVE_BLAS = importlib.util.find_spec("scipy") is not None


_import_numba()
import numba  # noqa: E402  (imported above, without its probes)
from numba.core import config as numba_config  # noqa: E402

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

#: a kernel compiled without numba's reference counting (NRT), for the observer's rounds (core/lanes.py):
#: they allocate nothing, and with NRT every array argument of a helper inlined at IR level is increfed
#: and decrefed (atomic operations) on every sample: 8 per sample in the rounds, and the increfs inside
#: the lane loop kept it from being vectorized (issue 15's set: the observer took 0.53 ms per body, 0.16
#: without)
uncounted_kernel = _decorator(_nrt=False)


def default_workers() -> int:
    """Cores this process may run on (the kernels' threads)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
