"""robovie.jit keys numba's cache by the kernels' sources (numba itself checks only the stamp
of a function's own file, so a kernel inlining another file's kernel kept stale machine code)."""
import hashlib
from pathlib import Path

import robovie
from robovie import jit

PKG = Path(robovie.__file__).resolve().parent


def test_kernel_sources_follow_the_cross_file_kernel_chain():
    names = {str(p.relative_to(PKG)) for p in jit.kernel_sources()}
    # FusionCore's kernel calls the filter's, which calls the EKF's; the slope kernel the FK's
    assert {"fusion/core_kernel.py", "fusion/madgwick.py", "fusion/tilt_ekf.py", "fusion/conditioning.py",
            "slope/kernel.py", "slope/measure.py", "kinematics_kernel.py", "jit.py"} <= names
    # and the modules whose constants a kernel may freeze (imported by a kernel module)
    assert "frames.py" in names
    # not the services' shells or the CLI: editing those recompiles nothing
    assert not any(n.startswith(("cli/", "bus/", "stages/")) for n in names)


def test_the_cache_directory_is_named_by_those_sources():
    h = hashlib.blake2b(digest_size=8)
    for p in jit.kernel_sources():
        h.update(str(p.relative_to(PKG)).encode() + b"\0" + p.read_bytes() + b"\0")
    assert jit.numba.config.CACHE_DIR.endswith("robovie-" + h.hexdigest())
    assert jit._cache_dir() == jit.numba.config.CACHE_DIR
