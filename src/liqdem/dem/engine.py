"""The time-step loop: one compiled chunk of many steps, and the Python object that drives it.

Stage order of a step (fixed, in :func:`run_steps`): contact loop (forces, torques; the stress
and stiffness sums at the steps that read them) -> cell controller (velocity gradient from the
stress or the strain schedule, or the volume a compressible pore fluid allows) -> leapfrog
(damping, velocities, reduced positions) -> cell update ``H <- exp(L dt) H`` -> Verlet validity
checks. A chunk returns early when the neighbour list must be rebuilt, the working list (the
pairs the contact loops take, see :mod:`liqdem.dem.neighbours`) selected again, the sample buffer
is full (before the step that would sample), or the state is no longer finite; :class:`System`
rebuilds or selects and continues, and writes the working list's histories back into the pair
list when :meth:`System.run` returns.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._jit import jit
from .cell import advance_cell, det3, inverse3
from .contact import (
    M_DENSITY,
    M_TAN_PHI,
    N_MATERIAL,
    complete_material,
    contact_loop,
    contact_loop_parallel,
    direct_span,
    law_parameters,
)
from .integrate import leapfrog_parallel, leapfrog_two_references, mean_resultant
from .neighbours import PairList, list_is_valid, sublist_is_valid

# controller vector layout: per axis a mode (strain rate, stress target or pore-fluid volume);
# rates are compression-positive, rate_k(t) = RATE_k + AMP_k cos(OMEGA (t - T0)); stresses in Pa.
# FLUID axes share equally the volume change that a pore fluid of compliance COMPLIANCE (1/Pa)
# allows: eps_v = -ln(V / V0) = COMPLIANCE (P0 - p'), with LNV0 = ln V0 (see fluid_control).
C_MODE, C_RATE, C_AMP, C_OMEGA, C_T0, C_TARGET, C_GAIN, C_MAXRATE = 0, 3, 6, 9, 10, 11, 14, 15
C_COMPLIANCE, C_P0, C_LNV0 = 16, 17, 18
# a DEVIATOR axis (z) follows the deviator q = s_zz - (s_xx + s_yy) / 2 to the target
# QMEAN + QAMP sin(OMEGA (t - T0)) (see deviator_control)
C_QMEAN, C_QAMP = 19, 20
# simple shear in the x-z plane, L_xz = d(gamma)/dt: none, strain-controlled (rate amplitude
# SHEAR_AMP = gamma_amp OMEGA) or stress-controlled (tau = SHEAR_AMP sin(OMEGA (t - T0)), Pa)
C_SHEAR_MODE, C_SHEAR_AMP = 21, 22
N_CONTROL = 23
STRAIN, STRESS, FLUID, DEVIATOR = 0.0, 1.0, 2.0, 3.0
NO_SHEAR, SHEAR_STRAIN, SHEAR_STRESS = 0.0, 1.0, 2.0
# affine bulk stiffness from the axial ones, sum_k kn |d|^2 n_k^4: an isotropic fabric has
# <sum_k n_k^4> = 3/5, and K = sum kn |d|^2 / (9 V)
BULK_FROM_AXIAL = 5.0 / 27.0

# rows of the sample table written by the chunk
SAMPLE_FIELDS = (
    "t", "Hxx", "Hyy", "Hzz", "sxx", "syy", "szz", "sxy", "sxz", "syz",
    "contacts", "unbalanced", "rate_xx", "rate_yy", "rate_zz", "Hxz", "rate_xz",
)
N_SAMPLE = len(SAMPLE_FIELDS)
N_SUMS = 14

STATUS_DONE, STATUS_REBUILD, STATUS_DIVERGED, STATUS_SAMPLES_FULL, STATUS_RESELECT = 0, 1, 2, 3, 4
# the working list of a run: the pairs of the list closer than this fraction of the skin
NEAR_GAP = 0.2


def strain_control(rate=(0.0, 0.0, 0.0), amplitude=(0.0, 0.0, 0.0), omega=0.0, t0=0.0):
    """Every axis strain-controlled: rate_k(t) = rate_k + amplitude_k cos(omega (t - t0))."""
    c = np.zeros(N_CONTROL)
    c[C_MODE:C_MODE + 3] = STRAIN
    c[C_RATE:C_RATE + 3] = rate
    c[C_AMP:C_AMP + 3] = amplitude
    c[C_OMEGA] = omega
    c[C_T0] = t0
    return c


def stress_control(target, max_rate, gain=0.1, axes=(True, True, True), rate=(0.0, 0.0, 0.0)):
    """Servo the axes flagged in ``axes`` to the normal stresses ``target`` (Pa, compression > 0).

    The strain increment of a step is ``gain (target - sigma) / K`` with K the cell's affine
    stiffness along the axis, capped at ``max_rate`` (1/s); the other axes follow ``rate``.
    """
    c = strain_control(rate=rate)
    for k in range(3):
        if axes[k]:
            c[C_MODE + k] = STRESS
    c[C_TARGET:C_TARGET + 3] = np.broadcast_to(np.asarray(target, dtype=float), (3,))
    c[C_GAIN] = gain
    c[C_MAXRATE] = max_rate
    return c


def fluid_control(compliance, p0, volume0, axes=(True, True, False), rate=(0.0, 0.0, 0.0),
                  amplitude=(0.0, 0.0, 0.0), omega=0.0, t0=0.0):
    """Undrained with a compressible pore fluid: the axes flagged in ``axes`` change the volume
    so that the compression-positive volumetric strain ``eps_v = -ln(V / volume0)`` follows
    ``compliance (p0 - p')`` (1/Pa, Pa; p' the mean stress of the skeleton), all by the same
    strain rate; the others follow ``rate + amplitude cos(omega (t - t0))``.

    The excess pore pressure is ``du = p0 - p'`` (the total mean stress held at ``p0``), and the
    pore fluid of bulk modulus ``K_f = 1 / compliance`` gives ``dV / V = -du / K_f``. Each step
    solves that for the next volume by one Newton step with the cell's affine bulk stiffness, so
    the record meets it up to the change of p' within one step. ``compliance = 0``: constant volume.
    """
    c = strain_control(rate=rate, amplitude=amplitude, omega=omega, t0=t0)
    for k in range(3):
        if axes[k]:
            c[C_MODE + k] = FLUID
    c[C_COMPLIANCE] = compliance
    c[C_P0] = p0
    c[C_LNV0] = math.log(volume0)
    return c


def deviator_control(q_amplitude, omega, t0, max_rate, gain=0.1, q_mean=0.0, compliance=0.0, p0=0.0,
                     volume0=1.0):
    """Stress-controlled undrained loading: the axial (z) strain rate servoes the deviator stress
    q to ``q_mean + q_amplitude sin(omega (t - t0))`` (Pa), and the lateral axes keep the volume
    that the pore fluid allows (:func:`fluid_control`; ``compliance = 0``: constant volume).

    Each step the axial rate is the feed-forward of the target's change over the step plus
    ``gain`` times the error at the step's end, divided by the cell's affine axial stiffness
    (for an isotropic fabric dq/deps_zz at constant volume equals d sigma_zz / d eps_zz of the
    affine field, sum kn |d|^2 n_z^4 / V); capped at ``max_rate`` (1/s) in either direction, so
    that a specimen that has lost its stiffness strains at that rate instead of jumping.
    """
    c = fluid_control(compliance, p0, volume0, axes=(True, True, False), omega=omega, t0=t0)
    c[C_MODE + 2] = DEVIATOR
    c[C_QMEAN] = q_mean
    c[C_QAMP] = q_amplitude
    c[C_GAIN] = gain
    c[C_MAXRATE] = max_rate
    return c


def shear_control(omega, t0, gamma_amplitude=None, tau_amplitude=None, max_rate=0.0, gain=0.1):
    """Cyclic simple shear at constant height and volume: every normal strain rate zero, the cell
    sheared in the x-z plane (x velocity growing with z, L_xz = d gamma / dt).

    Strain control (``gamma_amplitude``): gamma = gamma_amplitude sin(omega (t - t0)). Stress
    control (``tau_amplitude``, Pa): the shear rate servoes tau = -sigma_xz (compression-positive
    stresses, so tau > 0 goes with gamma > 0) to ``tau_amplitude sin(omega (t - t0))``, feed-forward
    plus ``gain`` times the error over an affine shear stiffness (sum kn |d|^2 (n_x^4 + n_z^4) / 6V,
    which an isotropic fabric's sum kn |d|^2 n_x^2 n_z^2 / V equals), capped at ``max_rate``.
    """
    if (gamma_amplitude is None) == (tau_amplitude is None):
        raise ValueError("give one of gamma_amplitude and tau_amplitude")
    c = strain_control(omega=omega, t0=t0)
    c[C_GAIN] = gain
    c[C_MAXRATE] = max_rate
    if gamma_amplitude is not None:
        c[C_SHEAR_MODE] = SHEAR_STRAIN
        c[C_SHEAR_AMP] = gamma_amplitude * omega
    else:
        c[C_SHEAR_MODE] = SHEAR_STRESS
        c[C_SHEAR_AMP] = tau_amplitude
    return c


@jit
def _servo_rate(need, stiff, dt, maxr):
    """The strain rate (compression > 0) that changes a stress by ``need`` (Pa) over the step at
    the affine stiffness ``stiff`` (Pa), capped at ``maxr`` in either direction; the cap, with the
    sign of ``need``, where there is no stiffness. Every stress servo of the cell goes through it."""
    if stiff > 0.0:
        rate = need / (stiff * dt)
    else:
        rate = maxr if need > 0.0 else -maxr
    return min(max(rate, -maxr), maxr)


@jit
def _tracking_need(ctrl, mean, amplitude, measured, t, dt):
    """What a stress must change by over the step from t to follow ``mean + amplitude sin(OMEGA
    (t - T0))``: the target's own change (feed-forward) plus GAIN times the error at the step's end."""
    w = ctrl[C_OMEGA]
    now = mean + amplitude * math.sin(w * (t - ctrl[C_T0]))
    then = mean + amplitude * math.sin(w * (t + dt - ctrl[C_T0]))
    return (then - now) + ctrl[C_GAIN] * (then - measured)


@jit
def _shear_rate(ctrl, sums, vol, t, dt):
    """L_xz over the step from t."""
    if ctrl[C_SHEAR_MODE] == SHEAR_STRAIN:
        return ctrl[C_SHEAR_AMP] * math.cos(ctrl[C_OMEGA] * (t + 0.5 * dt - ctrl[C_T0]))
    tau = -0.5 * (sums[2] + sums[6]) / vol
    need = _tracking_need(ctrl, 0.0, ctrl[C_SHEAR_AMP], tau, t, dt)
    return _servo_rate(need, (sums[9] + sums[11]) / (6.0 * vol), dt, ctrl[C_MAXRATE])


@jit
def _deviator_rate(ctrl, sums, vol, t, dt):
    """The axial strain rate (compression > 0) of a DEVIATOR axis over the step from t."""
    q = (sums[8] - 0.5 * (sums[0] + sums[4])) / vol
    need = _tracking_need(ctrl, ctrl[C_QMEAN], ctrl[C_QAMP], q, t, dt)
    return _servo_rate(need, sums[11] / vol, dt, ctrl[C_MAXRATE])


@jit
def _fluid_volume(L, ctrl, sums, vol, dt, fixed, nfluid):
    """The strain rate of the FLUID axes: one Newton step towards eps_v = C (p0 - p')."""
    c = ctrl[C_COMPLIANCE]
    p = (sums[0] + sums[4] + sums[8]) / (3.0 * vol)
    eps_v = ctrl[C_LNV0] - math.log(vol)
    bulk = BULK_FROM_AXIAL * (sums[9] + sums[10] + sums[11]) / vol
    step = (c * (ctrl[C_P0] - p) - eps_v) / (1.0 + c * bulk)
    rate = (step / dt - fixed) / nfluid
    for k in range(3):
        if ctrl[C_MODE + k] == FLUID:
            L[k, k] = -rate


@jit
def _control(L, ctrl, sums, vol, t, dt):
    nfluid = 0
    fixed = 0.0
    for k in range(3):
        mode = ctrl[C_MODE + k]
        if mode == STRAIN:
            rate = ctrl[C_RATE + k] + ctrl[C_AMP + k] * math.cos(ctrl[C_OMEGA] * (t + 0.5 * dt - ctrl[C_T0]))
        elif mode == FLUID:
            nfluid += 1
            continue
        elif mode == DEVIATOR:
            rate = _deviator_rate(ctrl, sums, vol, t, dt)
        else:
            need = ctrl[C_GAIN] * (ctrl[C_TARGET + k] - sums[4 * k] / vol)
            rate = _servo_rate(need, sums[9 + k] / vol, dt, ctrl[C_MAXRATE])
        L[k, k] = -rate
        fixed += rate
    if nfluid > 0:
        _fluid_volume(L, ctrl, sums, vol, dt, fixed, nfluid)
    L[0, 2] = _shear_rate(ctrl, sums, vol, t, dt) if ctrl[C_SHEAR_MODE] != NO_SHEAR else 0.0


@jit
def run_steps(s, u, w, r, inv_m, inv_I, H, L, clock, pi, pj, shift, hist, live, npairs,
              s_ref, H_ref_inv, skin, rmax, law, extra, damping, ctrl, nsteps, sample_every,
              samples, force, torque, sums, chunks, s_near, H_near_inv, gap, reach_out):
    """Run up to ``nsteps`` steps; return (steps done, status, samples written).

    ``law, extra`` are the contact law's parameter tuples (:func:`liqdem.dem.contact.law_parameters`):
    the chunk is compiled for the one law they name.

    ``clock`` = [t, dt, step counter]; a sample row is written every ``sample_every`` steps of the
    global counter (SAMPLE_FIELDS). ``chunks`` is None for the serial kernels, else the threaded
    kernels' arrays and span (start, foreign, foreign_j, chunk_sums, span); their results do not
    depend on the number of threads (they differ from the serial ones by rounding only). Numba prunes the
    branch on ``chunks is None`` when it compiles the chunk, so a serial run does not compile the
    threaded kernels (about 40 % of the compile time).

    The contact loop adds the stress and stiffness sums (14 per contact) only at the steps that
    read them: every step under stress or fluid control, the sampled steps and the last of the
    ``nsteps``, so that ``sums`` is that of the last step when the chunk completes its ``nsteps``
    (:meth:`System.run`: when the run returns). The forces and histories are the same bit for bit
    either way. ``live``: the working list's flags of the pairs that may hold a history
    (:func:`liqdem.dem.contact.contact_loop`).
    """
    dt = clock[1]
    nsamp = 0
    cap = samples.shape[0]
    d_ref = np.empty(s.shape[0])  # the integrator's scratch, once per chunk
    d_near = np.empty(s.shape[0])
    control_reads_sums = ctrl[C_SHEAR_MODE] == SHEAR_STRESS
    for k in range(3):
        if ctrl[C_MODE + k] != STRAIN:
            control_reads_sums = True
    for step in range(nsteps):
        t = clock[0]
        sample_now = sample_every > 0 and int(clock[2]) % sample_every == 0
        if sample_now and nsamp >= cap:  # before the step starts: the next call takes it whole
            return step, STATUS_SAMPLES_FULL, nsamp
        with_sums = control_reads_sums or sample_now or step == nsteps - 1
        if chunks is None:
            contact_loop(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, law, extra, dt, force,
                         torque, sums, with_sums)
        else:
            start, foreign, foreign_j, chunk_sums, span = chunks
            contact_loop_parallel(s, u, w, r, H, L, pi, pj, shift, hist, live, npairs, law, extra,
                                  dt, force, torque, sums, with_sums, start, foreign, foreign_j,
                                  chunk_sums, span)
        vol = det3(H)
        _control(L, ctrl, sums, vol, t, dt)
        if sample_now:
            row = samples[nsamp]
            row[0] = t
            row[1] = H[0, 0]
            row[2] = H[1, 1]
            row[3] = H[2, 2]
            row[4] = sums[0] / vol
            row[5] = sums[4] / vol
            row[6] = sums[8] / vol
            row[7] = 0.5 * (sums[1] + sums[3]) / vol
            row[8] = 0.5 * (sums[2] + sums[6]) / vol
            row[9] = 0.5 * (sums[5] + sums[7]) / vol
            row[10] = sums[12]
            mean_contact = sums[13] / sums[12] if sums[12] > 0 else 0.0
            row[11] = mean_resultant(force) / mean_contact if mean_contact > 0 else np.inf
            row[12] = -L[0, 0]
            row[13] = -L[1, 1]
            row[14] = -L[2, 2]
            row[15] = H[0, 2]
            row[16] = L[0, 2]
            nsamp += 1
            if not (math.isfinite(row[4]) and math.isfinite(row[5]) and math.isfinite(row[6])):
                return step, STATUS_DIVERGED, nsamp
        Hinv = inverse3(H)
        advance_cell(H, L, dt)
        if chunks is None:
            disp2, near2 = leapfrog_two_references(s, u, w, force, torque, inv_m, inv_I, Hinv, H, dt,
                                                   damping, s_ref, s_near, d_ref, d_near)
        else:
            disp2, near2 = leapfrog_parallel(s, u, w, force, torque, inv_m, inv_I, Hinv, H, dt,
                                             damping, s_ref, s_near, d_ref, d_near)
        clock[0] = t + dt
        clock[2] += 1.0
        if not list_is_valid(disp2, H, H_ref_inv, skin, rmax):
            return step + 1, STATUS_REBUILD, nsamp
        if not sublist_is_valid(near2, H, H_near_inv, gap, reach_out):
            return step + 1, STATUS_RESELECT, nsamp
    return nsteps, STATUS_DONE, nsamp


class SimulationDiverged(RuntimeError):
    """The state stopped being finite (a too large time step or a controller out of bounds)."""


class System:
    """Spheres in a periodic cell: the state arrays, the pair list and the stepping driver.

    Parameters are SI. ``mat`` is a vector from :func:`liqdem.dem.contact.material_vector`.
    """

    def __init__(self, radii, H, s, mat, density, damping=0.2, dt=None, dt_safety=0.5,
                 skin_factor=0.3, parallel=False):
        self.r = np.ascontiguousarray(radii, dtype=float)
        n = self.r.shape[0]
        self.H = np.array(H, dtype=float)
        self.s = np.ascontiguousarray(s, dtype=float).copy()
        self.u = np.zeros((n, 3))
        self.w = np.zeros((n, 3))
        self.L = np.zeros((3, 3))
        self.density = float(density)
        self.mat = complete_material(mat)
        self.mat[M_DENSITY] = self.density
        mass = density * 4.0 / 3.0 * np.pi * (self.r * self.r * self.r)  # not r**3: see solid_volume
        self.inv_m = 1.0 / mass
        self.inv_I = 1.0 / (0.4 * mass * self.r**2)
        self.damping = float(damping)
        self.parallel = bool(parallel)
        self.skin = skin_factor * float(np.mean(self.r))
        self.rmax = float(self.r.max())
        if dt is None:
            dt = dt_safety * pwave_time_step(self.r, self.mat[0], density)
        self.clock = np.array([0.0, float(dt), 0.0])
        self.pairs = PairList(n)
        self.force = np.zeros((n, 3))
        self.torque = np.zeros((n, 3))
        self.sums = np.zeros(N_SUMS)
        self.pairs.rebuild(self.s, self.r, self.H, self.skin)

    @property
    def n(self) -> int:
        return self.r.shape[0]

    @property
    def t(self) -> float:
        return float(self.clock[0])

    @property
    def dt(self) -> float:
        return float(self.clock[1])

    @property
    def steps(self) -> int:
        return int(self.clock[2])

    @property
    def volume(self) -> float:
        return float(abs(np.linalg.det(self.H)))

    @property
    def positions(self) -> np.ndarray:
        """Cartesian positions of the particles (inside the cell's primary image)."""
        return (np.mod(self.s, 1.0)) @ self.H.T

    def run(self, nsteps: int, ctrl: np.ndarray, sample_every: int = 0) -> np.ndarray:
        """Advance ``nsteps`` steps under the controller ``ctrl``; return the sample table."""
        samples = np.zeros((self._sample_rows(nsteps, sample_every), N_SAMPLE))
        self._sync_material()
        out = []
        left = int(nsteps)
        p = self.pairs
        law, extra = law_parameters(self.mat)
        # per velocity component, for the integrator's SIMD loops (from the public arrays, so
        # whoever changes inv_m or inv_I is heard)
        inv_m3 = np.repeat(self.inv_m, 3)
        inv_I3 = np.repeat(self.inv_I, 3)
        gap = NEAR_GAP * self.skin
        if self.parallel:
            # start numba's threads before the first threaded chunk: run_steps is not itself
            # parallel, and taken from the cache it may not start them (numba issue 8578; a
            # threaded run then crashed in a fresh process, here, until a thread call came first)
            numba.get_num_threads()
        if left > 0:
            p.select(self.s, self.r, self.H, gap)
        try:
            while left > 0:
                # the contact loops take the working list (the pairs closer than gap, in the
                # list's order: the same contacts, summed in the same order, as the whole list)
                chunks = None
                if self.parallel:  # the threaded loop's span is one of the working list
                    span = direct_span(p.npi, p.npj, p.ncount, self.n)
                    chunks = (p.nstart, p.foreign, p.foreign_j, p.chunk_sums, span)
                done, status, k = run_steps(
                    self.s, self.u, self.w, self.r, inv_m3, inv_I3, self.H, self.L,
                    self.clock, p.npi, p.npj, p.nshift, p.nhist, p.nlive, p.ncount, p.s_ref,
                    p.H_ref_inv, self.skin, self.rmax, law, extra, self.damping, ctrl, left,
                    int(sample_every), samples, self.force, self.torque, self.sums, chunks,
                    p.s_near, p.H_near_inv, gap, p.reach_out,
                )
                if k:
                    out.append(samples[:k].copy())
                left -= done
                if status == STATUS_DIVERGED:
                    raise SimulationDiverged(f"state not finite at step {self.steps}")
                if status in (STATUS_REBUILD, STATUS_RESELECT):
                    p.write_back()
                    if status == STATUS_REBUILD:
                        p.rebuild(self.s, self.r, self.H, self.skin)
                    p.select(self.s, self.r, self.H, gap)
        finally:
            p.write_back()
            p.ncount = 0  # written back: the list is current, the working list empty
        return np.concatenate(out) if out else np.zeros((0, N_SAMPLE))

    @staticmethod
    def _sample_rows(nsteps: int, sample_every: int) -> int:
        """Rows of a run's sample buffer, at least one: room for all its samples. (Were it
        smaller, a chunk that fills it would return before its next sampled step, and the run go
        on with the buffer emptied.)"""
        return max(nsteps // sample_every + 2 if sample_every > 0 else 0, 1)

    def measure(self) -> dict:
        """Stress, contacts and unbalanced force of the current state, without advancing it."""
        p = self.pairs
        hist = p.hist.copy()
        self._sync_material()
        contact_loop(self.s, self.u, self.w, self.r, self.H, self.L, p.pi, p.pj, p.shift,
                     hist, np.ones(p.count, dtype=np.uint8), p.count, *law_parameters(self.mat), 0.0,
                     self.force, self.torque, self.sums, True)
        vol = self.volume
        sig = self.sums[:9].reshape(3, 3) / vol
        sig = 0.5 * (sig + sig.T)
        nc = int(self.sums[12])
        mean_contact = self.sums[13] / nc if nc else 0.0
        unbalanced = mean_resultant(self.force) / mean_contact if mean_contact > 0 else np.inf
        return {
            "stress": sig,
            "contacts": nc,
            "unbalanced": float(unbalanced),
            "coordination": 2.0 * nc / self.n,
            "void_ratio": void_ratio(self.r, vol),
        }

    def snapshot(self) -> dict:
        """A copy of the whole dynamic state (particles, cell, clock, contacts)."""
        p = self.pairs
        return {
            "s": self.s.copy(), "u": self.u.copy(), "w": self.w.copy(), "H": self.H.copy(),
            "L": self.L.copy(), "clock": self.clock.copy(), "mat": self.mat.copy(),
            "pi": p.pi[: p.count].copy(), "pj": p.pj[: p.count].copy(),
            "shift": p.shift[: p.count].copy(), "hist": p.hist[: p.count].copy(),
            "start": p.start.copy(), "s_ref": p.s_ref.copy(), "H_ref_inv": p.H_ref_inv.copy(),
        }

    def restore(self, snap: dict) -> None:
        """Return to a state taken by :meth:`snapshot` (or loaded from a restart file)."""
        for name in ("s", "u", "w", "H", "L", "clock"):
            getattr(self, name)[...] = snap[name]
        self.mat = complete_material(snap["mat"])
        self.mat[M_DENSITY] = self.density
        p = self.pairs
        count = int(snap["pi"].shape[0])
        p._allocate(max(p.capacity, count, 64))
        p.pi[:count] = snap["pi"]
        p.pj[:count] = snap["pj"]
        p.shift[:count] = snap["shift"]
        p.hist[:count] = snap["hist"]
        p.start[:] = snap["start"]
        p.s_ref[:] = snap["s_ref"]
        p.H_ref_inv = np.array(snap["H_ref_inv"], dtype=float)
        p.count = count
        p._index()

    def _sync_material(self) -> None:
        """The material vector in the current layout, with the particles' density (the dashpot's
        masses must be the integrator's, whoever replaced ``mat``)."""
        if self.mat.shape[0] != N_MATERIAL:
            self.mat = complete_material(self.mat)
        self.mat[M_DENSITY] = self.density

    def set_friction(self, friction_deg: float) -> None:
        """Change the friction angle of the material and of every existing contact."""
        self.mat[M_TAN_PHI] = math.tan(math.radians(friction_deg))


def solid_volume(r) -> float:
    # r * r * r, not r ** 3: numpy's power rounds differently on AVX-512 CPUs (Intel's SVML)
    # than elsewhere (libm), and a packing is chaotic enough to amplify the last bit
    r = np.asarray(r)
    return float(np.sum(4.0 / 3.0 * np.pi * (r * r * r)))


def void_ratio(r, cell_volume: float) -> float:
    """e = (V_cell - V_solid) / V_solid (overlaps neglected, as in YADE)."""
    vs = solid_volume(r)
    return (cell_volume - vs) / vs


def pwave_time_step(r, young: float, density: float) -> float:
    """YADE's PWaveTimeStep: min R / sqrt(E / rho)."""
    return float(np.min(r) / math.sqrt(young / density))


def inertial_number(strain_rate: float, d50: float, density: float, pressure: float) -> float:
    """I = strain rate x d50 x sqrt(rho / p)."""
    if pressure <= 0:
        return math.inf
    return abs(strain_rate) * d50 * math.sqrt(density / pressure)
