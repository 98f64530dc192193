"""The project's one way to compile a hot numeric path (issue 18): numba's ``njit``.

Why numba: it installs from PyPI as wheels (numba + llvmlite, no compiler on the machine),
and the compiled function *is* the Python source (one source per algorithm: the same
function runs interpreted under ``NUMBA_DISABLE_JIT=1``). Settings, stated once:

* an explicit signature per function, loaded (from the cache, or compiled) when it is first
  needed — a call from Python, or the compilation of a kernel that calls it — and never
  compiled for another: a call with other types is a TypeError, never a compilation. A
  kernel that only kernels call needs no loading of its own (its code is linked into its
  callers' cached machine code), so a process loads only the entry points Python calls:
  each class whose methods call kernels on a service's real-time path loads them in its
  constructor (:func:`load`), before the service reports ready, counted in its start time.
  (Every kernel used to be compiled at import with its signature: ~74 cached kernels loaded
  at ~5–30 ms each, most of them helpers; bench/results/service_start.md.) Offline entry
  points (the ``*_batch`` kernels) load at their first call;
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
  uses it, and a process that imported scipy.linalg first keeps numba's probe. Nor does
  numba's import load scipy (a version check) or yaml (its config file, when there is none).
"""
from __future__ import annotations

import hashlib
import math
import os
import re
import sys
from pathlib import Path


def _import_numba_without_blas_probe() -> None:
    # a module set to None in sys.modules fails to import: numba goes without it, then it is
    # importable again. scipy.linalg: the BLAS probe above. scipy: numba only checks its
    # version (>= 1.0; the project requires a newer one), ~25 ms. yaml: numba reads a
    # `.numba_config.yaml` in the working directory with it, ~25 ms: skipped only when there
    # is none (the NUMBA_* environment variables are read either way).
    skip = [m for m in ("scipy.linalg", "scipy") if "scipy.linalg" not in sys.modules and m not in sys.modules]
    if "yaml" not in sys.modules and not os.path.exists(".numba_config.yaml"):
        skip.append("yaml")
    for m in skip:
        sys.modules[m] = None
    try:
        import numba.np.arraymath  # noqa: F401  (the probing module, loaded with numba)
    finally:
        for m in skip:
            if m in sys.modules and sys.modules[m] is None:
                del sys.modules[m]


_import_numba_without_blas_probe()

import numba  # noqa: E402
import numba.extending  # noqa: E402

__all__ = ["LOADED", "fma", "kernel_sources", "load", "njit", "numba", "warm"]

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
# (an unwritable directory falls back to numba's own locations, compiled at each first need)
numba.config.CACHE_DIR = _cache_dir()


from numba.core import typeinfer as _typeinfer  # noqa: E402
from numba.core.caching import FunctionCache as _FunctionCache  # noqa: E402
from numba.core.registry import CPUDispatcher as _CPUDispatcher  # noqa: E402
from numba.core.runtime import rtsys as _rtsys  # noqa: E402

LOADED: list[str] = []     # the kernels this process has loaded or compiled, in order (tests, benches)

_OPTIONS = {"nopython": True, "nogil": True, "boundscheck": None}    # what numba.njit(nogil=True) sets


class _Cache(_FunctionCache):
    """numba's cache of one kernel, reading without first refreshing the whole target context.

    numba's ``load_overload`` refreshes it before it looks into the cache: it imports and
    installs every typing and lowering registry numba has (~0.13 s of CPU, the first load of a
    process; bench/results/service_start.md), which only compiling uses. Machine code read
    from the cache needs the runtime it calls (NRT, initialised here as numba does) and the
    math symbols the context maps at its creation. A miss compiles as before: numba's
    compiler refreshes the context itself (numba.core.compiler.CompilerBase)."""

    def load_overload(self, sig, target_context):
        _rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)


class _Kernel(_CPUDispatcher):
    """numba's dispatcher for a kernel with declared signatures, loaded when first needed.

    Until then it can compile, so numba asks it (``get_call_template``: a kernel calling it
    is being typed; ``_compile_for_args``: a call from Python found no machine code); either
    loads the declared signatures — from the cache, else compiled and cached — and disables
    compiling, exactly as ``numba.njit(signature)`` leaves a dispatcher at import: callers
    are typed against the declared signature (with numba's conversions), never a new one."""

    _declared: tuple = ()

    def _load_declared(self) -> None:
        if self._can_compile:
            with _typeinfer.register_dispatcher(self):       # as numba.njit(signature) compiles
                for sig in self._declared:
                    self.compile(sig)
            self.disable_compile()
            LOADED.append(f"{self.py_func.__module__}.{self.py_func.__qualname__}")

    def get_call_template(self, args, kws):
        self._load_declared()
        return super().get_call_template(args, kws)

    def _compile_for_args(self, *args, **kws):
        self._load_declared()
        return self          # numba's C dispatcher calls it again: the declared code, or a TypeError

    def enable_caching(self):
        self._cache = _Cache(self.py_func)

    def _reduce_states(self):                                # pickling keeps the declaration
        return dict(super()._reduce_states(), declared=self._declared)

    @classmethod
    def _rebuild(cls, declared=(), **states):
        self = super()._rebuild(**states)
        self._declared = declared
        return self


def njit(signature):
    """A kernel: ``numba.njit(signature, cache=True, nogil=True)``, loaded when first needed
    (see above); under ``NUMBA_DISABLE_JIT=1`` the Python function itself."""
    def wrap(fn):
        if numba.config.DISABLE_JIT:
            return fn
        k = _Kernel(py_func=fn, locals={}, targetoptions=dict(_OPTIONS))
        k._declared = tuple(signature) if isinstance(signature, list) else (signature,)
        try:
            k.enable_caching()
        except RuntimeError as e:      # numba: "cannot cache function ...: no locator available"
            if "cannot cache" not in str(e):
                raise
        return k
    return wrap


def warm() -> int:
    """Load every kernel of the package — compiled and cached where the cache has none —
    as ``scripts/setup`` and the image's build do once, so no process start compiles; returns
    how many kernels there are."""
    import importlib
    kernels = []
    for p in kernel_sources():
        if not re.search(rb"^from robovie\.jit import", p.read_bytes(), re.M):
            continue
        rel = p.relative_to(_PKG).with_suffix("")
        mod = importlib.import_module(".".join(("robovie", *rel.parts)))
        kernels += [v for v in vars(mod).values() if isinstance(v, _Kernel) and v.py_func.__module__ == mod.__name__]
    load(*kernels)
    return len(kernels)


def load(*kernels) -> None:
    """Load these kernels now (a service's start): their declared signatures from the cache,
    else compiled. Nothing for the Python functions of ``NUMBA_DISABLE_JIT=1``."""
    for k in kernels:
        if isinstance(k, _Kernel):
            k._load_declared()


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


if numba.config.DISABLE_JIT:       # the kernels run as Python: the same single rounding, exactly
    def fma(a, b, c):  # noqa: F811
        """``a * b + c`` rounded once (exact rationals, then one rounding to float)."""
        from fractions import Fraction
        if not all(map(math.isfinite, (a, b, c))):
            return a * b + c
        x = Fraction(a) * Fraction(b) + Fraction(c)
        try:
            return float(x)
        except OverflowError:                       # beyond the largest float: IEEE's infinity
            return math.inf if x > 0 else -math.inf
