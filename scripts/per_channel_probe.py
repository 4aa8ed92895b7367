#!/usr/bin/env python3
"""Is the mouthguard's band limit (or gain) per channel? (docs/results.md, issue 15, "What remains")

    .venv/bin/python scripts/per_channel_probe.py OUT [--measured DIR] [--parts all|halves|both] [--folds K]

Fits fixed combinations of sensing effects jointly on train of the all-pairs split (67 train /
33 test, the split of ``scripts/real_pairs_loop.py``'s table of fixed combinations) and,
with ``--parts both``, of the two disjoint halves (and with ``--folds K`` of the K stability
folds of all pairs, :func:`.diagnose.fold_assignment`): the shared-corner forms of the candidate
list (``sensor_bandwidth_zero_phase``: one corner for the rates, one for the accelerations;
``sensor_gain``: one gain for each sensor) against per-channel forms (one zero-phase corner
per channel, ``fc0_<channel>_hz``; one gain per channel, ``gain_<channel>``; the forward
model in :mod:`brain_motion_node.identification.sensing_layer`). Each row: test nrmse (and
per channel), train AIC, parameters at a bound, the node's flag disagreements on the test
impacts, the median peak theta_b error. Per-channel forms start from the shared-corner fit
(warm start). Beside them two linear bounds fitted on train and scored on test: the
flexible bound of ``diagnose`` (a non-causal FIR of all twelve estimated channels per
reference channel) and a per-channel one (an FIR of the same channel of the misaligned
estimate only: the best any per-channel linear filter can do after the misalignment).
Writes ``OUT/per_channel.json`` / ``OUT/per_channel.md``; nothing measured goes into the
repository. Exit 2 with one line if the data are absent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.candidates import Param, candidates_for  # noqa: E402
from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts, split_impacts  # noqa: E402
from brain_motion_node.identification.downstream import downstream  # noqa: E402
from brain_motion_node.identification.fitting import Problem, fit_model, start_grid  # noqa: E402
from brain_motion_node.identification.noise_floor import flexible_bound  # noqa: E402
from brain_motion_node.identification.sensing_layer import (BAND_KEYS, CHANNELS, GAIN_KEYS,  # noqa: E402
                                                            predict_one, prepare_sensing)
from brain_motion_node.model import load_params  # noqa: E402

#: The per-channel forms (same bounds as their shared-corner twins in candidates.py).
PER_CHANNEL = {
    "band_per_channel": tuple(Param(k, "Hz", 20.0, 450.0, ()) for k in BAND_KEYS),
    "gain_per_channel": tuple(Param(k, "-", -0.6, 2.0, ()) for k in GAIN_KEYS),
}

COMBOS = (
    ("sensor_misalignment", "sensor_bandwidth_zero_phase"),
    ("sensor_misalignment", "sensor_gain", "sensor_bandwidth_zero_phase"),
    ("sensor_misalignment", "band_per_channel"),
    ("sensor_misalignment", "gain_per_channel"),
    ("sensor_misalignment", "sensor_gain", "band_per_channel"),
    ("sensor_misalignment", "gain_per_channel", "sensor_bandwidth_zero_phase"),
    ("sensor_misalignment", "gain_per_channel", "band_per_channel"),
)


def _warm(name: str, start: dict) -> list[dict]:
    """Start of a per-channel form from the shared-corner values already fitted."""
    if name == "band_per_channel":
        fw, ff = start.get("fcw0_hz", 55.0), start.get("fcf0_hz", 45.0)
        return [{k: (fw if c < 3 else ff) for c, k in enumerate(BAND_KEYS)}]
    gw, gf = start.get("gain_w", 0.0), start.get("gain_f", 0.0)
    return [{k: (gw if c < 3 else gf) for c, k in enumerate(GAIN_KEYS)}]


def _params_of(name, C):
    return PER_CHANNEL[name] if name in PER_CHANNEL else C[name].params


def diagonal_fir(train: Problem, test: Problem, phi: dict, taps: int = 20, ridge: float = 1e-6) -> dict:
    """Per-channel linear bound: each reference channel as a non-causal FIR (+/- taps samples)
    of the same channel of the misaligned estimate only, least squares on train, test nrmse."""
    def design(g):
        x = predict_one(g, phi)
        M, N, _ = x.shape
        X = np.zeros((M, N, 6, 2 * taps + 1))
        for k, lag in enumerate(range(-taps, taps + 1)):
            if lag >= 0:
                X[:, lag:, :, k] = x[:, :N - lag]
            else:
                X[:, :N + lag, :, k] = x[:, -lag:]
        return X
    W = []
    Xtr = [design(g) for g in train.groups]
    for c in range(6):
        G = sum(X[..., c, :][np.isfinite(g.ref[..., c])].T @ X[..., c, :][np.isfinite(g.ref[..., c])]
                for g, X in zip(train.groups, Xtr))
        b = sum(X[..., c, :][np.isfinite(g.ref[..., c])].T @ g.ref[..., c][np.isfinite(g.ref[..., c])]
                for g, X in zip(train.groups, Xtr))
        W.append(np.linalg.solve(G + ridge * np.trace(G) / len(G) * np.eye(len(G)), b))
    per = []
    for g in test.groups:
        X = design(g)
        for j in range(X.shape[0]):
            row = []
            for c in range(6):
                m = np.isfinite(g.ref[j, :, c])
                r = X[j, m, c, :] @ W[c] - g.ref[j, m, c]
                row.append(float(np.sqrt(np.mean(r ** 2)) / np.max(np.abs(g.ref[j, m, c]))))
            per.append(row)
    med = np.median(np.array(per), axis=0)
    return {"nrmse": float(med.mean()), "per_channel": dict(zip(CHANNELS, map(float, med)))}


def probe(train_imps, test_imps, label: str) -> dict:
    C = {c.name: c for c in candidates_for("sensing")}
    prior = load_params("default")
    train = Problem("sensing", prepare_sensing(train_imps), prior)
    test = Problem("sensing", prepare_sensing(test_imps), prior, scale=train.scale)
    rows = []
    fits = {}
    for combo in COMBOS:
        t0 = time.perf_counter()
        # warm start: the fit of the longest already-fitted prefix (shared forms first)
        start = {}
        for n in combo:
            if n in PER_CHANNEL:
                starts = _warm(n, start)
                # the shared twin is replaced, not stacked
                drop = ("fcw0_hz", "fcf0_hz") if n == "band_per_channel" else ("gain_w", "gain_f")
                start = {k: v for k, v in start.items() if k not in drop}
            else:
                starts = start_grid(C[n].params)
            free_n = [(p.name, p.lo, p.hi) for p in _params_of(n, C)]
            start = dict(fit_model(train, free_n, dict(start), starts, max_nfev=40).params)
        # prefer the shared-corner fit of the same combination as the start of the joint fit
        shared = tuple("sensor_bandwidth_zero_phase" if n == "band_per_channel" else
                       "sensor_gain" if n == "gain_per_channel" else n for n in combo)
        joint_starts = [start]
        if shared in fits and shared != combo:
            s = dict(fits[shared])
            for n in combo:
                if n in PER_CHANNEL:
                    s.update(_warm(n, s)[0])
                    for k in (("fcw0_hz", "fcf0_hz") if n == "band_per_channel" else ("gain_w", "gain_f")):
                        s.pop(k, None)
            joint_starts.append(s)
        free = [(p.name, p.lo, p.hi) for n in combo for p in _params_of(n, C)]
        fr = fit_model(train, free, {}, joint_starts)
        fits[combo] = fr.params
        m = test.metrics(fr.params)
        d = downstream(test, {}, fr.params, prior)
        rows.append({"effects": list(combo), "n_params": len(free), "test_nrmse": m["nrmse"],
                     "test_channels": {k: v["nrmse"] for k, v in m["channels"].items()},
                     "per_impact": [q["nrmse"] for q in m["per_impact"]],
                     "train_nrmse": train.metrics(fr.params)["nrmse"], "aic": fr.aic, "at_bound": fr.at_bound,
                     "params": fr.params, "ci95": fr.ci95, "ci95_robust": fr.ci95_robust,
                     "flags": d["selected"]["flag_disagreements"], "impacts": d["impacts"],
                     "flags_baseline": d["baseline"]["flag_disagreements"],
                     "peak_error": d["selected"]["median_abs_peak_error"], "elapsed_s": time.perf_counter() - t0})
        print(f"{label}: {_row_md(rows[-1])}  ({rows[-1]['elapsed_s']:.0f} s)", flush=True)
    # paired over the test impacts: each per-channel form against its shared-corner twin
    by = {tuple(r["effects"]): r for r in rows}
    for r in rows:
        twin = tuple("sensor_bandwidth_zero_phase" if n == "band_per_channel" else
                     "sensor_gain" if n == "gain_per_channel" else n for n in r["effects"])
        if twin != tuple(r["effects"]) and twin in by:
            d = np.array(r["per_impact"]) - np.array(by[twin]["per_impact"])
            r["vs_shared"] = {"twin": list(twin), "mean_diff": float(d.mean()),
                              "z": float(d.mean() / (d.std(ddof=1) / math.sqrt(d.size))),
                              "relative_drop": 1.0 - r["test_nrmse"] / by[twin]["test_nrmse"],
                              "daic": by[twin]["aic"] - r["aic"]}
    base = test.metrics({})
    flex = flexible_bound(train, test)
    phi = {k: v for k, v in fits[COMBOS[0]].items() if k.startswith("phi")}
    diag = diagonal_fir(train, test, phi)
    return {"label": label, "n_train": len(train_imps), "n_test": len(test_imps),
            "baseline_test_nrmse": base["nrmse"],
            "baseline_channels": {k: v["nrmse"] for k, v in base["channels"].items()},
            "rows": rows, "flexible_bound": flex["nrmse"], "flexible_channels": flex["per_channel"],
            "diagonal_fir": diag["nrmse"], "diagonal_fir_channels": diag["per_channel"]}


LABELS = {"sensor_misalignment": "misalignment", "sensor_gain": "gain (shared)",
          "sensor_bandwidth_zero_phase": "band (shared)", "band_per_channel": "band per channel",
          "gain_per_channel": "gain per channel"}


def _name(combo) -> str:
    return " + ".join(LABELS.get(e, e) for e in combo)


def _row_md(r) -> str:
    ps = ", ".join(f"{k.replace('_hz', '')} {v:.3g}" for k, v in r["params"].items() if not k.startswith("phi"))
    ch = " / ".join(f"{r['test_channels'][c]:.3f}" for c in CHANNELS)
    return (f"| {_name(r['effects'])} | {r['n_params']} | {r['test_nrmse']:.4f} | {ch} | {r['aic']:.0f} | "
            f"{', '.join(r['at_bound']) or '-'} | {r['flags']} of {r['impacts']} | {r['peak_error']:.1%} | {ps} |")


def summary(parts: list[dict]) -> str:
    """One row per part: the shared-corner forms against the per-channel ones (test nrmse,
    change, paired z over the test impacts - negative: per-channel better - train AIC
    difference, flags) and the two linear bounds."""
    L = ["| part | misalignment + band: shared -> per channel (change, paired z, train dAIC) | corners per channel, Hz "
         "(omega_x, y, z, f_x, y, z) | flags | + shared gain: shared band -> per-channel band (change, z) | "
         "misalignment + gain + band, all per channel (change, z; flags) | FIR bounds: 12 channels / per channel |",
         "|---|---|---|---|---|---|---|"]
    for p in parts:
        r = p["rows"]
        a, b = r[0], r[2]
        va, vb, vc = b["vs_shared"], r[4]["vs_shared"], r[6]["vs_shared"]
        cs = ", ".join(f"{b['params'][k]:.0f}" for k in BAND_KEYS)
        L.append(f"| {p['label']} | {a['test_nrmse']:.4f} -> {b['test_nrmse']:.4f} ({-va['relative_drop']:+.1%}, "
                 f"{va['z']:+.1f}, {-va['daic']:.0f}) | {cs} | {a['flags']} -> {b['flags']} of {a['impacts']} | "
                 f"{r[1]['test_nrmse']:.4f} -> {r[4]['test_nrmse']:.4f} ({-vb['relative_drop']:+.1%}, {vb['z']:+.1f}) | "
                 f"{r[6]['test_nrmse']:.4f} ({-vc['relative_drop']:+.1%}, {vc['z']:+.1f}; {r[1]['flags']} -> "
                 f"{r[6]['flags']}) | {p['flexible_bound']:.4f} / {p['diagonal_fir']:.4f} |")
    return "\n".join(L) + "\n\n"


def markdown(parts: list[dict]) -> str:
    L = [summary(parts)]
    for p in parts:
        L.append(f"{p['label']} ({p['n_train']} train / {p['n_test']} test): baseline {p['baseline_test_nrmse']:.4f}, "
                 f"flexible bound (FIR of all 12 channels) {p['flexible_bound']:.4f}, per-channel FIR bound "
                 f"{p['diagonal_fir']:.4f}\n")
        L.append("| model | parameters | test nrmse | per channel (omega_x / y / z / f_x / y / z) | train AIC | "
                 "at a bound | flags wrong | median peak theta_b error | fitted |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in p["rows"]:
            L.append(_row_md(r))
        L.append("")
        for r in p["rows"]:
            v = r.get("vs_shared")
            if v:
                L.append(f"- {_name(r['effects'])} vs {_name(v['twin'])}: test nrmse {-v['relative_drop']:+.1%}, "
                         f"paired per-impact difference {v['mean_diff']:+.4f} (z {v['z']:+.1f}), train AIC "
                         f"{v['daic']:.0f} lower")
        L.append("")
        for key, lab in (("baseline_channels", "baseline"), ("flexible_channels", "flexible bound"),
                         ("diagonal_fir_channels", "per-channel FIR bound")):
            L.append(f"| {lab} | - | {np.mean(list(p[key].values())):.4f} | "
                     + " / ".join(f"{p[key][c]:.3f}" for c in CHANNELS) + " | - | - | - | - | - |")
        L.append("")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--measured", default=None)
    ap.add_argument("--parts", choices=("all", "halves", "both"), default="all")
    ap.add_argument("--folds", type=int, default=0,
                    help="also the K folds of all pairs (diagnose's stability folds: fold k test, the rest train)")
    a = ap.parse_args(argv)
    measured = Path(a.measured or os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
    out = Path(a.out)
    try:
        imps = pair_impacts(measured / "mouthguard_pairs.npz", out)
    except FileNotFoundError as e:
        print(f"per_channel_probe: error: {e}", file=sys.stderr)
        return 2
    parts = []
    if a.parts in ("all", "both"):
        parts.append(("all pairs", imps))
    if a.parts in ("halves", "both"):
        ha, hb = disjoint_parts(imps, 2)
        parts += [("half A", ha), ("half B", hb)]
    res = []
    for label, part in parts:
        tr, te = split_impacts(part, 1.0 / 3.0)
        res.append(probe(tr, te, label))
        (out / "per_channel.json").write_text(json.dumps(res, indent=1, default=float))
    if a.folds:
        from brain_motion_node.identification.diagnose import fold_assignment
        fa = fold_assignment(imps, a.folds)
        for k in range(a.folds):
            tr = [i for i, f in zip(imps, fa) if f != k]
            te = [i for i, f in zip(imps, fa) if f == k]
            res.append(probe(tr, te, f"all pairs, fold {k}"))
        (out / "per_channel.json").write_text(json.dumps(res, indent=1, default=float))
    md = markdown(res)
    (out / "per_channel.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
