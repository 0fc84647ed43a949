"""YADE side of the liqdem cross-check (see yade_crosscheck.py, which writes its input).

Run by the driver as::

    yade -n -j1 -x benchmarks/yade_run.py EXPORT.npz PARAMS.json OUTDIR

It uses YADE's own Python only (numpy, json, csv). EXPORT.npz holds the liqdem specimen (cell,
positions, radii, velocities, contact law, time step and the touching contacts with their
history); PARAMS.json the test. It writes into OUTDIR:

* ``yade_timeseries.csv``: t, strains (%), stresses (kPa, compression positive), q, p, void ratio,
  coordination, unbalanced force, one row per recorded state;
* ``yade_cycles.csv`` (cyclic runs): one row per cycle, q_max, q_min, p at the peaks, p at the end;
* ``yade_summary.json``: initial state, contact transfer statistics, settling, steps, wall time
  (``O.run`` only), N_U.

Model (the paper's, as liqdem implements it): CohFrictMat without cohesion, incremental moment
law on every contact (``always_use_moment_law``, needed because a non-cohesive CohFrictPhys has
``cohesionBroken = True`` and would otherwise get no moments), Cundall damping in
NewtonIntegrator, periodic cell with ``homoDeform = 2`` (positions and velocities follow the
cell's velocity gradient, with the convective term: the fluctuation obeys dv/dt = F/m, as liqdem's
reduced-coordinate integration).

Strain control: a PyRunner every ``sample_every`` steps (between the contact loop and Newton)
records the state and sets a constant diagonal velocity gradient that brings the cell exactly to
the target logarithmic strains ``eps_zz(t + sample_every dt)`` with ``eps_xx = eps_yy = -eps_zz/2``
(constant volume, compression positive). Between two calls the strain rate is piecewise constant.
"""

import csv
import json
import math
import os
import sys
import time

import numpy as np
from yade import (
    Bo1_Sphere_Aabb,
    CohFrictMat,
    ForceResetter,
    Ig2_Sphere_Sphere_ScGeom6D,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_CohFrictMat_CohFrictMat_CohFrictPhys,
    Law2_ScGeom6D_CohFrictPhys_CohesionMoment,
    Matrix3,
    NewtonIntegrator,
    O,
    PeriTriaxController,
    PyRunner,
    Vector3,
    utils,
)

# the PyRunner command runs in this script's global namespace
RECORDER = None
SETTLE_DONE = False


def log(msg):
    print(f"[yade_run] {msg}", flush=True)


def diag(m):
    return np.array([m[0, 0], m[1, 1], m[2, 2]])


# --- scene ---------------------------------------------------------------------------------

def build_scene(spec):
    """Periodic cell, material, spheres and engines from the exported liqdem specimen."""
    H = spec["H"]
    O.periodic = True
    O.cell.hSize = Matrix3(*[float(v) for v in H.reshape(-1)])  # columns are the cell vectors
    O.cell.trsf = Matrix3.Identity
    O.cell.velGrad = Matrix3.Zero
    O.cell.homoDeform = 2
    m = {k: float(spec[k]) for k in ("young", "nu", "alpha_r", "alpha_tw", "friction_deg",
                                     "eta_r", "eta_tw", "rolling", "twisting")}
    mat = O.materials.append(CohFrictMat(
        young=m["young"], poisson=m["nu"], frictionAngle=math.radians(m["friction_deg"]),
        density=float(spec["density"]),
        alphaKr=m["alpha_r"] if m["rolling"] else 0.0,
        alphaKtw=m["alpha_tw"] if m["twisting"] else 0.0,
        etaRoll=m["eta_r"], etaTwist=m["eta_tw"],
        momentRotationLaw=bool(m["rolling"] or m["twisting"]),
        isCohesive=False, normalCohesion=0, shearCohesion=0, fragile=True,
    ))
    x = spec["x"]
    r = spec["radii"]
    O.bodies.append([utils.sphere(Vector3(*map(float, x[i])), float(r[i]), material=mat)
                     for i in range(r.shape[0])])
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb()], label="collider"),
        InteractionLoop(
            [Ig2_Sphere_Sphere_ScGeom6D()],
            [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()],
            [Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True,
                                                       always_use_moment_law=True)],
        ),
        NewtonIntegrator(damping=float(spec["damping"]), gravity=(0, 0, 0), label="newton"),
    ]
    O.dt = float(spec["dt"])


def insert_before_newton(engine):
    engines = list(O.engines)
    engines.insert(len(engines) - 1, engine)
    O.engines = engines


def remove_engine(engine):
    O.engines = [e for e in O.engines if e is not engine]


def make_contacts(spec):
    """One step with every body blocked and at rest: creates the interactions, moves nothing."""
    for b in O.bodies:
        b.state.blockedDOFs = "xyzXYZ"
        b.state.vel = Vector3.Zero
        b.state.angVel = Vector3.Zero
    O.step()
    u, w = spec["u"], spec["w"]
    for b in O.bodies:
        b.state.blockedDOFs = ""
        b.state.vel = Vector3(*map(float, u[b.id]))  # velGrad is 0 so far: vel = fluctuation
        b.state.angVel = Vector3(*map(float, w[b.id]))


def transfer_history(spec):
    """Give YADE's fresh interactions liqdem's shear force and rolling / twisting moments.

    liqdem stores per pair (i < j, image shift n of j) the shear force on j, the rolling moment
    on j and the scalar twisting moment about n_ij; YADE stores the force and moments on id2.
    """
    pi, pj, shift, hist = spec["c_i"], spec["c_j"], spec["c_shift"], spec["c_hist"]
    normal, overlap = spec["c_normal"], spec["c_overlap"]
    lookup = {(int(pi[p]), int(pj[p]), *map(int, shift[p])): p for p in range(pi.shape[0])}
    matched = 0
    unmatched_yade = 0
    dn_max = 0.0
    dov_max = 0.0
    for I in O.interactions:
        if not I.isReal:
            continue
        a, b = I.id1, I.id2
        cd = I.cellDist
        if a < b:
            key, sign = (a, b, cd[0], cd[1], cd[2]), 1.0
        else:
            key, sign = (b, a, -cd[0], -cd[1], -cd[2]), -1.0
        p = lookup.get(key)
        if p is None:
            unmatched_yade += 1
            continue
        matched += 1
        n = I.geom.normal
        dn_max = max(dn_max, float(np.linalg.norm(sign * np.array(n) - normal[p])))
        dov_max = max(dov_max, abs(I.geom.penetrationDepth - float(overlap[p])))
        h = hist[p]
        I.phys.shearForce = Vector3(*(sign * h[0:3]))
        I.phys.moment_bending = Vector3(*(sign * h[3:6]))
        I.phys.moment_twist = float(h[6]) * n
    return {"liqdem_contacts": int(pi.shape[0]), "yade_contacts": O.interactions.countReal(),
            "matched": matched, "unmatched_yade": unmatched_yade,
            "max_normal_difference": dn_max, "max_overlap_difference_m": dov_max}


def unbalanced_from_interactions():
    """Unbalanced-force ratio from the stored contact forces (O.forces may be stale)."""
    n = len(O.bodies)
    f = np.zeros((n, 3))
    total = 0.0
    count = 0
    for I in O.interactions:
        if not I.isReal:
            continue
        F = np.array(I.phys.normalForce + I.phys.shearForce)  # force on id2
        f[I.id2] += F
        f[I.id1] -= F
        total += float(np.linalg.norm(F))
        count += 1
    if count == 0 or total == 0.0:
        return float("inf")
    return float(np.mean(np.linalg.norm(f, axis=1)) / (total / count))


def state_row(unbalanced=None):
    """Stresses (Pa, compression positive), cell diagonal, contacts, unbalanced force."""
    sig = -utils.getStress()
    if unbalanced is None:
        unbalanced = utils.unbalancedForce()
    return {
        "H": diag(O.cell.hSize),
        "sxx": sig[0, 0], "syy": sig[1, 1], "szz": sig[2, 2],
        "sxy": 0.5 * (sig[0, 1] + sig[1, 0]), "sxz": 0.5 * (sig[0, 2] + sig[2, 0]),
        "syz": 0.5 * (sig[1, 2] + sig[2, 1]),
        "contacts": O.interactions.countReal(), "unbalanced": unbalanced,
    }


def describe(row, solid, n):
    vol = O.cell.volume
    p = (row["sxx"] + row["syy"] + row["szz"]) / 3.0
    return {"p_kPa": p / 1e3, "q_kPa": (row["szz"] - 0.5 * (row["sxx"] + row["syy"])) / 1e3,
            "sigma_kPa": [row["sxx"] / 1e3, row["syy"] / 1e3, row["szz"] / 1e3],
            "unbalanced": row["unbalanced"], "contacts": row["contacts"],
            "coordination": 2.0 * row["contacts"] / n, "void_ratio": (vol - solid) / solid,
            "cell_m": [float(v) for v in row["H"]]}


def _settle_done():
    global SETTLE_DONE
    SETTLE_DONE = True


def settle(mode, params, chunk=500):
    """Optional equilibration before the test: 'none', 'cell' (constant cell) or 'servo'."""
    tol = params["unbalanced_tolerance"]
    cap = int(params["settle_max_steps"])
    steps = 0
    if mode == "none":
        return 0
    if mode == "cell":
        O.cell.velGrad = Matrix3.Zero
        while steps < cap:
            O.run(chunk, True)
            steps += chunk
            if utils.unbalancedForce() < tol:
                break
        return steps
    if mode == "servo":
        global SETTLE_DONE
        SETTLE_DONE = False
        p0 = params["p0_Pa"]
        rate = params["settle_max_strain_rate"]
        # globUpdate=1: with the default 5 the controller extrapolates the stress between
        # updates with a per-contact stiffness (not the packing's), which drives this specimen
        # away from the goal instead of towards it
        ctrl = PeriTriaxController(goal=Vector3(-p0, -p0, -p0), stressMask=7, dynCell=False,
                                   maxStrainRate=Vector3(rate, rate, rate), maxUnbalanced=tol,
                                   relStressTol=params["stress_tolerance"], globUpdate=1,
                                   doneHook="_settle_done()", label="settle_servo")
        insert_before_newton(ctrl)
        while steps < cap and not SETTLE_DONE:
            O.run(100, True)
            steps += 100
        remove_engine(ctrl)
        O.cell.velGrad = Matrix3.Zero
        O.run(1, True)  # apply the zero gradient (deferred to Newton) and refresh the forces
        return steps + 1
    raise ValueError(f"unknown settle mode {mode!r}")


# --- strain-controlled test ----------------------------------------------------------------

class Recorder:
    """Called by a PyRunner every ``every`` steps: record the state, steer the cell."""

    def __init__(self, target, every):
        self.target = target  # compression-positive eps_zz(t), t from the start of the test
        self.every = int(every)
        self.t0 = O.time
        self.H0 = diag(O.cell.hSize)
        self.rows = []

    def tick(self):
        row = state_row()
        row["t"] = O.time - self.t0
        self.rows.append(row)
        H = row["H"]
        dt = O.dt
        eps = self.target(row["t"] + self.every * dt)
        goal = self.H0 * np.exp(np.array([0.5 * eps, 0.5 * eps, -eps]))
        L = ((goal / H) ** (1.0 / self.every) - 1.0) / dt
        O.cell.velGrad = Matrix3(L[0], 0, 0, 0, L[1], 0, 0, 0, L[2])

    def end_row(self):
        """The state after the last step of a run (forces of the last contact loop)."""
        row = state_row()
        row["t"] = O.time - O.dt - self.t0
        return row


def table(rows, H0, solid, n):
    """Observables (liqdem's timeseries columns) from recorded rows."""
    out = []
    for r in rows:
        eps = -np.log(r["H"] / H0) * 100.0
        vol = float(np.prod(r["H"]))
        sxx, syy, szz = r["sxx"] / 1e3, r["syy"] / 1e3, r["szz"] / 1e3
        out.append({
            "t_s": r["t"], "eps_zz_pct": eps[2], "eps_v_pct": float(eps.sum()),
            "q_kPa": szz - 0.5 * (sxx + syy), "p_kPa": (sxx + syy + szz) / 3.0,
            "sxx_kPa": sxx, "syy_kPa": syy, "szz_kPa": szz,
            "void_ratio": (vol - solid) / solid, "coordination": 2.0 * r["contacts"] / n,
            "unbalanced": r["unbalanced"],
        })
    return out


def cycle_row(obs, n_cycle, p0_kPa):
    q = np.array([o["q_kPa"] for o in obs])
    p = np.array([o["p_kPa"] for o in obs])
    kmax, kmin = int(np.argmax(q)), int(np.argmin(q))
    return {"cycle": n_cycle, "q_max_kPa": float(q[kmax]), "q_min_kPa": float(q[kmin]),
            "p_at_qmax_kPa": float(p[kmax]), "p_at_qmin_kPa": float(p[kmin]),
            "p_end_kPa": float(p[-1]), "r_u": 1.0 - float(p[-1]) / p0_kPa}


def write_csv(path, rows):
    if not rows:
        return
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})


def start_recorder(target, every):
    global RECORDER
    RECORDER = Recorder(target, every)
    runner = PyRunner(command="RECORDER.tick()", iterPeriod=RECORDER.every, initRun=True,
                      label="recorder")
    runner.iterLast = O.iter
    insert_before_newton(runner)
    return RECORDER


def run_cyclic(params, solid, n, p0_kPa):
    dt = O.dt
    f = params["frequency_Hz"]
    omega = 2.0 * math.pi * f
    amp = params["strain_pct"] / 100.0
    period = 1.0 / f
    steps_per_cycle = period / dt
    every = max(1, int(steps_per_cycle / params["samples_per_cycle"]))
    rec = start_recorder(lambda t: amp * math.sin(omega * t), every)
    if params.get("steps"):  # speed-only run
        t = time.perf_counter()
        O.run(int(params["steps"]), True)
        wall = time.perf_counter() - t
        return {"steps": int(params["steps"]), "wall_s": wall}, [], rec
    cycles = []
    ends = []
    done = 0
    wall = 0.0
    delta_f = params["delta_f"]
    n_u = None
    for k in range(1, int(params["max_cycles"]) + 1):
        end = int(math.ceil(k * period / dt - 1e-9))
        t = time.perf_counter()
        O.run(end - done, True)
        wall += time.perf_counter() - t
        done = end
        ends.append(rec.end_row())
        lo = (k - 1) * period - 0.5 * dt
        rows = [r for r in rec.rows if r["t"] >= lo] + [ends[-1]]
        row = cycle_row(table(rows, rec.H0, solid, n), k, p0_kPa)
        row["q_max_ratio"] = row["q_max_kPa"] / cycles[0]["q_max_kPa"] if cycles else 1.0
        cycles.append(row)
        log(f"cycle {k}: q_max {row['q_max_kPa']:.3f} kPa  q_min {row['q_min_kPa']:.3f} kPa  "
            f"ratio {row['q_max_ratio']:.3f}  ({done * n / max(wall, 1e-9):,.0f} particle-steps/s)")
        if cycles[0]["q_max_kPa"] > 0 and row["q_max_kPa"] <= delta_f * cycles[0]["q_max_kPa"]:
            n_u = k
            break
    return {"steps": done, "wall_s": wall, "N_U": n_u if n_u is not None else "censored",
            "cycles_run": len(cycles), "steps_per_cycle": steps_per_cycle}, cycles, rec


def run_monotonic(params):
    dt = O.dt
    rate = params["rate_pct_s"] / 100.0
    target = params["monotonic_pct"] / 100.0
    total = int(math.ceil(target / rate / dt))
    every = max(1, int(total / params["samples"]))
    rec = start_recorder(lambda t: rate * t, every)
    t = time.perf_counter()
    O.run(total, True)
    wall = time.perf_counter() - t
    rec.rows.append(rec.end_row())
    return {"steps": total, "wall_s": wall}, rec


def main(argv):
    if len(argv) != 4:
        print(__doc__)
        sys.exit(2)
    export, params_file, outdir = argv[1:4]
    os.makedirs(outdir, exist_ok=True)
    with open(params_file) as fh:
        params = json.load(fh)
    with np.load(export, allow_pickle=False) as z:
        spec = {k: z[k] for k in z.files}
    n = int(spec["radii"].shape[0])
    solid = float(np.sum(4.0 / 3.0 * np.pi * spec["radii"] ** 3))
    t_setup = time.perf_counter()
    build_scene(spec)
    make_contacts(spec)
    summary = {"particles": n, "dt_s": O.dt, "history": params["history"],
               "settle": params["settle"], "homoDeform": O.cell.homoDeform}
    if params["history"] == "transfer":
        summary["transfer"] = transfer_history(spec)
        log(f"contacts: {summary['transfer']}")
        unb = unbalanced_from_interactions()
    else:
        unb = utils.unbalancedForce()
    summary["initial"] = describe(state_row(unb), solid, n)
    log(f"initial state: {summary['initial']}")
    summary["settle_steps"] = settle(params["settle"], params)
    start = describe(state_row(), solid, n) if summary["settle_steps"] else summary["initial"]
    summary["before_test"] = start
    log(f"before the test ({summary['settle_steps']} settling steps): {start}")
    summary["setup_wall_s"] = time.perf_counter() - t_setup
    p0_kPa = start["p_kPa"]

    if params["mode"] == "monotonic":
        res, rec = run_monotonic(params)
        cycles = []
    else:
        res, cycles, rec = run_cyclic(params, solid, n, p0_kPa)
        if not params.get("steps"):
            rec.rows.append(rec.end_row())
    summary.update(res)
    summary["particle_steps_per_s"] = res["steps"] * n / res["wall_s"] if res["wall_s"] else None
    write_csv(os.path.join(outdir, "yade_timeseries.csv"), table(rec.rows, rec.H0, solid, n))
    write_csv(os.path.join(outdir, "yade_cycles.csv"), cycles)
    with open(os.path.join(outdir, "yade_summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2, default=float)
    log(f"done: {res['steps']} steps in {res['wall_s']:.2f} s "
        f"({summary['particle_steps_per_s']:,.0f} particle-steps/s)")


main(sys.argv)
