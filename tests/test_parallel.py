"""The threaded kernels: the same physics as the serial ones, results independent of threads."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from liqdem.dem import System, material_vector, strain_control

# 400 particles: one chunk of the threaded contact loop; 1600: three (contributions to other
# chunks' particles go through the grouped list of foreign contributions)
SIZES = pytest.mark.parametrize("n", [400, 1600], ids=["one chunk", "three chunks"])


def _packing(parallel: bool, n: int = 400) -> System:
    rng = np.random.default_rng(11)
    r = rng.uniform(0.8e-4, 1.2e-4, n)
    side = (np.sum(4 / 3 * np.pi * r**3) / 0.5) ** (1 / 3)  # solid fraction 0.5: many contacts
    H = np.eye(3) * side
    s = rng.random((n, 3))
    mat = material_vector(6e8, 0.2, 2.0, 2.0, 20.0, 0.15, -1.0)
    return System(r, H, s, mat, 1e12, damping=0.2, parallel=parallel)


def _run(parallel: bool, threads: int, n: int = 400) -> System:
    numba.set_num_threads(threads)
    try:
        sysm = _packing(parallel, n)
        sysm.run(300, strain_control(rate=(1e-3, -2e-3, 1e-3)))
        return sysm
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
@SIZES
def test_parallel_results_do_not_depend_on_the_thread_count(n):
    one = _run(True, 1, n)
    two = _run(True, 2, n)
    assert np.array_equal(one.s, two.s)
    assert np.array_equal(one.u, two.u)
    assert np.array_equal(one.w, two.w)
    assert np.array_equal(one.pairs.hist[: one.pairs.count], two.pairs.hist[: two.pairs.count])


@SIZES
def test_parallel_kernels_match_the_serial_ones(n):
    serial = _run(False, 1, n)
    par = _run(True, numba.config.NUMBA_NUM_THREADS, n)
    assert serial.pairs.builds == par.pairs.builds
    ms, mp = serial.measure(), par.measure()
    assert ms["contacts"] == mp["contacts"]
    np.testing.assert_allclose(mp["stress"], ms["stress"], rtol=1e-6, atol=1e-6 * abs(ms["stress"]).max())
    np.testing.assert_allclose(par.s, serial.s, rtol=0, atol=1e-9)
