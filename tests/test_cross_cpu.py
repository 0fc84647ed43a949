"""What makes a specimen the same on every x86-64 CPU: the code that decides it (api.SPECIMEN_CODE)
rounds by IEEE-754 basic operations, sqrt and libm only.

numpy sends its float ufuncs power, exp, log, sin, ... to Intel's SVML on AVX-512 CPUs and to
libm (or its own loops) elsewhere; the two differ in the last bit for a good share of the values
(power: about a quarter), and a packing amplifies one bit into another specimen. That is what gave
other packings from the same seeds on an AVX2 machine than on the AVX-512 one the suite was
written on. Outside the numba kernels (which call libm) these modules may therefore square
(``x ** 2`` is a multiplication in numpy) but take no other power of an array and call no numpy
transcendental function; a power of a Python float goes through ``math.pow``."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import liqdem
from liqdem import api
from liqdem.psd import ottawa_f65

TRANSCENDENTAL = {"exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "power", "float_power", "cbrt",
                  "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "sinh", "cosh", "tanh", "hypot"}


def _specimen_sources() -> list[Path]:
    root = Path(liqdem.__file__).parent
    return sorted({p for pattern in api.SPECIMEN_CODE for p in root.glob(pattern)})


def _numpy_rounding(tree: ast.AST):
    """(line, text) of each array power other than a square and of each numpy transcendental
    call, outside functions compiled by numba."""
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.Module)):
            continue
        if isinstance(fn, ast.FunctionDef) and any("jit" in ast.unparse(d) for d in fn.decorator_list):
            continue
        body = fn.body if isinstance(fn, ast.FunctionDef) else \
            [n for n in fn.body if not isinstance(n, ast.FunctionDef)]
        for stmt in body:
            for node in ast.walk(stmt):
                if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
                    if not (isinstance(node.right, ast.Constant) and node.right.value == 2):
                        yield node.lineno, ast.unparse(node)
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr in TRANSCENDENTAL and ast.unparse(node.func.value) in ("np", "numpy")):
                    yield node.lineno, ast.unparse(node)


@pytest.mark.parametrize("path", _specimen_sources(), ids=lambda p: p.name)
def test_specimen_code_rounds_the_same_on_every_cpu(path):
    found = sorted(set(_numpy_rounding(ast.parse(path.read_text()))))
    assert not found, f"{path.name}: numpy rounding that depends on the CPU: {found}"


def test_the_checker_sees_what_it_must():
    tree = ast.parse("import numpy as np\n"
                     "def f(a):\n    return a ** 3 + np.exp(a) + a ** 2\n"
                     "@jit\ndef g(a):\n    return a ** 0.5\n")
    assert [t for _, t in _numpy_rounding(tree)] == ["a ** 3", "np.exp(a)"]


def test_drawn_diameters_are_the_correctly_rounded_inverse_square_roots():
    """The draw by mass ends in 1 / sqrt(y) (sqrt and division are correctly rounded by IEEE-754 on
    every CPU); the diameters are within 2 ulp of the correctly rounded y ** -0.5 that libm's pow
    gives, so the change from power lost no accuracy."""
    d = ottawa_f65().draw_diameters(3000, np.random.default_rng(7))
    y = 1.0 / (d * d)
    ulp = np.spacing(d)
    assert np.all(np.abs(d - y ** -0.5) <= 2 * ulp)


_PREPARE = """
import hashlib, json, sys
from liqdem.config import load
from liqdem.protocols.prepare import prepare
out = {}
for seed in map(int, sys.argv[1:]):
    sp = prepare(load(overrides={"sample.particles": 150, "sample.seed": seed}))
    h = hashlib.sha256()
    for a in (sp.system.s, sp.system.H, sp.system.r):
        h.update(a.tobytes())
    out[seed] = [sp.info["void_ratio"], sp.info["steps"], h.hexdigest()]
print(json.dumps(out))
"""


def _prepared(seeds, tmp_path, **env) -> dict:
    res = subprocess.run([sys.executable, "-c", _PREPARE, *map(str, seeds)], capture_output=True, text=True,
                         env={**os.environ, "LIQDEM_CACHE": str(tmp_path / "liqdem-cache"), **env}, timeout=1200)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.splitlines()[-1])


@pytest.mark.slow
def test_kernels_compiled_for_a_generic_cpu_give_the_same_specimens(tmp_path):
    """The other half of the machine difference: numba compiles the kernels for the CPU it runs
    on. Compiled for a generic x86-64 (no AVX, no FMA: what the oldest machine would get), with a
    cache of its own, the kernels must give the same specimens bit for bit as this CPU's build:
    the same void ratio, the same number of steps, the same positions, cell and radii. A kernel
    that let the compiler contract or reassociate (fastmath) would fail this."""
    seeds = [1, 2, 3]
    native = _prepared(seeds, tmp_path)
    generic = _prepared(seeds, tmp_path, NUMBA_CPU_NAME="generic", NUMBA_CPU_FEATURES="",
                        NUMBA_CACHE_DIR=str(tmp_path / "numba-generic"))
    assert generic == native
