"""The project's one way to compile a hot numeric path (issue 18): numba's ``njit``.

Why numba: it installs from PyPI as wheels (numba + llvmlite, no compiler on the machine),
and the compiled function *is* the Python source (one source per algorithm: the same
function runs interpreted under ``NUMBA_DISABLE_JIT=1``). Settings, stated once:

* an explicit signature per function, so it is compiled when its module is imported — at
  a service's start, counted in its start time — and a call with other types is a
  TypeError, never a compilation on the real-time path;
* ``cache=True``: the machine code is kept beside the source (``__pycache__``; numba's
  per-user cache, or ``NUMBA_CACHE_DIR``, when the install is read-only), so a later start
  loads it instead of compiling (the image caches it at build, services/Dockerfile); where
  nothing is writable it is compiled at every start, still before the first sample;
* no ``fastmath``: IEEE arithmetic in the source's order, so the compiled path matches the
  interpreted one (and the golden traces of tests/golden) to rounding.
"""
from __future__ import annotations

import numba
import numba.extending

__all__ = ["fma", "njit", "numba"]


def njit(signature):
    """``numba.njit(signature, cache=True, nogil=True)``: compiled at import (see above)."""
    def wrap(fn):
        try:
            return numba.njit(signature, cache=True, nogil=True)(fn)
        except RuntimeError as e:      # numba: "cannot cache function ...: no locator available"
            if "cannot cache" not in str(e):
                raise
            return numba.njit(signature, nogil=True)(fn)
    return wrap


@numba.extending.intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's llvm.fma.f64), for the kernels that must round as
    numpy's BLAS does (robovie.fusion.conditioning.mat3_vec)."""
    f8 = numba.types.float64
    sig = f8(f8, f8, f8)

    def codegen(context, builder, signature, args):
        from llvmlite import ir
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)
    return sig, codegen
