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
code of that file: a stale contact law, or a crash where the arrays changed. So the cache is
also stamped with a digest of all the core's sources (:func:`drop_stale_cache`), and a change to
any of them drops the whole core's cache.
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


STAMP_FILE = "liqdem-kernels.sha256"


def sources_digest(directory: Path) -> str:
    """SHA-256 of the names and contents of the Python sources in ``directory``."""
    h = hashlib.sha256()
    for path in sorted(Path(directory).glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def drop_stale_cache(cache_dir: Path, digest: str, modules: set[str]) -> bool:
    """Remove the cached kernels of ``modules`` from ``cache_dir`` unless the stamp there is
    ``digest``; then write the stamp. True when something was dropped.

    A cache file is named ``<module>.<function>-<line>.py<ver>.nbi`` (or ``.nbc``). A directory
    that cannot be written is left as it is: numba then does not cache there either.
    """
    cache_dir = Path(cache_dir)
    stamp = cache_dir / STAMP_FILE
    try:
        if stamp.read_text().strip() == digest:
            return False
    except OSError:
        pass
    dropped = False
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        for path in cache_dir.iterdir():
            if path.suffix in (".nbi", ".nbc") and path.name.split(".", 1)[0] in modules:
                path.unlink(missing_ok=True)
                dropped = True
        part = stamp.with_name(f"{STAMP_FILE}.{os.getpid()}")
        part.write_text(digest + "\n")
        part.replace(stamp)
    except OSError:
        pass
    return dropped


def guard_cache(kernel) -> None:
    """Stamp the cache directory of ``kernel`` (a dispatcher of this package) with the digest
    of the package's sources, dropping its kernels if they were built from other sources."""
    cache_dir = getattr(getattr(kernel, "_cache", None), "_cache_path", None)
    if cache_dir is None:  # caching off (or a numba without a file cache)
        return
    here = Path(__file__).parent
    modules = {path.stem for path in here.glob("*.py")}
    drop_stale_cache(Path(cache_dir), sources_digest(here), modules)
