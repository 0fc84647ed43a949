"""The package's import graph (tools/import_graph.py): no circles between modules or folders, no
private names taken across modules; and the tool finds a circle made of lazy imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "import_graph.py"


def run(*args):
    return subprocess.run([sys.executable, str(TOOL), *map(str, args)], capture_output=True, text=True)


def test_no_circles_and_no_private_names_across_modules():
    res = run(ROOT / "src")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "circles between modules: none" in res.stdout
    assert "circles between folders: none" in res.stdout
    assert "private names imported across modules: none" in res.stdout
    for folder in ("cli", "effects", "campaign", "calibration", "analysis"):
        assert f"  {folder} " in res.stdout  # each a node of the folder graph


def test_a_lazy_circle_and_a_private_name_are_found(tmp_path):
    pkg = tmp_path / "liqdem"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub.b import thing\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def thing():\n    from ..a import _helper\n    return _helper\n")
    res = run(tmp_path)
    assert res.returncode == 1
    assert "liqdem.a <-> liqdem.sub.b" in res.stdout
    assert "from liqdem.a import _helper" in res.stdout
