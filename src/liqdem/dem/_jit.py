"""The project's one jit policy: every compiled kernel goes through :func:`jit`.

``cache=True`` so a second invocation does not recompile; ``error_model='numpy'`` so a division
by zero gives inf instead of raising inside a kernel. ``fastmath`` is only ``nsz`` (the sign of a
zero may be ignored). Contraction into fused multiply-adds and reassociation are left out on
purpose: with them the compiler rounds a kernel differently where it is inlined into another
(the time-step loop) than where it stands alone, and a first run, which compiles, then took
another trajectory than later runs, which load the cache (a chaotic packing amplifies one ulp).
Without them every copy of a kernel, scalar or SIMD, rounds the same way, so the results are
bitwise the same in every process; the SIMD loops need neither (they hold no sums across
iterations), and the cost was about 6 % at 3000 particles.
"""

from __future__ import annotations

import os

import numba

# OpenMP first: its parallel regions start in about a microsecond, TBB's and the workqueue's
# in about a hundred (measured here), which decides whether threads pay off per time step.
if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

FASTMATH = {"nsz"}


def jit(fn=None, **options):
    """Compile ``fn`` with the project's policy; keyword options override it."""
    policy = dict(nopython=True, cache=True, fastmath=FASTMATH, error_model="numpy")
    policy.update(options)
    if fn is None:
        return lambda f: numba.jit(**policy)(f)
    return numba.jit(**policy)(fn)
