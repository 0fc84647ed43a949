"""The threaded kernels: the same physics as the serial ones, results independent of threads."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from liqdem.dem import System, contact, engine, material_vector, strain_control
from liqdem.dem.neighbours import PAIR_BLOCK

# 400 particles: one chunk of the threaded contact loop; 1600: three (contributions to other
# chunks' particles go through the grouped list of foreign contributions); 6200: twelve, in two
# phases (contact.direct_span: the particles here are in no spatial order, so a span of one
# chunk saves foreign contributions; the rest still go through the list)
SIZES = pytest.mark.parametrize("n", [400, 1600, 6200], ids=["one chunk", "three chunks", "two phases"])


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
        p = sysm.pairs
        assert (contact.direct_span(p.pi, p.pj, p.count, n) > 0) == (n == 6200)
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


def test_the_span_sends_the_contributions_beyond_it_and_only_those_to_the_foreign_list():
    """Pass 1 of the threaded contact loop adds the force on j straight to j where j is at most
    ``span`` chunks after i's, else puts it in i's chunk's list of foreign contributions; every
    span gives the serial loop's forces, but for rounding."""
    sysm = _packing(True, 1600)
    sysm.run(50, strain_control(rate=(1e-3, -2e-3, 1e-3)))
    p = sysm.pairs
    p.select(sysm.s, sysm.r, sysm.H, engine.NEAR_GAP * sysm.skin)
    m, n = p.ncount, sysm.n
    nchunks = contact.parallel_chunks(n)
    assert nchunks == 3
    law, extra = contact.law_parameters(sysm.mat)

    def forces(loop, *tail):
        hist, force, torque = p.nhist.copy(), np.zeros((n, 3)), np.zeros((n, 3))
        loop(sysm.s, sysm.u, sysm.w, sysm.r, sysm.H, sysm.L, p.npi, p.npj, p.nshift, hist,
             p.nlive.copy(), m, law, extra, sysm.dt, force, torque, np.zeros(contact.N_BLOCK_SUMS),
             True, *tail)
        return force, torque, hist

    serial_force, serial_torque, _ = forces(contact.contact_loop)
    # chunk distance of each pair (contact._chunk_of, on the arrays)
    apart = (p.npj[:m].astype(np.int64) * nchunks) // n - (p.npi[:m].astype(np.int64) * nchunks) // n
    scale = np.abs(serial_force).max(), np.abs(serial_torque).max()
    for span in range(nchunks):
        p.foreign_j[:] = -1
        force, torque, hist = forces(contact.contact_loop_parallel, p.nstart, p.foreign,
                                     p.foreign_j, p.chunk_sums, span)
        np.testing.assert_allclose(force, serial_force, rtol=0, atol=1e-12 * scale[0])
        np.testing.assert_allclose(torque, serial_torque, rtol=0, atol=1e-12 * scale[1])
        touching = np.any(hist[:m, 7:10] != 0.0, axis=1)
        for c in range(nchunks):  # each chunk's foreign contributions, at its own pair slots
            lo = p.nstart[contact._chunk_start(c, n, nchunks)]
            hi = p.nstart[contact._chunk_start(c + 1, n, nchunks)]
            mine = np.arange(lo, hi)
            sent = mine[touching[lo:hi] & (apart[lo:hi] > span)]
            assert np.array_equal(p.foreign_j[lo:lo + sent.size], p.npj[sent])
            assert np.all(p.foreign_j[lo + sent.size:hi] == -1)
        assert (np.count_nonzero(p.foreign_j != -1) > 100) == (span < nchunks - 1)


def test_the_span_is_the_fewest_phases_that_leave_few_pairs_foreign():
    """direct_span: the smallest span whose foreign pairs are within SPAN_TOLERANCE of the pairs
    of those at the largest span that leaves MIN_CHUNKS_PER_PHASE chunks to a phase."""
    n = 24 * 512  # 24 chunks: at most 4 phases of 6 (span 3)
    nchunks = contact.parallel_chunks(n)
    assert nchunks // contact.MIN_CHUNKS_PER_PHASE - 1 == 3

    def span(apart_counts, wrapped=0):
        """The span of a list with apart_counts[d] pairs d chunks apart, and ``wrapped`` pairs
        from the first chunk to the last (across the cell's boundary)."""
        pi, pj = [], []
        for d, count in enumerate(apart_counts):
            for k in range(count):
                i = (k * 37) % (n - (d + 1) * 512)  # a chunk and a place in it
                pi.append(i)
                pj.append(min(n - 1, (i // 512 + d) * 512 + (k * 11) % 512))
        pi += [k % 512 for k in range(wrapped)]
        pj += [n - 1 - k % 512 for k in range(wrapped)]
        order = np.argsort(pi, kind="stable")
        pi, pj = np.array(pi, dtype=np.int32)[order], np.array(pj, dtype=np.int32)[order]
        apart = (pj.astype(np.int64) * nchunks) // n - (pi.astype(np.int64) * nchunks) // n
        assert np.array_equal(np.bincount(apart, minlength=nchunks)[: len(apart_counts)], apart_counts)
        assert np.count_nonzero(apart == nchunks - 1) == wrapped
        return contact.direct_span(pi, pj, pi.size, n)

    assert span([1000]) == 0  # all within their chunk
    assert span([600, 400]) == 1
    assert span([600, 300, 100]) == 2
    assert span([600, 300, 5]) == 1  # 0.5 % two chunks apart: not worth a phase
    assert span([600, 300, 100, 100]) == 3
    assert span([500, 200, 100, 100, 100]) == 3  # the most allowed: 100 stay foreign
    assert span([600, 400], wrapped=100) == 1  # pairs across the boundary stay foreign
    assert contact.direct_span(np.zeros(0, np.int32), np.zeros(0, np.int32), 0, n) == 0
    assert contact.direct_span(np.array([0], np.int32), np.array([1024], np.int32), 1, 3000) == 0  # 5 chunks


@numba.njit
def _gather_both(s, u, w, r, pi, pj, shift, hist_one, hist_two, live, touch, npairs, g):
    """Both gathers of the contact loops over every block: (number of touching pairs, number of
    blocks whose touching pairs, indices or buffered inputs differ). The row arrays come
    flattened, as the contact loops hand them to the gathers; ``live`` goes to the two-pass
    gather, ``touch`` receives 1 for the pairs the one-pass gather found touching."""
    buf_one = np.zeros(contact.N_BUFFER_ROWS * contact.BUFFER_STRIDE)
    buf_two = np.zeros(contact.N_BUFFER_ROWS * contact.BUFFER_STRIDE)
    idx_one = np.zeros(PAIR_BLOCK, dtype=np.uint64)
    idx_two = np.zeros(PAIR_BLOCK, dtype=np.uint64)
    apart = np.zeros(PAIR_BLOCK, dtype=np.uint64)
    touching = 0
    differ = 0
    for p0 in range(0, npairs, PAIR_BLOCK):
        p1 = min(npairs, p0 + PAIR_BLOCK)
        n1 = contact._gather_one_pass(p0, p1, s, u, w, r, pi, pj, shift, hist_one, g, buf_one, idx_one)
        n2 = contact._gather_two_pass(p0, p1, s, u, w, r, pi, pj, shift, hist_two, live, g, buf_two,
                                      idx_two, apart)
        touching += n1
        for q in range(n1):
            touch[idx_one[q]] = 1
        same = n1 == n2
        for q in range(min(n1, n2)):
            same = same and idx_one[q] == idx_two[q]
            for row in range(contact.B_KN):  # the law's inputs
                same = same and buf_one[contact._at(row, q)] == buf_two[contact._at(row, q)]
        if not same:
            differ += 1
    return touching, differ


def test_the_two_gathers_agree_bit_for_bit():
    """The contact loops gather in one pass below TWO_PASS_GATHER particles and in two from there
    on: the same contacts, inputs and lost histories, bit for bit. The two-pass gather looks at
    the history of a pair that is apart only where ``live`` says it may hold one (here: where it
    does), and leaves ``live`` saying which pairs touch."""
    sysm = _packing(False, 800)
    sysm.run(200, strain_control(rate=(1e-3, -2e-3, 1e-3)))
    p = sysm.pairs
    hist = p.hist[: p.count]
    had = np.any(hist[:, 7:10] != 0.0, axis=1)
    assert had.sum() > 100
    # dilate the cell by 1 %: some contacts open (and lose their histories), most stay closed
    H = sysm.H * 1.01
    g = np.concatenate([H.ravel(), sysm.L.ravel()])
    one, two = p.hist.copy(), p.hist.copy()
    live = had.astype(np.uint8)
    touch = np.zeros(p.count, dtype=np.uint8)
    flat = [a.reshape(-1) for a in (sysm.s, sysm.u, sysm.w, p.shift, one, two)]  # views
    touching, differ = _gather_both(*flat[:3], sysm.r, p.pi, p.pj, flat[3], flat[4], flat[5], live,
                                    touch, p.count, tuple(g))
    assert differ == 0
    assert 0 < touching < had.sum()
    lost = had & ~np.any(one[: p.count, 7:10] != 0.0, axis=1)
    assert lost.sum() > 10
    assert np.array_equal(one, two)
    assert np.array_equal(live, touch)


def test_the_selection_marks_the_pairs_that_hold_a_history():
    """The working list's ``nlive`` starts as 1 exactly where the selected pair holds a history
    (the two-pass gather then skips the history rows of the others while they stay apart)."""
    sysm = _packing(False, 800)
    sysm.run(200, strain_control(rate=(1e-3, -2e-3, 1e-3)))
    p = sysm.pairs
    p.select(sysm.s, sysm.r, sysm.H, engine.NEAR_GAP * sysm.skin)
    m = p.ncount
    held = np.any(p.nhist[:m, 7:10] != 0.0, axis=1)
    assert 0 < held.sum() < m
    assert np.array_equal(p.nlive[:m], held.astype(np.uint8))


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "threaded"])
def test_the_working_list_changes_nothing(parallel, monkeypatch):
    """The contact loops take the pairs closer than NEAR_GAP x skin (selected again whenever one
    left out could have closed the gap): bit for bit the run that takes the whole list."""
    settled = _packing(parallel, 400)
    settled.run(1500, strain_control(rate=(0.0, 0.0, 0.0)))  # the gas's overlaps push apart
    state = settled.snapshot()

    def run(near_gap):
        monkeypatch.setattr(engine, "NEAR_GAP", near_gap)
        sysm = _packing(parallel, 400)
        sysm.restore(state)
        builds, selections = sysm.pairs.builds, sysm.pairs.selections
        sysm.run(1500, strain_control(rate=(1e-3, -2e-3, 1e-3)))
        return sysm, sysm.pairs.builds - builds, sysm.pairs.selections - selections

    near_gap = engine.NEAR_GAP
    whole, whole_builds, whole_selections = run(100.0)  # every pair of the list
    near, near_builds, near_selections = run(near_gap)
    assert whole_selections == whole_builds + 1
    assert near_builds == whole_builds
    assert near_selections > near_builds + 1  # the working list was selected again
    for name in ("s", "u", "w", "force", "torque", "sums"):
        assert np.array_equal(getattr(near, name), getattr(whole, name)), name
    assert np.array_equal(near.pairs.hist[: near.pairs.count], whole.pairs.hist[: whole.pairs.count])


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "threaded"])
def test_the_sums_are_added_only_where_read_and_change_nothing(parallel):
    """Under strain control the contact loops add the stress sums only at the sampled steps and
    the last one: the same run, bit for bit, as one that adds them at every step, and the same
    samples at the steps both take (threaded: 1600 particles, three chunks)."""
    n = 1600 if parallel else 400
    settled = _packing(parallel, n)
    settled.run(50, strain_control(rate=(0.0, 0.0, 0.0)))  # the gas's overlaps push apart
    state = settled.snapshot()
    ctrl = strain_control(rate=(1e-3, -2e-3, 1e-3))

    def run(sample_every):
        sysm = _packing(parallel, n)
        sysm.restore(state)
        rows = sysm.run(200, ctrl, sample_every=sample_every)
        return sysm, rows

    every, every_rows = run(1)
    sparse, sparse_rows = run(7)
    never, _ = run(0)
    assert every.sums[12] > 50  # contacts: the sums are those of the last step
    assert every_rows.shape[0] == 200
    counter = state["clock"][2] + np.arange(200)  # a sample every 7 of the counter
    assert sparse_rows.shape[0] == 28  # steps 56, 63, ..., 245
    assert np.array_equal(sparse_rows, every_rows[counter % 7 == 0])
    for other in (sparse, never):
        for name in ("s", "u", "w", "force", "torque", "sums"):
            assert np.array_equal(getattr(other, name), getattr(every, name)), name
        assert np.array_equal(other.pairs.hist[: other.pairs.count],
                              every.pairs.hist[: every.pairs.count])


def test_a_full_sample_buffer_loses_and_repeats_no_step(monkeypatch):
    """A chunk whose sample buffer is full returns before the step that would sample: the run
    goes on with the buffer emptied, the same run bit for bit as one with room for every sample."""
    settled = _packing(False, 400)
    settled.run(50, strain_control(rate=(0.0, 0.0, 0.0)))
    state = settled.snapshot()
    ctrl = strain_control(rate=(1e-3, -2e-3, 1e-3))
    statuses = []
    chunk = engine.run_steps

    def counted(*args):
        done, status, k = chunk(*args)
        statuses.append(status)
        return done, status, k

    monkeypatch.setattr(engine, "run_steps", counted)

    def run():
        sysm = _packing(False, 400)
        sysm.restore(state)
        return sysm, sysm.run(200, ctrl, sample_every=1)

    roomy, roomy_rows = run()
    assert engine.STATUS_SAMPLES_FULL not in statuses
    monkeypatch.setattr(engine.System, "_sample_rows", staticmethod(lambda nsteps, every: 2))
    statuses.clear()
    cramped, cramped_rows = run()
    assert statuses.count(engine.STATUS_SAMPLES_FULL) > 10
    assert roomy_rows.shape[0] == 200
    assert np.array_equal(cramped_rows, roomy_rows)
    for name in ("s", "u", "w", "force", "torque", "sums", "clock"):
        assert np.array_equal(getattr(cramped, name), getattr(roomy, name)), name
    assert np.array_equal(cramped.pairs.hist[: cramped.pairs.count],
                          roomy.pairs.hist[: roomy.pairs.count])


def test_a_serial_run_takes_one_thread_and_a_threaded_one_those_configured():
    """numerics.parallel false: one thread for all of the core (the neighbour search is threaded
    in either case); true: numerics.threads, 0 for all cores."""
    from liqdem.config import load
    from liqdem.protocols.prepare import configure_threads

    cores = numba.config.NUMBA_NUM_THREADS
    try:
        configure_threads(load(None, {"numerics.parallel": False, "numerics.threads": 0}))
        assert numba.get_num_threads() == 1
        configure_threads(load(None, {"numerics.parallel": True, "numerics.threads": 0}))
        assert numba.get_num_threads() == cores
        configure_threads(load(None, {"numerics.parallel": True, "numerics.threads": 1}))
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(cores)
