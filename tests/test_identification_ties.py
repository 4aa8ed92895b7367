"""The near-tie rule of the greedy selection (``diagnose.near_ties``): it must test the
statistic the selection ranks by (``Problem.metrics()["nrmse"]``: per channel the median
over impacts, then the mean over channels), and reduce to the paired z-test where that
statistic is a mean of normal differences."""

import math

import numpy as np

from brain_motion_node.identification.diagnose import (TIE_Z, _tied, near_ties, per_impact_values,
                                                       selection_statistic, tie_share, tie_shares)
from brain_motion_node.identification.fitting import Problem
from brain_motion_node.identification.sensing_layer import CHANNELS, SensingData


def _metrics(values: np.ndarray) -> dict:
    """A sensing test-metrics dict (the shape of ``Problem.metrics``) of per-impact,
    per-channel nrmse ``values`` (impacts, 6)."""
    per = [{"impact": f"i{j}", "channels": {ch: {"nrmse": float(v)} for ch, v in zip(CHANNELS, row)},
            "nrmse": float(np.mean(row))} for j, row in enumerate(values)]
    return {"nrmse": float(np.mean(np.median(values, axis=0))), "per_impact": per}


def _old_rule(tests: list[dict], z: float = TIE_Z) -> list[int]:
    """The rule before this change (kept here to show the difference): paired z-test on
    the per-impact mean over channels, ``mean(d) <= z sd(d) / sqrt(n)``."""
    best = np.array([p["nrmse"] for p in tests[0]["per_impact"]])
    out = [0]
    for i, t in enumerate(tests[1:], start=1):
        d = np.array([p["nrmse"] for p in t["per_impact"]]) - best
        if d.mean() <= z * d.std(ddof=1) / math.sqrt(d.size):
            out.append(i)
    return out


def test_the_statistic_is_the_selections_test_nrmse():
    """selection_statistic of per_impact_values reproduces Problem.metrics' nrmse (sensing:
    mean over channels of the per-channel medians over impacts), on a real Problem."""
    rng = np.random.default_rng(3)
    M, N = 11, 80
    est = rng.normal(size=(M, N, 12))
    ref = np.concatenate([est[..., 0:3], est[..., 6:9]], axis=-1) * rng.uniform(0.5, 2.0, (M, 1, 6))
    ref += rng.normal(0, 0.3, ref.shape)
    prob = Problem("sensing", [SensingData(1e-3, [f"i{j}" for j in range(M)], np.full(M, N), est, ref)])
    for params in ({}, {"phiz_rad": 0.1}):
        m = prob.metrics(params)
        v = per_impact_values(m)
        assert v.shape == (M, 6)
        assert math.isclose(float(selection_statistic(v)), m["nrmse"], rel_tol=1e-12)
    brain = {"nrmse": 0.2, "per_impact": [{"nrmse": x} for x in (0.3, 0.1, 0.2)]}
    assert per_impact_values(brain).shape == (3, 1)
    assert float(selection_statistic(per_impact_values(brain))) == 0.2  # the median over impacts


def test_ties_follow_the_median_statistic_where_the_old_mean_rule_disagrees():
    """Per-impact values built so that the median-based statistic and the per-impact mean
    disagree; the new rule follows the statistic the options were ranked by, the old one
    (paired z on per-impact means) gives the opposite answer in both cases."""
    rng = np.random.default_rng(1)
    n = 33
    # A: the best (by the statistic) is better on 28 of 33 impacts by 0.015 in every
    # channel but much worse on 5 outliers: its medians are clearly lower (separable), its
    # per-impact mean is higher (old rule: "tied")
    best = 0.10 + rng.normal(0, 0.003, (n, 6))
    opt = best + 0.015 + rng.normal(0, 0.002, (n, 6))
    best[:5] = 0.6
    opt[:5] = 0.2
    a = [_metrics(best), _metrics(opt)]
    assert a[0]["nrmse"] < a[1]["nrmse"]
    assert near_ties(a) == [0]
    assert _old_rule(a) == [0, 1]
    assert tie_shares(a)[1] == tie_share(per_impact_values(a[0]), per_impact_values(a[1]))
    # B: the option is worse only on the impacts above the median of every channel: the
    # medians are the same (not separable), the mean differs by 5 standard errors (old
    # rule: "separable")
    best = 0.10 + rng.normal(0, 0.01, (n, 6))
    opt = np.where(best > np.median(best, axis=0), best + 0.05, best)
    b = [_metrics(best), _metrics(opt)]
    assert math.isclose(b[0]["nrmse"], b[1]["nrmse"])
    assert near_ties(b) == [0, 1]
    assert _old_rule(b) == [0]
    # plain greedy: never tied
    assert _tied([None, 1.0], None) == [0]


def test_bootstrap_rule_is_the_z_rule_for_a_mean_of_normal_differences():
    """Analytic limit: for statistic = mean and d_i normal, the bootstrap share of d* <= 0
    is Phi(-t), t = mean(d) / (sd(d) / sqrt(n)), so 'tied' is the paired z-test
    mean(d) <= TIE_Z sd / sqrt(n). Checked at n = 1000 over t in 0.5 .. 3 (share within its
    Monte-Carlo error), and the decision on both sides of TIE_Z."""
    def mean_stat(x):
        return x.mean(axis=(-2, -1))
    n = 1000
    e = np.random.default_rng(7).normal(size=(n, 1))
    e = (e - e.mean()) / e.std()
    zero = np.zeros((n, 1))
    for t in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        d = e + t / math.sqrt(n)  # mean t / sqrt(n), sd 1: exactly t standard errors
        share = tie_share(zero, d, mean_stat, draws=2000)
        want = 0.5 * math.erfc(t / math.sqrt(2.0))
        assert abs(share - want) < 4 * math.sqrt(want * (1 - want) / 2000) + 0.003, (t, share, want)
    best = _metrics(np.zeros((n, 6)))
    for t, tied in ((1.6, True), (2.4, False)):
        opt = _metrics(np.repeat(e + t / math.sqrt(n), 6, axis=1))
        assert (near_ties([best, opt], statistic=mean_stat) == [0, 1]) is tied, t
        assert (_old_rule([best, opt]) == [0, 1]) is tied, t


def test_bootstrap_of_the_median_statistic_has_the_analytic_spread():
    """Known value: the median of n normal(0, s) values has sd s sqrt(pi / (2 n)); the
    statistic's difference over 6 independent channels of two independent options then has
    sd s sqrt(pi / (6 n)). With the observed difference set to t = 1.5 of those sd, the
    share of d* <= 0 implies t_hat = -Phi^-1(share). The bootstrap's sd of a median is itself
    noisy (relative error of order n^-1/4: +/- 20 % per replicate at n = 601, measured), so
    the mean of t_hat / t over 8 replicates is checked (within 0.12, 3 of its sd)."""
    from scipy.stats import norm
    n, t = 601, 1.5
    sd = math.sqrt(math.pi / (6 * n))
    ratios = []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        b = rng.normal(0, 1, (n, 6))
        o = rng.normal(0, 1, (n, 6))
        o += np.median(b, axis=0) - np.median(o, axis=0) + t * sd  # observed difference: t sd
        assert math.isclose(float(selection_statistic(o) - selection_statistic(b)), t * sd)
        ratios.append(-norm.ppf(tie_share(b, o, draws=1000)) / t)
    assert abs(np.mean(ratios) - 1.0) < 0.12, ratios
