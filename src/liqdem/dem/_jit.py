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

Numba checks a cached kernel against its own source file only, but a kernel carries the code of
the kernels it calls from other files (``run_steps`` in ``engine.py`` holds the contact law of
``contact.py``). After a change to one file the cache would hand out kernels built from the old
code of that file: a stale contact law, or a crash where the arrays changed. So every kernel's
cache stamp also holds a digest of all the core's sources (:func:`stamp_kernels`).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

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


def sources_digest(directory: Path, patterns=("*.py",)) -> str:
    """SHA-256 of the paths (relative to ``directory``) and contents of the files that match
    ``patterns`` there."""
    root = Path(directory)
    h = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(root.glob(pattern)):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


CORE_DIGEST = sources_digest(Path(__file__).parent)


def stamp_kernels(modules) -> int:
    """Make the cache of every kernel defined in ``modules`` depend on all the core's sources.

    Numba writes, with a kernel's cached code, a stamp of the kernel's own source file, and
    takes the code only while that stamp is current. This adds :data:`CORE_DIGEST` to it, so
    a change to any file of the core makes every cached kernel stale: it is compiled again and
    saved over the old one. A process started before the change keeps the old digest, so what it
    saves is stale for the processes started after. Must run before a kernel is first called
    (numba reads the cache then); returns the number of kernels stamped.
    """
    done = 0
    for module in modules:
        for obj in vars(module).values():
            index = getattr(getattr(obj, "_cache", None), "_cache_file", None)
            py_func = getattr(obj, "py_func", None)
            if index is None or py_func is None or py_func.__module__ != module.__name__:
                continue  # not cached, or another module's kernel (stamped there)
            own = getattr(index, "_liqdem_own_stamp", None)
            if own is None:
                own = index._liqdem_own_stamp = index._source_stamp
            index._source_stamp = (own, CORE_DIGEST)
            done += 1
    return done
