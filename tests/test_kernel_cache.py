"""The core's numba cache is dropped whenever any of the core's sources changes.

Numba checks a cached kernel against its own file only; a kernel inlines the kernels it calls
from the core's other files, so a change there must drop it too (liqdem.dem._jit).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from liqdem.dem import _jit
from liqdem.dem.engine import run_steps

CORE = Path(_jit.__file__).parent


def _fake_cache(directory: Path) -> list[Path]:
    files = [directory / "engine.run_steps-147.py311.nbi", directory / "engine.run_steps-147.py311.1.nbc",
             directory / "contact.contact_loop-590.py311.nbi"]
    for f in files:
        f.write_bytes(b"compiled")
    return files


def test_a_change_to_any_core_file_changes_the_digest(tmp_path):
    for f in CORE.glob("*.py"):
        shutil.copy(f, tmp_path / f.name)
    before = _jit.sources_digest(tmp_path)
    assert before == _jit.sources_digest(CORE)
    contact = tmp_path / "contact.py"
    contact.write_text(contact.read_text() + "\n# a change to the contact law only\n")
    assert _jit.sources_digest(tmp_path) != before


def test_stale_kernels_are_dropped_and_current_ones_kept(tmp_path):
    kernels = _fake_cache(tmp_path)
    other = tmp_path / "someone_else.kernel-3.py311.nbi"  # not a module of the core
    other.write_bytes(b"theirs")
    modules = {"engine", "contact"}

    # no stamp yet (a cache written before the guard, or by other sources): dropped, stamped
    assert _jit.drop_stale_cache(tmp_path, "digest-a", modules)
    assert not any(f.exists() for f in kernels)
    assert other.exists()
    assert (tmp_path / _jit.STAMP_FILE).read_text().strip() == "digest-a"

    # the same sources: kept
    kernels = _fake_cache(tmp_path)
    assert not _jit.drop_stale_cache(tmp_path, "digest-a", modules)
    assert all(f.exists() for f in kernels)

    # another source: dropped again
    assert _jit.drop_stale_cache(tmp_path, "digest-b", modules)
    assert not any(f.exists() for f in kernels)
    assert (tmp_path / _jit.STAMP_FILE).read_text().strip() == "digest-b"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([other.name, _jit.STAMP_FILE])


def test_a_missing_cache_directory_is_created_and_stamped(tmp_path):
    where = tmp_path / "not" / "yet"
    assert not _jit.drop_stale_cache(where, "digest-a", {"engine"})
    assert (where / _jit.STAMP_FILE).read_text().strip() == "digest-a"


def test_the_core_cache_carries_the_stamp_of_the_current_sources():
    cache_dir = Path(run_steps._cache._cache_path)
    stamp = (cache_dir / _jit.STAMP_FILE).read_text().strip()
    assert stamp == _jit.sources_digest(CORE)
