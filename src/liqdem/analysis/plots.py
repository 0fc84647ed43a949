"""Figures of the analyses (matplotlib, Agg canvas, no pyplot state), each written as PNG and PDF.

Import this module only where a figure is drawn: matplotlib costs a noticeable start-up time.

- ``fig7_degradation_mean_p<p0>kPa``: the mean strength degradation index against the cycle number for
  each strain amplitude (the runs' curves averaged at equal D = N_c / N_U and drawn against
  N_c = D x mean N_U), with the law (eq. 4) at the condition's mean theta and mean N_U (paper,
  Fig. 7);
- ``fig8_degradation_runs_p<p0>kPa``: one panel per amplitude: every run's delta_s (grey), its fitted law
  (dashed), the law at the mean theta and N_U (thick) (paper, Fig. 8);
- ``fig3_6_wohler_fits``: axial strain amplitude against N_U on log axes, one panel per pressure: every run,
  censored runs at their cycle cap (open triangles), condition means, the fitted regression
  lines, the paper's DEM means (Tables 3–4) and the experiments (LEAP at 100 kPa, Vasko 2015 at
  200 kPa) (paper, Figs. 3 and 6);
- ``predicted_observed``: N_U predicted by each per-pressure model against the observed one.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from .observables import is_extension

FORMATS = ("png", "pdf")


def new_figure(w: float = 6.4, h: float = 4.8):
    """A figure of ``w`` x ``h`` inches with constrained layout, on the Agg canvas (no pyplot state)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def save(fig, out_dir: str | Path, stem: str, formats=FORMATS) -> list[Path]:
    """Write ``fig`` as ``out_dir/stem.<fmt>`` for each format, each file atomically."""
    from ..store import write_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150)
        p = out / f"{stem}.{fmt}"
        write_atomic(p, buf.getvalue())
        paths.append(p)
    return paths


def _colours(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.85, max(n, 1))]


def _log_axes(ax, x: bool = True, y: bool = True, yticks=None) -> None:
    """Log axes with plain numbers at 1, 2, 5 x 10^k (and at ``yticks`` if given), no minor labels."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    for on, axis in ((x, ax.xaxis), (y, ax.yaxis)):
        if not on:
            continue
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(plain)
        axis.set_minor_formatter(NullFormatter())
    if y and yticks is not None:
        ax.yaxis.set_major_locator(FixedLocator(sorted(set(yticks))))


def _ratio_axes(ax, lo: float, hi: float) -> None:
    """Square log-log axes from lo to hi with the 1:1 line and the factor-2 lines (measured against modelled)."""
    x = np.array([lo, hi])
    ax.plot(x, x, "k-", lw=0.8)
    ax.plot(x, 2 * x, "k:", lw=0.6)
    ax.plot(x, x / 2, "k:", lw=0.6)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    _log_axes(ax)
    ax.set_aspect("equal")


def _label_p(p0: float) -> str:
    return f"p{p0:g}kPa"


def degradation_figures(table: pd.DataFrame, run_fits: pd.DataFrame, out_dir: str | Path,
                        delta_f: float = 0.1, formats=FORMATS) -> list[Path]:
    """Figs. 7 and 8 for every pressure of a campaign (runs with a cycles table only): the strength
    degradation index delta_s of strain-controlled runs, or the stiffness degradation index
    delta_N of stress-controlled ones (each with its run's own delta_f, the law relative to its first
    cycle), per strain amplitude or CSR level."""
    from .data import read_cycles
    from .degradation import delta_s, level_of, relative_law, stiffness_index

    fits = run_fits.merge(table[["run_id", "run_dir"]], on="run_id", how="left")
    ok = fits.loc[fits["status"].isin(["fitted", "at bound"])]
    level = level_of(fits)
    stiff = level == "csr"
    name, symbol = ("stiffness degradation index", "delta_N") if stiff else ("strength degradation index", "delta_s")

    def label(lev):
        return f"CSR {lev:g}" if stiff else f"{lev:g} %"

    def run_delta(f):
        return stiffness_index(f) if stiff else f["delta_s"]

    def run_df(g):
        return g["delta_f"].to_numpy(float) if stiff else np.full(len(g), delta_f)

    def law(points, nu, theta, df):
        """eq. 4 from cycle 0, or for delta_N relative to its first cycle and ending at ``df``."""
        nc = np.linspace(1 if stiff else 0, nu, points)
        return nc, (relative_law(nc, nu, theta, end=df) if stiff else delta_s(nc / nu, theta, df))

    paths: list[Path] = []
    for p0 in sorted(ok["p0_kPa"].unique()):
        at_p = ok.loc[ok["p0_kPa"] == p0]
        levels = sorted(at_p[level].unique())
        colours = _colours(len(levels))
        curves = {rid: read_cycles(d) for rid, d in zip(at_p["run_id"], at_p["run_dir"], strict=True)}
        # Fig. 7: mean curves
        fig = new_figure()
        ax = fig.add_subplot()
        for lev, col in zip(levels, colours, strict=True):
            g = at_p.loc[at_p[level] == lev]
            # the mean curve in D = N_c / N_U (each run interpolated, with the index 1 at D = 0),
            # drawn against N_c = D x mean N_U, so that it ends at delta_f at the mean N_U
            grid = np.linspace(0.0, 1.0, 101)
            ys = []
            for r, nu_r in zip(g["run_id"], g["N_U"], strict=True):
                c = curves[r].loc[curves[r]["cycle"] <= nu_r]
                y = np.asarray(run_delta(c), dtype=float)
                good = np.isfinite(y)  # a cycle without a finite index is left out, not a gap in the mean
                ys.append(np.interp(grid, np.r_[0.0, c["cycle"].to_numpy(float)[good] / nu_r], np.r_[1.0, y[good]]))
            nu_mean = float(g["N_U"].mean())
            ax.plot(grid * nu_mean, np.mean(ys, axis=0), "-", lw=2.2, color=col,
                    label=f"{label(lev)}: mean of {len(g)} runs")
            th, df = float(g["theta"].mean()), float(np.mean(run_df(g)))
            ax.plot(*law(200, nu_mean, th, df), "--", color=col, lw=1.2,
                    label=f"eq. 4, theta = {th:.2f}, N_U = {nu_mean:.1f}" + (f", delta_f = {df:.2g}" if stiff else ""))
        if not stiff:
            ax.axhline(delta_f, color="0.5", lw=0.8, ls=":")
        ax.set_xlabel("number of cycles N_c")
        ax.set_ylabel(f"{name} {symbol}")
        ax.set_ylim(0, 1.1)
        ax.set_xlim(left=0)
        ax.set_title(f"Mean degradation curves, p0 = {p0:g} kPa" + (" (stress-controlled)" if stiff else ""))
        ax.legend(fontsize=7)
        paths += save(fig, out_dir, f"fig7_degradation_mean_{_label_p(p0)}", formats)
        # Fig. 8: every run with its fitted law, one panel per level
        ncols = min(3, len(levels))
        nrows = int(np.ceil(len(levels) / ncols))
        fig = new_figure(4.2 * ncols, 3.4 * nrows)
        axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
        for ax, lev in zip(axes, levels, strict=False):
            g = at_p.loc[at_p[level] == lev]
            for r, nu, th, df in zip(g["run_id"], g["N_U"], g["theta"], run_df(g), strict=True):
                c = curves[r].loc[curves[r]["cycle"] <= nu]
                ax.plot(c["cycle"], run_delta(c), color="0.65", lw=0.8)
                ax.plot(*law(100, nu, th, df), "k--", lw=0.6)
            th, nu, df = float(g["theta"].mean()), float(g["N_U"].mean()), float(np.mean(run_df(g)))
            ax.plot(*law(200, nu, th, df), "k-", lw=2.5, label=f"mean: theta = {th:.2f}")
            title = f"CSR = {lev:g}" if stiff else f"eps_max = {lev:g} %"
            ax.set_title(f"{title}, p0 = {p0:g} kPa ({len(g)} runs)", fontsize=9)
            ax.set_xlabel("N_c")
            ax.set_ylabel(symbol)
            ax.set_ylim(0, 1.1)
            ax.set_xlim(left=0)
            ax.legend(fontsize=7, loc="lower left")
        for ax in axes[len(levels):]:
            ax.set_visible(False)
        paths += save(fig, out_dir, f"fig8_degradation_runs_{_label_p(p0)}", formats)
    return paths


def wohler_figure(table: pd.DataFrame, fits: list, out_dir: str | Path, measurements: pd.DataFrame | None = None,
                  formats=FORMATS) -> list[Path]:
    """eps - N_U (or CSR - N for fits in ln CSR) on log axes per pressure, with the regression lines
    and the paper's data."""
    from .regression import level_column

    done = table.loc[table["status"] == "complete"]
    pressures = sorted({float(p) for p in done["p0_kPa"]})
    if not pressures or not fits:
        return []
    level = level_column(fits[0].terms)
    csr = level == "csr"
    fig = new_figure(5.0 * len(pressures), 4.4)
    axes = np.atleast_1d(fig.subplots(1, len(pressures), squeeze=False).ravel())
    styles = {"eps": "-", "eps-cc": "-.", "eps-d80": "--", "eps-cc-d80": ":",
              "csr": "-", "csr-cc": "-.", "csr-d80": "--", "csr-cc-d80": ":"}
    for ax, p0 in zip(axes, pressures, strict=True):
        g = done.loc[np.isclose(done["p0_kPa"], p0)]
        liq = g.loc[~g["censored"].astype(bool)]
        cens = g.loc[g["censored"].astype(bool)]
        ax.plot(liq["N_U"], liq[level], "o", color="tab:blue", ms=3, alpha=0.35,
                label="runs (DEM)")
        if len(cens):
            ax.plot(cens["cycles_run"], cens[level], ">", mfc="none", color="tab:blue", ms=5,
                    label=f"censored ({len(cens)}): N_U > cap")
        means = liq.groupby(level)["N_U"].mean()
        ax.plot(means.to_numpy(), means.index, "s-", color="navy", ms=5, label="mean of runs")
        eps_lo, eps_hi = float(g[level].min()), float(g[level].max())
        eps_line = np.geomspace(eps_lo / 1.15, eps_hi * 1.15, 50)
        for f in fits:
            if f.p0_kPa is None or not np.isclose(f.p0_kPa, p0) or f.status != "fitted":
                continue
            cc = float(liq["CC_pct"].mean()) if "CC_pct" in f.terms else None
            d80 = float(liq["D80_mm"].mean()) if "D80_mm" in f.terms else None
            nu = f.predict_n_u(eps_line, CC_pct=cc, D80_mm=d80)
            lab = f"{f.model}: a = {f.params['a']:.2f}, R2 = {f.r2:.2f}" if np.isfinite(f.r2) else \
                f"{f.model} ({f.method}): a = {f.params['a']:.2f}"
            ax.plot(nu, eps_line, styles.get(f.model, "-"), color="k", lw=1.2, label=lab)
        if measurements is not None:
            m = measurements.loc[np.isclose(measurements["p0_kPa"], p0)]
            if len(m):
                ax.plot(m["NU_mean_dem"], m["strain_amp_pct"], "D", mfc="none", color="tab:green", ms=6,
                        label="paper DEM mean (Tables 3-4)")
                who = "LEAP (El Ghoraiby et al. 2020)" if np.isclose(p0, 100) else \
                    "Vasko (2015)" if np.isclose(p0, 200) else "experiment"
                ax.plot(m["NU_exp"], m["strain_amp_pct"], "o-", color="tab:red", label=f"experiment: {who}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = list(g[level])
        if measurements is not None:
            ticks += list(measurements.loc[np.isclose(measurements["p0_kPa"], p0), "strain_amp_pct"])
        _log_axes(ax, yticks=ticks)
        ax.set_xlabel("number of cycles to the runs' criterion N" if csr else "number of cycles to liquefaction N_U")
        ax.set_ylabel("cyclic stress ratio CSR" if csr else "axial strain amplitude eps_max [%]")
        ax.set_title(f"p0 = {p0:g} kPa")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=6.5)
    return save(fig, out_dir, "csr_n_fits" if csr else "fig3_6_wohler_fits", formats)


def predicted_observed_figure(po: pd.DataFrame, out_dir: str | Path, formats=FORMATS) -> list[Path]:
    """Predicted against observed N_U, one panel per model (per-pressure fits; pooled with ln p0)."""
    if po.empty:
        return []
    models = list(dict.fromkeys(po["model"]))
    fig = new_figure(3.6 * len(models), 4.1)
    axes = np.atleast_1d(fig.subplots(1, len(models), squeeze=False).ravel())
    lo = float(np.exp(min(po["ln_N_U"].min(), po["ln_N_U_pred"].min()))) / 1.3
    hi = float(np.exp(max(po["ln_N_U"].max(), po["ln_N_U_pred"].max()))) * 1.3
    for ax, m in zip(axes, models, strict=True):
        sub = po.loc[(po["model"] == m) & ~po["pressure_term"].astype(bool)]
        groups = list(dict.fromkeys(sub["group"]))
        for grp, col in zip(groups, _colours(len(groups)), strict=True):
            s = sub.loc[sub["group"] == grp]
            r = s["ln_N_U"] - s["ln_N_U_pred"]
            ax.plot(np.exp(s["ln_N_U"]), np.exp(s["ln_N_U_pred"]), "o", ms=3, alpha=0.6, color=col,
                    label=f"{grp} (rms ln {np.sqrt(np.mean(r**2)):.2f})")
        pooled = po.loc[(po["model"] == m) & po["pressure_term"].astype(bool)]
        if len(pooled):
            r = pooled["ln_N_U"] - pooled["ln_N_U_pred"]
            ax.plot(np.exp(pooled["ln_N_U"]), np.exp(pooled["ln_N_U_pred"]), "x", ms=3, alpha=0.5,
                    color="tab:red", label=f"pooled + ln p0 (rms ln {np.sqrt(np.mean(r**2)):.2f})")
        _ratio_axes(ax, lo, hi)
        ax.set_xlabel("observed N_U")
        ax.set_ylabel("predicted N_U")
        ax.set_title(f"model {m}", fontsize=9)
        ax.legend(fontsize=6)
    return save(fig, out_dir, "predicted_observed", formats)


# --- compare: measured against modelled, residuals against the conditions ----------------------------

COMPARE_FORMATS = ("png",)
_COND_LABEL = {"p0_kPa": "confining pressure p0 [kPa]", "strain_amp_pct": "strain amplitude eps [%]",
               "e0": "void ratio e0", "D80_mm": "D80 [mm]", "CC_pct": "coarse content CC [%]", "Cu": "Cu = D60/D10"}


def _pressure_colours(p0s):
    ps = sorted({float(p) for p in p0s if np.isfinite(p)})
    return dict(zip(ps, _colours(len(ps)), strict=False))


def compare_figures(rep, out_dir: str | Path, suffix: str = "", formats=COMPARE_FORMATS) -> list[Path]:
    """The figures of ``liqdem compare``: ``compare_measured_model``, ``compare_residuals`` and, where
    the measurements have them, ``compare_degradation`` and ``compare_backbone``."""
    paths = []
    paths += _measured_model_figure(rep, out_dir, f"compare_measured_model{suffix}", formats)
    paths += _residual_figure(rep, out_dir, f"compare_residuals{suffix}", formats)
    if (rep.curves["observable"] == "delta_s").any() if len(rep.curves) else False:
        paths += _degradation_compare_figure(rep, out_dir, f"compare_degradation{suffix}", formats)
    if (rep.curves["observable"] == "q_backbone_kPa").any() if len(rep.curves) else False:
        paths += _backbone_compare_figure(rep, out_dir, f"compare_backbone{suffix}", formats)
    return paths


def _measured_model_figure(rep, out_dir, stem, formats):
    res = rep.residuals
    model = rep.model
    nu = res.loc[res["observable"] == "N_U"]
    others = [o for o in dict.fromkeys(res["observable"]) if o != "N_U"]
    panels = (2 if len(nu) else 0) + len(others)
    if panels == 0:
        return []
    ncols = min(3, panels)
    nrows = int(np.ceil(panels / ncols))
    fig = new_figure(4.4 * ncols, 3.9 * nrows)
    axes = list(np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel()))
    cols = _pressure_colours(res["p0_kPa"])
    k = 0
    if len(nu):
        ax = axes[k]
        k += 1
        tests = rep.measurements.tests
        for p0, col in cols.items():
            g = nu.loc[np.isclose(nu["p0_kPa"], p0)]
            if g.empty:
                continue
            ax.plot(g["measured"], g["strain_amp_pct"], "o", color=col, label=f"measured, {p0:g} kPa")
            if model.has_wohler:
                at = tests.loc[np.isclose(tests["p0_kPa"], p0)]
                eps = np.geomspace(g["strain_amp_pct"].min() / 1.15, g["strain_amp_pct"].max() * 1.15, 60)
                line = pd.DataFrame({"strain_amp_pct": eps, "p0_kPa": p0})
                for c in ("e0", "D80_mm", "CC_pct", "Cu"):
                    line[c] = float(at[c].mean()) if c in at and at[c].notna().any() else np.nan
                ax.plot(np.exp(model.predict_ln_n_u(line)), eps, "-", color=col, lw=1.4,
                        label=f"model at {p0:g} kPa")
            else:
                ax.plot(g["model"], g["strain_amp_pct"], "s", mfc="none", color=col, label=f"model, {p0:g} kPa")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _log_axes(ax, yticks=list(nu["strain_amp_pct"]))
        ax.set_xlabel("number of cycles to liquefaction N_U")
        ax.set_ylabel("strain amplitude eps [%]")
        ax.set_title("Wöhler curve: measured (points), model (lines)", fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=6.5)
        ax = axes[k]
        k += 1
        lo = float(min(nu["measured"].min(), nu["model"].min())) / 1.4
        hi = float(max(nu["measured"].max(), nu["model"].max())) * 1.4
        for p0, col in cols.items():
            g = nu.loc[np.isclose(nu["p0_kPa"], p0)]
            if len(g):
                ax.plot(g["measured"], g["model"], "o", color=col, ms=4, label=f"{p0:g} kPa")
        _ratio_axes(ax, lo, hi)
        rms = float(np.sqrt(np.mean(nu["error"] ** 2)))
        ax.set_xlabel("measured N_U")
        ax.set_ylabel("model N_U")
        ax.set_title(f"N_U (rms of ln N_U {rms:.2f}; dotted: factor 2)", fontsize=9)
        ax.legend(fontsize=6.5)
    from .observables import OBSERVABLES

    for obs in others:
        ax = axes[k]
        k += 1
        g = res.loc[res["observable"] == obs]
        if obs == "theta":
            for p0, col in cols.items():
                s = g.loc[np.isclose(g["p0_kPa"], p0)]
                ax.plot(s["N_U_measured"], s["measured"], "o", color=col, ms=4, label=f"measured, {p0:g} kPa")
            order = np.argsort(g["N_U_measured"].to_numpy())
            ax.plot(g["N_U_measured"].to_numpy()[order], g["model"].to_numpy()[order], "k-", lw=1.4, label="model")
            ax.set_xscale("log")
            _log_axes(ax, y=False)
            ax.set_xlabel("measured N_U")
            ax.set_ylabel("theta")
            ax.set_title("degradation curve shape theta", fontsize=9)
        else:
            ax.plot(g["measured"], g["model"], "o", ms=4)
            lo = float(min(g["measured"].min(), g["model"].min()))
            hi = float(max(g["measured"].max(), g["model"].max()))
            pad = 0.1 * (hi - lo or abs(hi) or 1.0)
            ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k-", lw=0.8)
            ax.set_xlabel(f"measured {obs}")
            ax.set_ylabel(f"model {obs}")
            ax.set_title(OBSERVABLES[obs][0], fontsize=9)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(fontsize=6.5) if ax.get_legend_handles_labels()[0] else None
    for ax in axes[k:]:
        ax.set_visible(False)
    fig.suptitle(f"measured against {rep.model.label}", fontsize=9)
    return save(fig, out_dir, stem, formats)


def _residual_figure(rep, out_dir, stem, formats):
    res = rep.residuals
    nu = res.loc[res["observable"] == "N_U"]
    th = res.loc[res["observable"] == "theta"]
    panels = []
    for c in _COND_LABEL:
        v = nu[c].to_numpy(float) if len(nu) else np.array([])
        if v.size and np.all(np.isfinite(v)) and np.ptp(v) > 0:
            panels.append(("N_U", c))
    if len(th):
        panels.append(("theta", "N_U_measured"))
    if not panels:
        return []
    ncols = min(3, len(panels))
    nrows = int(np.ceil(len(panels) / ncols))
    fig = new_figure(4.0 * ncols, 3.3 * nrows)
    axes = list(np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel()))
    cols = _pressure_colours(res["p0_kPa"])
    for ax, (obs, c) in zip(axes, panels, strict=False):
        g = nu if obs == "N_U" else th
        for p0, col in cols.items():
            s = g.loc[np.isclose(g["p0_kPa"], p0)]
            if len(s):
                ax.plot(s[c], s["error"], "o", ms=4, color=col, label=f"{p0:g} kPa")
        ax.axhline(0.0, color="k", lw=0.8)
        x = g[c].to_numpy(float)
        e = g["error"].to_numpy(float)
        logx = c in ("p0_kPa", "strain_amp_pct", "N_U_measured")
        if len(x) >= 3 and np.ptp(x) > 0:
            xx = np.log(x) if logx else x
            b = np.polyfit(xx, e, 1)
            grid = np.linspace(xx.min(), xx.max(), 20)
            ax.plot(np.exp(grid) if logx else grid, np.polyval(b, grid), "--", color="0.4", lw=1.0,
                    label="linear trend")
        if logx:
            ax.set_xscale("log")
            _log_axes(ax, y=False)
            levels = np.unique(x)
            if c != "N_U_measured" and len(levels) <= 8:
                from matplotlib.ticker import FixedLocator

                ax.xaxis.set_major_locator(FixedLocator(levels))
        ax.set_xlabel(_COND_LABEL.get(c, "measured N_U"))
        ax.set_ylabel("ln(measured / model N_U)" if obs == "N_U" else "theta measured - model")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(fontsize=6.5)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"residuals of {rep.model.label} against the conditions", fontsize=9)
    return save(fig, out_dir, stem, formats)


def _degradation_compare_figure(rep, out_dir, stem, formats, most: int = 12):
    cur = rep.curves.loc[rep.curves["observable"] == "delta_s"]
    counts = cur.groupby("test_id").size()
    ids = [i for i in dict.fromkeys(cur["test_id"]) if counts[i] >= 2]
    if not ids:
        return []
    if len(ids) > most:  # spread over the range of N_U
        nus = cur.groupby("test_id")["N_U_measured"].first().loc[ids].to_numpy()
        order = np.argsort(nus)
        ids = [ids[i] for i in order[np.linspace(0, len(ids) - 1, most).round().astype(int)]]
    ncols = min(4, len(ids))
    nrows = int(np.ceil(len(ids) / ncols))
    fig = new_figure(3.3 * ncols, 2.8 * nrows)
    axes = list(np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel()))
    for ax, tid in zip(axes, ids, strict=False):
        g = cur.loc[cur["test_id"] == tid]
        ax.plot(g["x"], g["measured"], "o", ms=3, color="tab:blue", label="measured")
        ax.plot(g["x"], g["model"], "-", color="k", lw=1.2, label="model")
        ax.set_ylim(0, 1.1)
        ax.set_title(f"{tid}: N_U = {g['N_U_measured'].iloc[0]:g}", fontsize=8)
        ax.set_xlabel("cycle N_c", fontsize=8)
        ax.set_ylabel("q_max / q_max(1)", fontsize=8)
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].legend(fontsize=6.5)
    for ax in axes[len(ids):]:
        ax.set_visible(False)
    return save(fig, out_dir, stem, formats)


def _backbone_compare_figure(rep, out_dir, stem, formats):
    cur = rep.curves.loc[rep.curves["observable"] == "q_backbone_kPa"]
    fig = new_figure(5.0, 4.0)
    ax = fig.add_subplot()
    several = len(rep.model.backbones) > 1  # a set of runs: each test has the run matched to it
    for tid, g in cur.groupby("test_id"):
        (line,) = ax.plot(g["x"], g["measured"], "o", ms=3, label=f"measured {tid}")
        if several:
            ax.plot(g["x"], g["model"], "-", color=line.get_color(), lw=1.2, label=f"model at {tid}")
    if not several:
        mb = rep.model.backbone
        e, q = mb["eps_zz_pct"].to_numpy(float), mb["q_kPa"].to_numpy(float)
        ext = is_extension(e)  # an extension run: compared (and drawn) in magnitude
        ax.plot(-e if ext else e, -q if ext else q, "k-", lw=1.4,
                label=f"{rep.model.label} (|eps_zz|, |q|)" if ext else rep.model.label)
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("q [kPa]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
    return save(fig, out_dir, stem, formats)


# --- the DEM model against measurements (liqdem compare CALIBRATION) -----------------------------------

def dem_compare_figure(res: pd.DataFrame, out_dir: str | Path, stem: str = "dem_compare", title: str = "",
                       formats=COMPARE_FORMATS) -> list[Path]:
    """The DEM model against the measurements, from the residual table of
    :func:`liqdem.calibration.residuals`: N_U against the strain amplitude per pressure (measured
    filled, model open, a model that had not liquefied as a triangle: a lower bound), the monotonic
    backbones as q against the axial strain per test (measured filled, model open; an extension's
    strain and q < 0), and every other observable as model against measured with the 1:1 line (the
    backbone's q in magnitude, so that compression and extension share log axes)."""
    nu = res.loc[res["observable"] == "N_U"]
    rest = res.loc[res["observable"] != "N_U"]
    bb = res.loc[res["observable"] == "q_backbone_kPa"]
    panels = int(len(nu) > 0) + int(len(bb) > 0) + int(len(rest) > 0)
    if not panels:
        return []
    fig = new_figure(6.0 * panels, 4.6)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    k = 0
    if len(nu):
        ax = axes[k]
        k += 1
        colours = _pressure_colours(nu["p0_kPa"])
        for p0, g in nu.groupby("p0_kPa"):
            c = colours[float(p0)]
            g = g.sort_values("strain_amp_pct")
            ax.plot(g["strain_amp_pct"], g["measured"], "o-", color=c, label=f"measured, {p0:g} kPa")
            cens = g["censored"].fillna(False).astype(bool) if "censored" in g else np.zeros(len(g), bool)
            ax.plot(g["strain_amp_pct"], g["model"], "o--", color=c, mfc="white", label=f"DEM, {p0:g} kPa")
            if "model_lo" in g and np.isfinite(g["model_lo"].to_numpy(float)).any():  # compare --intervals
                ok = np.isfinite(g["model_lo"].to_numpy(float))
                m = g.loc[ok, "model"].to_numpy(float)
                ax.errorbar(g.loc[ok, "strain_amp_pct"], m, yerr=[m - g.loc[ok, "model_lo"].to_numpy(float),
                                                                  g.loc[ok, "model_hi"].to_numpy(float) - m],
                            fmt="none", ecolor=c, capsize=3, lw=1)
            if cens.any():
                ax.plot(g.loc[cens, "strain_amp_pct"], g.loc[cens, "model"], "^", color=c, ms=9, mfc="white",
                        ls="none", label="DEM not liquefied (lower bound)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _log_axes(ax)
        ax.set_xlabel("axial strain amplitude [%]")
        ax.set_ylabel("cycles to liquefaction N_U")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    if len(bb):
        ax = axes[k]
        k += 1
        ids = list(dict.fromkeys(bb["test_id"]))
        colours = dict(zip(ids, _colours(len(ids)), strict=True))
        for tid in ids:
            g = bb.loc[bb["test_id"] == tid].sort_values("x")
            ax.plot(g["x"], g["measured"], "o-", color=colours[tid], ms=4, label=f"measured {tid}")
            ax.plot(g["x"], g["model"], "o--", color=colours[tid], ms=4, mfc="white", label=f"DEM {tid}")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlabel("axial strain eps_zz [%] (extension < 0)")
        ax.set_ylabel("deviator stress q [kPa]")
        ax.legend(fontsize=6, ncol=2 if len(ids) > 4 else 1)
        ax.grid(True, alpha=0.3)
    if len(rest):
        ax = axes[k]
        rest = rest.copy()
        signed = (rest["observable"] == "q_backbone_kPa").to_numpy()
        rest.loc[signed, ["measured", "model"]] = rest.loc[signed, ["measured", "model"]].abs()
        colours = dict(zip(dict.fromkeys(rest["observable"]), _colours(rest["observable"].nunique()), strict=True))
        for obs, g in rest.groupby("observable", sort=False):
            ax.plot(g["measured"], g["model"], "o", color=colours[obs],
                    label=f"|{obs}|" if obs == "q_backbone_kPa" and (bb["measured"] < 0).any() else obs, alpha=0.8)
        lo = float(np.nanmin(rest[["measured", "model"]].to_numpy()))
        hi = float(np.nanmax(rest[["measured", "model"]].to_numpy()))
        if lo > 0:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8, label="1:1")
        ax.set_xlabel("measured")
        ax.set_ylabel("DEM model")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=9)
    return save(fig, out_dir, stem, formats)


def csr_figure(law, dem: pd.DataFrame, residuals: pd.DataFrame, out_dir: str | Path, stem: str = "csr_n",
               title: str = "", formats=COMPARE_FORMATS) -> list[Path]:
    """``csr_n``: the cyclic stress ratio against the cycles to the criterion, on log axes: the DEM
    runs (censored ones as open triangles at their last cycle, a lower bound), the fitted law (at
    each measured density series' mean density when it has a density term), and the measurements
    by density series."""
    from .csr import DENSITY_COLUMN, GROUP_GAP, density_groups, density_of

    fig = new_figure(6.4, 4.8)
    ax = fig.add_subplot()
    by = DENSITY_COLUMN.get(law.density) if law.density else None
    series = by or ("e0" if residuals["e0"].notna().all() else None)  # the measured densities, told apart
    labels = (density_groups(residuals[series].to_numpy(dtype=float), GROUP_GAP[series]) if series
              else np.array([""] * len(residuals), dtype=object))
    groups = list(dict.fromkeys(labels))
    colours = dict(zip(groups, _colours(len(groups)), strict=True))
    n_lo = max(1.0, 0.7 * float(np.nanmin(np.concatenate([residuals["N_U"], dem["cycles_run"]]))))
    n_hi = 1.4 * float(np.nanmax(np.concatenate([residuals["N_U"], dem["cycles_run"]])))
    n_line = np.geomspace(n_lo, n_hi, 60)
    for g in groups:
        r = residuals.loc[labels == g]
        c = colours[g]
        ax.plot(r["N_U"], r["CSR"], "o", color=c, ls="none",
                label=f"measured, {series} {g}" if series else "measured")
        if by is None:
            continue
        x = float(density_of(r, law.density).mean())
        ax.plot(n_line, law.csr_at(n_line, x), "-", color=c, lw=1.2, label=f"DEM law at {law.density} {x:.3g}")
    if by is None:
        ax.plot(n_line, law.csr_at(n_line), "k-", lw=1.2, label="DEM law")
    # the DEM runs by their own density series (grey levels), censored ones at their last cycle
    dem_series = density_groups(dem["e0"].to_numpy(dtype=float), GROUP_GAP["e0"])
    greys = dict(zip(dict.fromkeys(dem_series), np.linspace(0.0, 0.55, len(set(dem_series))), strict=True))
    for g in greys:
        d = dem.loc[dem_series == g]
        ok = ~d["censored"].astype(bool)
        grey = str(greys[g])
        if ok.any():
            ax.plot(d.loc[ok, "N"], d.loc[ok, "CSR"], "s", color=grey, mfc="white", ls="none",
                    label=f"DEM runs, e0 {g}")
        if (~ok).any():
            ax.plot(d.loc[~ok, "cycles_run"], d.loc[~ok, "CSR"], "^", color=grey, mfc="white", ms=8, ls="none",
                    label=f"DEM e0 {g}: not reached (lower bound)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    _log_axes(ax)
    ax.set_xlabel("cycles to the criterion N")
    ax.set_ylabel("cyclic stress ratio CSR")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or law.equation(), fontsize=8)
    return save(fig, out_dir, stem, formats)
