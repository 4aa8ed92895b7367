"""The held-out check of the reported set (method step 8b of docs/identification.md).

After the K-fold selection, every model built from the effects the folds chose (the
*pool*: the effects of any fold's final model and of the main split's; every subset of
at most ``MAX_EFFECTS``, the empty one = the baseline) is fitted on the train impacts of
every fold and predicts that fold's test impacts. Pooled over the folds this is a
cross-validated prediction of *every* impact by every model - K times the test impacts
of one fold, so more power than any one of them - scored by the selection's own
statistic (:func:`.diagnose.selection_statistic`).

The decision (:func:`decide`), with the two rules the selection already uses:

- *better*: model T is better than model S when it lowers the pooled held-out statistic
  by at least ``SELECT_MIN_DROP`` (relevance) **and** the paired bootstrap by impact
  separates them (:func:`.diagnose.tie_share` < Phi(-``TIE_Z``): confidence);
- *adequate*: a model the best model (lowest held-out statistic) is not better than;
- the **reported model** is the smallest adequate model (fewest effects; among several of
  that size the lowest statistic): the parsimony of the one-standard-error rule of
  cross-validation (Breiman et al. 1984; Hastie, Tibshirani & Friedman, ESL 7.10), with
  the selection's relevance bar and tie rule in place of one standard error. It does not
  depend on the order in which a greedy path met the effects;
- **swaps**: an effect e of the reported model R and an effect c of the pool outside it
  are an *ambiguous group* ("e or c") when the bootstrap cannot separate R from
  R - e + c (the same tie rule): the held-out impacts cannot say which of the two;
- the **fold rule** stays: an effect of R outside any group is reported only if it is in
  at least ``STABILITY_MIN_FREQ`` of the folds' final models; a group only if that share of
  the folds' final models holds one of its effects. Effects the folds hold but R does not
  need are dropped (``dropped``); grouped effects are not added to the reported model.

Discovered terms are not part of the check (they keep the fold rule alone).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .candidates import BRAIN_BASE, candidates_for, public_name
from .diagnose import (MAX_EFFECTS, SELECT_MIN_DROP, STABILITY_MIN_FREQ, TIE_Z, per_impact_values,
                       selection_statistic, tie_share)
from .fitting import fit_model

__all__ = ["model_family", "cv_fold", "decide", "heldout_check"]


def model_family(pool: list[str], max_effects: int = MAX_EFFECTS) -> list[tuple]:
    """Every subset of ``pool`` with at most ``max_effects`` effects (sorted tuples; the
    empty one first), smallest first."""
    pool = sorted(set(pool))
    return [c for k in range(0, min(max_effects, len(pool)) + 1) for c in itertools.combinations(pool, k)]


def _free(layer: str, effects) -> list[tuple]:
    by = {c.name: c for c in candidates_for(layer)}
    free = [(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE] if layer == "brain" else []
    return free + [(p.name, p.lo, p.hi) for e in effects for p in by[e].params]


def cv_fold(args) -> dict:
    """One fold of the check (top-level for the process pool): every model of ``family``
    (tuples of internal names) on the fold's train problem, scored on its test problem. A
    model the fold's greedy path already fitted jointly (``fits``, :attr:`.diagnose.
    Selection.fits`) is taken as fitted there; the others are fitted from the fold's
    baseline with each effect's first-round values on this fold (the effect fitted alone on
    the baseline) and from the largest path fit inside the model completed by those values
    (the best start, screened in one batch, is refined). Returns {model: {"values":
    (impacts, channels), "test_nrmse", "path_fit": bool}}."""
    layer, trp, tep, base_params, first_round, fits, family = args
    by = {c.name: c for c in candidates_for(layer)}
    out = {}
    for model in family:
        if not model:
            params = dict(base_params)
        elif model in fits:
            params = dict(fits[model])
        else:
            own = {}
            for e in model:
                own.update({p.name: first_round[e][p.name] for p in by[e].params if p.name in first_round.get(e, {})})
            starts = [{**base_params, **own}]
            inside = [k for k in fits if set(k) < set(model)]
            if inside:
                starts.append({**own, **fits[max(inside, key=lambda k: (len(k), k))]})
            params = fit_model(trp, _free(layer, model), {}, starts, keep=1).params
        m = tep.metrics(params)
        out[model] = {"values": per_impact_values(m), "test_nrmse": m["nrmse"], "path_fit": bool(model in fits)}
    return out


def _alpha(z: float) -> float:
    return 0.5 * math.erfc(z / math.sqrt(2.0))  # Phi(-z)


def decide(values: dict, fold_effects: list[list[str]], min_freq: float = STABILITY_MIN_FREQ,
           z: float = TIE_Z, min_drop: float = SELECT_MIN_DROP, draws: int | None = None,
           seed: int | None = None) -> dict:
    """The decision of the check on pooled held-out values.

    ``values``: {model (tuple of effect names): (impacts, channels) per-impact held-out
    values, every model on the same impacts in the same order}; ``fold_effects``: the
    effects of each fold's final model (the fold rule). Returns the ``heldout_check``
    block: ``models`` (every model's statistic, drop to the best, bootstrap share, adequate),
    ``best``, ``reported_model``, ``moves`` (remove / add / swap from it), ``groups``,
    ``effects`` (reported, outside groups), ``ambiguous`` (the groups that pass the fold
    rule, in the format of :func:`.diagnose.ambiguous_groups`), ``dropped`` and
    ``not_in_enough_folds``."""
    alpha = _alpha(z)
    keys = sorted(values, key=lambda k: (len(k), k))
    stat = {k: float(selection_statistic(values[k])) for k in keys}
    best = min(keys, key=lambda k: (stat[k], len(k), k))

    def share(lo, hi):  # bootstrap share of draws where hi is no worse than lo
        return tie_share(values[lo], values[hi], draws=draws, seed=seed)

    def better(t, s) -> tuple[bool, float, float | None]:
        rel = 1.0 - stat[t] / stat[s] if stat[s] > 0 else 0.0
        sh = share(t, s)
        return bool(rel >= min_drop and sh is not None and sh < alpha), rel, sh

    rows, adequate = [], []
    for k in keys:
        b, rel, sh = better(best, k) if k != best else (False, 0.0, None)
        if not b:
            adequate.append(k)
        rows.append({"effects": list(k), "heldout_nrmse": stat[k], "best_lower_by": rel,
                     "bootstrap_share_vs_best": sh, "adequate": not b})
    kmin = min(len(k) for k in adequate)
    reported = min((k for k in adequate if len(k) == kmin), key=lambda k: (stat[k], k))
    pool = sorted({e for k in keys for e in k})
    R = set(reported)

    def tied(a, b):
        lo, hi = (a, b) if stat[a] <= stat[b] else (b, a)
        sh = share(lo, hi)
        return sh is not None and sh >= alpha, sh

    moves, groups = [], []
    for e in sorted(R):
        rem = tuple(sorted(R - {e}))
        if rem in values:
            b, rel, sh = better(reported, rem)
            moves.append({"move": "remove", "effect": e, "effects": list(rem), "heldout_nrmse": stat[rem],
                          "reported_lower_by": rel, "bootstrap_share": sh, "needed": b})
        alts = []
        for c in pool:
            if c in R:
                continue
            sw = tuple(sorted((R - {e}) | {c}))
            if sw not in values:
                continue
            t, sh = tied(reported, sw)
            moves.append({"move": "swap", "effect": e, "for": c, "effects": list(sw), "heldout_nrmse": stat[sw],
                          "bootstrap_share": sh, "tied": t})
            if t:
                alts.append(c)
        if alts:
            groups.append([e] + alts)
    for c in pool:
        if c in R:
            continue
        add = tuple(sorted(R | {c}))
        if add in values:
            b, rel, sh = better(add, reported)
            moves.append({"move": "add", "effect": c, "effects": list(add), "heldout_nrmse": stat[add],
                          "lower_by": rel, "bootstrap_share": sh, "better": b})
    K = len(fold_effects)
    freq = {e: (sum(e in fe for fe in fold_effects) / K if K else 0.0) for e in pool}
    grouped = {e for g in groups for e in g}
    effects, ambiguous, not_enough = [], [], []
    for e in sorted(R - grouped):
        (effects if freq[e] >= min_freq else not_enough).append(e)
    for g in groups:
        cover = (sum(any(e in fe for e in g) for fe in fold_effects) / K) if K else 0.0
        entry = {"effects": sorted(g), "folds_with_one": cover, "frequency": {e: freq[e] for e in sorted(g)},
                 "heldout_nrmse": {e: stat[tuple(sorted((R - {g[0]}) | {e}))] for e in g},
                 "note": "the held-out impacts cannot separate the reported model from the same model with "
                         "one of these in place of the other (swap tied): one of them, not which"}
        if cover >= min_freq:
            ambiguous.append(entry)
        else:
            not_enough.append(" or ".join(sorted(g)))
    dropped = [e for e in pool if freq[e] >= min_freq and e not in R and e not in grouped]
    return {"pool": pool, "models": rows, "best": list(best), "reported_model": list(reported),
            "moves": moves, "groups": [sorted(g) for g in groups], "effects": effects, "ambiguous": ambiguous,
            "dropped": dropped, "not_in_enough_folds": not_enough, "frequency": freq,
            "rule": {"min_relative_drop": min_drop, "tie_z": z, "tie_alpha": alpha, "min_frequency": min_freq}}


def heldout_check(stab: dict, layer: str, main_chosen: list[str], workers: int = 1, progress=None,
                  extra=()) -> dict | None:
    """Run the check on the folds of :func:`.diagnose.fold_stability` (``stab`` with its
    ``_runs``): the pool, every fold's fits (:func:`cv_fold`, in ``workers`` processes),
    the pooled values and :func:`decide`. Effect names in the result are public. None
    without folds. ``extra``: internal names added to the pool (for measurements; the
    diagnosis passes none)."""
    log = progress or (lambda s: None)
    runs = stab.get("_runs") or []
    if len(runs) < 2:
        return None
    pool = sorted({e for r in runs for e in r["chosen"]} | set(main_chosen) | set(extra))
    family = model_family(pool)
    jobs = [(layer, r["_train"], r["_test"], r["baseline_params"], r["first_round_params"], r.get("fits", {}),
             family) for r in runs]
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("fork")) as ex:
            per_fold = list(ex.map(cv_fold, jobs))
    else:
        per_fold = [cv_fold(j) for j in jobs]
    pub = {c.name: public_name(c) for c in candidates_for(layer)}
    values = {tuple(sorted(pub[e] for e in m)): np.concatenate([pf[m]["values"] for pf in per_fold])
              for m in family}
    out = decide(values, [r["effects"] for r in runs])
    out["per_fold"] = [{" + ".join(sorted(pub[e] for e in m)) or "baseline":
                        {"test_nrmse": pf[m]["test_nrmse"], "path_fit": pf[m]["path_fit"]} for m in family}
                       for pf in per_fold]
    out["impacts"] = int(next(iter(values.values())).shape[0])
    log(f"held-out check ({out['impacts']} impacts, {len(family)} models): reported model "
        f"{'+'.join(out['reported_model']) or 'baseline'}; groups {out['groups'] or 'none'}")
    return out
