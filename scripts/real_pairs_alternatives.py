#!/usr/bin/env python3
"""Are two alternative second effects distinguishable on held-out impacts? (docs/results.md,
issue 15: the all-pairs folds split between ``sensor_gain`` and
``sensor_bandwidth_zero_phase``.)

    .venv/bin/python scripts/real_pairs_alternatives.py OUT [--measured DIR] [--part all|A|B]

On the 5 folds of a part of the measured mouthguard pairs (the folds of the stability check,
:func:`.diagnose.fold_assignment`), fits on each fold's train impacts the baseline and the
fixed models misalignment + gain, misalignment + band limit and misalignment + gain + band
limit (effect by effect, as the selection adds them), scores them on the fold's test
impacts, and prints per fold: each model's test nrmse, train AIC, and the first-round
test-nrmse drop and AIC drop of gain and band limit alone (the 10 % / 10 rule of the
selection's first step). Then over all held-out impacts (each scored by the fold that held
it out: cross-validated predictions of every impact): the selection statistic of each model
and the near-tie rule's bootstrap share between the two alternatives. Writes
``OUT/alternatives.json``. Exit 2 with one line if the data are absent.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts  # noqa: E402
from brain_motion_node.identification.diagnose import (SELECT_MIN_DAIC, SELECT_MIN_DROP, STABILITY_FOLDS,  # noqa: E402
                                                       _internal_names, fit_baseline, fit_effects,
                                                       fold_assignment, per_impact_values,
                                                       selection_statistic, tie_share)
from brain_motion_node.identification.fitting import Problem  # noqa: E402
from brain_motion_node.identification.sensing_layer import prepare_sensing  # noqa: E402
from brain_motion_node.model import load_params  # noqa: E402

MODELS = {"misalignment + gain": ["sensor_misalignment", "sensor_gain"],
          "misalignment + band limit": ["sensor_misalignment", "sensor_bandwidth_zero_phase"],
          "misalignment + gain + band limit": ["sensor_misalignment", "sensor_bandwidth_zero_phase", "sensor_gain"]}
ALONE = {"gain": ["sensor_gain"], "band limit": ["sensor_bandwidth_zero_phase"],
         "misalignment": ["sensor_misalignment"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--measured", default=None)
    ap.add_argument("--part", default="all", choices=("all", "A", "B"))
    a = ap.parse_args(argv)
    measured = Path(a.measured or os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        imps = pair_impacts(measured / "mouthguard_pairs.npz", out)
    except FileNotFoundError as e:
        print(f"real_pairs_alternatives: error: {e}", file=sys.stderr)
        return 2
    if a.part != "all":
        imps = disjoint_parts(imps, 2)["AB".index(a.part)]
    prior = load_params("default")
    fa = fold_assignment(imps, STABILITY_FOLDS)
    held = {m: [] for m in ["baseline", *MODELS]}
    rows = []
    for k in range(STABILITY_FOLDS):
        tr = Problem("sensing", prepare_sensing([i for i, f in zip(imps, fa) if f != k]), prior)
        te = Problem("sensing", prepare_sensing([i for i, f in zip(imps, fa) if f == k]), prior, scale=tr.scale)
        base = fit_baseline(tr, prior)
        bt = te.metrics(base.params)
        row = {"fold": k, "test_impacts": te.n_impacts, "baseline_test_nrmse": bt["nrmse"], "alone": {}, "models": {}}
        held["baseline"].append(per_impact_values(bt))
        for name, eff in ALONE.items():
            f = fit_effects(tr, prior, _internal_names("sensing", eff), base=base)
            m = te.metrics(f.params)
            row["alone"][name] = {"test_nrmse": m["nrmse"], "test_relative_drop": 1 - m["nrmse"] / bt["nrmse"],
                                  "delta_aic": base.aic - f.aic,
                                  "passes": bool(1 - m["nrmse"] / bt["nrmse"] >= SELECT_MIN_DROP
                                                 and base.aic - f.aic >= SELECT_MIN_DAIC)}
        vals = {}
        for name, eff in MODELS.items():
            f = fit_effects(tr, prior, _internal_names("sensing", eff), base=base)
            m = te.metrics(f.params)
            vals[name] = per_impact_values(m)
            held[name].append(vals[name])
            row["models"][name] = {"test_nrmse": m["nrmse"], "train_aic": f.aic}
        g, b = vals["misalignment + gain"], vals["misalignment + band limit"]
        best, opt = (g, b) if selection_statistic(g) <= selection_statistic(b) else (b, g)
        row["share_alternatives"] = tie_share(best, opt)
        rows.append(row)
        print(f"fold {k}: baseline {bt['nrmse']:.4f}; alone: " + ", ".join(
            f"{n} {v['test_nrmse']:.4f} ({v['test_relative_drop']:+.1%}, dAIC {v['delta_aic']:.0f}"
            f"{'' if v['passes'] else ', fails the rule'})" for n, v in row["alone"].items()) + "; models: " + ", ".join(
            f"{n} {v['test_nrmse']:.4f} (AIC {v['train_aic']:.0f})" for n, v in row["models"].items())
            + f"; share gain vs band {row['share_alternatives']:.3f}", flush=True)
    pooled = {m: np.concatenate(v) for m, v in held.items()}
    stat = {m: float(selection_statistic(v)) for m, v in pooled.items()}
    g, b = pooled["misalignment + gain"], pooled["misalignment + band limit"]
    best, opt = (g, b) if stat["misalignment + gain"] <= stat["misalignment + band limit"] else (b, g)
    res = {"part": a.part, "folds": rows, "held_out_nrmse": stat, "held_out_impacts": int(g.shape[0]),
           "held_out_share_gain_vs_band": tie_share(best, opt),
           "held_out_share_gain_vs_band_4000": tie_share(best, opt, draws=4000),
           "held_out_per_channel_median": {m: np.median(v, axis=0).tolist() for m, v in pooled.items()},
           "held_out_mean_of_impact_means": {m: float(np.mean(v)) for m, v in pooled.items()}}
    d = g.mean(axis=1) - b.mean(axis=1)
    res["held_out_gain_minus_band_mean_z"] = float(d.mean() / (d.std(ddof=1) / np.sqrt(d.size)))
    res["held_out_gain_better_impacts"] = int(np.sum(d < 0))
    print("held out (" + str(res["held_out_impacts"]) + " impacts): " + ", ".join(f"{m} {v:.4f}" for m, v in stat.items())
          + f"; bootstrap share (no worse) of the worse alternative {res['held_out_share_gain_vs_band']:.3f}; "
          f"per-impact mean z gain - band {res['held_out_gain_minus_band_mean_z']:+.2f}; gain better on "
          f"{res['held_out_gain_better_impacts']} impacts")
    (out / f"alternatives_{a.part}.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
