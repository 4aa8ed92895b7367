"""``diagnose``: split, fit the baseline, analyse the residual, try the candidates, select,
check the selection on K folds, compare with the noise floor.

1. Impacts are split by impact (:func:`.dataset.split_impacts`), never by sample.
2. The baseline is fitted on train (brain: k, c, d_x, d_z; sensing: nothing to fit).
3. The test residual is analysed (:mod:`.residual`).
4. Every candidate of the layer (:mod:`.candidates`) is fitted on train jointly with the
   baseline's free parameters (best of several starts; first the effect alone, then all),
   and scored on test.
5. Greedy forward selection: an effect is added to the current model only if it lowers
   the test nrmse by at least ``SELECT_MIN_DROP`` (relative) AND lowers the train AIC by
   at least ``SELECT_MIN_DAIC``; the best such effect is taken, up to ``MAX_EFFECTS``.
   Steps 2, 4 and 5 are one function, :func:`select_effects` (the unit that is repeated).
6. The noise floor of the test impacts (:func:`.noise_floor.noise_floor`), with the input
   noise propagated through the list's model.
7. Open-ended discovery (:func:`.discovery.discover`) when the list's model stays above
   that floor by more than its uncertainty (the floor is the target): library terms found
   by sparse regression, added and refitted; list effects they make redundant are pruned
   (mimics). :func:`select_with_discovery` is steps 2, 4, 5 and 7 as one unit.
8. Stability (:func:`fold_stability`): the whole selection (the list's and, when the main
   split ran it, discovery: ``fold_discovery="full"`` repeats the search on every fold,
   ``"confirm"`` - the default, for speed - refits the main split's discovered terms on
   every fold, keeps them by the same acceptance rule and prunes the list effects the same
   way) is repeated on K folds of all impacts (``STABILITY_FOLDS``); an effect or a
   discovered term is reported only if it is in at least ``STABILITY_MIN_FREQ`` of the
   folds' final models (the reported model is refitted if that changes the set). The
   final model refitted on each fold gives delete-a-fold jackknife intervals
   (``ci95_fold``) beside the local and the impact-level (``ci95_robust``) ones.
   8b. The held-out check of the reported set (:mod:`.heldout`): every model of the folds'
   effects fitted on each fold and scored on the impacts it held out (pooled: a
   cross-validated prediction of every impact); the smallest model the best one is not
   better than (``SELECT_MIN_DROP`` and the paired bootstrap) is the answer, a swap the
   bootstrap cannot separate an ambiguous group, the fold rule still applies.
9. ``unexplained``: the final model's test nrmse stands above the noise floor (the input
   noise propagated through the final model) by more than its uncertainty
   (:func:`.noise_floor.above_floor`), OR a generic black-box model of the remaining train
   residual (:func:`.residual.predictability`) still lowers the test nrmse by at least
   ``UNEXPLAINED_MIN_DROP``. A selected list effect with the black-box reason, or one that
   discovery completed or replaced, is marked ``mimic: true``.

Thresholds were fixed on the simulated cases (:mod:`.truth_sim`), before the real data
were run.
"""

from __future__ import annotations

import math
import os
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from ..core.estimation import EstimatorConfig
from ..model import load_params
from .brain_layer import BASE_PARAMS, prepare_brain, predict_brain, with_params
from .bias import BOOTSTRAP_DRAWS_DIAGNOSE, bootstrap_bias
from .candidates import BRAIN_BASE, CANDIDATES, candidates_for, not_applicable, public_name
from .discovery import PRUNE_TOL, discover
from .dataset import DatasetError, detect_layer, load_impacts, split_impacts, usable
from .fitting import Problem, fit_model, start_grid
from .noise_floor import above_floor, flexible_bound, noise_floor
from .residual import analyse, predictability
from .sensing_layer import CHANNELS, prepare_sensing

__all__ = ["diagnose", "run_layer", "select_effects", "select_with_discovery", "confirm_terms", "Selection",
           "fit_effects", "fold_stability", "fold_assignment", "above_floor", "FOLD_DISCOVERY", "SELECT_MIN_DROP", "SELECT_MIN_DAIC", "UNEXPLAINED_MIN_DROP",
           "MAX_EFFECTS", "TIE_Z", "TIE_DRAWS", "near_ties", "tie_share", "tie_shares", "selection_statistic",
           "per_impact_values", "tie_pairs", "ambiguous_groups", "STABILITY_FOLDS", "STABILITY_MIN_FREQ", "fit_baseline"]

SELECT_MIN_DROP = 0.10
SELECT_MIN_DAIC = 10.0
UNEXPLAINED_MIN_DROP = 0.10
MAX_EFFECTS = 3
#: Near-ties in a greedy round: options whose test nrmse (the selection's own statistic)
#: exceeds the best one's by less than TIE_Z standard errors - one-sided confidence
#: Phi(TIE_Z), by a paired bootstrap over the test impacts - are not separable by them;
#: among them the lowest train AIC is taken (:func:`near_ties`).
TIE_Z = 2.0
#: Draws of that bootstrap and its seed (fixed: the same options give the same decision).
TIE_DRAWS = 1000
TIE_SEED = 15
#: K of the stability check (folds of the impacts) and the share of folds an effect must
#: be chosen in to be reported as selected.
STABILITY_FOLDS = 5
STABILITY_MIN_FREQ = 0.8
#: On a fold, the joint refit of a first-round candidate needs its fit alone to lower the
#: train AIC by at least this much - the screen the later greedy rounds use everywhere
#: (speed; the main split refits every first-round candidate).
FOLD_FIRST_SCREEN_DAIC = SELECT_MIN_DAIC
#: How the folds repeat discovery when the main split ran it: "confirm" (refit the main
#: split's terms on the fold, same acceptance rule, same pruning) or "full" (the whole
#: library search on every fold).
FOLD_DISCOVERY = "confirm"


def _metric_summary(m: dict) -> dict:
    if "channels" in m:
        return {"rmse": m["rmse"], "nrmse": m["nrmse"],
                "channels": {ch: m["channels"][ch] for ch in CHANNELS}}
    return {"rmse": m["rmse"], "nrmse": m["nrmse"]}


def fit_baseline(problem: Problem, prior, warm: dict | None = None):
    """Fit the layer's baseline on ``problem``; returns a FitResult.

    ``warm``: the same model fitted on other impacts (e.g. the main split, for a fold):
    added to the starts, and only the best start (screened in one batch) is refined."""
    if problem.layer == "sensing":
        return fit_model(problem, [], {}, [{}])
    free = [(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE]
    base = {n: getattr(prior, n) for n in BASE_PARAMS}
    starts = [dict(base), {**base, "k": base["k"] * 0.4, "c": base["c"] * 0.6},
              {**base, "k": base["k"] * 2.5, "c": base["c"] * 1.6}]
    if warm:
        return fit_model(problem, free, {}, [{n: warm[n] for n in BASE_PARAMS}] + starts, keep=1)
    return fit_model(problem, free, {}, starts)


def _fit_candidate(problem: Problem, current, cand, screen=None, warm: dict | None = None):
    """Fit ``cand`` added to the model ``current`` (a FitResult).

    ``screen(fit) -> bool``: if given, the joint fit is only done when the stage-1 fit
    (the effect alone, the rest held) passes it; otherwise the stage-1 fit is returned.
    ``warm``: the effect's parameters fitted on other impacts: added to the start grid
    (screened in one batch with it) and only the best start is refined.
    """
    cfree = [(p.name, p.lo, p.hi) for p in cand.params]
    # stage 1: the effect alone from each start, the rest held at the current fit
    starts = start_grid(cand.params)
    keep, nfev = 2, 40
    if warm and all(p.name in warm for p in cand.params):
        starts = [{p.name: warm[p.name] for p in cand.params}] + starts
        keep, nfev = 1, 20
    best = fit_model(problem, cfree, dict(current.params), starts, max_nfev=nfev, keep=keep)
    if screen is not None and not screen(best):
        return best
    start = best.params if math.isfinite(best.rss) else dict(current.params)
    free = [f for f in _free_of(problem, current)] + cfree
    return fit_model(problem, free, {}, [start])


def _free_of(problem, fit):
    bounds = {n: (lo, hi) for n, _u, lo, hi in BRAIN_BASE}
    for c in candidates_for(problem.layer):
        for p in c.params:
            bounds[p.name] = (p.lo, p.hi)
    return [(n, *bounds[n]) for n in fit.free]


def _param_report(fit, names=None, robust: bool = True, fold_params=None, boot=None) -> dict:
    """{name: {value, ci95 (local), stderr, ci95_robust (impact-level jackknife), ci95_fold,
    and with ``boot`` (:func:`.bias.bootstrap_bias` of ``fit``) value_bias_corrected,
    bias_estimate, bias_mc_sd, ci95_bias_corrected}}."""
    from scipy import stats

    from .bias import corrected_intervals
    from .fitting import robust_t
    out = {}
    for n in (names if names is not None else fit.free):
        out[n] = {"value": float(fit.params[n]), "ci95": fit.ci95.get(n), "stderr": fit.stderr.get(n)}
        if robust and n in fit.ci95_robust:
            out[n]["ci95_robust"] = fit.ci95_robust[n]
            out[n]["stderr_robust"] = fit.stderr_robust[n]
        if fold_params:
            K = len(fold_params)
            v = np.array([fp[n] for fp in fold_params])
            sd = math.sqrt((K - 1) / K * float(np.sum((v - v.mean()) ** 2)))
            t = float(stats.t.ppf(0.975, K - 1))
            out[n]["ci95_fold"] = [float(fit.params[n] - t * sd), float(fit.params[n] + t * sd)]
        if boot is not None and n in boot["names"] and n in fit.stderr_robust:
            i = boot["names"].index(n)
            out[n].update(corrected_intervals(fit.params[n], fit.stderr_robust[n], boot["draws"][:, i],
                                              boot["estimate"][i], robust_t(boot["n_impacts"])))
    return out


@dataclass
class LayerRun:
    layer: str
    train: Problem
    test: Problem
    prior: object
    baseline: object
    result: dict


@dataclass
class Selection:
    """Outcome of :func:`select_effects` / :func:`select_with_discovery` (one run of the
    whole selection on one split).

    ``base``/``base_test``: the fitted baseline and its test metrics; ``first_round``:
    candidate name -> (FitResult, test metrics) of each effect alone on the baseline;
    ``cand_json``: their report rows; ``chosen``: internal candidate names in the order
    added (after discovery: the list effects kept); ``steps``: report rows of the greedy
    steps; ``fit``/``test``: the final model and its test metrics. After discovery:
    ``terms`` (the discovered terms, :func:`.discovery.discover`'s reports), ``disc`` (its
    whole result) and ``list_chosen``/``list_fit``/``list_test`` (the list's selection).
    """

    base: object
    base_test: dict
    first_round: dict
    cand_json: list
    chosen: list
    steps: list
    fit: object
    test: dict
    terms: list = field(default_factory=list)
    disc: dict | None = None
    list_chosen: list | None = None
    list_fit: object = None
    list_test: dict | None = None
    layer: str = "brain"
    #: every model the greedy path fitted jointly on train: sorted tuple of internal names ->
    #: parameters (the held-out check reuses them on the folds instead of refitting)
    fits: dict = field(default_factory=dict)

    @property
    def effects(self) -> list[str]:
        by = {c.name: c for c in CANDIDATES}
        return [public_name(by[n]) for n in self.chosen]

    @property
    def term_labels(self) -> list[str]:
        return [term_label(self.layer, t) for t in self.terms]

    def warm_starts(self) -> dict:
        """Starts for the same selection on other impacts (the folds): the baseline's and
        each candidate's first-round parameters (and the discovered terms, if any)."""
        w = {"base": dict(self.base.params),
             "cands": {n: dict(fr.params) for n, (fr, _te) in self.first_round.items()}}
        if self.disc is not None:
            w["discovery"] = {"terms": [term_spec(t) for t in self.terms]}
        return w


def term_label(layer: str, t: dict) -> str:
    """Identity of a discovered term across folds: the library kind (brain: its shape is
    refitted, so ``maxwell_branch`` at 11.8 ms and 12.1 ms are one term) or the channel and
    source (sensing: ``omega_x:f_x``)."""
    if layer == "brain":
        return t["kind"]
    return t["param"][3:]


def term_spec(t: dict) -> dict:
    """A discovered term's report -> the spec :func:`confirm_terms` refits (start values:
    its fitted coefficient and shape)."""
    key = t["param"][3:]
    if t.get("shape") is not None or ":" not in key:  # brain: xi:<kind>#<k>
        return {"kind": t["kind"], "key": key, "sh": (t.get("shape") or {}).get("value"),
                "start": float(t["coefficient"]), "text": t["term"]}
    ch, src = key.split(":", 1)
    return {"key": key, "channel": ch, "id": src, "text": t["term"], "start": float(t["coefficient"])}


def _spec_free(layer: str, specs: list[dict]):
    from .discovery import _brain_free_for, _coef_bound
    if layer == "brain":
        return _brain_free_for(specs)
    return ([("xi:" + t["key"], -_coef_bound(t["start"]), _coef_bound(t["start"])) for t in specs],
            {"xi:" + t["key"]: t["start"] for t in specs})


def per_impact_values(metrics: dict) -> np.ndarray:
    """(impacts, channels) per-impact test nrmse of :meth:`.fitting.Problem.metrics`
    (brain: one column; sensing: one column per channel of ``CHANNELS``)."""
    per = metrics["per_impact"]
    if per and "channels" in per[0]:
        return np.array([[p["channels"][ch]["nrmse"] for ch in CHANNELS] for p in per], dtype=float)
    return np.array([[p["nrmse"]] for p in per], dtype=float)


def selection_statistic(values: np.ndarray) -> np.ndarray:
    """The statistic the selection ranks by (``Problem.metrics()["nrmse"]``) of per-impact
    values ``(..., impacts, channels)``: the mean over the channels of each channel's median
    over the impacts (brain: one channel, the median over the impacts)."""
    return np.median(values, axis=-2).mean(axis=-1)


def tie_share(best: np.ndarray, option: np.ndarray, statistic=selection_statistic, draws: int = None,
              seed: int = None) -> float | None:
    """Paired bootstrap by impact of ``d = statistic(option) - statistic(best)``: the test
    impacts are resampled with replacement (the same draw for both options, so what the
    two share cancels), and the share of draws with ``d* <= 0`` is returned: the one-sided
    bootstrap p-value of "the best is better". ``best``/``option``: (impacts, channels)
    per-impact values (:func:`per_impact_values`); impacts not finite in either are left
    out; None with fewer than 3 left."""
    m = np.all(np.isfinite(best), axis=1) & np.all(np.isfinite(option), axis=1)
    b, o = best[m], option[m]
    n = b.shape[0]
    if n < 3:
        return None
    idx = _resamples(n, draws, seed)
    d = statistic(o[idx]) - statistic(b[idx])
    return float(np.mean(d <= 0.0))


def _resamples(n: int, draws: int | None, seed: int | None) -> np.ndarray:
    """(draws, n) impact indices drawn with replacement (defaults TIE_DRAWS, TIE_SEED)."""
    return np.random.default_rng(TIE_SEED if seed is None else seed).integers(
        0, n, size=(TIE_DRAWS if draws is None else draws, n))


def near_ties(tests: list[dict], z: float = TIE_Z, draws: int = None, seed: int = None,
              statistic=selection_statistic) -> list[int]:
    """Indices of the options (test metrics, sorted best first) that the test impacts cannot
    separate from the best, by the statistic the selection ranks them by: paired bootstrap
    by impact (:func:`tie_share`) of ``d = nrmse(option) - nrmse(best)``; tied when the best
    is not better with one-sided confidence ``Phi(z)``, i.e. when at least ``Phi(-z)`` of
    the draws have ``d* <= 0`` (z = 2: 2.3 %; for a mean of normal d_i this is the paired
    z-test ``mean(d) <= z sd(d) / sqrt(n)``). Always holds 0 (the best itself)."""
    return _tied(tie_shares(tests, draws, seed, statistic), z)


def _mean_z(best: dict, option: dict) -> float | None:
    """The rule before issue 15's third round, for the record: mean over the test impacts of
    the per-impact (channel-mean) nrmse difference, in standard errors."""
    d = per_impact_values(option).mean(axis=1) - per_impact_values(best).mean(axis=1)
    d = d[np.isfinite(d)]
    if d.size < 3 or not np.any(d):
        return None
    sd = float(d.std(ddof=1))
    return float(d.mean()) / (sd / math.sqrt(d.size)) if sd > 0 else None


def _tied(shares: list, z: float | None) -> list[int]:
    """Indices tied with the first, from :func:`tie_shares`; ``z=None``: none (plain greedy)."""
    if z is None:
        return [0]
    alpha = 0.5 * math.erfc(z / math.sqrt(2.0))  # Phi(-z)
    return [0] + [i for i, sh in enumerate(shares[1:], start=1) if sh is not None and sh >= alpha]


def tie_shares(tests: list[dict], draws: int = None, seed: int = None, statistic=selection_statistic) -> list:
    """:func:`tie_share` of every option (test metrics, best first) against the first."""
    best = per_impact_values(tests[0])
    opts = [per_impact_values(t) for t in tests[1:]]
    n = best.shape[0]
    if n < 3 or not all(np.isfinite(o).all() for o in opts + [best]):
        return [None] + [tie_share(best, o, statistic, draws, seed) for o in opts]
    # the common case, every impact finite: one draw and the best's statistic once (what
    # tie_share would do per option with the same seed)
    idx = _resamples(n, draws, seed)
    sb = statistic(best[idx])
    return [None] + [float(np.mean(statistic(o[idx]) - sb <= 0.0)) for o in opts]


def select_effects(train: Problem, test: Problem, prior, log=None, warm: dict | None = None,
                   skip_effects=(), tie_z: float | None = TIE_Z) -> Selection:
    """The whole selection on one split: baseline fitted on ``train``, every candidate of
    the layer fitted on train and scored on ``test``, greedy forward selection
    (``SELECT_MIN_DROP`` and ``SELECT_MIN_DAIC``, at most ``MAX_EFFECTS``).

    This is the unit :func:`fold_stability` repeats on every fold; a later stage (e.g.
    open-ended discovery) extends it by wrapping this function and passing the wrapper
    as ``select_fn`` (called as ``select_fn(train, test, prior, log, warm)``). ``warm``:
    :meth:`Selection.warm_starts` of a run on other impacts (the main split, for a fold):
    extra starts, so a fold costs less; the rule and the candidates are the same.
    ``skip_effects``: internal candidate names left out of the list (e.g. the previous
    round's list, for a before/after comparison). ``tie_z``: the near-tie rule
    (:func:`near_ties`); ``None``: plain greedy (the lowest test nrmse always wins; the rule
    before issue 15's second round, for before/after comparisons).
    """
    log = log or (lambda s: None)
    layer = train.layer
    warm = warm or {}
    base = fit_baseline(train, prior, warm.get("base"))
    base_test = test.metrics(base.params)
    cands = [c for c in candidates_for(layer) if c.name not in skip_effects]
    first_round = {}
    cand_json = []
    # on a fold (warm starts given) the joint refit is skipped for an effect whose fit alone
    # does not pass the rule's dAIC (as in the later rounds): null effects cost one small fit
    first_screen = (lambda f, b=base: b.aic - f.aic >= FOLD_FIRST_SCREEN_DAIC) if warm else None
    fits = {}

    def record(fr, cur, c, model):
        # a joint fit (not the stage-1 fit a screen stopped at): all of the model's parameters free
        if set(fr.free) == set(cur.free) | {p.name for p in c.params} and math.isfinite(fr.rss):
            fits[tuple(sorted(model))] = dict(fr.params)

    for c in cands:
        fr = _fit_candidate(train, base, c, screen=first_screen, warm=warm.get("cands", {}).get(c.name))
        te = test.metrics(fr.params)
        first_round[c.name] = (fr, te)
        record(fr, base, c, [c.name])
        cand_json.append({"effect": public_name(c), "physics": c.physics,
                          "params": _param_report(fr, [p.name for p in c.params]),
                          "params_at_bound": [n for n in fr.at_bound if n in {p.name for p in c.params}],
                          "train": _metric_summary(train.metrics(fr.params)), "test": _metric_summary(te),
                          "aic": fr.aic, "delta_aic": base.aic - fr.aic,
                          "test_relative_drop": 1.0 - te["nrmse"] / base_test["nrmse"]})
        log(f"  {public_name(c):24s} test nrmse {te['nrmse']:.4f}  dAIC {base.aic - fr.aic:10.1f}")

    # greedy forward selection
    current, current_test = base, base_test
    chosen = []
    steps = []
    for _round in range(MAX_EFFECTS):
        options = []
        for c in cands:
            if c.name in chosen:
                continue
            if not chosen:
                fr, te = first_round[c.name]
            else:
                # later rounds: the joint refit only for effects whose stage-1 fit already
                # improves the train AIC (a joint refit can only lower the train RSS further)
                fr = _fit_candidate(train, current, c,
                                    screen=lambda f, cur=current: cur.aic - f.aic >= SELECT_MIN_DAIC)
                te = test.metrics(fr.params)
                record(fr, current, c, chosen + [c.name])
            drop = 1.0 - te["nrmse"] / current_test["nrmse"]
            daic = current.aic - fr.aic
            if drop >= SELECT_MIN_DROP and daic >= SELECT_MIN_DAIC:
                options.append((te["nrmse"], c, fr, te, drop, daic))
        if not options:
            break
        options.sort(key=lambda o: o[0])
        shares = tie_shares([o[3] for o in options]) if tie_z is not None else [None] * len(options)
        tied = _tied(shares, tie_z)
        # among options the test impacts cannot separate, the train evidence decides
        pick = min(tied, key=lambda i: options[i][2].aic)
        _n, c, fr, te, drop, daic = options[pick]
        chosen.append(c.name)
        steps.append({"added": public_name(c), "test_nrmse": te["nrmse"], "test_relative_drop": drop,
                      "delta_aic": daic,
                      "tied_with": [{"effect": public_name(options[i][1]), "test_nrmse": options[i][0],
                                     "train_aic_minus_chosen": options[i][2].aic - fr.aic}
                                    for i in tied if i != pick],
                      # every qualifying option: the share of bootstrap draws in which it is
                      # no worse than the lowest test nrmse (near_ties), for the per-fold story
                      "options": [{"effect": public_name(o[1]), "test_nrmse": o[0], "train_aic": o[2].aic,
                                   "bootstrap_share_not_worse": shares[i],
                                   "per_impact_mean_z": _mean_z(options[0][3], o[3])} for i, o in enumerate(options)],
                      "lowest_test_nrmse": public_name(options[0][1])})
        current, current_test = fr, te
        log(f"selected {public_name(c)} (test nrmse {te['nrmse']:.4f}, drop {drop:.1%}, dAIC {daic:.1f})")
    return Selection(base, base_test, first_round, cand_json, chosen, steps, current, current_test, layer=layer,
                     fits=fits)


def confirm_terms(train: Problem, test: Problem, current, chosen: list, specs: list[dict],
                  min_drop: float = SELECT_MIN_DROP, min_daic: float = SELECT_MIN_DAIC, log=None) -> dict:
    """Discovery's acceptance, refit and pruning for given terms (those another split
    discovered), without the library search: the terms ``specs`` (:func:`term_spec`) are
    added to ``current`` (list effects ``chosen``), refitted on train from their values and
    kept if the test nrmse drops by ``min_drop`` and the train AIC by ``min_daic``; then,
    as :func:`.discovery.discover` does, a term whose removal costs less than ``PRUNE_TOL``
    of test nrmse is dropped (the smallest set), and so is a list effect (a mimic).
    Returns the keys of :func:`.discovery.discover` that :func:`select_with_discovery` uses.
    """
    from .discovery import _effect_param_names, _refit, _term_report
    log = log or (lambda s: None)
    layer = train.layer
    cur, cur_test = current, test.metrics(current.params)
    cur_chosen, terms, pruned = list(chosen), [], []
    if specs:
        fr = _refit(train, cur, *_spec_free(layer, specs))
        te = test.metrics(fr.params)
        drop, daic = 1.0 - te["nrmse"] / cur_test["nrmse"], cur.aic - fr.aic
        log(f"  terms {[t['text'] for t in specs]}: test nrmse {cur_test['nrmse']:.4f} -> {te['nrmse']:.4f}, "
            f"dAIC {daic:.1f}")
        if drop >= min_drop and daic >= min_daic:
            cur, cur_test, terms = fr, te, list(specs)
            for t in list(terms) if len(terms) > 1 else []:
                names = ["xi:" + t["key"], "sh:" + t["key"]]
                fr2 = _refit(train, cur, [], {}, drop_params=names)
                te2 = test.metrics(fr2.params)
                if te2["nrmse"] / cur_test["nrmse"] - 1.0 < PRUNE_TOL:
                    terms.remove(t)
                    cur, cur_test = fr2, te2
            for eff in list(cur_chosen):
                fr2 = _refit(train, cur, [], {}, drop_params=_effect_param_names(layer, [eff]))
                te2 = test.metrics(fr2.params)
                rel = te2["nrmse"] / cur_test["nrmse"] - 1.0
                if rel < PRUNE_TOL:
                    pruned.append({"effect": eff, "test_nrmse_without": te2["nrmse"], "relative_change": rel})
                    cur_chosen.remove(eff)
                    cur, cur_test = fr2, te2
    return {"fit": cur, "test": cur_test, "chosen": cur_chosen, "pruned": pruned,
            "terms": [_term_report(cur, t, layer) for t in terms]}


def select_with_discovery(train: Problem, test: Problem, prior, log=None, warm: dict | None = None,
                          skip_effects=(), fold_discovery: str = FOLD_DISCOVERY,
                          tie_z: float | None = TIE_Z) -> Selection:
    """The unit the folds repeat when the main split ran discovery (``select_fn`` of
    :func:`fold_stability`): :func:`select_effects`, then discovery from its model -
    ``fold_discovery="full"``: :func:`.discovery.discover` (the library search, the refit,
    the pruning); ``"confirm"``: :func:`confirm_terms` with the main split's terms
    (``warm["discovery"]["terms"]``). Without ``warm["discovery"]`` it is
    :func:`select_effects` alone (discovery was not triggered on the main split)."""
    sel = select_effects(train, test, prior, log, warm, skip_effects=skip_effects, tie_z=tie_z)
    wd = (warm or {}).get("discovery")
    if wd is None:
        return sel
    if fold_discovery == "full":
        disc = discover(train, test, sel.fit, list(sel.chosen), min_drop=SELECT_MIN_DROP,
                        min_daic=SELECT_MIN_DAIC, progress=log, baseline=sel.base)
    else:
        disc = confirm_terms(train, test, sel.fit, list(sel.chosen), wd["terms"], log=log)
    return _with_discovery(sel, disc)


def _with_discovery(sel: Selection, disc: dict) -> Selection:
    """``sel`` (the list's selection) updated with a discovery result."""
    out = Selection(sel.base, sel.base_test, sel.first_round, sel.cand_json, list(sel.chosen), sel.steps,
                    sel.fit, sel.test, layer=sel.layer, list_chosen=list(sel.chosen), list_fit=sel.fit,
                    list_test=sel.test, disc=disc, fits=sel.fits)
    if disc["terms"] or disc["pruned"]:
        out.fit, out.test, out.chosen, out.terms = disc["fit"], disc["test"], list(disc["chosen"]), disc["terms"]
    return out


def fit_effects(problem: Problem, prior, effects: list[str], start: dict | None = None, base=None,
                bounds: dict | None = None):
    """The baseline plus the candidate effects ``effects`` (internal names) fitted jointly
    on ``problem``: from ``start`` (e.g. the same model fitted on other impacts) in one
    joint fit, else effect by effect from the baseline as the selection does. With
    ``start``, ``bounds`` (name -> (lo, hi); a discovered model's ``FitResult.bounds``)
    adds every other parameter of ``start`` it names (discovered terms) to the fit."""
    by = {c.name: c for c in candidates_for(problem.layer)}
    if start is not None:
        free = ([(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE] if problem.layer == "brain" else [])
        free += [(p.name, p.lo, p.hi) for n in effects for p in by[n].params]
        have = {f[0] for f in free}
        free += [(n, *bounds[n]) for n in (bounds or {}) if n in start and n not in have
                 and (n.startswith("xi:") or n.startswith("sh:"))]
        return fit_model(problem, free, {}, [{k: start[k] for k, *_r in free if k in start}])
    base = base or fit_baseline(problem, prior)
    if not effects:
        return base
    cur = base
    for n in effects:
        cur = _fit_candidate(problem, cur, by[n])
    return cur


def _internal_names(layer: str, public: list[str]) -> list[str]:
    by = {public_name(c): c.name for c in candidates_for(layer)}
    return [by[p] for p in public]


def run_layer(layer: str, train_imps, test_imps, prior=None, config=None, progress=None,
              folds: int = STABILITY_FOLDS, select_fn=None, workers: int | None = None,
              discovery: bool = True, fold_discovery: str = FOLD_DISCOVERY, skip_effects=(),
              bias_draws: int = BOOTSTRAP_DRAWS_DIAGNOSE, tie_z: float | None = TIE_Z,
              heldout: bool = True) -> LayerRun:
    """The whole diagnosis of one layer on given train/test impacts (returns the json dict
    in ``result`` and the fitted objects for the report).

    ``folds``: K of the stability check (:func:`fold_stability`; 0 or 1: off, the main
    split's selection is reported as is); ``select_fn``: the list selection run on the main
    split (default :func:`select_effects`; the folds run it too, extended by discovery as
    :func:`select_with_discovery` does when the main split ran discovery);
    ``discovery``: open-ended discovery when the list's model stays above the noise floor;
    ``fold_discovery``: "confirm" or "full" (:func:`select_with_discovery`);
    ``skip_effects``: internal candidate names left out of the list; ``bias_draws``: draws
    of the bootstrap bias correction of the final model (:func:`.bias.bootstrap_bias`,
    brain layer; 0: off); ``tie_z``: the near-tie rule of :func:`select_effects`
    (``None``: plain greedy); ``heldout``: the held-out check of the reported set on the
    folds (:mod:`.heldout`; ``False``: the fold rule and the folds' tie groups alone, the
    rule before issue 15's fourth round).
    """
    import functools
    log = progress or (lambda s: None)
    if fold_discovery not in ("confirm", "full"):
        raise ValueError(f"fold_discovery must be 'confirm' or 'full', got {fold_discovery!r}")
    list_fn = select_fn or functools.partial(select_effects, skip_effects=tuple(skip_effects), tie_z=tie_z)
    t0 = time.perf_counter()
    timings = {}
    prior = load_params(prior or "default")
    prep = prepare_brain if layer == "brain" else prepare_sensing
    train = Problem(layer, prep(train_imps, config), prior)
    test = Problem(layer, prep(test_imps, config), prior, scale=train.scale)
    timings["prepare_s"] = time.perf_counter() - t0
    log(f"{layer} layer: {len(train_imps)} train / {len(test_imps)} test impacts")

    # -- list selection on the main split --------------------------------------------------
    t1 = time.perf_counter()
    sel = list_fn(train, test, prior, log, None)
    timings["selection_s"] = time.perf_counter() - t1
    base, base_test = sel.base, sel.base_test
    log(f"baseline test nrmse {base_test['nrmse']:.4f}")
    base_train = train.metrics(base.params)
    base_pred_test = [p[0] for p in test.predict([base.params])]
    base_res_test = test.residuals(base.params)
    base_res_train = train.residuals(base.params)
    base_pred_train = [p[0] for p in train.predict([base.params])]
    metric = _metric_fn(test)
    resid = analyse(test, base_res_test, base_pred_test)
    resid["predictability"] = predictability(train, test, base_pred_train, base_pred_test,
                                             base_res_train, base_res_test, metric)
    baseline_json = {
        "model": ("constrained 1-DOF brain model (Laksari et al. 2015), nonlinear, driven by the "
                  "RTS-smoothed skull kinematics; k, c, d_x, d_z fitted, m, I, alpha, beta from "
                  f"the prior set {prior.name!r}") if layer == "brain" else
                 ("rigid sensor at its declared placement: RTS-smoothed gyro and the specific force "
                  "transferred to the CG taken as the reference"),
        "params": _param_report(base),
        "train": _metric_summary(base_train), "test": _metric_summary(base_test),
        "aic": base.aic,
    }
    if layer == "brain":
        baseline_json["fixed"] = {k: getattr(prior, k) for k in ("m", "I", "alpha", "beta")}
        baseline_json["linear_vs_nonlinear"] = _linear_vs_nonlinear(train, prior, base)

    # -- noise floor of the test impacts (input noise through the list's model) ------------
    t1 = time.perf_counter()
    floor_list = noise_floor(test, test_imps, sel.fit.params, config)
    timings["noise_floor_s"] = time.perf_counter() - t1
    above_list = above_floor(sel.test["nrmse"], floor_list)
    log(f"noise floor (test) nrmse {floor_list['nrmse']:.4f} +/- {floor_list['uncertainty']:.4f}; "
        f"list model {sel.test['nrmse']:.4f}")

    # -- open-ended discovery, when the list's model stays above the floor -----------------
    list_sel = {"effect": "+".join(sel.effects) or None, "effects": sel.effects,
                "test": _metric_summary(sel.test), "above_noise_floor": above_list}
    triggered = bool(discovery and above_list["above"])
    if triggered:
        t1 = time.perf_counter()
        log("discovery: the list's model stays above the noise floor")
        disc = discover(train, test, sel.fit, list(sel.chosen), target_nrmse=floor_list["nrmse"],
                        target_unc=floor_list["uncertainty"], min_drop=SELECT_MIN_DROP,
                        min_daic=SELECT_MIN_DAIC, progress=log, baseline=sel.base)
        sel = _with_discovery(sel, disc)
        timings["discovery_s"] = time.perf_counter() - t1
    main = sel  # the main split's whole selection (list + discovery)

    # -- stability over K folds ------------------------------------------------------------
    stab = None
    final_internal = list(main.chosen)
    final_specs = [term_spec(t) for t in main.terms]
    n_all = len(train_imps) + len(test_imps)
    folds_used = min(int(folds or 0), n_all // 2)  # every fold needs >= 2 impacts... and a train set
    if folds_used >= 2:
        t1 = time.perf_counter()
        fold_fn = functools.partial(select_with_discovery, fold_discovery=fold_discovery,
                                    skip_effects=tuple(skip_effects), tie_z=tie_z) if select_fn is None else select_fn
        stab = fold_stability(list(train_imps) + list(test_imps), layer, prior, config, folds_used,
                              select_fn=fold_fn, progress=log, workers=workers, warm=main.warm_starts())
        timings["stability_s"] = time.perf_counter() - t1
        stable = [e for e, f in stab["frequency"].items() if f >= STABILITY_MIN_FREQ]
        # the alternatives the folds' greedy paths met (before the held-out check; kept for the record)
        fold_groups = ambiguous_groups([r["effects"] for r in stab["_runs"]], stab["frequency"],
                                       tie_pairs([main.steps] + [r["steps"] for r in stab["_runs"]]))
        check = None
        if heldout:
            from .heldout import heldout_check
            t2 = time.perf_counter()
            # in this process: its few fits per fold cost less than a process pool's start
            # (half A of the real pairs: 5.8 s against 8.4-9.2 s with 2 workers)
            check = heldout_check(stab, layer, list(main.chosen), workers=1, progress=log)
            timings["heldout_check_s"] = time.perf_counter() - t2
        if check is not None:
            # the held-out check decides the set; the fold rule is applied inside it
            stab["heldout_check"] = check
            stab["ambiguous_fold_ties"] = fold_groups
            stable = list(check["effects"])
            stab["ambiguous"] = check["ambiguous"]
        else:
            stab["ambiguous"] = fold_groups
        # keep the main split's order for effects it chose, then the others by frequency
        pub_main = main.effects
        order = [e for e in pub_main if e in stable] + sorted(
            [e for e in stable if e not in pub_main], key=lambda e: -stab["frequency"][e])
        final_internal = _internal_names(layer, order)
        for g in stab["ambiguous"]:
            log(f"ambiguous: one of {' | '.join(g['effects'])} in {g['folds_with_one']:.0%} of the folds")
        dfreq = stab.setdefault("discovered_frequency", {})
        for lb in main.term_labels:  # the main split's terms, also when no fold confirms them
            dfreq.setdefault(lb, 0.0)
        final_specs = [sp for sp, lb in zip(final_specs, main.term_labels)
                       if dfreq.get(lb, 0.0) >= STABILITY_MIN_FREQ]
        main_labels = set(main.term_labels)
        for lb, f in dfreq.items():  # stable in the folds but not on the main split (full mode)
            if f >= STABILITY_MIN_FREQ and lb not in main_labels:
                final_specs.append(stab["_fold_specs"][lb])
    # the final model: the main split's, unless stability changed the set
    final_labels = [term_label(layer, {"kind": sp.get("kind"), "param": "xi:" + sp["key"]}) for sp in final_specs]
    if final_internal == main.chosen and final_labels == main.term_labels:
        current, current_test = main.fit, main.test
        term_reports = main.terms
    else:
        from .discovery import _refit, _term_report
        current = fit_effects(train, prior, final_internal, base=base)
        if final_specs:
            current = _refit(train, current, *_spec_free(layer, final_specs))
        current_test = test.metrics(current.params)
        term_reports = [_term_report(current, sp, layer) for sp in final_specs]
        log(f"stable effects {final_internal or 'none'}, terms {final_labels or 'none'}: "
            f"test nrmse {current_test['nrmse']:.4f}")
    if stab is not None:
        t1 = time.perf_counter()
        stab["final_model_fold_intervals"] = _fold_intervals(stab, current, final_internal, final_labels, prior,
                                                             n_all=len(train_imps) + len(test_imps),
                                                             n_train=len(train_imps))
        timings["fold_refits_s"] = time.perf_counter() - t1
    # -- bias of the final model from the input pipeline (brain layer) ---------------------
    boot = None
    if layer == "brain" and bias_draws and bias_draws >= 2:
        t1 = time.perf_counter()
        boot = bootstrap_bias(train, train_imps, current, config, draws=bias_draws)
        timings["bias_s"] = time.perf_counter() - t1

    # -- noise floor through the final model -------------------------------------------------
    # the input noise is propagated through the reported model (an inverted mount or a
    # per-impact zeroing passes more of it than the baseline); the measurement part is the
    # same for every model
    t1 = time.perf_counter()
    if current is sel.list_fit or (sel.list_fit is None and current is sel.fit):
        floor = dict(floor_list)
    else:
        floor = noise_floor(test, test_imps, current.params, config)
    reported = bool(final_internal or final_specs)
    floor["model"] = "reported" if reported else "baseline"
    resid["noise_floor"] = floor
    if reported:
        fb = noise_floor(test, test_imps, base.params, config)
        resid["noise_floor_baseline_model"] = {k: fb[k] for k in ("nrmse", "uncertainty", "components")}
    timings["noise_floor_s"] += time.perf_counter() - t1
    t1 = time.perf_counter()
    flex = flexible_bound(train, test)  # the floor's upper side (sensing; None for brain)
    if flex is not None:
        resid["flexible_bound"] = flex
        timings["flexible_bound_s"] = time.perf_counter() - t1

    # -- residual after the final model, unexplained -----------------------------------------
    t1 = time.perf_counter()
    sel_pred_test = [p[0] for p in test.predict([current.params])]
    sel_res_test = test.residuals(current.params)
    sel_res_train = train.residuals(current.params)
    sel_pred_train = [p[0] for p in train.predict([current.params])]
    after = analyse(test, sel_res_test, sel_pred_test)
    after["predictability"] = predictability(train, test, sel_pred_train, sel_pred_test,
                                             sel_res_train, sel_res_test, metric)
    above = above_floor(current_test["nrmse"], floor)
    after["above_noise_floor"] = above
    predictable = bool(after["predictability"]["relative_drop"] >= UNEXPLAINED_MIN_DROP)
    unexplained = bool(predictable or above["above"])
    timings["residual_after_s"] = time.perf_counter() - t1
    by = {c.name: c for c in candidates_for(layer)}
    effect_names = [public_name(by[n]) for n in final_internal]
    sel_param_names = [p.name for n in final_internal for p in by[n].params]
    selected = {"effect": "+".join(effect_names) if effect_names else None, "effects": effect_names,
                "params": _param_report(current, sel_param_names, boot=boot),
                "baseline_params": _param_report(current, [n for n in current.free if n in BASE_PARAMS],
                                                 boot=boot),
                "bias_correction": None if boot is None else {k: boot[k] for k in ("noise", "draws_n", "method")},
                "train": _metric_summary(train.metrics(current.params)),
                "test": _metric_summary(current_test), "aic": current.aic, "steps": sel.steps,
                "test_relative_drop": 1.0 - current_test["nrmse"] / base_test["nrmse"],
                "test_over_noise_floor": above["ratio"],
                "test_over_flexible_bound": (current_test["nrmse"] / flex["nrmse"]) if flex else None,
                "main_split_effects": main.effects,
                "ambiguous": (stab or {}).get("ambiguous", []),
                "discovered_terms": [t["term"] for t in term_reports],
                "list_selection": list_sel,
                "list_complete": not term_reports,
                "mimic": bool(predictable and effect_names)}
    for t in term_reports:
        shp = "sh:" + t["param"][3:]
        pr = _param_report(current, [t["param"]] + ([shp] if shp in current.free else []), boot=boot)
        selected["params"].update(pr)
        t["ci95_robust"] = pr[t["param"]].get("ci95_robust")
        t["ci95_bias_corrected"] = pr[t["param"]].get("ci95_bias_corrected")
        if t.get("shape") is not None and shp in pr:
            t["shape"]["ci95_robust"] = pr[shp].get("ci95_robust")
    if stab is not None:
        fi = stab["final_model_fold_intervals"]
        for blk in (selected["params"], selected["baseline_params"]):
            for n, v in blk.items():
                if n in fi:
                    v["ci95_fold"] = fi[n]["ci95_fold"]
        for t in term_reports:
            t["ci95_fold"] = (fi.get(t["param"]) or {}).get("ci95_fold")
            if t.get("shape") is not None:
                t["shape"]["ci95_fold"] = (fi.get("sh:" + t["param"][3:]) or {}).get("ci95_fold")
            t["stability"] = stab.get("discovered_frequency", {}).get(term_label(layer, t))
    pruned = (main.disc or {}).get("pruned") or []
    if pruned and not any(p["effect"] in final_internal for p in pruned):
        selected["mimic"] = True
        selected["note"] = ("the list selected " + ", ".join(p["effect"] for p in pruned)
                            + " but discovered terms explain the residual better; it was a stand-in "
                              "(mimic) and was removed")
    elif term_reports and list_sel["effect"] and effect_names:
        selected["mimic"] = True
        selected["note"] = "the list selection was not complete: discovered terms were added to it"
    elif selected["mimic"]:
        selected["note"] = ("the selected effect lowers the error but structure remains: it may be "
                            "standing in for an effect outside the candidate list")
    elif above["above"] and (effect_names or term_reports):
        selected["note"] = ("the selected model's test error stays above the noise floor: part of the "
                            "residual is not explained by it")
    if main.effects != effect_names or main.term_labels != final_labels:
        selected["stability_note"] = (
            f"the main split chose {main.effects or 'nothing'}"
            + (f" and the terms {main.term_labels}" if main.terms else "")
            + f"; reported are the effects and terms chosen in at least {STABILITY_MIN_FREQ:.0%} "
              f"of the {folds_used} folds")
    resid_spec = resid.pop("spectrum")  # kept for the figure, not for the json
    after_spec = after.pop("spectrum")
    disc = main.disc
    result = {
        "layer": layer,
        "impacts": {"train": len(train_imps), "test": len(test_imps),
                    "train_names": [i.name for i in train_imps], "test_names": [i.name for i in test_imps]},
        "baseline": baseline_json,
        "residual": resid,
        "candidates": sel.cand_json,
        "not_applicable": not_applicable(layer),
        "selected": selected,
        "residual_after_selection": after,
        "unexplained": unexplained,
        "unexplained_reasons": {"predictable_by_black_box": predictable,
                                "above_noise_floor": bool(above["above"])},
        "discovered": [{k: t.get(k) for k in ("term", "coefficient", "ci95", "ci95_robust", "ci95_fold",
                                              "ci95_bias_corrected",
                                              "physics", "unit", "param", "shape", "formula", "stability")}
                       for t in term_reports],
        "discovery": {
            "enabled": bool(discovery), "triggered": triggered,
            "trigger": ("the list's model stays above the noise floor by more than its uncertainty "
                        f"({sel.test['nrmse'] if disc is None else main.list_test['nrmse']:.4f} vs "
                        f"{floor_list['nrmse']:.4f} +/- {floor_list['uncertainty']:.4f})")
                       if triggered else ("disabled" if not discovery else "the list's model is at the noise floor"),
            "fold_mode": fold_discovery if (triggered and stab is not None) else None,
            "method": None if disc is None else disc["method"],
            "rounds": [] if disc is None else disc["rounds"],
            "pruned": pruned, "alternatives": [] if disc is None else disc.get("alternatives", []),
            "main_split_terms": [t["term"] for t in main.terms],
            "target_nrmse": floor_list["nrmse"], "target_uncertainty": floor_list["uncertainty"],
            "reached_target": not above["above"],
            "before": list_sel, "after": {"test": _metric_summary(current_test)},
            "elapsed_s": timings.get("discovery_s", 0.0)},
        "thresholds": {"select_min_relative_test_drop": SELECT_MIN_DROP, "select_min_delta_aic": SELECT_MIN_DAIC,
                       "unexplained_min_relative_drop": UNEXPLAINED_MIN_DROP, "n_eff_factor_q": train.q,
                       "stability_min_frequency": STABILITY_MIN_FREQ, "stability_folds": folds_used},
    }
    if stab is not None:
        stab.pop("_fold_specs", None)
        result["stability"] = stab
    elif folds and folds >= 2:
        result["stability"] = {"folds": 0, "note": f"too few impacts ({n_all}) for a fold check"}
    if layer == "sensing":
        from .downstream import downstream
        result["downstream"] = downstream(test, base.params, current.params, prior, config=config)
    timings["total_s"] = time.perf_counter() - t0
    result["timings"] = timings
    result["elapsed_s"] = timings["total_s"]
    run = LayerRun(layer, train, test, prior, base, result)
    run.selected_fit = current
    run.selection = main
    run.spectra = (resid_spec, after_spec)
    return run


def tie_pairs(step_lists) -> set:
    """Pairs of effects that were near-tied alternatives (:func:`near_ties`) at a greedy step
    of any of the given selections (lists of ``Selection.steps``)."""
    out = set()
    for steps in step_lists:
        for st in steps:
            for t in st.get("tied_with", []):
                out.add(frozenset((st["added"], t["effect"])))
    return out


def ambiguous_groups(fold_effects: list[list[str]], freq: dict, ties: set,
                     min_freq: float = STABILITY_MIN_FREQ) -> list[dict]:
    """Alternatives the folds cannot decide between: pairs of effects, each below
    ``min_freq`` of the folds, that were near-tied at a greedy step (``ties``,
    :func:`tie_pairs`) and of which at least one is in ``min_freq`` of the folds' final
    models. Disjoint; the pair that covers most folds first (then the larger summed
    frequency). Reported beside the selection (not added to the model): the data support
    one of them, not which."""
    K = len(fold_effects)
    weak = [e for e, f in freq.items() if 0 < f < min_freq]
    pairs = []
    for i, a in enumerate(weak):
        for b in weak[i + 1:]:
            if frozenset((a, b)) not in ties:
                continue
            cover = sum((a in fe) or (b in fe) for fe in fold_effects) / K
            if cover >= min_freq:
                pairs.append((cover, freq[a] + freq[b], a, b))
    pairs.sort(key=lambda x: (-x[0], -x[1], x[2], x[3]))
    used, out = set(), []
    for cover, _s, a, b in pairs:
        if a in used or b in used:
            continue
        used |= {a, b}
        out.append({"effects": sorted((a, b)), "folds_with_one": cover, "frequency": {a: freq[a], b: freq[b]},
                    "note": "near-tied alternatives: one of them is in the folds' models, the folds do not agree which"})
    return out


def fold_assignment(impacts, folds: int) -> list[int]:
    """Fold index of every impact: ranked by ``crc32(name)`` (as the main split), dealt
    round-robin, so each fold is an even spread and depends on names only."""
    keys = sorted(range(len(impacts)), key=lambda i: (zlib.crc32(impacts[i].name.encode()), impacts[i].name))
    out = [0] * len(impacts)
    for r, i in enumerate(keys):
        out[i] = r % folds
    return out


def _fold_run(args):
    """One fold (top-level for the process pool): (chosen, params of its final model,
    test nrmse, baseline params, discovered terms)."""
    layer, tr, te, prior, config, select_fn, warm = args
    prep = prepare_brain if layer == "brain" else prepare_sensing
    trp = Problem(layer, prep(tr, config), prior)
    tep = Problem(layer, prep(te, config), prior, scale=trp.scale)
    s = (select_fn or select_effects)(trp, tep, prior, None, warm)
    return {"chosen": list(s.chosen), "effects": s.effects, "params": dict(s.fit.params),
            "free": list(s.fit.free), "test_nrmse": s.test["nrmse"],
            "baseline_test_nrmse": s.base_test["nrmse"], "baseline_params": dict(s.base.params),
            "terms": s.term_labels, "term_specs": [term_spec(t) for t in s.terms], "steps": list(s.steps),
            "list_effects": [public_name(next(c for c in CANDIDATES if c.name == n))
                             for n in (s.list_chosen if s.list_chosen is not None else s.chosen)],
            "train_names": [i.name for i in tr], "_train": trp, "_test": tep,
            "first_round_params": {n: dict(fr.params) for n, (fr, _te) in s.first_round.items()},
            "fits": dict(s.fits)}


def _workers(workers: int | None) -> int:
    """Processes for the folds: ``workers``, else env ``BRAIN_MOTION_DIAGNOSE_WORKERS``,
    else min(2, CPUs)."""
    if workers is None:
        return int(os.environ.get("BRAIN_MOTION_DIAGNOSE_WORKERS", "0")) or min(2, os.cpu_count() or 1)
    return workers


def fold_stability(impacts, layer: str, prior, config=None, folds: int = STABILITY_FOLDS, select_fn=None,
                   progress=None, workers: int | None = None, warm: dict | None = None) -> dict:
    """Repeat the whole selection on K folds of the impacts (fold k is the test set, the
    others train); each effect's and each discovered term's selection frequency (in the
    folds' final models) and parameter spread.

    ``workers``: processes for the folds (independent; default: env
    ``BRAIN_MOTION_DIAGNOSE_WORKERS``, else min(2, CPUs)); 1 runs them in this process.
    Returns the ``stability`` block of ``diagnosis.json`` (plus ``_runs`` and
    ``_fold_specs``, dropped from json).
    """
    log = progress or (lambda s: None)
    prior = load_params(prior or "default")
    if len(impacts) < 2 * folds:
        raise DatasetError(f"{folds}-fold stability needs at least {2 * folds} impacts, got {len(impacts)}")
    fa = fold_assignment(impacts, folds)
    jobs = []
    for k in range(folds):
        tr = [imp for imp, f in zip(impacts, fa) if f != k]
        te = [imp for imp, f in zip(impacts, fa) if f == k]
        jobs.append((layer, tr, te, prior, config, select_fn, warm))
    workers = _workers(workers)
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=min(workers, folds), mp_context=mp.get_context("fork")) as ex:
            runs = list(ex.map(_fold_run, jobs))
    else:
        runs = [_fold_run(j) for j in jobs]
    names = [public_name(c) for c in candidates_for(layer)]
    freq = {n: sum(n in r["effects"] for r in runs) / folds for n in names}
    list_freq = {n: sum(n in r["list_effects"] for r in runs) / folds for n in names}
    labels = []
    for r in runs:
        labels += [lb for lb in r["terms"] if lb not in labels]
    dfreq = {lb: sum(lb in r["terms"] for r in runs) / folds for lb in labels}
    fold_specs = {}
    for r in runs:
        for lb, sp in zip(r["terms"], r["term_specs"]):
            fold_specs.setdefault(lb, sp)
    by = {c.name: c for c in candidates_for(layer)}
    params = {}
    for c in candidates_for(layer):
        vals = {p.name: [r["params"][p.name] for r in runs if c.name in r["chosen"]] for p in c.params}
        params[public_name(c)] = {n: _spread(v) for n, v in vals.items() if v}
    term_params = {}
    for lb in labels:
        vals = {}
        for r in runs:
            for lb2, sp in zip(r["terms"], r["term_specs"]):
                if lb2 == lb:
                    for n in ("xi:" + sp["key"], "sh:" + sp["key"]):
                        if n in r["params"]:
                            vals.setdefault(n.split(":")[0], []).append(r["params"][n])
        term_params[lb] = {("coefficient" if n == "xi" else "shape"): _spread(v) for n, v in vals.items()}
    base_spread = {n: _spread([r["baseline_params"][n] for r in runs if n in r["baseline_params"]])
                   for n in (BASE_PARAMS if layer == "brain" else ())}
    per_fold = [{"fold": k, "test_impacts": sum(1 for f in fa if f == k), "effects": r["effects"],
                 "list_effects": r["list_effects"], "discovered": r["terms"],
                 "test_nrmse": r["test_nrmse"], "baseline_test_nrmse": r["baseline_test_nrmse"],
                 "steps": r["steps"]}
                for k, r in enumerate(runs)]
    for k, r in enumerate(runs):
        log(f"fold {k + 1}/{folds}: {'+'.join(r['effects']) or 'nothing'}"
            + (f" + terms {r['terms']}" if r["terms"] else "") + f" (test nrmse {r['test_nrmse']:.4f})")
    return {"folds": folds, "min_frequency": STABILITY_MIN_FREQ, "frequency": freq,
            "list_frequency": list_freq, "discovered_frequency": dfreq,
            "effect_params": params, "discovered_params": term_params, "baseline_params": base_spread,
            "per_fold": per_fold,
            "same_effects_in_every_fold": len({(tuple(sorted(r["effects"])), tuple(sorted(r["terms"])))
                                               for r in runs}) == 1,
            "_runs": runs, "_by": by, "_fold_specs": fold_specs}


def _spread(v):
    v = np.asarray(v, dtype=float)
    return {"values": v.tolist(), "mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max())}


def _fold_intervals(stab, final, final_internal, final_labels, prior, n_all, n_train) -> dict:
    """95 % intervals of the final model's parameters from its refits on the K fold train
    sets (delete-a-group jackknife): ``var = (K-1)/K sum (x_k - mean)^2`` is the variance
    of the estimate on all impacts; scaled by ``n_all / n_train`` for the main split's fit
    (fitted on n_train impacts), centred on it, Student t with K-1 degrees of freedom."""
    from scipy import stats
    runs = stab.pop("_runs")
    stab.pop("_by", None)
    K = len(runs)
    vals = {n: [] for n in final.free}
    for r in runs:
        if (sorted(r["chosen"]) == sorted(final_internal) and sorted(r["terms"]) == sorted(final_labels)
                and all(n in r["params"] for n in final.free)):
            p = r["params"]
        else:  # refit the final model on this fold's train impacts, from the main fit
            p = fit_effects(r["_train"], prior, final_internal, start=final.params,
                            bounds=getattr(final, "bounds", None)).params
        for n in final.free:
            vals[n].append(float(p[n]))
    t = float(stats.t.ppf(0.975, K - 1))
    out = {}
    for n, v in vals.items():
        v = np.asarray(v)
        var_j = (K - 1) / K * float(np.sum((v - v.mean()) ** 2))
        sd = math.sqrt(var_j * n_all / max(n_train, 1))
        x = float(final.params[n])
        out[n] = {"values": v.tolist(), "sd_jackknife": sd, "ci95_fold": [x - t * sd, x + t * sd]}
    return out


def _linear_vs_nonlinear(train, prior, base) -> dict:
    lin_pred = [predict_brain(g, with_params(prior, base.params), [{}], model="linear")[0]
                for g in train.groups]
    nl_pred = [p[0] for p in train.predict([base.params])]
    diffs = []
    for g, lp, npd in zip(train.groups, lin_pred, nl_pred):
        for j in range(lp.shape[0]):
            n = int(g.n[j])
            pk = float(np.max(np.abs(npd[j, :n]))) or 1.0
            diffs.append(float(np.max(np.abs(lp[j, :n] - npd[j, :n]))) / pk)
    return {"median_max_abs_diff_over_peak": float(np.median(diffs)), "max": float(np.max(diffs)),
            "note": "the linearised model is not used for the fits; this says how much the "
                    "nonlinearity of the constrained model matters on these impacts"}


def _metric_fn(test: Problem):
    """nrmse of a residual list on the test problem's impacts (the layer's metric)."""
    def fn(res_list):
        per = []
        for g, r in zip(test.groups, res_list):
            meas = test.measured(g)
            for j in range(r.shape[0]):
                n = int(g.n[j])
                if test.layer == "brain":
                    m = np.isfinite(r[j, :n])
                    pk = float(np.max(np.abs(meas[j, :n][m])))
                    per.append(float(np.sqrt(np.mean(r[j, :n][m] ** 2))) / pk)
                else:
                    row = []
                    for c in range(6):
                        m = np.isfinite(r[j, :n, c])
                        pk = float(np.max(np.abs(meas[j, :n, c][m])))
                        row.append(float(np.sqrt(np.mean(r[j, :n, c][m] ** 2))) / pk)
                    per.append(row)
        if test.layer == "brain":
            return float(np.median(per))
        return float(np.mean(np.median(np.array(per), axis=0)))
    return fn


def diagnose(path, outdir=None, layer=None, prior="default", config: EstimatorConfig | None = None,
             test_fraction: float = 1.0 / 3.0, figures: bool = True, progress=None,
             folds: int = STABILITY_FOLDS, workers: int | None = None, discovery: bool = True,
             fold_discovery: str = FOLD_DISCOVERY, bias_draws: int = BOOTSTRAP_DRAWS_DIAGNOSE) -> dict:
    """Run the diagnosis on the bags under ``path``; write ``diagnosis.json`` and
    ``report.md`` (+ PNGs) into ``outdir`` if given. Returns the json dict.
    (``folds``, ``workers``, ``discovery``, ``fold_discovery``, ``bias_draws``: :func:`run_layer`.)

    Raises DatasetError (one-line reason) for unusable input.
    """
    impacts = load_impacts(path)
    layer = detect_layer(impacts, layer)
    imps = usable(impacts, layer)
    train, test = split_impacts(imps, test_fraction)
    run = run_layer(layer, train, test, prior, config, progress, folds=folds, workers=workers,
                    discovery=discovery, fold_discovery=fold_discovery, bias_draws=bias_draws)
    result = run.result
    result["input"] = str(path)
    if outdir is not None:
        from .report import write_diagnosis
        write_diagnosis(run, outdir, figures=figures)
    return result
