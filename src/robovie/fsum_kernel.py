"""``math.fsum`` over a column of a ring buffer, compiled (issue 18): the one exactly rounded
sum the fusion conditioning (robovie.fusion.conditioning: tilt-rate reference, rest detector)
and the slope kernel (robovie.slope.kernel: the gait cycle's sums) both run per sample.

A module of its own so that the slope estimator imports this one kernel, not conditioning's
module (a kernel is loaded only when first needed, robovie/jit.py; it once loaded every
kernel of the modules a process imported). tests/unit/test_fusion_kernel.py checks it against ``math.fsum``.
"""
from __future__ import annotations

import numpy as np

from robovie.jit import njit, numba

_F8 = numba.float64
_A2 = numba.float64[:, :]


@njit(_F8(_A2, numba.int64, numba.int64, numba.int64, numba.int64, numba.boolean))
def ring_fsum(buf, newest, count, col, size, square):
    """math.fsum (exactly rounded, Shewchuk's partials) of column ``col`` (squared if
    ``square``) over the ``count`` ring rows ending at ``newest`` (ring of ``size`` rows)."""
    partials = np.zeros(80)
    m = 0
    for j in range(count):
        x = buf[(newest - j) % size, col]
        if square:
            x = x * x
        i = 0
        for k in range(m):
            y = partials[k]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        partials[i] = x
        m = i + 1
    # CPython's final rounding of the partials
    n = m
    hi = 0.0
    lo = 0.0
    if n > 0:
        n -= 1
        hi = partials[n]
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return hi
