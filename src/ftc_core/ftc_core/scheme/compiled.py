"""How the scheme's maths is compiled: each equation once, as a small function on numbers, for two callers.

`equation` compiles it for the one-run kernels (the nodes and ftc-sim); `fused(equation)` compiles the
same source for the SIMD lanes (lanes.py), where a * b + c may become one fused multiply-add. Both are
inlined into their callers by LLVM, so the split costs nothing per step. `entry_point` types a kernel's
arguments once per object instead of at every call from Python.
"""

from __future__ import annotations

from types import FunctionType

from numba import njit, typeof

# a * b + c as one fused multiply-add where LLVM finds it: one rounding instead of two (the lanes only:
# the one-run kernels keep the plain rounding the nodes and the oracle comparisons were measured with)
FMA = {"contract"}


def equation(fn):
    """fn compiled for the one-run kernels."""
    return njit(cache=True, error_model="numpy")(fn)


def fused(compiled):
    """The source of `compiled` (an `equation` or a kernel) compiled again with FMA contraction, under a
    name of its own (numba's cache tells functions apart by name)."""
    fn = compiled.py_func
    twin = FunctionType(fn.__code__, fn.__globals__, f"{fn.__name__}_fused", fn.__defaults__, fn.__closure__)
    twin.__qualname__, twin.__module__, twin.__doc__ = f"{fn.__qualname__}_fused", fn.__module__, fn.__doc__
    return njit(cache=True, error_model="numpy", fastmath=FMA)(twin)


class entry_point:
    """A kernel compiled (or loaded from the cache) for the argument types of its first call, then called
    without numba's per-call typing of every argument (about 0.1 ms for a model's kernel functions). The
    caller keeps the types fixed: C-contiguous float64 arrays and Python floats where it started so."""

    def __init__(self, kernel):
        self.kernel = kernel
        self.compiled = None

    def __call__(self, *args):
        if self.compiled is None:
            self.compiled = self.kernel.compile(tuple(typeof(a) for a in args))
        return self.compiled(*args)
