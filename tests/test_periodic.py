"""Periodic cell: contacts across faces, sheared cells, the cell-list search and the Verlet skin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import R, brute_set, mat_vector, pair_set

from liqdem.dem import System, strain_control
from liqdem.dem.neighbours import PairList, random_gas

SIDE = 10 * R
KN = 1e5  # E R for equal spheres (conftest)


def two(H, si, sj, mat=None):
    mat = mat_vector() if mat is None else mat
    return System([R, R], H, np.array([si, sj], dtype=float), mat, 1e12, damping=0.0, dt=1e-3)


# --- contacts across the faces of a cube -------------------------------------------------


FACES = [(k, sign) for k in range(3) for sign in (-1, 1)]


FACE_IDS = [f"{'xyz'[k]}{'-+'[(s + 1) // 2]}" for k, s in FACES]


@pytest.mark.parametrize("axis,sign", FACES, ids=FACE_IDS)
def test_contact_across_each_face(axis, sign):
    # branch 0.19 SIDE = 1.9 R along +-axis: overlap 0.1 R = 1e-4 m, Fn = kn 1e-4 = 10 N
    e = np.eye(3)[axis]
    si = np.full(3, 0.5)
    si[axis] = 0.99 if sign > 0 else 0.01
    sj = np.mod(si + sign * 0.19 * e, 1.0)
    across = two(np.eye(3) * SIDE, si, sj)
    inside = two(np.eye(3) * SIDE, np.full(3, 0.5), np.full(3, 0.5) + sign * 0.19 * e)

    p = across.pairs
    assert p.count == 1
    assert tuple(p.shift[0]) == tuple(int(v) for v in sign * e)  # the image across the face
    fn = KN * 1e-4
    stress = np.zeros((3, 3))
    stress[axis, axis] = fn * 1.9 * R / SIDE**3  # = 19000 Pa
    for sysm in (across, inside):
        m = sysm.measure()
        assert m["contacts"] == 1
        np.testing.assert_allclose(sysm.force[1], sign * fn * e, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(sysm.force[0], -sign * fn * e, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(m["stress"], stress, rtol=1e-9, atol=1e-6)


def test_contact_across_a_corner():
    # the image across three faces at once: shift (1, 1, 1)
    si = np.array([0.95, 0.95, 0.95])
    step = 0.19 / math.sqrt(3.0)
    sj = np.mod(si + step, 1.0)
    sysm = two(np.eye(3) * SIDE, si, sj)
    assert [tuple(sysm.pairs.shift[k]) for k in range(sysm.pairs.count)] == [(1, 1, 1)]
    m = sysm.measure()
    n = np.ones(3) / math.sqrt(3.0)
    np.testing.assert_allclose(sysm.force[1], 10.0 * n, rtol=1e-9)
    np.testing.assert_allclose(m["stress"], 10.0 * 1.9 * R * np.outer(n, n) / SIDE**3, rtol=1e-9,
                               atol=1e-6)


# --- sheared cells -----------------------------------------------------------------------


def test_contact_in_a_sheared_cell_straight_across():
    # H = SIDE [[1, 1, 0], [0, 1, 0], [0, 0, 1]]; sphere 1 placed 1.9 R straight below sphere 0
    # (-y): reduced step (0.19, -0.19, 0), which leaves the cell through x and y -> shift (1, -1, 0)
    H = SIDE * np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    si = np.array([0.9, 0.02, 0.5])
    sj = np.array([0.09, 0.83, 0.5])
    sysm = two(H, si, sj)
    assert [tuple(sysm.pairs.shift[k]) for k in range(sysm.pairs.count)] == [(1, -1, 0)]
    m = sysm.measure()
    assert m["contacts"] == 1
    np.testing.assert_allclose(sysm.force[1], [0.0, -10.0, 0.0], rtol=1e-9, atol=1e-8)
    expected = np.zeros((3, 3))
    expected[1, 1] = 10.0 * 1.9 * R / SIDE**3  # det H = SIDE^3
    np.testing.assert_allclose(m["stress"], expected, rtol=1e-9, atol=1e-6)


def test_contact_in_a_sheared_cell_oblique_branch():
    # H = SIDE [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]; reduced step (0, -0.17, 0) across the y face
    # gives d = SIDE (-0.085, -0.17, 0) = R (-0.85, -1.7, 0), |d| = R sqrt(3.6125) = 1.90066 R
    H = SIDE * np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    sysm = two(H, [0.5, 0.02, 0.5], [0.5, 0.85, 0.5])
    assert [tuple(sysm.pairs.shift[k]) for k in range(sysm.pairs.count)] == [(0, -1, 0)]
    m = sysm.measure()
    d = R * np.array([-0.85, -1.7, 0.0])
    dist = R * math.sqrt(3.6125)
    fn = KN * (2 * R - dist)  # 9.93 N
    n = d / dist
    np.testing.assert_allclose(sysm.force[1], fn * n, rtol=1e-9, atol=1e-9)
    expected = fn * np.outer(n, d) / SIDE**3
    np.testing.assert_allclose(m["stress"], expected, rtol=1e-9, atol=1e-6)
    assert expected[0, 1] > 0  # a genuine off-diagonal term


# --- neighbour search against brute force --------------------------------------------------


def _packing(rng, n, H, rmin=0.7, rmax=1.3):
    r = rng.uniform(rmin, rmax, n) * R
    s = rng.random((n, 3))
    return s, r


SKIN = 0.3 * R
CELLS = {
    # cutoff = 2 r_max + skin = 2.9 R; bins per axis = int(width / cutoff)
    "cube": (200, np.eye(3) * 12.8 * R),  # 4 x 4 x 4 bins
    "compressed_z": (200, np.diag([25.0, 25.0, 3.2]) * R),  # one bin along z
    "sheared": (200, 13.0 * R * np.array([[1.0, 0.6, 0.2], [0.0, 1.0, -0.4], [0.1, 0.0, 1.0]])),
    "strong_shear": (150, 14.0 * R * np.array([[1.0, 1.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
    "two_bins_z": (200, np.diag([17.0, 17.0, 6.0]) * R),  # two bins along z
    "two_bins_all": (25, np.eye(3) * 6.0 * R),
    "three_bins": (40, np.eye(3) * 9.0 * R),
}


def _assert_list_is_brute_force(s, r, H):
    """The pair list of (s, r, H) holds the brute-force pairs, each once, every particle's block
    sorted by (j, shift) where start[] says; returns the brute-force set."""
    n = s.shape[0]
    pl = PairList(n)
    pl.rebuild(s, r, H, SKIN)
    got = pair_set(pl.pi, pl.pj, pl.shift, pl.count)
    assert len(got) == pl.count  # no duplicates
    want = brute_set(s, r, H, SKIN)
    assert got == want, f"missing {sorted(want - got)[:5]}, extra {sorted(got - want)[:5]}"
    for i in range(n):
        rows = range(pl.start[i], pl.start[i + 1])
        block = [(int(pl.pj[k]), *map(int, pl.shift[k])) for k in rows]
        assert block == sorted(block)
        assert all(int(pl.pi[k]) == i for k in rows)
    return want


@pytest.mark.parametrize("name", list(CELLS))
def test_build_pairs_matches_brute_force(name):
    n, H = CELLS[name]
    rng = np.random.default_rng(list(CELLS).index(name))
    for _ in range(3):
        s, r = _packing(rng, n, H)
        assert len(_assert_list_is_brute_force(s, r, H)) > 0


# A wide grading: a few grains of 2.5-4 R among grains of 0.5-1 R. The search then splits the
# particles: small ones in bins of their own size, the large ones from themselves over more bins.
WIDE_CELLS = {  # (particles, cell, radii of the large grains / R)
    "cube": (600, np.eye(3) * 30.0 * R, (2.5, 4.0)),
    "sheared": (500, 34.0 * R * np.array([[1.0, 0.6, 0.2], [0.0, 1.0, -0.4], [0.1, 0.0, 1.0]]),
                (2.5, 4.0)),
    "thin_z": (400, np.diag([40.0, 40.0, 9.0]) * R, (2.5, 4.0)),  # large reach spans the cell in z
    # two small bins along z, and the large grains' search wraps over them more than once
    "two_small_bins_z": (300, np.diag([30.0, 30.0, 6.0]) * R, (1.6, 2.0)),
}


def _wide_packing(rng, n, big_range):
    r = rng.uniform(0.5, 1.0, n) * R
    big = rng.random(n) < 0.05
    r[big] = rng.uniform(*big_range, big.sum()) * R
    return rng.random((n, 3)), r


@pytest.mark.parametrize("name", list(WIDE_CELLS))
def test_build_pairs_with_a_wide_grading_matches_brute_force(name):
    from liqdem.dem.cell import perpendicular_widths
    from liqdem.dem.neighbours import _bin_counts, _split_radius

    n, H, big_range = WIDE_CELLS[name]
    rng = np.random.default_rng(100 + list(WIDE_CELLS).index(name))
    for _ in range(3):
        s, r = _wide_packing(rng, n, big_range)
        widths = perpendicular_widths(H)
        rs = _split_radius(r, r.max(), widths, SKIN)
        assert rs < r.max()  # the search splits
        if name == "two_small_bins_z":
            assert _bin_counts(widths, 2 * rs + SKIN, n)[2] == 2
        want = _assert_list_is_brute_force(s, r, H)
        large = [p for p in want if max(r[p[0]], r[p[1]]) > rs]
        assert len(large) > 20  # pairs with a large grain
        assert any(min(r[p[0]], r[p[1]]) > rs for p in large)  # and of two large grains


# Several tasks of the neighbour search (SEARCH_CHUNK particles each): the lists the tasks write
# at their shares are moved together in task order. Solid fraction about 0.3: one or two pairs each.
def _tasks_packing(rng, wide):
    from liqdem.dem.neighbours import SEARCH_CHUNK

    n = 3 * SEARCH_CHUNK + 100  # three tasks
    if wide:
        s, r = _wide_packing(rng, n, (2.5, 4.0))
    else:
        s, r = _packing(rng, n, None)
    side = (np.sum(4 / 3 * np.pi * r**3) / 0.3) ** (1 / 3)
    H = side * np.array([[1.0, 0.3, 0.0], [0.0, 1.0, -0.2], [0.0, 0.0, 1.0]])
    return s, r, H


@pytest.mark.parametrize("wide", [False, True], ids=["narrow", "wide grading"])
def test_build_pairs_in_several_tasks_matches_brute_force_on_any_threads(wide):
    import numba

    from liqdem.dem.neighbours import SEARCH_CHUNK, build_pairs

    s, r, H = _tasks_packing(np.random.default_rng(5), wide)
    n = s.shape[0]
    assert n // SEARCH_CHUNK == 3
    want = _assert_list_is_brute_force(s, r, H)
    assert len(want) > n // 2
    lists = []
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        numba.set_num_threads(threads)
        try:
            cap = 16 * n
            pi, pj = np.full(cap, -1, np.int32), np.full(cap, -1, np.int32)
            shift, start = np.full((cap, 3), -1, np.int32), np.full(n + 1, -1, np.int64)
            count = build_pairs(s, r, H, SKIN, pi, pj, shift, start)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        assert count == len(want)
        lists.append((pi[:count], pj[:count], shift[:count], start))
    for a, b in zip(*lists, strict=True):
        assert np.array_equal(a, b)


def test_a_task_out_of_room_makes_the_build_overflow():
    """Each task of the search has a share of the capacity; one that runs out makes the build
    report an overflow (and the list grow), even if the capacity would hold every pair."""
    from liqdem.dem.neighbours import BUILD_OVERFLOW, build_pairs

    s, r, H = _tasks_packing(np.random.default_rng(6), False)
    n = s.shape[0]
    need = len(brute_set(s, r, H, SKIN))
    arrays = (np.zeros(need, np.int32), np.zeros(need, np.int32), np.zeros((need, 3), np.int32))
    assert build_pairs(s, r, H, SKIN, *arrays, np.zeros(n + 1, np.int64)) == BUILD_OVERFLOW
    pl = PairList(n, capacity=need)
    pl.rebuild(s, r, H, SKIN)
    assert pl.capacity > need
    assert pair_set(pl.pi, pl.pj, pl.shift, pl.count) == brute_set(s, r, H, SKIN)


def test_a_rebuild_into_the_arrays_of_an_older_list_leaves_nothing_of_it():
    """A rebuild writes the new list into the arrays of the list before the last one, where
    they are large enough: a pair gets the history carried from the list before, or zero,
    whatever those arrays held."""
    n, H = CELLS["cube"]
    rng = np.random.default_rng(9)
    s0, r = _packing(rng, n, H)
    other = rng.random((n, 3))  # another packing: some of its pairs are those of s0
    pl = PairList(n)

    def histories():
        return {pair: pl.hist[k].copy() for k, pair in enumerate(
            (int(pl.pi[k]), int(pl.pj[k]), *map(int, pl.shift[k])) for k in range(pl.count))}

    pl.rebuild(s0.copy(), r, H, SKIN)
    first = pl.hist
    pl.hist[: pl.count] = rng.uniform(1.0, 2.0, (pl.count, pl.hist.shape[1]))  # every pair touched
    pl.hist[pl.count:] = 7.0
    pl.rebuild(other.copy(), r, H, SKIN)
    before = histories()
    assert 0 < sum(np.any(h != 0.0) for h in before.values()) < len(before)
    pl.rebuild(s0.copy(), r, H, SKIN)  # back, into the first list's arrays
    assert pl.hist is first
    now = histories()
    assert set(now) == brute_set(s0, r, H, SKIN)
    zero = np.zeros(pl.hist.shape[1])
    for pair, h in now.items():
        assert np.array_equal(h, before.get(pair, zero)), pair
    assert sum(pair not in before for pair in now) > 10  # pairs new to the list, at zero
    # after an empty list the rebuild carries nothing and zeroes what its arrays held
    pl.hist[: pl.count] = 5.0
    pl.rebuild(other.copy(), np.full(n, 1e-6 * R), H, 1e-6 * R)
    assert pl.count == 0
    pl.rebuild(s0.copy(), r, H, SKIN)
    assert pl.hist is first
    assert pl.count > 0 and np.all(pl.hist[: pl.count] == 0.0)


def test_bin_layout_of_the_cases():
    """The cases above do exercise one, two and three bins along an axis (the bins the search
    takes for the cases' first packings)."""
    from liqdem.dem.cell import perpendicular_widths
    from liqdem.dem.neighbours import _bin_counts, _split_radius

    got = {}
    for name, (n, H) in CELLS.items():
        _, r = _packing(np.random.default_rng(list(CELLS).index(name)), n, H)
        widths = perpendicular_widths(H)
        got[name] = tuple(_bin_counts(widths, 2 * _split_radius(r, r.max(), widths, SKIN) + SKIN, n))
    assert got["compressed_z"][2] == 1
    assert got["two_bins_z"][2] == 2
    assert got["two_bins_all"] == (2, 2, 2)
    assert got["three_bins"] == (3, 3, 3)


def test_brute_force_oracle_on_a_hand_case():
    # three spheres of R in a cube of 10 R: 0-1 touch through the x face, 1-2 inside, 0-2 far
    H = np.eye(3) * SIDE
    s = np.array([[0.02, 0.5, 0.5], [0.84, 0.5, 0.5], [0.84, 0.71, 0.5]])
    r = np.full(3, R)
    assert brute_set(s, r, H, 0.0) == {(0, 1, -1, 0, 0)}  # 0-1 at 1.8 R; 1-2 at 2.1 R
    assert brute_set(s, r, H, 0.5 * R) == {(0, 1, -1, 0, 0), (1, 2, 0, 0, 0)}


def test_rebuild_with_a_small_capacity_grows():
    n, H = CELLS["cube"]
    rng = np.random.default_rng(7)
    s, r = _packing(rng, n, H)
    pl = PairList(n, capacity=8)
    pl.rebuild(s, r, H, SKIN)
    assert pl.capacity >= pl.count > 8
    assert pair_set(pl.pi, pl.pj, pl.shift, pl.count) == brute_set(s, r, H, SKIN)


def test_rebuild_wraps_positions_and_keeps_history():
    # sphere 1 leaves the cell through its +x face; its pair with 0 keeps its history
    H = np.eye(3) * SIDE
    s = np.array([[0.85, 0.5, 0.5], [0.999, 0.5, 0.5], [0.3, 0.3, 0.3]])
    r = np.full(3, R)
    pl = PairList(3)
    pl.rebuild(s, r, H, SKIN)
    assert pair_set(pl.pi, pl.pj, pl.shift, pl.count) == {(0, 1, 0, 0, 0)}
    pl.hist[0, :] = np.arange(1.0, 11.0)
    s[1, 0] = 1.002
    s[2] += [2.0, -1.0, 3.0]  # far outside, no pairs
    pl.rebuild(s, r, H, SKIN)
    assert np.all((s >= 0.0) & (s < 1.0))
    np.testing.assert_allclose(s[1], [0.002, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(s[2], [0.3, 0.3, 0.3], atol=1e-12)
    assert pair_set(pl.pi, pl.pj, pl.shift, pl.count) == {(0, 1, 1, 0, 0)}
    np.testing.assert_array_equal(pl.hist[0], np.arange(1.0, 11.0))


@pytest.mark.parametrize("below", [1e-12, 1e-17])
def test_rebuild_keeps_history_of_a_particle_just_below_a_face(below):
    # sphere 0 drifts from s_x = 0 to s_x = -below, i.e. out through its -x face. For
    # below = 1e-17, s - floor(s) = 1 - 1e-17 rounds to 1.0, which wrap_positions maps to 0.0:
    # the position is still right, but the pair's image shift must then not be changed either.
    H = np.eye(3) * SIDE
    s = np.array([[0.0, 0.5, 0.5], [0.19, 0.5, 0.5]])
    r = np.full(2, R)
    pl = PairList(2)
    pl.rebuild(s, r, H, SKIN)
    pl.hist[0, :] = np.arange(1.0, 11.0)
    s[0, 0] = -below
    pl.rebuild(s, r, H, SKIN)
    assert np.all((s >= 0.0) & (s < 1.0))
    listed = pair_set(pl.pi, pl.pj, pl.shift, pl.count)
    assert listed == brute_set(s, r, H, SKIN) and len(listed) == 1
    # the branch vector is still 0.19 SIDE along +x, and the contact kept its history
    k = 0
    d = H @ (s[1] + pl.shift[k] - s[0])
    np.testing.assert_allclose(d, [0.19 * SIDE, 0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(pl.hist[k], np.arange(1.0, 11.0))


def test_cell_too_small_is_refused():
    # 2 r_max + skin = 2.3 R: the cell is wide enough along x and y, not along z
    H = np.diag([2.5, 2.5, 2.0]) * R
    with pytest.raises(ValueError, match="narrower"):
        PairList(2).rebuild(np.array([[0.1, 0.1, 0.1], [0.6, 0.6, 0.6]]), np.full(2, R), H, SKIN)


# --- the Verlet criterion under compression ------------------------------------------------


def test_verlet_list_holds_every_contact_during_compression():
    rng = np.random.default_rng(11)
    n = 100
    r = rng.uniform(0.8, 1.2, n) * R
    solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    side = (solid / 0.25) ** (1.0 / 3.0)
    H = np.eye(3) * side
    s = random_gas(r, H, rng)
    sysm = System(r, H, s, mat_vector(nu=0.3, eta_r=0.1), 1e12, damping=0.2)
    # 4e-4 strain per step on x and y, 3e-4 on z, 600 steps: solid fraction 0.25 -> 0.46
    ctrl = strain_control(rate=(4e-4 / sysm.dt, 4e-4 / sysm.dt, 3e-4 / sysm.dt))
    builds0 = sysm.pairs.builds
    checked_contacts = 0
    for step in range(600):
        sysm.run(1, ctrl)
        p = sysm.pairs
        touching = brute_set(sysm.s, sysm.r, sysm.H, 0.0)
        listed = pair_set(p.pi, p.pj, p.shift, p.count)
        missing = touching - listed
        assert not missing, f"step {step + 1}: touching pairs not listed: {sorted(missing)[:5]}"
        checked_contacts += len(touching)
    assert sysm.H[0, 0] == pytest.approx(side * math.exp(-0.24), rel=1e-9)
    assert sysm.pairs.builds - builds0 >= 5  # the list was rebuilt along the way
    assert len(touching) > n  # the packing ends up dense: Z > 2
    assert checked_contacts > 10_000
