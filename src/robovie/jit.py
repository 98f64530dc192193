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
  interpreted one (and the golden traces of tests/golden) to rounding;
* the cache is keyed by the sources, all of them: numba checks only the stamp of a function's
  own file, so a kernel calling a kernel of another file (core_kernel → madgwick → tilt_ekf),
  or freezing another module's constant, kept the old machine code after that file changed,
  silently (a new filter key read by the EKF was ignored by FusionCore). The cache lives in a
  directory named by a digest of every module the kernels import from this package
  (:func:`kernel_sources`), so any change to one of them compiles every kernel afresh;
* numba is imported without its BLAS probe: loading its numpy implementations
  (``numba.np.arraymath``) imports ``scipy.linalg`` only to see whether ``np.correlate`` /
  ``np.convolve`` may call BLAS, ~0.17 s of CPU at the start of every process that runs a
  kernel (bench/results/service_start.md). No kernel here calls those two (a unit test
  checks it); BLAS itself (``np.dot``, ``np.linalg``) still imports scipy when a kernel
  uses it, and a process that imported scipy.linalg first keeps numba's probe.
"""
from __future__ import annotations

import hashlib
import os
import re
import sys
from pathlib import Path


def _import_numba_without_blas_probe() -> None:
    if "scipy.linalg" in sys.modules:
        import numba.np.arraymath  # noqa: F401
        return
    sys.modules["scipy.linalg"] = None    # `import scipy.linalg` fails while numba probes
    try:
        import numba.np.arraymath  # noqa: F401  (the probing module, loaded with numba)
    finally:
        if "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is None:
            del sys.modules["scipy.linalg"]


_import_numba_without_blas_probe()

import numba  # noqa: E402
import numba.extending  # noqa: E402

__all__ = ["fma", "kernel_sources", "njit", "numba"]

_PKG = Path(__file__).resolve().parent
_IMPORT = re.compile(rb"^[ \t]*(?:from[ \t]+(robovie[\w.]*)[ \t]+import|import[ \t]+(robovie[\w.]*))", re.M)


def _module_file(name: str) -> Path | None:
    rel = Path(*name.split(".")[1:])
    for p in (_PKG / rel).with_suffix(".py"), _PKG / rel / "__init__.py":
        if p.is_file():
            return p
    return None


def kernel_sources() -> list[Path]:
    """Every module of the package that defines a compiled kernel (imports robovie.jit), and
    every package module those import, transitively: what a kernel's machine code can depend on."""
    texts = {p: p.read_bytes() for p in _PKG.rglob("*.py")}
    todo = [p for p, t in texts.items() if b"robovie.jit" in t] + [Path(__file__).resolve()]
    seen = set(todo)
    while todo:
        text = texts.get(todo.pop()) or b""
        for a, b in _IMPORT.findall(text):
            p = _module_file((a or b).decode())
            if p is not None and p not in seen:
                seen.add(p)
                todo.append(p)
    return sorted(seen)


def _cache_dir() -> str:
    h = hashlib.blake2b(digest_size=8)
    for p in kernel_sources():
        h.update(str(p.relative_to(_PKG)).encode() + b"\0" + p.read_bytes() + b"\0")
    # NUMBA_CACHE_DIR (a read-only install) is honoured, with the digest below it
    base = os.environ.get("NUMBA_CACHE_DIR") or str(_PKG / "__pycache__" / "numba")
    return os.path.join(base, "robovie-" + h.hexdigest())


# before any kernel is defined: numba's locator reads it when a cached function is created
# (an unwritable directory falls back to numba's own locations, still compiled at import)
numba.config.CACHE_DIR = _cache_dir()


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
