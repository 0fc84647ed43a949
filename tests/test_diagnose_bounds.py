"""The DEM-level diagnosis on a model whose runs are replaced by a closed-form stand-in (no DEM):
observables whose model value is a cycle cap are left out of the score test, and a diagnosis that
cannot reach significance on so few observables says so."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from liqdem import effects as fx
from liqdem.calibration.diagnose import diagnose_dem
from liqdem.config import Config

E0 = 6e8


class StandIn:
    """An evaluator whose 'runs' are ln N = 3 - 0.8 ln(E/E0) + 2 alpha ln(p/100) + 0.3 (1 - e) cos(i)
    + offset_i, a cap of 100 cycles (censored) on the tests in ``capped``."""

    def __init__(self, pressures, capped=(), capped_with_hertz=()):
        self.base = Config().to_dict()
        self.p = np.asarray(pressures, float)
        self.capped = set(capped)
        self.capped_with_hertz = set(capped_with_hertz)  # capped only where the dose of hertz is on
        self.offset = 0.2 * np.sin(np.arange(len(self.p)) * 1.7)

    def ln_n(self, values: dict) -> np.ndarray:
        alpha = values.get("hertz.alpha", 0.0)
        e = values.get("restitution.restitution", 1.0)
        i = np.arange(len(self.p))
        return 3.0 - 0.8 * math.log(values["E"] / E0) + 2.0 * alpha * np.log(self.p / 100.0) \
            + 0.3 * (1.0 - e) * np.cos(i) + self.offset

    def observe_many(self, points):
        out = []
        for values, _ in points:
            rows = []
            for i, v in enumerate(self.ln_n(values)):
                cap = i in self.capped or (i in self.capped_with_hertz and "hertz.alpha" in values)
                rows.append({"test_id": f"t{i}", "observable": "N_U", "x": 0.0, "model": 100.0 if cap else math.exp(v),
                             "censored": cap, "spread": math.nan})
            out.append(pd.DataFrame(rows))
        return out


def _measured(ev: StandIn, alpha: float, capped_measured: float = 5.0) -> pd.DataFrame:
    ln = ev.ln_n({"E": E0, "hertz.alpha": alpha}) + 0.01 * np.cos(np.arange(len(ev.p)) * 2.3)
    n = np.exp(ln)
    for i in ev.capped:
        n[i] = capped_measured  # the model is stuck at its cap far above what was measured
    return pd.DataFrame({"test_id": [f"t{i}" for i in range(len(n))], "observable": "N_U", "x": 0.0, "measured": n})


CANDIDATES = [fx.get("hertz"), fx.get("restitution")]


def test_capped_observables_are_left_out_and_the_effect_is_found():
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = StandIn(pressures, capped={2, 6, 10})
    d = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], CANDIDATES, dose_fraction=0.5, alpha=0.01)
    assert d.baseline["tested"] == len(pressures) - 3
    assert d.baseline["bounds"] == ["t10", "t2", "t6"]
    first = d.table.iloc[0]
    assert first["effect"] == "hertz" and bool(first["significant"]) and bool(first["physical"])
    assert abs(first["suggested"] - 0.3) < 0.05  # linear in alpha: the fit recovers it
    text = " ".join(d.explanation)
    assert "Left out of the test: 3 observables" in text and "Missing: hertz" in text


def test_too_few_observables_cannot_be_significant_and_it_says_so():
    ev = StandIn([50.0, 100.0, 200.0, 300.0, 150.0])
    d = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], CANDIDATES, dose_fraction=0.5, alpha=0.01)
    assert d.baseline["tested"] == 5 and d.baseline["best_p"] > d.threshold
    assert not d.table["significant"].any()
    assert "cannot show any candidate significant" in " ".join(d.explanation)


def test_a_test_capped_only_at_a_dose_is_left_out_too():
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = StandIn(pressures, capped_with_hertz={5})
    d = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], CANDIDATES, dose_fraction=0.5, alpha=0.01)
    assert d.baseline["bounds"] == ["t5"] and d.baseline["tested"] == len(pressures) - 1
    assert "over the 23 tested" in d.explanation[0]


class TwoEffects(StandIn):
    """The stand-in with a second effect, K0 fabric: ln N gains 2 (1 - k0) g_i, g = ln(p/100) (the
    direction of hertz: the two cannot be told apart) or a direction of its own."""

    def __init__(self, pressures, same_direction: bool):
        super().__init__(pressures)
        i = np.arange(len(self.p))
        self.g = np.log(self.p / 100.0) if same_direction else 0.5 * np.cos(2.1 * i)

    def ln_n(self, values: dict) -> np.ndarray:
        return super().ln_n(values) + 2.0 * (1.0 - values.get("k0-fabric.k0", 1.0)) * self.g


@pytest.mark.parametrize("apart, words", [(0.0, "act in one direction at these measurements"),
                                           (0.003, "are not told apart by these measurements"),
                                           (0.01, "the measurements favour hertz")])
def test_two_candidates_of_one_direction_are_said_not_told_apart(apart, words):
    # the fabric's direction that of hertz (exactly: neither testable after the other; nearly, within the
    # measured scatter: neither explains more; a little apart: the data made with hertz favour it)
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = TwoEffects(pressures, same_direction=True)
    ev.g = ev.g + apart * np.cos(3.3 * np.arange(len(pressures)))
    d = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], [fx.get("hertz"), fx.get("k0-fabric")],
                     dose_fraction=0.5, alpha=0.01)
    assert d.table["significant"].all() and d.table["physical"].all()
    assert d.table.iloc[0]["effect"] == "hertz" and d.baseline["rival"] == "k0-fabric"
    text = " ".join(d.explanation)
    assert words in text, text


def test_two_candidates_of_their_own_directions_are_told_apart():
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = TwoEffects(pressures, same_direction=False)
    # measured with hertz and a little of the fabric: both significant, each beyond the other
    ln = ev.ln_n({"E": E0, "hertz.alpha": 0.3, "k0-fabric.k0": 0.5}) + 0.01 * np.cos(np.arange(len(pressures)) * 2.3)
    measured = pd.DataFrame({"test_id": [f"t{i}" for i in range(len(ln))], "observable": "N_U", "x": 0.0,
                             "measured": np.exp(ln)})
    d = diagnose_dem(ev, measured, {"E": E0}, ["E"], [fx.get("hertz"), fx.get("k0-fabric")],
                     dose_fraction=0.5, alpha=0.05)
    assert d.table["significant"].all(), d.table
    first, rival = d.table.iloc[0]["effect"], d.baseline["rival"]
    assert {first, rival} == {"hertz", "k0-fabric"}
    # each explains what the other cannot: after the other, its residual share is nearly all of what is left
    assert d.baseline["p_first_after_rival"] < 1e-6 and d.baseline["p_rival_after_first"] < 1e-6
    assert f"{first} and {rival}, the next significant candidate, each explain what the other cannot" in \
        " ".join(d.explanation)


def test_cluster_lm_counts_a_specimen_once_however_many_observables_it_has():
    from scipy.stats import ttest_1samp

    from liqdem.analysis.equations import cluster_lm, lm_scores

    rng = np.random.default_rng(3)
    n = 12
    X = np.column_stack([np.ones(n), rng.normal(size=n)])
    z = rng.normal(size=n)
    y = 0.8 * z + rng.normal(size=n)
    one = lm_scores(y, X, {"c": z}, groups=np.arange(n)).iloc[0]
    # each row repeated three times inside its own group: the same evidence, the same statistic,
    # where the test of independent rows triples it
    Y, XX, Z = np.repeat(y, 3), np.repeat(X, 3, axis=0), np.repeat(z, 3)
    three = lm_scores(Y, XX, {"c": Z}, groups=np.repeat(np.arange(n), 3)).iloc[0]
    assert three["lm"] == pytest.approx(one["lm"], rel=1e-9)
    plain = lm_scores(y, X, {"c": z}).iloc[0]["lm"], lm_scores(Y, XX, {"c": Z}).iloc[0]["lm"]
    assert plain[1] == pytest.approx(3 * plain[0], rel=1e-9)
    # one parameter: the one-sample t-test of the groups' scores (scipy's), T^2 = t^2 and its p
    zp = z - X @ np.linalg.lstsq(X, z, rcond=None)[0]
    e = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
    t2, p, q, _ = cluster_lm(e, zp, np.arange(n))
    t = ttest_1samp(zp * e, 0.0)
    assert t2 == pytest.approx(t.statistic**2) and p == pytest.approx(t.pvalue) and q == 1
    assert one["p_value"] == pytest.approx(p)


def test_cluster_lm_holds_its_size_under_the_null():
    # 16 groups of 4 rows sharing a group error, no effect: rejections at 5 % near 5 % (the test that
    # takes the rows as independent rejects far more often)
    from liqdem.analysis.equations import cluster_lm

    rng = np.random.default_rng(11)
    G, m, draws = 16, 4, 4000
    groups = np.repeat(np.arange(G), m)
    z = np.repeat(rng.normal(size=G), m) + 0.3 * rng.normal(size=G * m)
    rejected = 0
    for _ in range(draws):
        e = np.repeat(rng.normal(size=G), m) + 0.5 * rng.normal(size=G * m)
        rejected += cluster_lm(e - e.mean(), z - z.mean(), groups)[1] < 0.05
    assert 0.03 < rejected / draws < 0.07, rejected / draws


def test_a_robust_diagnosis_tests_the_measured_tests_as_specimens():
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = StandIn(pressures)
    plain = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], CANDIDATES, dose_fraction=0.5, alpha=0.01)
    robust = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], CANDIDATES, dose_fraction=0.5, alpha=0.01,
                          robust=True)
    a, b = (d.table.set_index("effect").loc["hertz"] for d in (plain, robust))
    assert a["explained"] == pytest.approx(b["explained"])  # the same fit, another test of it
    assert b["p_value"] > a["p_value"]  # F with 23 degrees of freedom, not chi-square
    assert "cluster-robust" in " ".join(robust.explanation) and robust.baseline["robust"]


def test_a_rival_that_explains_the_first_and_more_is_named_first(monkeypatch):
    # the pairwise tests (stubbed) say k0-fabric explains what hertz does and more: it moves to rank 1
    import liqdem.calibration.diagnose as D

    monkeypatch.setattr(D, "_rival", lambda table, *a, **k: {"first": "hertz", "rival": "k0-fabric",
                                                             "p_first_after_rival": 0.5,
                                                             "p_rival_after_first": 1e-4})
    pressures = np.tile([50.0, 100.0, 200.0, 300.0], 6)
    ev = TwoEffects(pressures, same_direction=True)
    ev.g = ev.g + 0.003 * np.cos(3.3 * np.arange(len(pressures)))
    d = diagnose_dem(ev, _measured(ev, 0.3), {"E": E0}, ["E"], [fx.get("hertz"), fx.get("k0-fabric")],
                     dose_fraction=0.5, alpha=0.01)
    assert list(d.table["effect"][:2]) == ["k0-fabric", "hertz"] and list(d.table["rank"][:2]) == [1, 2]
    text = " ".join(d.explanation)
    assert "Missing: k0-fabric" in text and "k0-fabric is named before hertz" in text, text
