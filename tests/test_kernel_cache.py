"""A change to any file of the DEM core makes every cached kernel stale.

Numba checks a cached kernel against its own file only; a kernel carries the code of the kernels
it calls from the core's other files, so their changes must count too (liqdem.dem._jit).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import liqdem
import liqdem.dem
from liqdem.dem import _jit

CORE = Path(_jit.__file__).parent


def test_a_change_to_any_core_file_changes_the_digest(tmp_path):
    for f in CORE.glob("*.py"):
        shutil.copy(f, tmp_path / f.name)
    before = _jit.sources_digest(tmp_path)
    contact = tmp_path / "contact.py"
    contact.write_text(contact.read_text() + "\n# a change to the contact law only\n")
    assert _jit.sources_digest(tmp_path) != before


def test_every_cached_kernel_of_the_core_carries_the_digest():
    stamped = 0
    for m in pkgutil.iter_modules(liqdem.dem.__path__):
        module = importlib.import_module(f"liqdem.dem.{m.name}")
        for obj in vars(module).values():
            index = getattr(getattr(obj, "_cache", None), "_cache_file", None)
            if index is None or obj.py_func.__module__ != module.__name__:
                continue
            own, digest = index._source_stamp
            assert digest == _jit.CORE_DIGEST
            assert own == index._liqdem_own_stamp
            stamped += 1
    assert stamped > 20  # run_steps, the contact loops, the integrators, the search...
    assert _jit.stamp_kernels([liqdem.dem.engine]) > 0  # again: the same stamps, not nested
    assert liqdem.dem.engine.run_steps._cache._cache_file._source_stamp[1] == _jit.CORE_DIGEST


PROBE = textwrap.dedent("""
    import numpy as np
    from liqdem.dem.neighbours import build_pairs
    n = 2
    s = np.array([[0.1, 0.5, 0.5], [0.2, 0.5, 0.5]])
    r = np.full(n, 1.0)
    pi, pj = np.zeros(8, np.int32), np.zeros(8, np.int32)
    print(build_pairs(s, r, np.eye(3) * 10.0, 0.1, pi, pj, np.zeros((8, 3), np.int32),
                      np.zeros(n + 1, np.int64)))
""")


def _probe(src: Path, cache: Path) -> int:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         check=True)
    return int(out.stdout.split()[-1])


def test_a_kernel_is_compiled_again_when_a_kernel_it_calls_changes(tmp_path):
    """build_pairs (neighbours.py) calls perpendicular_widths (cell.py): a change to cell.py alone
    must reach the cached build_pairs."""
    src = tmp_path / "src"
    shutil.copytree(Path(liqdem.__file__).parent, src / "liqdem",
                    ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    assert _probe(src, cache) == 1  # the two spheres, 1 apart at radii 1, are a pair
    cell = src / "liqdem" / "dem" / "cell.py"
    text = cell.read_text()
    old = "        w[k] = vol / math.sqrt(cx * cx + cy * cy + cz * cz)\n"
    assert old in text
    cell.write_text(text.replace(old, old.replace("vol /", "0.01 * vol /")))
    # widths of 0.1: the cell is narrower than a search radius (BUILD_CELL_TOO_SMALL)
    assert _probe(src, cache) == -2


def test_the_specimen_cache_key_holds_the_code_that_makes_a_specimen(monkeypatch):
    from liqdem import api
    from liqdem.config import load

    root = Path(liqdem.__file__).parent
    covered = {p.relative_to(root).as_posix() for pattern in api.SPECIMEN_CODE
               for p in root.glob(pattern)}
    assert {"dem/contact.py", "dem/engine.py", "dem/neighbours.py", "protocols/prepare.py",
            "psd.py"} <= covered
    cfg = load(None, {})
    key = api.specimen_key(cfg)
    assert key == api.specimen_key(cfg)
    monkeypatch.setattr(api, "specimen_code_digest", lambda: "other code")
    assert api.specimen_key(cfg) != key
