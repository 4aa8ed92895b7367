"""The held-out check of the reported set (``identification.heldout.decide``), on built
per-impact held-out values: the smallest model the best one is not better than (10 % and
the paired bootstrap), swaps the bootstrap cannot separate reported as ambiguous groups,
and the fold rule. Where relevant, the rule before it (the fold rule alone, by the
frequency of each effect in the folds' final models) is shown to give the other answer."""

import numpy as np

from brain_motion_node.identification.heldout import decide, model_family

MIS, GAIN, BAND, GRAV = "sensor_misalignment", "sensor_gain", "sensor_bandwidth_zero_phase", "gravity_preload"


def _values(levels: dict, n: int = 60, spread: float = 0.3, own: float = 0.0, seed: int = 0) -> dict:
    """Per-impact held-out values (impacts, 6) of every model of ``levels`` (tuple of
    effects -> level): an impact's difficulty shared by every model (paired), times the
    model's level, plus model-specific noise of relative size ``own`` (0: the models
    differ by their levels only)."""
    rng = np.random.default_rng(seed)
    common = np.exp(rng.normal(0.0, spread, (n, 6)))
    return {tuple(sorted(k)): lv * common * np.exp(rng.normal(0.0, own, (n, 6))) for k, lv in levels.items()}


def _family(pool, fn) -> dict:
    return {m: fn(set(m)) for m in model_family(pool)}


def _old_rule(fold_effects, min_freq=0.8):
    """The fold rule alone (before the check): effects in >= 80 % of the folds' final models."""
    pool = sorted({e for fe in fold_effects for e in fe})
    return [e for e in pool if sum(e in fe for fe in fold_effects) / len(fold_effects) >= min_freq]


def _level(s: set) -> float:
    """The real pairs' pattern: misalignment needed; gain and band limit each lower the
    error by ~25 % after it and by about the same (gain 1 % lower); both together 5 % below gain alone
    (below the 10 % bar); gravity_preload nothing."""
    lv = 0.20
    if MIS in s:
        lv = 0.14
        if GAIN in s and BAND in s:
            lv = 0.100
        elif GAIN in s:
            lv = 0.104
        elif BAND in s:
            lv = 0.105
    elif GAIN in s or BAND in s:
        lv = 0.17
    return lv * (1.003 if GRAV in s else 1.0)


FOLDS_HALF = [[MIS, BAND], [MIS, BAND, GRAV], [MIS, GAIN, GRAV], [MIS, BAND, GRAV], [MIS, BAND]]


def test_family_is_every_subset_up_to_three():
    fam = model_family([GAIN, MIS, BAND, GRAV])
    assert fam[0] == () and len(fam) == 1 + 4 + 6 + 4
    assert all(list(m) == sorted(m) for m in fam)


def test_a_tied_swap_is_an_ambiguous_group_where_the_fold_rule_alone_picks_one():
    """Gain and band limit are exchangeable on held-out impacts (model noise 3 % per impact:
    the bootstrap cannot separate them); the folds chose the band limit in 4 of 5. The fold
    rule alone reports misalignment + band limit; the check: misalignment, and "band limit
    or gain" (one of them in 5 of 5 folds)."""
    vals = _values({m: _level(set(m)) for m in model_family([MIS, GAIN, BAND, GRAV])}, own=0.03, seed=0)
    assert _old_rule(FOLDS_HALF) == [BAND, MIS]
    r = decide(vals, FOLDS_HALF)
    assert r["reported_model"] == [GAIN, MIS]  # parsimony: not the 3-effect best
    assert len(r["best"]) == 3
    assert r["effects"] == [MIS]
    assert [g["effects"] for g in r["ambiguous"]] == [[BAND, GAIN]]
    assert r["ambiguous"][0]["folds_with_one"] == 1.0
    swaps = [m for m in r["moves"] if m["move"] == "swap" and {m["effect"], m["for"]} == {GAIN, BAND}]
    assert swaps and swaps[0]["tied"] and swaps[0]["bootstrap_share"] >= 0.023
    # the effect added to the reported model lowers the statistic by < 10 %: not added
    add = [m for m in r["moves"] if m["move"] == "add" and m["effect"] in (GAIN, BAND)]
    assert add and not add[0]["better"] and add[0]["lower_by"] < 0.10
    assert r["dropped"] == []  # the band limit (4 of 5 folds) is in the group, not dropped


def test_a_separable_swap_gives_one_effect():
    """The same folds, but the band limit lowers the held-out error clearly more than the
    gain (0.090 against 0.105, a 14 % difference, every impact paired): misalignment + band
    limit, no group - the check does not turn a separable truth ambiguous."""
    def lv(s):
        v = _level(s)
        if MIS in s and BAND in s:
            v = 0.090 if GAIN not in s else 0.088
        return v
    vals = _values({m: lv(set(m)) for m in model_family([MIS, GAIN, BAND, GRAV])}, own=0.03, seed=2)
    r = decide(vals, FOLDS_HALF)
    assert r["reported_model"] == [BAND, MIS]
    assert r["effects"] == [BAND, MIS] and r["ambiguous"] == [] and r["groups"] == []
    sw = [m for m in r["moves"] if m["move"] == "swap" and m["effect"] == BAND and m["for"] == GAIN]
    assert sw and not sw[0]["tied"]
    rem = [m for m in r["moves"] if m["move"] == "remove"]
    assert rem and all(m["needed"] for m in rem)


def test_an_effect_the_folds_hold_but_the_held_out_data_do_not_need_is_dropped():
    """gravity_preload in 5 of 5 folds' final models, but it changes the held-out error by
    0.3 %: the smallest adequate model leaves it out, and the check says so (``dropped``);
    the fold rule alone reports it."""
    folds = [fe + [GRAV] if GRAV not in fe else fe for fe in FOLDS_HALF]
    vals = _values({m: (0.09 if (MIS in m and BAND in m) else _level(set(m))) * (1.003 if GRAV in m else 1.0)
                    for m in model_family([MIS, GAIN, BAND, GRAV])}, own=0.03, seed=3)
    assert GRAV in _old_rule(folds)
    r = decide(vals, folds)
    assert GRAV not in r["effects"] and r["dropped"] == [GRAV]


def test_nothing_on_a_null_case():
    """No model lowers the held-out error by 10 %: the baseline is the reported model."""
    vals = _values({m: 0.1 * (1.0 - 0.02 * len(m)) for m in model_family([MIS, GAIN])}, own=0.05, seed=4)
    r = decide(vals, [[MIS], [], [], [GAIN], []])
    assert r["reported_model"] == [] and r["effects"] == [] and r["ambiguous"] == []


def test_the_fold_rule_is_kept():
    """An effect the held-out check needs but that only 2 of 5 folds chose is not reported
    (``not_in_enough_folds``); with 4 of 5 it is."""
    vals = _values({m: (0.1 if MIS in m else 0.2) for m in model_family([MIS])}, own=0.03, seed=5)
    r = decide(vals, [[MIS], [MIS], [], [], []])
    assert r["reported_model"] == [MIS] and r["effects"] == [] and r["not_in_enough_folds"] == [MIS]
    r = decide(vals, [[MIS], [MIS], [MIS], [MIS], []])
    assert r["effects"] == [MIS]


def test_tied_within_noise_is_adequate_even_beyond_ten_percent():
    """A model 18 % lower than the baseline on held-out impacts, but with per-impact noise
    the bootstrap cannot separate (20 impacts, model noise of the size of the values) does
    not make the baseline inadequate: the relevance bar needs confidence too. The same
    levels with 3 % noise: the effect is needed."""
    vals = _values({(): 0.2, (MIS,): 0.176}, n=20, own=1.0, seed=3)
    r = decide(vals, [[MIS]] * 5)
    row = {tuple(x["effects"]): x for x in r["models"]}
    assert row[()]["best_lower_by"] >= 0.10 and row[()]["bootstrap_share_vs_best"] >= 0.023
    assert r["best"] == [MIS] and r["reported_model"] == []
    r = decide(_values({(): 0.2, (MIS,): 0.176}, n=20, own=0.03, seed=3), [[MIS]] * 5)
    assert r["reported_model"] == [MIS] and r["effects"] == [MIS]
