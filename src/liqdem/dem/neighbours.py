"""Neighbour search in a deforming periodic cell: a cell list with a Verlet skin.

The pair list holds every pair (i, j, image shift n) whose surfaces are closer than ``skin``,
with i < j; the image of j seen from i sits at reduced position ``s_j + n``. Pairs are grouped by
i and sorted by (j, n) within a group, which lets a rebuild carry each contact's history over by a
merge of the old and new lists.

A list stays valid while no pair can have closed its gap by more than ``skin``: with ``D`` the
largest fluctuation displacement since the build and ``F = H H_ref^-1`` the cell's deformation
since then, that holds while ``2 D + |F - I| (2 r_max + skin) < skin`` (see :func:`list_is_valid`).
The bins are laid out in reduced coordinates and sized by the cell's perpendicular widths, so the
search stays correct while the cell shrinks or is sheared.

The contact loops take a working list (:meth:`PairList.select`): the pairs of the list whose
surfaces are closer than a smaller gap, in the list's order, picked from the list without a
search, and picked again whenever a pair left out could have closed that gap
(:func:`sublist_is_valid`). It holds every contact in the same order as the whole list, so the
results are the same bit for bit, with fewer pairs to test (about 8200 instead of 11 800 at
3000 particles with a gap of 0.2 skin).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._jit import jit
from .cell import inverse3, perpendicular_widths

HISTORY = 10  # per-pair history: shear force (3), rolling moment (3), twisting moment, normal (3)
H_FS, H_MR, H_MT, H_N = 0, 3, 6, 7

PAIR_BLOCK = 256  # pairs per block of the contact loops' gather, law and scatter (one buffer)
# the threaded contact loop cuts the particles into fixed chunks of about this many (at most MAX_CHUNKS)
PARTICLES_PER_CHUNK = 512
MAX_CHUNKS = 256
# the neighbour search takes the particles in tasks of about this many (build_pairs)
SEARCH_CHUNK = 2048

BUILD_OK = 0
BUILD_OVERFLOW = -1
BUILD_CELL_TOO_SMALL = -2


class CellTooSmall(ValueError):
    """The periodic cell is narrower than one neighbour-search radius (2 r_max + skin)."""


@jit
def _key(j, n0, n1, n2):
    return j * 4096 + (n0 + 8) * 256 + (n1 + 8) * 16 + (n2 + 8)


@jit(inline="always")
def branch_vector(p, s, H, pi, pj, shift):
    """(i, j, d) of pair ``p``: the vector from i to the image of j, d = H (s_j + n - s_i)."""
    i = pi[p]
    j = pj[p]
    a0 = s[j, 0] + shift[p, 0] - s[i, 0]
    a1 = s[j, 1] + shift[p, 1] - s[i, 1]
    a2 = s[j, 2] + shift[p, 2] - s[i, 2]
    return (i, j, H[0, 0] * a0 + H[0, 1] * a1 + H[0, 2] * a2,
            H[1, 0] * a0 + H[1, 1] * a1 + H[1, 2] * a2,
            H[2, 0] * a0 + H[2, 1] * a1 + H[2, 2] * a2)


@jit
def wrap_positions(s, pi, pj, shift, npairs):
    """Bring reduced positions into [0, 1) and correct the image shifts of existing pairs."""
    n = s.shape[0]
    w = np.zeros((n, 3), dtype=np.int64)
    for i in range(n):
        for k in range(3):
            f = math.floor(s[i, k])
            if f != 0.0:
                s[i, k] -= f
                if s[i, k] >= 1.0:  # a value just below an integer rounds up to the next one
                    s[i, k] = 0.0
                    f += 1.0
                w[i, k] = int(f)
    for p in range(npairs):
        i = pi[p]
        j = pj[p]
        for k in range(3):
            shift[p, k] += w[j, k] - w[i, k]


@jit
def _bin_counts(widths, cutoff, n):
    nb = np.empty(3, dtype=np.int64)
    # a dilute gas in a large cell needs no more bins than a few per particle (the product in
    # floating point: tiny grains in a large cell would overflow it in integers)
    limit = max(27, 4 * n)
    for k in range(3):
        nb[k] = max(1, int(min(widths[k] / cutoff, limit)))
    while float(nb[0]) * float(nb[1]) * float(nb[2]) > limit:
        k = 0
        if nb[1] > nb[k]:
            k = 1
        if nb[2] > nb[k]:
            k = 2
        nb[k] = max(1, nb[k] * 3 // 4)
    return nb


# Candidate split radii, in mean radii: the search takes the one of least estimated work.
SPLIT_CANDIDATES = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 7.0)


@jit(inline="always")
def _stencil(reach, nb, widths):
    """Bins to search on each side, per direction, for pairs up to ``reach`` apart."""
    return (int(math.ceil(reach * nb[0] / widths[0])), int(math.ceil(reach * nb[1] / widths[1])),
            int(math.ceil(reach * nb[2] / widths[2])))


@jit
def _split_radius(r, rmax, widths, skin):
    """The radius that splits the particles into small ones, searched with bins of
    2 r_split + skin, and large ones, searched from themselves with their own reach.

    Bins sized by the largest particle (r_split = r_max) hold many small ones per bin when the
    grading is wide (at 30 000 particles the largest is over 4 mean radii); the estimate counts,
    per particle, the bins it visits times (1 + the particles per bin).
    """
    n = r.shape[0]
    rmean = 0.0
    for i in range(n):
        rmean += r[i]
    rmean /= n
    best = rmax
    best_cost = np.inf
    for c in range(len(SPLIT_CANDIDATES) + 1):
        # r_max first: a tie (a one-size grading) keeps the search without a split
        rs = rmax if c == 0 else min(SPLIT_CANDIDATES[c - 1] * rmean, rmax)
        nb = _bin_counts(widths, 2.0 * rs + skin, n)
        per_bin = 1.0 + n / (nb[0] * nb[1] * nb[2])
        cost = 0.0
        for i in range(n):
            if r[i] <= rs:
                cost += 27.0 * per_bin
            else:
                m0, m1, m2 = _stencil(r[i] + rmax + skin, nb, widths)
                cost += (2 * m0 + 1) * (2 * m1 + 1) * (2 * m2 + 1) * per_bin
        if cost < best_cost:
            best_cost = cost
            best = rs
    return best


@jit(inline="always")
def _close(s, r, H, skin, i, j, n0, n1, n2):
    """Whether the image n of j is within skin of i's surface (i < j: the list's arithmetic)."""
    a0 = s[j, 0] + n0 - s[i, 0]
    a1 = s[j, 1] + n1 - s[i, 1]
    a2 = s[j, 2] + n2 - s[i, 2]
    dx = H[0, 0] * a0 + H[0, 1] * a1 + H[0, 2] * a2
    dy = H[1, 0] * a0 + H[1, 1] * a1 + H[1, 2] * a2
    dz = H[2, 0] * a0 + H[2, 1] * a1 + H[2, 2] * a2
    reach = r[i] + r[j] + skin
    return dx * dx + dy * dy + dz * dz < reach * reach


@jit(inline="always")
def _image(t, nb):
    """(bin, image) of bin index ``t`` that may lie outside [0, nb)."""
    n = t // nb
    return t - n * nb, n


@jit(inline="always")
def _put(pi, pj, shift, k, i, j, n0, n1, n2):
    """Row k of a pair list: (i, j, image n)."""
    pi[k] = i
    pj[k] = j
    shift[k, 0] = n0
    shift[k, 1] = n1
    shift[k, 2] = n2


@jit(inline="always")
def _search_from(g, m0, m1, m2, large, rs, s, r, H, skin, nb, pbin, counts, members, oi, oj, on,
                 count):
    """Append to (oi, oj, on) from row ``count`` the pairs of particle g in the bins within
    (m0, m1, m2) of its own, as (lower index, higher, image of the higher seen from the lower).
    A small g (``large`` False) takes the small j > g; a large g every j but a large one of
    lower index, which finds the pair itself. Returns the new count, or BUILD_OVERFLOW."""
    cap = oi.shape[0]
    for o0 in range(-m0, m0 + 1):
        t0, n0 = _image(pbin[g, 0] + o0, nb[0])
        for o1 in range(-m1, m1 + 1):
            t1, n1 = _image(pbin[g, 1] + o1, nb[1])
            for o2 in range(-m2, m2 + 1):
                t2, n2 = _image(pbin[g, 2] + o2, nb[2])
                flat = (t0 * nb[1] + t1) * nb[2] + t2
                for m in range(counts[flat], counts[flat + 1]):
                    j = members[m]
                    if large:
                        if j == g or (r[j] > rs and j < g):
                            continue
                    elif j <= g or r[j] > rs:
                        continue
                    if j > g:
                        lo, hi, q0, q1, q2 = g, j, n0, n1, n2
                    else:
                        lo, hi, q0, q1, q2 = j, g, -n0, -n1, -n2
                    if _close(s, r, H, skin, lo, hi, q0, q1, q2):
                        if count >= cap:
                            return BUILD_OVERFLOW
                        _put(oi, oj, on, count, lo, hi, q0, q1, q2)
                        count += 1
    return count


@jit(inline="always")
def _search_range(c, nchunks, n):
    """The particles [lo, hi) of task c of the neighbour search."""
    return c * n // nchunks, (c + 1) * n // nchunks


@jit(inline="always")
def _compact(counts, share, arrays_3, arrays_1a, arrays_1b):
    """Move the rows each task wrote at its share (task c: from row c share on) together, in
    task order; the rows move to lower rows only, so the copy runs in place. Returns the total."""
    total = 0
    for c in range(counts.shape[0]):
        base = c * share
        if total != base:
            for q in range(counts[c]):
                arrays_1a[total + q] = arrays_1a[base + q]
                arrays_1b[total + q] = arrays_1b[base + q]
                for k in range(3):
                    arrays_3[total + q, k] = arrays_3[base + q, k]
        total += counts[c]
    return total


@jit(parallel=True)
def build_pairs(s, r, H, skin, pi, pj, shift, start):
    """Fill (pi, pj, shift, start) with the pairs closer than ``skin``; return the count.

    ``s`` must lie in [0, 1). Returns BUILD_OVERFLOW when the arrays are too small (the caller
    enlarges them and calls again) and BUILD_CELL_TOO_SMALL when the cell is narrower than one
    search radius in some direction.

    Pairs of two small particles (radius up to :func:`_split_radius`) are searched in the 27
    bins around the first; a pair with a large particle is searched from the large one over as
    many bins as its reach needs. Either way each pair is tested with the same arithmetic, and
    the list, sorted by (i, j, n), is the same whatever the split.

    Both searches run on all threads, in fixed ranges of about SEARCH_CHUNK particles: each task
    writes its pairs at its share of the arrays (``capacity / tasks`` rows; one that runs out
    makes the build overflow), and the shares are then moved together in task order, so the list
    is the same as one search in particle order, whatever the number of threads.
    """
    n = s.shape[0]
    cap = pi.shape[0]
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, r[i])
    widths = perpendicular_widths(H)
    for k in range(3):
        if widths[k] < 2.0 * rmax + skin:
            return BUILD_CELL_TOO_SMALL
    rs = _split_radius(r, rmax, widths, skin)
    nb = _bin_counts(widths, 2.0 * rs + skin, n)
    nbins = nb[0] * nb[1] * nb[2]
    pbin = np.empty((n, 3), dtype=np.int64)
    counts = np.zeros(nbins + 1, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            b = int(s[i, k] * nb[k])
            pbin[i, k] = min(max(b, 0), nb[k] - 1)
        flat = (pbin[i, 0] * nb[1] + pbin[i, 1]) * nb[2] + pbin[i, 2]
        counts[flat + 1] += 1
    for b in range(nbins):
        counts[b + 1] += counts[b]
    fill = counts[:-1].copy()
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        flat = (pbin[i, 0] * nb[1] + pbin[i, 1]) * nb[2] + pbin[i, 2]
        members[fill[flat]] = i
        fill[flat] += 1

    tasks = max(1, n // SEARCH_CHUNK)
    share = cap // tasks
    found = np.zeros(tasks, dtype=np.int64)  # per task: its pairs, or BUILD_OVERFLOW

    # the pairs with a large particle, found from it and kept as (lower index, higher, image)
    big_i = np.empty(cap, dtype=np.int32)
    big_j = np.empty(cap, dtype=np.int32)
    big_n = np.empty((cap, 3), dtype=np.int32)
    for c in numba.prange(tasks):
        lo, hi = _search_range(c, tasks, n)
        base = c * share
        mine = 0
        for g in range(lo, hi):
            if r[g] > rs:
                m0, m1, m2 = _stencil(r[g] + rmax + skin, nb, widths)
                mine = _search_from(g, m0, m1, m2, True, rs, s, r, H, skin, nb, pbin, counts,
                                    members, big_i[base:base + share], big_j[base:base + share],
                                    big_n[base:base + share], mine)
                if mine < 0:
                    break
        found[c] = mine
    for c in range(tasks):
        if found[c] < 0:
            return BUILD_OVERFLOW
    nbig = _compact(found, share, big_n, big_i, big_j)
    # grouped by their lower index (a counting sort)
    big_start = np.zeros(n + 1, dtype=np.int64)
    for q in range(nbig):
        big_start[big_i[q] + 1] += 1
    for i in range(n):
        big_start[i + 1] += big_start[i]
    big_fill = big_start[:-1].copy()
    big_order = np.empty(nbig, dtype=np.int64)
    for q in range(nbig):
        big_order[big_fill[big_i[q]]] = q
        big_fill[big_i[q]] += 1

    for c in numba.prange(tasks):
        lo, hi = _search_range(c, tasks, n)
        base = c * share
        end = base + share
        row = base  # the task's next row
        for i in range(lo, hi):
            start[i] = row
            first = row
            if r[i] <= rs:
                row = _search_from(i, 1, 1, 1, False, rs, s, r, H, skin, nb, pbin, counts,
                                   members, pi[:end], pj[:end], shift[:end], row)
                if row < 0:
                    break
            for b in range(big_start[i], big_start[i + 1]):
                if row >= end:
                    row = BUILD_OVERFLOW
                    break
                q = big_order[b]
                _put(pi, pj, shift, row, i, big_j[q], big_n[q, 0], big_n[q, 1], big_n[q, 2])
                row += 1
            if row < 0:
                break
            _sort_block(pj, shift, first, row)
        found[c] = row - base if row >= 0 else BUILD_OVERFLOW
    for c in range(tasks):
        if found[c] < 0:
            return BUILD_OVERFLOW
    for c in numba.prange(tasks):  # the offsets of the rows once moved together
        lo, hi = _search_range(c, tasks, n)
        moved = 0  # the rows left free by the tasks before
        for d in range(c):
            moved += share - found[d]
        for i in range(lo, hi):
            start[i] -= moved
    count = _compact(found, share, shift, pi, pj)
    start[n] = count
    return count


@jit(inline="always")
def _sort_block(pj, shift, first, count):
    """Insertion sort of one particle's block by (j, shift): blocks are short (tens of pairs;
    a few hundred for the largest grains of a wide grading, few of them)."""
    for a in range(first + 1, count):
        ja, s0, s1, s2 = pj[a], shift[a, 0], shift[a, 1], shift[a, 2]
        ka = _key(ja, s0, s1, s2)
        b = a - 1
        while b >= first and _key(pj[b], shift[b, 0], shift[b, 1], shift[b, 2]) > ka:
            pj[b + 1] = pj[b]
            shift[b + 1, 0] = shift[b, 0]
            shift[b + 1, 1] = shift[b, 1]
            shift[b + 1, 2] = shift[b, 2]
            b -= 1
        pj[b + 1] = ja
        shift[b + 1, 0] = s0
        shift[b + 1, 1] = s1
        shift[b + 1, 2] = s2


@jit(parallel=True)
def carry_history(old_start, old_pj, old_shift, old_hist, new_start, new_pj, new_shift, new_hist):
    """Copy each surviving pair's history from the old list to the new one (merge by key, one
    particle's pairs per task)."""
    n = new_start.shape[0] - 1
    for i in numba.prange(n):
        a = old_start[i]
        a_end = old_start[i + 1]
        for b in range(new_start[i], new_start[i + 1]):
            kb = _key(new_pj[b], new_shift[b, 0], new_shift[b, 1], new_shift[b, 2])
            while a < a_end and _key(old_pj[a], old_shift[a, 0], old_shift[a, 1], old_shift[a, 2]) < kb:
                a += 1
            if a < a_end and _key(old_pj[a], old_shift[a, 0], old_shift[a, 1], old_shift[a, 2]) == kb:
                for h in range(new_hist.shape[1]):
                    new_hist[b, h] = old_hist[a, h]
            else:
                for h in range(new_hist.shape[1]):
                    new_hist[b, h] = 0.0


@jit
def select_near(s, r, H, pi, pj, shift, hist, count, gap, near, npi, npj, nshift, nhist, nlive,
                nstart):
    """The working list: the pairs of the list whose surfaces are closer than ``gap``, in the
    list's order, with their histories (``near``: their indices in the list; ``nstart``: the
    working list's offsets by i; ``nlive``: 1 where the pair holds a history, for the contact
    loops' two-pass gather). A pair left out is apart and loses its history, as the contact
    loop would take it. Returns (count, the largest branch-vector length of the pairs left out).
    """
    n = s.shape[0]
    m = 0
    reach_out = 0.0
    i_prev = -1
    for p in range(count):
        i, j, d0, d1, d2 = branch_vector(p, s, H, pi, pj, shift)
        while i_prev < i:
            i_prev += 1
            nstart[i_prev] = m
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        reach = r[i] + r[j] + gap
        if dist2 < reach * reach:
            near[m] = p
            npi[m] = i
            npj[m] = j
            for k in range(3):
                nshift[m, k] = shift[p, k]
            for c in range(HISTORY):
                nhist[m, c] = hist[p, c]
            held = hist[p, H_N] != 0.0 or hist[p, H_N + 1] != 0.0 or hist[p, H_N + 2] != 0.0
            nlive[m] = 1 if held else 0
            m += 1
        else:
            reach_out = max(reach_out, math.sqrt(dist2))
            for c in range(HISTORY):
                hist[p, c] = 0.0
    while i_prev < n:  # the list is sorted by i
        i_prev += 1
        nstart[i_prev] = m
    return m, reach_out


@jit
def write_back(near, nhist, ncount, hist):
    """The working list's histories back into the list."""
    for m in range(ncount):
        p = near[m]
        for c in range(HISTORY):
            hist[p, c] = nhist[m, c]


@jit
def sublist_is_valid(max_disp2, H, H_ref_inv, gap, reach_out):
    """True while no pair left out of the working list can have come into contact: each was
    ``gap`` apart at least, at a branch-vector length of at most ``reach_out``, and since then
    its length has changed by at most 2 D + |F - I| reach_out (D: the largest fluctuation
    displacement, ``max_disp2`` its square, F = H H_ref^-1 the deformation since the selection).
    """
    F = H @ H_ref_inv
    eps = 0.0
    for a in range(3):
        for b in range(3):
            v = F[a, b] - (1.0 if a == b else 0.0)
            eps += v * v
    budget = gap - math.sqrt(eps) * reach_out
    return budget > 0.0 and 4.0 * max_disp2 < budget * budget


@jit
def list_is_valid(max_disp2, H, H_ref_inv, skin, rmax):
    """True while no pair outside the list can have come into contact (module docstring).

    ``max_disp2`` is the largest squared fluctuation displacement since the build.
    """
    return sublist_is_valid(max_disp2, H, H_ref_inv, skin, 2.0 * rmax + skin)


@jit
def displacements2(s, s_ref, H):
    """Largest squared fluctuation displacement |H (s - s_ref)|^2 (for checks outside a step)."""
    m = 0.0
    for i in range(s.shape[0]):
        a0 = s[i, 0] - s_ref[i, 0]
        a1 = s[i, 1] - s_ref[i, 1]
        a2 = s[i, 2] - s_ref[i, 2]
        dx = H[0, 0] * a0 + H[0, 1] * a1 + H[0, 2] * a2
        dy = H[1, 0] * a0 + H[1, 1] * a1 + H[1, 2] * a2
        dz = H[2, 0] * a0 + H[2, 1] * a1 + H[2, 2] * a2
        m = max(m, dx * dx + dy * dy + dz * dz)
    return m


@jit
def brute_force_pairs(s, r, H, gap):
    """Reference O(N^2) search over every image within reach: rows (i, j, n0, n1, n2), i < j.

    Used by the tests as an oracle for :func:`build_pairs`.
    """
    n = s.shape[0]
    widths = perpendicular_widths(H)
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, r[i])
    reach_max = 2.0 * rmax + gap
    m = np.empty(3, dtype=np.int64)
    for k in range(3):
        m[k] = int(math.ceil(reach_max / widths[k])) + 1
    out = []
    for i in range(n):
        for j in range(i + 1, n):
            for n0 in range(-m[0], m[0] + 1):
                for n1 in range(-m[1], m[1] + 1):
                    for n2 in range(-m[2], m[2] + 1):
                        a0 = s[j, 0] + n0 - s[i, 0]
                        a1 = s[j, 1] + n1 - s[i, 1]
                        a2 = s[j, 2] + n2 - s[i, 2]
                        dx = H[0, 0] * a0 + H[0, 1] * a1 + H[0, 2] * a2
                        dy = H[1, 0] * a0 + H[1, 1] * a1 + H[1, 2] * a2
                        dz = H[2, 0] * a0 + H[2, 1] * a1 + H[2, 2] * a2
                        reach = r[i] + r[j] + gap
                        if dx * dx + dy * dy + dz * dz < reach * reach:
                            out.append((i, j, n0, n1, n2))
    res = np.empty((len(out), 5), dtype=np.int64)
    for k in range(len(out)):
        for c in range(5):
            res[k, c] = out[k][c]
    return res


class PairList:
    """The Verlet list and the contact history it carries (allocated here, filled by kernels)."""

    def __init__(self, n_particles: int, capacity: int | None = None):
        self.n = n_particles
        cap = capacity or max(64, 16 * n_particles)
        self._allocate(cap)
        self._spare = None  # the arrays of the list before, for the next rebuild
        self._index()
        self.start = np.zeros(n_particles + 1, dtype=np.int64)
        self.count = 0
        self.s_ref = np.zeros((n_particles, 3))
        self.H_ref_inv = np.eye(3)
        self.builds = 0
        # the working list (see select): a subset of the list in its order, with its histories
        self._allocate_near(0)
        self.nstart = np.zeros(n_particles + 1, dtype=np.int64)
        self.ncount = 0
        self.reach_out = 0.0
        self.s_near = np.zeros((n_particles, 3))
        self.H_near_inv = np.eye(3)
        self.selections = 0

    def _allocate(self, cap):
        self.pi = np.zeros(cap, dtype=np.int32)
        self.pj = np.zeros(cap, dtype=np.int32)
        self.shift = np.zeros((cap, 3), dtype=np.int32)
        self.hist = np.zeros((cap, HISTORY))

    @property
    def capacity(self) -> int:
        return self.pi.shape[0]

    def rebuild(self, s: np.ndarray, r: np.ndarray, H: np.ndarray, skin: float) -> None:
        """Wrap positions, rebuild the list and carry the contact history over.

        The new list goes into the arrays of the list before the last one where they are of
        the size needed (``_spare``): their memory is mapped already, where fresh arrays of this
        size cost a page fault per 4 KiB on first touch (at 30 000 particles the history's
        alone took about a quarter of a rebuild). Every row up to the count is written."""
        wrap_positions(s, self.pi, self.pj, self.shift, self.count)
        old = (self.start.copy(), self.pj, self.shift, self.hist)
        cap = self.capacity
        while True:
            if self._spare is not None and self._spare[0].shape[0] == cap:
                pi, pj, shift, hist = self._spare
            else:
                # zeros, not empty: the same cost (calloc), and no garbage (NaN) past the count
                pi = np.zeros(cap, dtype=np.int32)
                pj = np.zeros(cap, dtype=np.int32)
                shift = np.zeros((cap, 3), dtype=np.int32)
                hist = np.zeros((cap, HISTORY))
            self._spare = None
            start = np.empty(self.n + 1, dtype=np.int64)
            count = build_pairs(s, r, H, skin, pi, pj, shift, start)
            if count == BUILD_CELL_TOO_SMALL:
                raise CellTooSmall(
                    "periodic cell narrower than one neighbour-search radius (2 r_max + skin): "
                    "too few particles for this grading"
                )
            if count >= 0:
                break
            cap *= 2
        if self.count > 0:
            carry_history(old[0], old[1], old[2], old[3], start, pj, shift, hist)
        else:
            hist[:count] = 0.0
        grown = cap != self.capacity
        self._spare = (self.pi, self.pj, self.shift, self.hist)
        self.pi, self.pj, self.shift, self.hist, self.start = pi, pj, shift, hist, start
        self.count = int(count)
        self.s_ref[:] = s
        self.H_ref_inv = inverse3(H)
        self.builds += 1
        if grown:  # else the threaded loop's work arrays stay (nothing in them outlives a step)
            self._index()

    def select(self, s: np.ndarray, r: np.ndarray, H: np.ndarray, gap: float) -> None:
        """Select the working list (:func:`select_near`) for the current positions: the pairs
        closer than ``gap``, which the contact loops then take instead of the whole list."""
        if self.near.shape[0] < self.count:
            self._allocate_near(self.capacity)
        self.ncount, self.reach_out = select_near(s, r, H, self.pi, self.pj, self.shift, self.hist, self.count,
                                                  gap, self.near, self.npi, self.npj, self.nshift, self.nhist,
                                                  self.nlive, self.nstart)
        self.s_near[:] = s
        self.H_near_inv = inverse3(H)
        self.selections += 1

    def _allocate_near(self, cap):
        self.near = np.zeros(cap, dtype=np.int64)
        self.npi = np.zeros(cap, dtype=np.int32)
        self.npj = np.zeros(cap, dtype=np.int32)
        self.nshift = np.zeros((cap, 3), dtype=np.int32)
        self.nhist = np.zeros((cap, HISTORY))
        self.nlive = np.zeros(cap, dtype=np.uint8)

    def write_back(self) -> None:
        """The working list's histories back into the list (the list is then current)."""
        write_back(self.near, self.nhist, self.ncount, self.hist)

    def _index(self):
        """The work arrays of the threaded contact loop (``contact_loop_parallel``): a slot per
        pair for a contribution to a particle of another chunk, and each chunk's sums."""
        cap = self.capacity
        self.foreign = np.zeros((cap, 6))
        self.foreign_j = np.zeros(cap, dtype=np.int64)
        self.chunk_sums = np.zeros((MAX_CHUNKS, 14))  # contact.N_BLOCK_SUMS per chunk


def overlapping_particles(s: np.ndarray, r: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Indices of the particles that overlap another one (each pair reported by its j)."""
    start = np.zeros(s.shape[0] + 1, dtype=np.int64)
    cap = max(64, 4 * s.shape[0])
    while True:
        pi = np.zeros(cap, dtype=np.int32)
        pj = np.zeros(cap, dtype=np.int32)
        shift = np.zeros((cap, 3), dtype=np.int32)
        count = build_pairs(s, r, H, 0.0, pi, pj, shift, start)
        if count == BUILD_CELL_TOO_SMALL:
            raise ValueError("cell too small for the largest particle")
        if count >= 0:
            return np.unique(pj[:count])
        cap *= 2


def random_gas(r: np.ndarray, H: np.ndarray, rng: np.random.Generator, max_tries: int = 1000):
    """Reduced positions of non-overlapping spheres placed at random in the cell."""
    s = rng.random((r.shape[0], 3))
    for _ in range(max_tries):
        bad = overlapping_particles(s, r, H)
        if bad.size == 0:
            return s
        s[bad] = rng.random((bad.size, 3))
    raise ValueError("could not place the particles without overlap: the cell is too dense")


def morton_order(s: np.ndarray, bits: int = 10) -> np.ndarray:
    """Permutation that orders reduced positions along a Z-order (Morton) curve.

    Particles close in space then sit close in memory, so the contact loop's accesses to the
    particles' arrays stay in cache. The affine motion of the cell keeps the order useful as the
    specimen is compressed.
    """
    g = np.clip((np.mod(s, 1.0) * (1 << bits)).astype(np.int64), 0, (1 << bits) - 1)
    code = np.zeros(s.shape[0], dtype=np.int64)
    for b in range(bits):
        for k in range(3):
            code |= ((g[:, k] >> b) & 1) << (3 * b + k)
    return np.argsort(code, kind="stable")


def row_order(s: np.ndarray, rows: int) -> np.ndarray:
    """Permutation that orders reduced positions in rows along x: by z slab, then y slab, then x,
    with ``rows`` slabs across the cell in y and in z.

    With rows about two grain diameters wide, most of a particle's contacts are in its own row
    and the rest in the rows beside it, so the particles one stretch of the pair list touches are
    about two z slabs of the specimen, a narrower range than a Z-order curve's (at 30 000
    particles, as prepared: 90 % of the pairs have |j - i| < 1830 in rows, < 4300 in Morton order).
    """
    g = np.mod(s, 1.0)
    cell = np.minimum((g[:, 1:] * rows).astype(np.int64), rows - 1)
    return np.lexsort((g[:, 0], cell[:, 0], cell[:, 1]))
