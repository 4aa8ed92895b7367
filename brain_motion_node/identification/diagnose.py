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
6. The noise floor of the test impacts (:func:`.noise_floor.noise_floor`).
7. Stability (:func:`fold_stability`): :func:`select_effects` is repeated on K folds of all
   impacts (``STABILITY_FOLDS``); an effect is reported as selected only if it is chosen
   in at least ``STABILITY_MIN_FREQ`` of the folds (the reported model is refitted with
   those effects if that changes the set). The final model refitted on each fold gives
   delete-a-fold jackknife intervals (``ci95_fold``) beside the local and the
   impact-level (``ci95_robust``) ones.
8. ``unexplained``: the selected model's test nrmse stands above the noise floor by more
   than its uncertainty (:func:`.noise_floor.above_floor`), OR a generic black-box model of
   the remaining train residual (:func:`.residual.predictability`) still lowers the test
   nrmse by at least ``UNEXPLAINED_MIN_DROP``. A selected effect with the black-box reason
   is marked ``mimic: true`` (it may stand in for an effect outside the list).

Thresholds were fixed on the simulated cases (:mod:`.truth_sim`), before the real data
were run.
"""

from __future__ import annotations

import math
import os
import time
import zlib
from dataclasses import dataclass

import numpy as np

from ..estimation import EstimatorConfig
from ..model import load_params
from .brain_layer import BASE_PARAMS, prepare_brain, predict_brain, with_params
from .candidates import BRAIN_BASE, CANDIDATES, candidates_for, not_applicable, public_name
from .dataset import DatasetError, detect_layer, load_impacts, split_impacts, usable
from .fitting import Problem, fit_model, start_grid
from .noise_floor import above_floor, noise_floor
from .residual import analyse, predictability
from .sensing_layer import CHANNELS, prepare_sensing

__all__ = ["diagnose", "run_layer", "select_effects", "Selection", "fit_effects", "fold_stability",
           "fold_assignment", "above_floor", "SELECT_MIN_DROP", "SELECT_MIN_DAIC", "UNEXPLAINED_MIN_DROP",
           "MAX_EFFECTS", "STABILITY_FOLDS", "STABILITY_MIN_FREQ", "fit_baseline"]

SELECT_MIN_DROP = 0.10
SELECT_MIN_DAIC = 10.0
UNEXPLAINED_MIN_DROP = 0.10
MAX_EFFECTS = 3
#: K of the stability check (folds of the impacts) and the share of folds an effect must
#: be chosen in to be reported as selected.
STABILITY_FOLDS = 5
STABILITY_MIN_FREQ = 0.8
#: On a fold, the joint refit of a first-round candidate needs its fit alone to lower the
#: train AIC by at least this much - the screen the later greedy rounds use everywhere
#: (speed; the main split refits every first-round candidate).
FOLD_FIRST_SCREEN_DAIC = SELECT_MIN_DAIC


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


def _param_report(fit, names=None, robust: bool = True, fold_params=None) -> dict:
    """{name: {value, ci95 (local), stderr, ci95_robust (impact-level jackknife), ci95_fold}}."""
    from scipy import stats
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
    """Outcome of :func:`select_effects` (one run of the whole selection on one split).

    ``base``/``base_test``: the fitted baseline and its test metrics; ``first_round``:
    candidate name -> (FitResult, test metrics) of each effect alone on the baseline;
    ``cand_json``: their report rows; ``chosen``: internal candidate names in the order
    added; ``steps``: report rows of the greedy steps; ``fit``/``test``: the final model
    and its test metrics.
    """

    base: object
    base_test: dict
    first_round: dict
    cand_json: list
    chosen: list
    steps: list
    fit: object
    test: dict

    @property
    def effects(self) -> list[str]:
        by = {c.name: c for c in CANDIDATES}
        return [public_name(by[n]) for n in self.chosen]

    def warm_starts(self) -> dict:
        """Starts for the same selection on other impacts (the folds): the baseline's and
        each candidate's first-round parameters."""
        return {"base": dict(self.base.params),
                "cands": {n: dict(fr.params) for n, (fr, _te) in self.first_round.items()}}


def select_effects(train: Problem, test: Problem, prior, log=None, warm: dict | None = None) -> Selection:
    """The whole selection on one split: baseline fitted on ``train``, every candidate of
    the layer fitted on train and scored on ``test``, greedy forward selection
    (``SELECT_MIN_DROP`` and ``SELECT_MIN_DAIC``, at most ``MAX_EFFECTS``).

    This is the unit :func:`fold_stability` repeats on every fold; a later stage (e.g.
    open-ended discovery) extends it by wrapping this function and passing the wrapper
    as ``select_fn`` (called as ``select_fn(train, test, prior, log, warm)``). ``warm``:
    :meth:`Selection.warm_starts` of a run on other impacts (the main split, for a fold):
    extra starts, so a fold costs less; the rule and the candidates are the same.
    """
    log = log or (lambda s: None)
    layer = train.layer
    warm = warm or {}
    base = fit_baseline(train, prior, warm.get("base"))
    base_test = test.metrics(base.params)
    cands = candidates_for(layer)
    first_round = {}
    cand_json = []
    # on a fold (warm starts given) the joint refit is skipped for an effect whose fit alone
    # does not pass the rule's dAIC (as in the later rounds): null effects cost one small fit
    first_screen = (lambda f, b=base: b.aic - f.aic >= FOLD_FIRST_SCREEN_DAIC) if warm else None
    for c in cands:
        fr = _fit_candidate(train, base, c, screen=first_screen, warm=warm.get("cands", {}).get(c.name))
        te = test.metrics(fr.params)
        first_round[c.name] = (fr, te)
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
            drop = 1.0 - te["nrmse"] / current_test["nrmse"]
            daic = current.aic - fr.aic
            if drop >= SELECT_MIN_DROP and daic >= SELECT_MIN_DAIC:
                options.append((te["nrmse"], c, fr, te, drop, daic))
        if not options:
            break
        options.sort(key=lambda o: o[0])
        _n, c, fr, te, drop, daic = options[0]
        chosen.append(c.name)
        steps.append({"added": public_name(c), "test_nrmse": te["nrmse"], "test_relative_drop": drop,
                      "delta_aic": daic})
        current, current_test = fr, te
        log(f"selected {public_name(c)} (test nrmse {te['nrmse']:.4f}, drop {drop:.1%}, dAIC {daic:.1f})")
    return Selection(base, base_test, first_round, cand_json, chosen, steps, current, current_test)


def fit_effects(problem: Problem, prior, effects: list[str], start: dict | None = None, base=None):
    """The baseline plus the candidate effects ``effects`` (internal names) fitted jointly
    on ``problem``: from ``start`` (e.g. the same model fitted on other impacts) in one
    joint fit, else effect by effect from the baseline as the selection does."""
    by = {c.name: c for c in candidates_for(problem.layer)}
    if start is not None:
        free = ([(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE] if problem.layer == "brain" else [])
        free += [(p.name, p.lo, p.hi) for n in effects for p in by[n].params]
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
              folds: int = STABILITY_FOLDS, select_fn=None, workers: int | None = None) -> LayerRun:
    """The whole diagnosis of one layer on given train/test impacts (returns the json dict
    in ``result`` and the fitted objects for the report).

    ``folds``: K of the stability check (:func:`fold_stability`; 0 or 1: off, the main
    split's selection is reported as is); ``select_fn``: the selection run on the main
    split and on every fold (default :func:`select_effects`).
    """
    log = progress or (lambda s: None)
    select_fn = select_fn or select_effects
    t0 = time.perf_counter()
    timings = {}
    prior = load_params(prior or "default")
    prep = prepare_brain if layer == "brain" else prepare_sensing
    train = Problem(layer, prep(train_imps, config), prior)
    test = Problem(layer, prep(test_imps, config), prior, scale=train.scale)
    timings["prepare_s"] = time.perf_counter() - t0
    log(f"{layer} layer: {len(train_imps)} train / {len(test_imps)} test impacts")

    # -- selection on the main split ---------------------------------------------------
    t1 = time.perf_counter()
    sel = select_fn(train, test, prior, log, None)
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

    # -- stability over K folds ------------------------------------------------------------
    stab = None
    final_internal = list(sel.chosen)
    n_all = len(train_imps) + len(test_imps)
    folds_used = min(int(folds or 0), n_all // 2)  # every fold needs >= 2 impacts... and a train set
    if folds_used >= 2:
        t1 = time.perf_counter()
        stab = fold_stability(list(train_imps) + list(test_imps), layer, prior, config, folds_used,
                              select_fn=select_fn, progress=log, workers=workers,
                              warm=sel.warm_starts())
        timings["stability_s"] = time.perf_counter() - t1
        stable = [e for e, f in stab["frequency"].items() if f >= STABILITY_MIN_FREQ]
        # keep the main split's order for effects it chose, then the others by frequency
        pub_main = sel.effects
        order = [e for e in pub_main if e in stable] + sorted(
            [e for e in stable if e not in pub_main], key=lambda e: -stab["frequency"][e])
        final_internal = _internal_names(layer, order)
    # the final model: the main split's, unless stability changed the set
    if final_internal == sel.chosen:
        current, current_test = sel.fit, sel.test
    else:
        current = fit_effects(train, prior, final_internal, base=base)
        current_test = test.metrics(current.params)
        log(f"stable effects {final_internal or 'none'}: test nrmse {current_test['nrmse']:.4f}")
    if stab is not None:
        t1 = time.perf_counter()
        stab["final_model_fold_intervals"] = _fold_intervals(stab, current, final_internal, prior,
                                                             n_all=len(train_imps) + len(test_imps),
                                                             n_train=len(train_imps))
        timings["fold_refits_s"] = time.perf_counter() - t1

    # -- noise floor of the test impacts -----------------------------------------------------
    # the input noise is propagated through the reported model (an inverted mount or a
    # per-impact zeroing passes more of it than the baseline); the measurement part is the
    # same for every model
    t1 = time.perf_counter()
    floor = noise_floor(test, test_imps, current.params, config)
    floor["model"] = "reported" if final_internal else "baseline"
    resid["noise_floor"] = floor
    if final_internal:
        fb = noise_floor(test, test_imps, base.params, config)
        resid["noise_floor_baseline_model"] = {k: fb[k] for k in ("nrmse", "uncertainty", "components")}
    timings["noise_floor_s"] = time.perf_counter() - t1
    log(f"noise floor (test) nrmse {floor['nrmse']:.4f} +/- {floor['uncertainty']:.4f}")

    # -- residual after selection, unexplained ---------------------------------------------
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
                "params": _param_report(current, sel_param_names),
                "baseline_params": _param_report(current, [n for n in current.free if n in BASE_PARAMS]),
                "train": _metric_summary(train.metrics(current.params)),
                "test": _metric_summary(current_test), "aic": current.aic, "steps": sel.steps,
                "test_relative_drop": 1.0 - current_test["nrmse"] / base_test["nrmse"],
                "test_over_noise_floor": above["ratio"],
                "main_split_effects": sel.effects,
                "mimic": bool(predictable and effect_names)}
    if stab is not None:
        fi = stab["final_model_fold_intervals"]
        for blk in (selected["params"], selected["baseline_params"]):
            for n, v in blk.items():
                if n in fi:
                    v["ci95_fold"] = fi[n]["ci95_fold"]
    if selected["mimic"]:
        selected["note"] = ("the selected effect lowers the error but structure remains: it may be "
                            "standing in for an effect outside the candidate list")
    elif above["above"] and effect_names:
        selected["note"] = ("the selected model's test error stays above the noise floor: part of the "
                            "residual is not explained by it")
    if sel.effects != effect_names:
        selected["stability_note"] = (f"the main split chose {sel.effects or 'nothing'}; reported are the "
                                      f"effects chosen in at least {STABILITY_MIN_FREQ:.0%} of the {folds_used} folds")
    resid_spec = resid.pop("spectrum")  # kept for the figure, not for the json
    after_spec = after.pop("spectrum")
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
        "thresholds": {"select_min_relative_test_drop": SELECT_MIN_DROP, "select_min_delta_aic": SELECT_MIN_DAIC,
                       "unexplained_min_relative_drop": UNEXPLAINED_MIN_DROP, "n_eff_factor_q": train.q,
                       "stability_min_frequency": STABILITY_MIN_FREQ, "stability_folds": folds_used},
    }
    if stab is not None:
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
    run.selection = sel
    run.spectra = (resid_spec, after_spec)
    return run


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
    test nrmse, baseline params)."""
    layer, tr, te, prior, config, select_fn, warm = args
    prep = prepare_brain if layer == "brain" else prepare_sensing
    trp = Problem(layer, prep(tr, config), prior)
    tep = Problem(layer, prep(te, config), prior, scale=trp.scale)
    s = (select_fn or select_effects)(trp, tep, prior, None, warm)
    return {"chosen": list(s.chosen), "effects": s.effects, "params": dict(s.fit.params),
            "free": list(s.fit.free), "test_nrmse": s.test["nrmse"],
            "baseline_test_nrmse": s.base_test["nrmse"], "baseline_params": dict(s.base.params),
            "train_names": [i.name for i in tr], "_train": trp}


def fold_stability(impacts, layer: str, prior, config=None, folds: int = STABILITY_FOLDS, select_fn=None,
                   progress=None, workers: int | None = None, warm: dict | None = None) -> dict:
    """Repeat the whole selection on K folds of the impacts (fold k is the test set, the
    others train); each effect's selection frequency and parameter spread.

    ``workers``: processes for the folds (independent; default: env
    ``BRAIN_MOTION_DIAGNOSE_WORKERS``, else min(2, CPUs)); 1 runs them in this process.
    Returns the ``stability`` block of ``diagnosis.json`` (plus ``_runs``, dropped from json).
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
    if workers is None:
        workers = int(os.environ.get("BRAIN_MOTION_DIAGNOSE_WORKERS", "0")) or min(2, os.cpu_count() or 1)
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=min(workers, folds), mp_context=mp.get_context("fork")) as ex:
            runs = list(ex.map(_fold_run, jobs))
    else:
        runs = [_fold_run(j) for j in jobs]
    names = [public_name(c) for c in candidates_for(layer)]
    freq = {n: sum(n in r["effects"] for r in runs) / folds for n in names}
    by = {c.name: c for c in candidates_for(layer)}
    params = {}
    for c in candidates_for(layer):
        vals = {p.name: [r["params"][p.name] for r in runs if c.name in r["chosen"]] for p in c.params}
        params[public_name(c)] = {n: _spread(v) for n, v in vals.items() if v}
    base_spread = {n: _spread([r["baseline_params"][n] for r in runs if n in r["baseline_params"]])
                   for n in (BASE_PARAMS if layer == "brain" else ())}
    per_fold = [{"fold": k, "test_impacts": sum(1 for f in fa if f == k), "effects": r["effects"],
                 "test_nrmse": r["test_nrmse"], "baseline_test_nrmse": r["baseline_test_nrmse"]}
                for k, r in enumerate(runs)]
    for k, r in enumerate(runs):
        log(f"fold {k + 1}/{folds}: {'+'.join(r['effects']) or 'nothing'} (test nrmse {r['test_nrmse']:.4f})")
    return {"folds": folds, "min_frequency": STABILITY_MIN_FREQ, "frequency": freq,
            "effect_params": params, "baseline_params": base_spread, "per_fold": per_fold,
            "same_effects_in_every_fold": len({tuple(sorted(r["effects"])) for r in runs}) == 1,
            "_runs": runs, "_by": by}


def _spread(v):
    v = np.asarray(v, dtype=float)
    return {"values": v.tolist(), "mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max())}


def _fold_intervals(stab, final, final_internal, prior, n_all, n_train) -> dict:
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
        if sorted(r["chosen"]) == sorted(final_internal):
            p = r["params"]
        else:  # refit the final model on this fold's train impacts, from the main fit
            p = fit_effects(r["_train"], prior, final_internal, start=final.params).params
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
             folds: int = STABILITY_FOLDS, workers: int | None = None) -> dict:
    """Run the diagnosis on the bags under ``path``; write ``diagnosis.json`` and
    ``report.md`` (+ PNGs) into ``outdir`` if given. Returns the json dict.

    Raises DatasetError (one-line reason) for unusable input.
    """
    impacts = load_impacts(path)
    layer = detect_layer(impacts, layer)
    imps = usable(impacts, layer)
    train, test = split_impacts(imps, test_fraction)
    run = run_layer(layer, train, test, prior, config, progress, folds=folds, workers=workers)
    result = run.result
    result["input"] = str(path)
    if outdir is not None:
        from .report import write_diagnosis
        write_diagnosis(run, outdir, figures=figures)
    return result
