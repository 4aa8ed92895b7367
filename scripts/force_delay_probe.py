#!/usr/bin/env python3
"""Is the mouthguard's accelerometer late against its gyro? (docs/results.md, issue 15, "What remains")

    .venv/bin/python scripts/force_delay_probe.py OUT [--measured DIR]

On the all-pairs split (67 train / 33 test, as ``scripts/real_pairs_loop.py``) and on each
half of :func:`.dataset.disjoint_parts` (split 2/3 : 1/3 the same way), fits
``sensor_misalignment + sensor_bandwidth_zero_phase`` jointly on train, then the same with
one more parameter, ``tauf_s``: the accelerometer's channels shifted against the gyro's
(:func:`.sensing_layer.predict_one`; not a candidate). Prints per part the test nrmse of
both (the selection's statistic), the paired per-impact difference over its standard error
(z < 0: the delay helps per impact), the train AIC difference and the fitted delay with its
local 95 % interval. The thread of docs/results.md: a throwaway transfer function of the
reference over the corrected mouthguard showed f_x lagging by about 1 ms at 14-39 Hz.
Exit 2 with one line if the data are absent.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.candidates import candidates_for  # noqa: E402
from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts, split_impacts  # noqa: E402
from brain_motion_node.identification.fitting import Problem, fit_model, start_grid  # noqa: E402
from brain_motion_node.identification.sensing_layer import prepare_sensing  # noqa: E402
from brain_motion_node.model import load_params  # noqa: E402

EFFECTS = ("sensor_misalignment", "sensor_bandwidth_zero_phase")


def probe(part, label: str) -> dict:
    C = {c.name: c for c in candidates_for("sensing")}
    prior = load_params("default")
    tr, te = split_impacts(part, 1.0 / 3.0)
    train = Problem("sensing", prepare_sensing(tr), prior)
    test = Problem("sensing", prepare_sensing(te), prior, scale=train.scale)
    start = {}
    for n in EFFECTS:  # greedy warm start, then the joint fit
        start = dict(fit_model(train, [(p.name, p.lo, p.hi) for p in C[n].params], dict(start),
                               start_grid(C[n].params), max_nfev=40).params)
    free = [(p.name, p.lo, p.hi) for n in EFFECTS for p in C[n].params]
    a = fit_model(train, free, {}, [start])
    b = fit_model(train, free + [("tauf_s", -0.01, 0.01)], {},
                  [dict(a.params, tauf_s=s) for s in (-0.001, 0.001)])
    ma, mb = test.metrics(a.params), test.metrics(b.params)
    d = np.array([q["nrmse"] for q in mb["per_impact"]]) - np.array([q["nrmse"] for q in ma["per_impact"]])
    out = {"part": label, "test_nrmse": ma["nrmse"], "test_nrmse_with_delay": mb["nrmse"],
           "relative_drop": 1.0 - mb["nrmse"] / ma["nrmse"],
           "paired_z": float(d.mean() / (d.std(ddof=1) / math.sqrt(d.size))),
           "delta_aic": a.aic - b.aic, "tauf_ms": b.params["tauf_s"] * 1e3,
           "tauf_ci95_ms": [x * 1e3 for x in b.ci95["tauf_s"]]}
    print(f"| {label} | {out['test_nrmse']:.4f} -> {out['test_nrmse_with_delay']:.4f} "
          f"({out['relative_drop']:+.1%}) | {out['paired_z']:+.2f} | {out['delta_aic']:.0f} | "
          f"{out['tauf_ms']:.3f} [{out['tauf_ci95_ms'][0]:.3f}, {out['tauf_ci95_ms'][1]:.3f}] |", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--measured", default=None)
    a = ap.parse_args(argv)
    measured = Path(a.measured or os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
    try:
        imps = pair_impacts(measured / "mouthguard_pairs.npz", Path(a.out))
    except FileNotFoundError as e:
        print(f"force_delay_probe: error: {e}", file=sys.stderr)
        return 2
    print("| part | misalignment + band limit, test nrmse -> with tau_f (drop) | paired z | train dAIC | "
          "tau_f ms [95 %] |\n|---|---|---|---|---|")
    half_a, half_b = disjoint_parts(imps, 2)
    for label, part in (("all pairs", imps), ("half A", half_a), ("half B", half_b)):
        probe(part, label)
    return 0


if __name__ == "__main__":
    sys.exit(main())
