"""The order of the particles in memory: a Z-order curve below ROW_ORDER_FROM, rows above."""

from __future__ import annotations

import numpy as np

from liqdem.dem.neighbours import morton_order, row_order
from liqdem.protocols.prepare import ROW_ORDER_FROM, memory_order


def test_row_order_sorts_by_z_slab_then_y_slab_then_x():
    rng = np.random.default_rng(5)
    s = rng.random((5000, 3))
    s[:10] -= 1.0  # reduced positions outside [0, 1) count by their primary image
    rows = 9
    order = row_order(s, rows)
    assert np.array_equal(np.sort(order), np.arange(s.shape[0]))
    g = np.mod(s[order], 1.0)
    key = (np.floor(g[:, 2] * rows) * rows + np.floor(g[:, 1] * rows)).astype(int)
    assert np.all(np.diff(key) >= 0)
    same_row = np.diff(key) == 0
    assert np.all(np.diff(g[:, 0])[same_row] > 0)
    assert key[0] == 0 and key[-1] == rows * rows - 1


def test_small_specimens_keep_the_morton_order():
    rng = np.random.default_rng(6)
    n = ROW_ORDER_FROM - 1
    s = rng.random((n, 3))
    d = rng.uniform(0.1, 0.3, n)
    assert np.array_equal(memory_order(s, d, 0.6), morton_order(s))


def test_large_specimens_are_stored_in_rows_two_diameters_wide():
    rng = np.random.default_rng(7)
    n = ROW_ORDER_FROM
    s = rng.random((n, 3))
    d = np.full(n, 0.2)
    e = 0.6
    side = ((1.0 + e) * n * np.pi / 6.0 * 0.2**3) ** (1.0 / 3.0)  # the specimen's cell, mm
    rows = round(side / 0.4)
    assert rows > 3
    assert np.array_equal(memory_order(s, d, e), row_order(s, rows))
