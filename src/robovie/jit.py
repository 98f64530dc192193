"""The project's one way to compile a hot numeric path (issue 18): numba's ``njit``.

Why numba: it installs from PyPI as wheels (numba + llvmlite, no compiler on the machine),
and the compiled function *is* the Python source (one source per algorithm: the same
function runs interpreted under ``NUMBA_DISABLE_JIT=1``, which the tests can use to read
it). Settings, stated once:

* an explicit signature per function, so it is compiled when its module is imported — at
  a service's start, counted in its start time — and a call with other types is a
  TypeError, never a compilation on the real-time path;
* ``cache=True``: the machine code is kept beside the source (``__pycache__``, or numba's
  per-user cache when the install is read-only), so a later start loads it in milliseconds;
* no ``fastmath``: IEEE arithmetic in the source's order, so the compiled path matches the
  interpreted one (and the golden traces of tests/golden) to rounding.
"""
from __future__ import annotations

import numba

__all__ = ["njit", "numba"]


def njit(signature):
    """``numba.njit(signature, cache=True, nogil=True)``: compiled at import (see above)."""
    return numba.njit(signature, cache=True, nogil=True)
