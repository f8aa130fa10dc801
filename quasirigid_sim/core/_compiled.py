"""The one decorator of every compiled kernel of the core."""

from __future__ import annotations

import numba

#: cached on disk; releases the GIL (the batch runs bodies on threads); division by
#: zero gives inf/NaN as in numpy instead of raising, so a trial stage that leaves the
#: domain is caught by the step control and the finiteness checks, never by an exception
kernel = numba.njit(cache=True, nogil=True, error_model="numpy")

#: the same, inlined into its callers at numba-IR level (small helpers of the step loop)
inline_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
