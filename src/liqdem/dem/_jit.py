"""The project's one jit policy: every compiled kernel goes through :func:`jit`.

``cache=True`` so a second invocation does not recompile; ``fastmath`` is limited to the
flags that cannot change the meaning of a comparison with zero or a NaN test (no ``nnan``/``ninf``),
``error_model='numpy'`` so a division by zero gives inf instead of raising inside a kernel.
"""

from __future__ import annotations

import os

import numba

# OpenMP first: its parallel regions start in about a microsecond, TBB's and the workqueue's
# in about a hundred (measured here), which decides whether threads pay off per time step.
if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

FASTMATH = {"contract", "arcp", "reassoc", "nsz"}


def jit(fn=None, **options):
    """Compile ``fn`` with the project's policy; keyword options override it."""
    policy = dict(nopython=True, cache=True, fastmath=FASTMATH, error_model="numpy")
    policy.update(options)
    if fn is None:
        return lambda f: numba.jit(**policy)(f)
    return numba.jit(**policy)(fn)
