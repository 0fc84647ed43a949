"""Cycles of a cyclic test: a strain history split into loading cycles, one row per cycle, and the
criterion of liquefaction.

:func:`liquefaction_cycle` is the one definition of N_U, the first cycle whose q_max falls to
delta_f q_max(1): the DEM's cyclic test (:mod:`liqdem.protocols.triaxial`) and the measured time
series (:mod:`liqdem.measurements`) both count it so. :func:`split_cycles` and
:func:`cycles_of_series` make the per-cycle table of a time series (a laboratory file's, where the
DEM writes its own ``cycles.csv`` as it runs). numpy and pandas only: no numba.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

DELTA_F = 0.1  # liquefaction: q_max down to this fraction of the first cycle's
CYCLE_COLUMNS = ["cycle", "q_max_kPa", "q_min_kPa", "p_at_qmax_kPa", "p_end_kPa", "eps_amp_pct", "asymmetry",
                 "secant_modulus_MPa", "q_max_ratio"]


def split_cycles(eps: np.ndarray) -> list[np.ndarray]:
    """Index arrays of the loading cycles of an axial strain history: split at the upward zero
    crossings (about the middle of its range when it does not cross zero). A first piece shorter
    than half a typical cycle joins the next one."""
    e = np.asarray(eps, dtype=float)
    if not (e.min() < 0.0 < e.max()):
        e = e - 0.5 * (e.min() + e.max())
    up = np.nonzero((e[:-1] < 0.0) & (e[1:] >= 0.0))[0] + 1
    bounds = [0, *[int(u) for u in up if u > 0], len(e)]
    pieces = [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    if len(pieces) > 2:
        typical = float(np.median([len(p) for p in pieces[1:-1]]))
        if len(pieces[0]) < 0.5 * typical:
            pieces = [np.concatenate([pieces[0], pieces[1]]), *pieces[2:]]
    return pieces


def cycles_of_series(ts: pd.DataFrame) -> pd.DataFrame:
    """One row per loading cycle of a cyclic time series (columns :data:`CYCLE_COLUMNS`)."""
    eps = ts["eps_zz_pct"].to_numpy(dtype=float)
    q = ts["q_kPa"].to_numpy(dtype=float)
    p = ts["p_kPa"].to_numpy(dtype=float)
    rows = []
    for k, idx in enumerate(split_cycles(eps), start=1):
        qq, ee, pp = q[idx], eps[idx], p[idx]
        kmax, kmin = int(np.argmax(qq)), int(np.argmin(qq))
        deps = ee[kmax] - ee[kmin]
        rows.append({
            "cycle": k, "q_max_kPa": float(qq[kmax]), "q_min_kPa": float(qq[kmin]),
            "p_at_qmax_kPa": float(pp[kmax]), "p_end_kPa": float(pp[-1]),
            "eps_amp_pct": float(np.max(np.abs(ee))),
            "asymmetry": float(-qq[kmin] / qq[kmax]) if qq[kmax] > 0 else math.nan,
            "secant_modulus_MPa": float((qq[kmax] - qq[kmin]) / deps * 100.0 / 1e3) if deps != 0 else math.nan,
        })
    out = pd.DataFrame(rows, columns=CYCLE_COLUMNS[:-1])
    q1 = out["q_max_kPa"].iloc[0]
    out["q_max_ratio"] = out["q_max_kPa"] / q1 if q1 > 0 else math.nan
    return out


def liquefaction_cycle(q_max, delta_f: float = DELTA_F) -> int | None:
    """N_U: the first cycle (1-based) whose q_max <= delta_f q_max(1); None if none (censored)."""
    q = np.asarray(q_max, dtype=float)
    if q.size == 0 or not q[0] > 0:
        return None
    hit = np.nonzero(q <= delta_f * q[0])[0]
    return int(hit[0]) + 1 if hit.size else None
