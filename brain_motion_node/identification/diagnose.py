"""``diagnose``: split, fit the baseline, analyse the residual, try the candidates, select.

1. Impacts are split by impact (:func:`.dataset.split_impacts`), never by sample.
2. The baseline is fitted on train (brain: k, c, d_x, d_z; sensing: nothing to fit).
3. The test residual is analysed (:mod:`.residual`).
4. Every candidate of the layer (:mod:`.candidates`) is fitted on train jointly with the
   baseline's free parameters (best of several starts; first the effect alone, then all),
   and scored on test.
5. Greedy forward selection: an effect is added to the current model only if it lowers
   the test nrmse by at least ``SELECT_MIN_DROP`` (relative) AND lowers the train AIC by
   at least ``SELECT_MIN_DAIC``; the best such effect is taken, up to ``MAX_EFFECTS``.
   ``selected.effect`` is null when nothing qualifies.
6. ``unexplained``: a generic black-box model of the remaining train residual
   (:func:`.residual.predictability`) still lowers the test nrmse by at least
   ``UNEXPLAINED_MIN_DROP``: the residual holds structure no selected effect explains.
   A selected effect with ``unexplained`` true is marked ``mimic: true`` (it may stand
   in for an effect outside the list).

Thresholds were fixed on the simulated cases (:mod:`.truth_sim`), before the real data
were run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..estimation import EstimatorConfig
from ..model import load_params
from .brain_layer import BASE_PARAMS, prepare_brain, predict_brain, with_params
from .candidates import BRAIN_BASE, candidates_for, not_applicable, public_name
from .dataset import detect_layer, load_impacts, split_impacts, usable
from .fitting import Problem, fit_model, start_grid
from .residual import analyse, predictability
from .sensing_layer import CHANNELS, prepare_sensing

__all__ = ["diagnose", "run_layer", "SELECT_MIN_DROP", "SELECT_MIN_DAIC", "UNEXPLAINED_MIN_DROP",
           "MAX_EFFECTS", "fit_baseline"]

SELECT_MIN_DROP = 0.10
SELECT_MIN_DAIC = 10.0
UNEXPLAINED_MIN_DROP = 0.10
MAX_EFFECTS = 3


def _metric_summary(m: dict) -> dict:
    if "channels" in m:
        return {"rmse": m["rmse"], "nrmse": m["nrmse"],
                "channels": {ch: m["channels"][ch] for ch in CHANNELS}}
    return {"rmse": m["rmse"], "nrmse": m["nrmse"]}


def fit_baseline(problem: Problem, prior):
    """Fit the layer's baseline on ``problem``; returns a FitResult."""
    if problem.layer == "sensing":
        return fit_model(problem, [], {}, [{}])
    free = [(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE]
    base = {n: getattr(prior, n) for n in BASE_PARAMS}
    starts = [dict(base), {**base, "k": base["k"] * 0.4, "c": base["c"] * 0.6},
              {**base, "k": base["k"] * 2.5, "c": base["c"] * 1.6}]
    return fit_model(problem, free, {}, starts)


def _fit_candidate(problem: Problem, current, cand, screen=None):
    """Fit ``cand`` added to the model ``current`` (a FitResult).

    ``screen(fit) -> bool``: if given, the joint fit is only done when the stage-1 fit
    (the effect alone, the rest held) passes it; otherwise the stage-1 fit is returned.
    """
    cfree = [(p.name, p.lo, p.hi) for p in cand.params]
    # stage 1: the effect alone from each start, the rest held at the current fit
    best = fit_model(problem, cfree, dict(current.params), start_grid(cand.params), max_nfev=40)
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


def _param_report(fit, names=None) -> dict:
    out = {}
    for n in (names if names is not None else fit.free):
        out[n] = {"value": float(fit.params[n]), "ci95": fit.ci95.get(n), "stderr": fit.stderr.get(n)}
    return out


@dataclass
class LayerRun:
    layer: str
    train: Problem
    test: Problem
    prior: object
    baseline: object
    result: dict


def run_layer(layer: str, train_imps, test_imps, prior=None, config=None, progress=None,
              discovery: bool = True, noise_floor_nrmse: float | None = None,
              noise_floor_unc: float = 0.0, skip_effects=()) -> LayerRun:
    """The whole diagnosis of one layer on given train/test impacts (returns the json dict
    in ``result`` and the fitted objects for the report)."""
    log = progress or (lambda s: None)
    t0 = time.perf_counter()
    prior = load_params(prior or "default")
    prep = prepare_brain if layer == "brain" else prepare_sensing
    train = Problem(layer, prep(train_imps, config), prior)
    test = Problem(layer, prep(test_imps, config), prior, scale=train.scale)
    log(f"{layer} layer: {len(train_imps)} train / {len(test_imps)} test impacts")
    base = fit_baseline(train, prior)
    base_train = train.metrics(base.params)
    base_test = test.metrics(base.params)
    log(f"baseline test nrmse {base_test['nrmse']:.4f}")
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
        lin_pred = [predict_brain(g, with_params(prior, base.params), [{}], model="linear")[0]
                    for g in train.groups]
        nl_pred = [p[0] for p in train.predict([base.params])]
        diffs = []
        for g, lp, npd in zip(train.groups, lin_pred, nl_pred):
            for j in range(lp.shape[0]):
                n = int(g.n[j])
                pk = float(np.max(np.abs(npd[j, :n]))) or 1.0
                diffs.append(float(np.max(np.abs(lp[j, :n] - npd[j, :n]))) / pk)
        baseline_json["linear_vs_nonlinear"] = {
            "median_max_abs_diff_over_peak": float(np.median(diffs)), "max": float(np.max(diffs)),
            "note": "the linearised model is not used for the fits; this says how much the "
                    "nonlinearity of the constrained model matters on these impacts"}

    # candidates (first round: each alone on the baseline)
    cands = [c for c in candidates_for(layer) if c.name not in skip_effects]
    first_round = {}
    cand_json = []
    for c in cands:
        fr = _fit_candidate(train, base, c)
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

    # ---- open-ended discovery (identification/discovery.py), after the list-based selection
    list_sel = {"effect": "+".join(public_name(next(c for c in cands if c.name == n)) for n in chosen) or None,
                "test": _metric_summary(current_test)}
    disc = None
    if discovery:
        from .discovery import discover
        disc = discover(train, test, current, chosen, target_nrmse=noise_floor_nrmse,
                        target_unc=noise_floor_unc, min_drop=SELECT_MIN_DROP, min_daic=SELECT_MIN_DAIC,
                        progress=log, baseline=base)
        if disc["terms"]:
            current, current_test, chosen = disc["fit"], disc["test"], disc["chosen"]
    # ---- end of discovery
    sel_pred_test = [p[0] for p in test.predict([current.params])]
    sel_res_test = test.residuals(current.params)
    sel_res_train = train.residuals(current.params)
    sel_pred_train = [p[0] for p in train.predict([current.params])]
    after = analyse(test, sel_res_test, sel_pred_test)
    after["predictability"] = predictability(train, test, sel_pred_train, sel_pred_test,
                                             sel_res_train, sel_res_test, metric)
    unexplained = bool(after["predictability"]["relative_drop"] >= UNEXPLAINED_MIN_DROP)
    if disc is not None and disc["reached_target"] is False:
        unexplained = True  # above the noise floor after the list and the library
    effect_names = [public_name(next(c for c in cands if c.name == n)) for n in chosen]
    sel_param_names = [p.name for n in chosen for p in next(c for c in cands if c.name == n).params]
    selected = {"effect": "+".join(effect_names) if effect_names else None, "effects": effect_names,
                "params": _param_report(current, sel_param_names),
                "baseline_params": _param_report(current, [n for n in current.free if n in BASE_PARAMS]),
                "train": _metric_summary(train.metrics(current.params)),
                "test": _metric_summary(current_test), "aic": current.aic, "steps": steps,
                "test_relative_drop": 1.0 - current_test["nrmse"] / base_test["nrmse"],
                "mimic": bool(unexplained and effect_names)}
    if disc is not None:
        selected["discovered_terms"] = [t["term"] for t in disc["terms"]]
        selected["params"].update({t["param"]: {"value": t["coefficient"], "ci95": t["ci95"],
                                                "stderr": current.stderr.get(t["param"])}
                                   for t in disc["terms"]})
        selected["list_selection"] = list_sel
        selected["list_complete"] = not disc["terms"]
        if disc["pruned"]:
            selected["mimic"] = True
            selected["note"] = ("the list selected " + ", ".join(p["effect"] for p in disc["pruned"])
                                + " but discovered terms explain the residual better; it was a stand-in "
                                  "(mimic) and was removed")
        elif disc["terms"] and list_sel["effect"]:
            selected["mimic"] = True
            selected["note"] = "the list selection was not complete: discovered terms were added to it"
    if selected["mimic"] and "note" not in selected:
        selected["note"] = ("the selected effect lowers the error but structure remains: it may be "
                            "standing in for an effect outside the candidate list")
    resid_spec = resid.pop("spectrum")  # kept for the figure, not for the json
    after_spec = after.pop("spectrum")
    result = {
        "layer": layer,
        "impacts": {"train": len(train_imps), "test": len(test_imps),
                    "train_names": [i.name for i in train_imps], "test_names": [i.name for i in test_imps]},
        "baseline": baseline_json,
        "residual": resid,
        "candidates": cand_json,
        "not_applicable": not_applicable(layer),
        "selected": selected,
        "residual_after_selection": after,
        "unexplained": unexplained,
        "discovered": [] if disc is None else [
            {k: t.get(k) for k in ("term", "coefficient", "ci95", "physics", "unit", "param", "shape", "formula")}
            for t in disc["terms"]],
        "discovery": None if disc is None else {
            "method": disc["method"], "rounds": disc["rounds"], "pruned": disc["pruned"],
            "target_nrmse": disc["target_nrmse"], "reached_target": disc["reached_target"],
            "before": list_sel, "after": {"test": _metric_summary(current_test)},
            "elapsed_s": disc["elapsed_s"]},
        "thresholds": {"select_min_relative_test_drop": SELECT_MIN_DROP, "select_min_delta_aic": SELECT_MIN_DAIC,
                       "unexplained_min_relative_drop": UNEXPLAINED_MIN_DROP, "n_eff_factor_q": train.q},
        "elapsed_s": time.perf_counter() - t0,
    }
    if layer == "sensing":
        from .downstream import downstream
        result["downstream"] = downstream(test, base.params, current.params, prior, config=config)
    run = LayerRun(layer, train, test, prior, base, result)
    run.selected_fit = current
    run.spectra = (resid_spec, after_spec)
    return run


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
             discovery: bool = True, noise_floor_nrmse: float | None = None) -> dict:
    """Run the diagnosis on the bags under ``path``; write ``diagnosis.json`` and
    ``report.md`` (+ PNGs) into ``outdir`` if given. Returns the json dict.

    Raises DatasetError (one-line reason) for unusable input.
    """
    impacts = load_impacts(path)
    layer = detect_layer(impacts, layer)
    imps = usable(impacts, layer)
    train, test = split_impacts(imps, test_fraction)
    run = run_layer(layer, train, test, prior, config, progress, discovery=discovery,
                    noise_floor_nrmse=noise_floor_nrmse)
    result = run.result
    result["input"] = str(path)
    if outdir is not None:
        from .report import write_diagnosis
        write_diagnosis(run, outdir, figures=figures)
    return result
