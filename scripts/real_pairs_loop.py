#!/usr/bin/env python3
"""One more turn of the loop on the measured mouthguard pairs (docs/results.md, issue 15).

    .venv/bin/python scripts/real_pairs_loop.py OUT [--measured DIR] [--folds 5]

Imports ``mouthguard_pairs.npz`` into one bag per impact (``OUT/mouthguard_bags``), then
runs the sensing-layer diagnosis

- *before*: what ``diagnose`` did two rounds ago: the candidate list without
  ``sensor_bandwidth`` and ``sensor_bandwidth_zero_phase``, the main split only, no
  discovery, plain greedy;
- *greedy*: the first round of issue 15: the current list, plain greedy (no near-tie
  rule), the ``--folds``-fold stability; without discovery (on these data no discovered
  term survives the folds, and it is the slow part);
- *after*: what ``brain-motion diagnose`` does now: the current list with the near-tie
  rule, the noise floor, discovery when the list's model stays above it, the
  ``--folds``-fold stability of the whole selection (an effect or a term reported only if
  in >= 80 % of the folds);

on all pairs (the usual hash split, 67 train / 33 test) and on the two disjoint halves
(:func:`.dataset.disjoint_parts`: alternate impacts in ``crc32(name)`` order, 50 each - the
halves of ``tests/test_identification_loop.py``; each split by the same hash rule); the per-fold
answers of the *after* runs come from their stability check. Writes ``OUT/loop.json`` and
``OUT/loop.md`` (the tables of docs/results.md) and prints them. Nothing measured is
written into the repository. Exit 2 with one line if the data are absent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts, split_impacts  # noqa: E402
from brain_motion_node.identification.diagnose import run_layer  # noqa: E402

NEW = ("sensor_bandwidth", "sensor_bandwidth_zero_phase")


STAGES = ("before", "greedy", "after")


def _one(train, test, stage: str, folds: int = 5) -> dict:
    t = time.perf_counter()
    if stage == "before":  # the previous round: no band-limit candidates, main split only, plain greedy
        run = run_layer("sensing", train, test, discovery=False, skip_effects=NEW, folds=0, tie_z=None)
    elif stage == "greedy":  # the first round of issue 15 (main before this branch), without discovery
        run = run_layer("sensing", train, test, discovery=False, folds=folds, tie_z=None)
    else:  # what brain-motion diagnose does now
        run = run_layer("sensing", train, test, discovery=True, folds=folds)
    r = run.result
    s = r["selected"]
    d = r["downstream"]
    st = r.get("stability") or {}
    return {"baseline_test_nrmse": r["baseline"]["test"]["nrmse"],
            "list_selection": s["list_selection"]["effect"],
            "list_test_nrmse": s["list_selection"]["test"]["nrmse"],
            "main_split_effects": s["main_split_effects"],
            "selected": s["effect"], "effects": s["effects"], "test_nrmse": s["test"]["nrmse"],
            "ambiguous": s.get("ambiguous", []),
            "channels": {k: v["nrmse"] for k, v in s["test"]["channels"].items()},
            "params": {k: {"value": v["value"], "ci95": v["ci95"], "ci95_robust": v.get("ci95_robust"),
                           "ci95_fold": v.get("ci95_fold")} for k, v in s["params"].items()},
            "discovered": r["discovered"], "pruned": r["discovery"]["pruned"],
            "discovery_triggered": r["discovery"]["triggered"],
            "main_split_terms": r["discovery"]["main_split_terms"],
            "noise_floor": r["residual"]["noise_floor"]["nrmse"],
            "flexible_bound": r["residual"]["flexible_bound"]["nrmse"],
            "noise_floor_uncertainty": r["residual"]["noise_floor"]["uncertainty"],
            "unexplained": r["unexplained"], "unexplained_reasons": r["unexplained_reasons"], "mimic": s["mimic"],
            "still_predictable": r["residual_after_selection"]["predictability"]["relative_drop"],
            "stability": {k: st.get(k) for k in ("frequency", "list_frequency", "discovered_frequency", "per_fold",
                                                 "ambiguous_fold_ties")},
            "heldout_check": st.get("heldout_check"),
            "flags_reference": d["flags_reference"], "impacts_test": d["impacts"],
            "flag_disagreements_baseline": d["baseline"]["flag_disagreements"],
            "flag_disagreements_selected": d["selected"]["flag_disagreements"],
            "peak_error_selected": d["selected"]["median_abs_peak_error"],
            "steps": s["steps"], "timings": r["timings"], "elapsed_s": time.perf_counter() - t}


def transfer_table(imps, bands_hz=(4, 12, 20, 31, 51, 78, 102, 156)) -> str:
    """H1 of reference over the baseline estimate per channel (gain, phase, coherence) at a
    few frequencies, pooled over the impacts (Hann window, 256-point FFT): a filter on one
    side shows as gain < 1 with (zero-phase) or without (causal) a lag."""
    import numpy as np
    from brain_motion_node.identification.sensing_layer import CHANNELS, prepare_sensing, predict_one
    g = prepare_sensing(imps)[0]
    est = predict_one(g, {})
    ref = np.nan_to_num(g.ref)
    nfft = 256
    f = np.fft.rfftfreq(nfft, g.dt_s)
    idx = [int(np.argmin(abs(f - b))) for b in bands_hz]
    win = np.hanning(est.shape[1])[None, :]
    L = ["| channel | " + " | ".join(f"{f[i]:.0f} Hz" for i in idx) + " |", "|---|" + "---|" * len(idx)]
    for c, ch in enumerate(CHANNELS):
        X = np.fft.rfft(est[..., c] * win, nfft, axis=1)
        Y = np.fft.rfft(ref[..., c] * win, nfft, axis=1)
        sxy = (np.conj(X) * Y).sum(0)
        sxx = (abs(X) ** 2).sum(0)
        syy = (abs(Y) ** 2).sum(0)
        H = sxy / sxx
        coh = abs(sxy) ** 2 / (sxx * syy)
        L.append(f"| {ch} | " + " | ".join(f"{abs(H[i]):.2f} / {np.degrees(np.angle(H[i])):+.0f} deg / {coh[i]:.2f}"
                                             for i in idx) + " |")
    return "\n".join(L) + "\n"


COMBOS = (("sensor_misalignment", "sensor_mount_dynamics"), ("sensor_misalignment", "sensor_gain"),
          ("sensor_misalignment", "sensor_bandwidth_zero_phase"),
          ("sensor_misalignment", "sensor_gain", "sensor_bandwidth_zero_phase"),
          ("sensor_misalignment", "sensor_gain", "sensor_mount_dynamics"))


def combo_table(train_imps, test_imps) -> tuple[str, list]:
    """Fixed combinations of effects fitted jointly on train (each effect's start from its
    own fit, added one after the other), scored on test, with the downstream flags."""
    from brain_motion_node.identification.candidates import candidates_for
    from brain_motion_node.identification.downstream import downstream
    from brain_motion_node.identification.fitting import Problem, fit_model, start_grid
    from brain_motion_node.identification.sensing_layer import prepare_sensing
    from brain_motion_node.model import load_params
    C = {c.name: c for c in candidates_for("sensing")}
    prior = load_params("default")
    train = Problem("sensing", prepare_sensing(train_imps), prior)
    test = Problem("sensing", prepare_sensing(test_imps), prior, scale=train.scale)
    rows = []
    L = ["| model | test nrmse | train AIC | parameters at a bound | flags wrong | median peak theta_b error |",
         "|---|---|---|---|---|---|"]
    for combo in COMBOS:
        start = {}
        for n in combo:
            start = dict(fit_model(train, [(p.name, p.lo, p.hi) for p in C[n].params], dict(start),
                                   start_grid(C[n].params), max_nfev=40).params)
        free = [(p.name, p.lo, p.hi) for n in combo for p in C[n].params]
        fr = fit_model(train, free, {}, [start])
        m = test.metrics(fr.params)
        d = downstream(test, {}, fr.params, prior)
        rows.append({"effects": combo, "test_nrmse": m["nrmse"], "aic": fr.aic, "at_bound": fr.at_bound,
                     "params": fr.params, "flags": d["selected"]["flag_disagreements"], "impacts": d["impacts"],
                     "peak_error": d["selected"]["median_abs_peak_error"]})
        ps = ", ".join(f"{k} {v:.3g}" for k, v in fr.params.items() if not k.startswith("phi"))
        L.append(f"| {' + '.join(e.replace('sensor_', '') for e in combo)} ({ps}) | {m['nrmse']:.4f} | "
                 f"{fr.aic:.0f} | {', '.join(fr.at_bound) or '-'} | {d['selected']['flag_disagreements']} of "
                 f"{d['impacts']} | {d['selected']['median_abs_peak_error']:.1%} |")
        print(L[-1], flush=True)
    return "\n".join(L) + "\n", rows


def _fmt_params(p: dict, keys) -> str:
    out = []
    for k in keys:
        if k in p:
            v = p[k]
            ci = v["ci95"]
            out.append(f"{k} {v['value']:.3g}" + (f" [{ci[0]:.3g}, {ci[1]:.3g}]" if ci else ""))
    return "; ".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--measured", default=None)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--h1-only", action="store_true", help="only the transfer-function table")
    ap.add_argument("--stages", default=",".join(STAGES),
                    help="comma-separated stages to run (default: all; 'before' and 'greedy' do not use the tie rule)")
    ap.add_argument("--no-combos", action="store_true", help="skip the fixed-combinations table")
    ap.add_argument("--parts", default="all pairs,half A,half B", help="comma-separated parts to run")
    a = ap.parse_args(argv)
    measured = Path(a.measured or os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
    out = Path(a.out)
    try:
        imps = pair_impacts(measured / "mouthguard_pairs.npz", out)
    except FileNotFoundError as e:
        print(f"real_pairs_loop: error: {e}", file=sys.stderr)
        return 2
    h1 = transfer_table(imps)
    print("H1 reference / baseline estimate (gain / phase / coherence):\n" + h1, flush=True)
    if a.h1_only:
        return 0
    # the halves of tests/test_identification_loop.py: interleaved in crc32(name) order
    half_a, half_b = disjoint_parts(imps, 2)
    parts = {"all pairs": imps, "half A": half_a, "half B": half_b}
    parts = {k: v for k, v in parts.items() if k in a.parts.split(",")}
    stages = [s for s in STAGES if s in a.stages.split(",")]
    res = {"parts": {}, "folds": {}, "stages": stages}
    tr_all, te_all = split_impacts(imps, 1.0 / 3.0)
    combos_md, res["combos"] = ("(not run)\n", []) if a.no_combos else combo_table(tr_all, te_all)
    for label, part in parts.items():
        tr, te = split_impacts(part, 1.0 / 3.0)
        res["parts"][label] = {}
        for stage in stages:
            res["parts"][label][stage] = _one(tr, te, stage, a.folds)
            x = res["parts"][label][stage]
            print(f"{label:24s} {stage:6s} {x['selected']} + {len(x['discovered'])} terms, test nrmse "
                  f"{x['baseline_test_nrmse']:.4f} -> {x['test_nrmse']:.4f} (floor {x['noise_floor']:.4f}, flexible "
                  f"{x['flexible_bound']:.4f}), flags "
                  f"{x['flag_disagreements_baseline']} -> {x['flag_disagreements_selected']}/{x['impacts_test']}, "
                  f"unexplained {x['unexplained']} ({x['elapsed_s']:.0f} s)", flush=True)
            (out / "loop.json").write_text(json.dumps(res, indent=1, default=str))  # partial results
    (out / "loop.json").write_text(json.dumps(res, indent=1, default=str))
    md = ("H1 reference / baseline estimate, all pairs (gain / phase / coherence):\n\n" + h1 + "\n"
          + "Fixed combinations, all-pairs split:\n\n" + combos_md + "\n" + _markdown(res))
    (out / "loop.md").write_text(md)
    print(md)
    return 0


def _markdown(res) -> str:
    L = ["| part | stage | list selection (main split) | reported: effects + discovered terms (>= 80 % of folds) | "
         "test nrmse baseline -> list -> final | noise floor | flexible bound | flag disagreements baseline -> final | "
         "unexplained (reason) |", "|---|---|---|---|---|---|---|---|---|"]
    keys = ("phix_rad", "phiy_rad", "phiz_rad", "fcw0_hz", "fcf0_hz", "fcw_hz", "fcf_hz", "fm_hz", "zeta_m",
            "gain_w", "gain_f")
    plines, flines = [], []
    for label, st in res["parts"].items():
        for stage in [s for s in STAGES if s in st]:
            x = st[stage]
            why = [k for k, v in x["unexplained_reasons"].items() if v]
            terms = ", ".join(f"`{t['term']}`" for t in x["discovered"]) or "no term"
            ms = x.get("main_split_terms") or []
            if len(ms) > len(x["discovered"]):
                terms += f" ({len(ms)} discovered on the main split, not confirmed in >= 80 % of the folds)"
            amb = "".join(f"; one of {' or '.join(g['effects'])} (ambiguous, {g['folds_with_one']:.0%} of folds)"
                          for g in x.get("ambiguous", []))
            L.append(f"| {label} | {stage} | {x['list_selection'] or '-'} | {x['selected'] or '-'}{amb}; {terms} | "
                     f"{x['baseline_test_nrmse']:.3f} -> {x['list_test_nrmse']:.3f} -> {x['test_nrmse']:.3f} | "
                     f"{x['noise_floor']:.4f} +/- {x['noise_floor_uncertainty']:.4f} | {x['flexible_bound']:.3f} | "
                     f"{x['flag_disagreements_baseline']} -> {x['flag_disagreements_selected']} of "
                     f"{x['impacts_test']} | {x['unexplained']} ({', '.join(why) or '-'}; black box "
                     f"{x['still_predictable']:.0%}) |")
            plines.append(f"- {label}, {stage}: {_fmt_params(x['params'], keys)}")
            for t in x["discovered"]:
                plines.append(f"  - `{t['term']}`: {t['coefficient']:.4g} [{t['ci95'][0]:.4g}, {t['ci95'][1]:.4g}] "
                              f"(robust {t.get('ci95_robust')}, folds {t.get('stability')}) - {t.get('physics')}")
            sb = x["stability"]
            if sb.get("per_fold"):
                cells = [f"{'+'.join(p['effects']) or '-'}" + (f" + {len(p['discovered'])} terms" if p["discovered"] else "")
                         + f" ({p['test_nrmse']:.3f})" for p in sb["per_fold"]]
                fr = ", ".join(f"{e} {v:.0%}" for e, v in sb["frequency"].items() if v > 0)
                lf = ", ".join(f"{e} {v:.0%}" for e, v in sb["list_frequency"].items() if v > 0)
                df = ", ".join(f"{e} {v:.0%}" for e, v in sb["discovered_frequency"].items())
                flines.append(f"| {label} | {stage} | " + " | ".join(cells) + f" | list: {lf or '-'}; final: {fr or '-'}; "
                              f"terms: {df or '-'} |")
    L.append("")
    L += plines
    if flines:
        K = max(len(x["stability"].get("per_fold") or []) for st in res["parts"].values() for x in st.values())
        L.append("")
        L.append(f"Stability ({K} folds of each part, by impact; final model of each fold, "
                 "and the frequencies):\n")
        L.append("| part | stage | " + " | ".join(f"fold {k}" for k in range(K)) + " | frequency |")
        L.append("|---|---|" + "---|" * (K + 1))
        L += flines
    L += _heldout_md(res)
    L += _steps_md(res)
    return "\n".join(L) + "\n"


def _heldout_md(res) -> list[str]:
    """The held-out check of the *after* runs (diagnose's method step 8b): every model of
    the pool scored on every impact by the fold that held it out; the smallest adequate
    model, its moves and the groups."""
    L = ["", "Held-out check of the *after* runs (each impact predicted by the fold that held it out; "
         "statistic: the selection's test nrmse over all held-out impacts; adequate: the best is not lower by "
         ">= 10 % with bootstrap confidence):", "",
         "| part | held-out impacts | models: held-out nrmse (share vs best; adequate = *) | best | "
         "reported model (smallest adequate) | moves from it: held-out nrmse, share | groups (swap tied) | "
         "dropped / not in enough folds |", "|---|---|---|---|---|---|---|---|"]
    short = lambda es: "+".join(e.replace("sensor_", "").replace("bandwidth_zero_phase", "band") for e in es) or "baseline"
    for label, st in res["parts"].items():
        c = (st.get("after") or {}).get("heldout_check")
        if not c:
            continue
        ms = "; ".join(f"{short(m['effects'])} {m['heldout_nrmse']:.4f}"
                       + ("" if m["bootstrap_share_vs_best"] is None else f" ({m['bootstrap_share_vs_best']:.3f})")
                       + ("*" if m["adequate"] else "") for m in c["models"])
        mv = "; ".join(f"{mo['move']} {short([mo['effect']])}" + (f" for {short([mo['for']])}" if "for" in mo else "")
                       + f" {mo['heldout_nrmse']:.4f}, {'-' if mo['bootstrap_share'] is None else format(mo['bootstrap_share'], '.3f')}"
                       + (" tied" if mo.get("tied") else "") for mo in c["moves"])
        gs = "; ".join(" or ".join(short([e]) for e in g) for g in c["groups"]) or "-"
        L.append(f"| {label} | {c['impacts']} | {ms} | {short(c['best'])} | {short(c['reported_model'])} | {mv} | {gs} | "
                 f"{', '.join(c['dropped']) or '-'} / {', '.join(c['not_in_enough_folds']) or '-'} |")
    return L


def _steps_md(res) -> list[str]:
    """The greedy steps of the main split and of every fold of the *after* runs: the
    qualifying options by test nrmse, each with its train AIC and the share of the tie
    rule's bootstrap draws in which it is no worse than the lowest (tied: >= Phi(-TIE_Z))."""
    from brain_motion_node.identification.diagnose import TIE_Z
    alpha = 0.5 * math.erfc(TIE_Z / math.sqrt(2.0))
    L = ["", f"Greedy steps of the *after* runs (options by test nrmse; AIC relative to the chosen; share of "
         f"bootstrap draws no worse than the lowest, tied when >= {alpha:.3f}; **chosen**):", "",
         "| part | split | step | options: test nrmse, train AIC - chosen, share |", "|---|---|---|---|"]
    for label, st in res["parts"].items():
        x = st.get("after")
        if x is None:
            continue
        splits = [("main", x["steps"])] + [(f"fold {p['fold']}", p.get("steps") or [])
                                          for p in x["stability"].get("per_fold") or []]
        for split, steps in splits:
            for k, step in enumerate(steps):
                opts = step.get("options") or []
                aic = {o["effect"]: o["train_aic"] for o in opts}
                chosen_aic = aic.get(step["added"], math.nan)
                cells = []
                for o in opts:
                    sh = o["bootstrap_share_not_worse"]
                    mz = o.get("per_impact_mean_z")
                    txt = (f"{o['effect'].replace('sensor_', '')} {o['test_nrmse']:.4f}, "
                           f"{o['train_aic'] - chosen_aic:+.0f}, {'-' if sh is None else f'{sh:.3f}'}"
                           f"{'' if mz is None else f' (mean z {mz:+.1f})'}")
                    cells.append(f"**{txt}**" if o["effect"] == step["added"] else txt)
                L.append(f"| {label} | {split} | {k + 1} | " + "; ".join(cells) + " |")
    return L


if __name__ == "__main__":
    sys.exit(main())
