"""``diagnosis.json``, ``report.md`` and the PNGs of a diagnosis (matplotlib, Agg)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .sensing_layer import CHANNELS, CHANNEL_UNITS

__all__ = ["write_diagnosis", "figures"]


def _json_default(o):
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _clean(o):
    """NaN/inf -> None so that the file is strict JSON."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def figures(run, outdir, prefix: str = "") -> list[str]:
    """Residual vs time, residual spectrum, overlays, per-impact errors; returns PNG paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..evaluation.report import save_png

    def _save(fig, png):
        fig.tight_layout()
        save_png(fig, png, dpi=110)
        plt.close(fig)
        return str(png)

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    test = run.test
    res = run.result
    base_p, sel_p = run.baseline.params, run.selected_fit.params
    sel_name = res["selected"]["effect"] or ("" if res.get("discovered") else "baseline (nothing selected)")
    if res.get("discovered"):
        sel_name = " + ".join(([sel_name] if sel_name else []) + [f"`{t['term']}`" for t in res["discovered"]])
    pb = [p[0] for p in test.predict([base_p])]
    ps = [p[0] for p in test.predict([sel_p])]
    brain = run.layer == "brain"
    # choose up to 3 test impacts: largest baseline error first
    per = test.metrics(base_p)["per_impact"]
    order = sorted(range(len(per)), key=lambda i: -per[i]["nrmse"])[:3]
    flat = [(gi, j) for gi, g in enumerate(test.groups) for j in range(len(g.names))]
    picks = [flat[i] for i in order]
    paths = []

    # 1. residual vs time
    fig, axes = plt.subplots(len(picks), 1, figsize=(8, 2.4 * len(picks)), squeeze=False)
    for ax, (gi, j) in zip(axes[:, 0], picks):
        g = test.groups[gi]
        n = int(g.n[j])
        t = np.arange(n) * g.dt_s * 1e3
        meas = test.measured(g)
        if brain:
            rb, rs, unit = pb[gi][j, :n] - meas[j, :n], ps[gi][j, :n] - meas[j, :n], "rad"
        else:
            c = int(np.nanargmax(np.nanmax(np.abs(meas[j, :n]), axis=0) / test.scale))
            rb, rs = pb[gi][j, :n, c] - meas[j, :n, c], ps[gi][j, :n, c] - meas[j, :n, c]
            unit = f"{CHANNELS[c]} [{CHANNEL_UNITS[c]}]"
        ax.plot(t, rb, lw=1, label="baseline")
        ax.plot(t, rs, lw=1, label=f"selected: {sel_name}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"residual {unit}" if brain else f"residual\n{unit}")
        ax.set_title(g.names[j], fontsize=9)
    axes[-1, 0].set_xlabel("time in impact [ms]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{run.layer} layer: test residual (prediction - measurement)")
    paths.append(_save(fig, out / f"{prefix}residual_time.png"))

    # 2. residual spectrum
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for spec, lab in zip(run.spectra, ("baseline", f"selected: {sel_name}")):
        if spec["f_hz"]:
            ax.semilogy(spec["f_hz"][1:], spec["psd"][1:], label=lab)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD of normalised residual [1/Hz]" if not brain else "PSD [rad^2/Hz]")
    ax.set_title(f"test residual spectrum (Welch, mean over impacts); baseline peak "
                 f"{res['residual']['spectrum_peak_hz']:.0f} Hz")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / f"{prefix}residual_spectrum.png"))

    # 3. overlays
    fig, axes = plt.subplots(len(picks), 1, figsize=(8, 2.4 * len(picks)), squeeze=False)
    for ax, (gi, j) in zip(axes[:, 0], picks):
        g = test.groups[gi]
        n = int(g.n[j])
        t = np.arange(n) * g.dt_s * 1e3
        meas = test.measured(g)
        if brain:
            y, yb, ys, lab = meas[j, :n], pb[gi][j, :n], ps[gi][j, :n], "theta_b [rad]"
        else:
            c = int(np.nanargmax(np.nanmax(np.abs(meas[j, :n]), axis=0) / test.scale))
            y, yb, ys = meas[j, :n, c], pb[gi][j, :n, c], ps[gi][j, :n, c]
            lab = f"{CHANNELS[c]}\n[{CHANNEL_UNITS[c]}]"
        ax.plot(t, y, "k", lw=1.6, label="measured" if brain else "reference")
        ax.plot(t, yb, lw=1, label="baseline")
        ax.plot(t, ys, "--", lw=1, label=f"selected: {sel_name}")
        ax.set_ylabel(lab)
        ax.set_title(g.names[j], fontsize=9)
    axes[-1, 0].set_xlabel("time in impact [ms]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{run.layer} layer: before / after on test impacts (largest baseline error)")
    paths.append(_save(fig, out / f"{prefix}overlay.png"))

    # 4. error bars per impact
    mb = test.metrics(base_p)["per_impact"]
    ms = test.metrics(sel_p)["per_impact"]
    fig, ax = plt.subplots(figsize=(max(6, 0.3 * len(mb)), 3.6))
    x = np.arange(len(mb))
    ax.bar(x - 0.2, [m["nrmse"] * 100 for m in mb], 0.4, label=f"baseline (median {res['baseline']['test']['nrmse']:.3f})")
    ax.bar(x + 0.2, [m["nrmse"] * 100 for m in ms], 0.4,
           label=f"selected: {sel_name} (median {res['selected']['test']['nrmse']:.3f})")
    ax.set_xticks(x)
    ax.set_xticklabels([m["impact"].split("#")[0][-8:] if len(mb) > 12 else m["impact"] for m in mb],
                       rotation=90, fontsize=6)
    ax.set_ylabel("test nrmse per impact [%]")
    ax.set_title(f"{run.layer} layer: error per test impact")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / f"{prefix}error_bars.png"))
    return paths


def _fmt(v, nd=4):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}g}"
    return str(v)


def _metric_line(m):
    if isinstance(m.get("rmse"), dict):
        parts = ", ".join(f"{ch} {m['channels'][ch]['nrmse']:.3f}" for ch in CHANNELS)
        return f"nrmse {m['nrmse']:.4f} (per channel: {parts})"
    return f"rmse {m['rmse']:.3g} rad, nrmse {m['nrmse']:.4f}"


def report_markdown(res: dict, pngs: list[str]) -> str:
    L = []
    L.append(f"# Diagnosis: {res['layer']} layer\n")
    L.append(f"Input: `{res.get('input', '?')}`; impacts: {res['impacts']['train']} train, "
             f"{res['impacts']['test']} test (split by impact, fixed hash of the impact name).\n")
    b = res["baseline"]
    L.append("## Baseline\n")
    L.append(f"{b['model']}.\n")
    if b["params"]:
        L.append("| parameter | value | 95% CI |\n|---|---|---|")
        for k, v in b["params"].items():
            ci = v["ci95"]
            L.append(f"| {k} | {_fmt(v['value'])} | [{_fmt(ci[0])}, {_fmt(ci[1])}] |")
        L.append("")
    L.append(f"- train: {_metric_line(b['train'])}")
    L.append(f"- test: {_metric_line(b['test'])}")
    if "linear_vs_nonlinear" in b:
        lv = b["linear_vs_nonlinear"]
        L.append(f"- linearised vs nonlinear model on these impacts: median max difference "
                 f"{lv['median_max_abs_diff_over_peak']:.1%} of the peak (max {lv['max']:.1%}); "
                 "the fits use the nonlinear model.")
    r = res["residual"]
    L.append("\n## Residual of the baseline (test impacts)\n")
    L.append(f"- white (Ljung-Box, p > 0.01 at {res['thresholds']['n_eff_factor_q']}x subsampling): "
             f"{r['white']} (p = {_fmt(r['ljung_box']['p_value'], 3)})")
    L.append(f"- spectrum peak: {_fmt(r['spectrum_peak_hz'], 3)} Hz (prominence {_fmt(r['spectrum_peak_prominence'], 3)})")
    L.append(f"- lag of the measurement behind the prediction: {_fmt(r['lag_s'] * 1e3, 3)} ms")
    L.append(f"- amplitude dependence (Spearman rmse vs peak): {_fmt(r['amplitude_dependence']['spearman_rmse_vs_peak'], 3)}")
    L.append(f"- regressor correlations: `{json.dumps(r['regressor_correlation'], default=_json_default)[:600]}`")
    L.append(f"- predictable from the inputs (black-box on train, scored on test): "
             f"{r['predictability']['relative_drop']:.1%} of the test nrmse")
    L.append("\n## Candidates (each fitted on train with the baseline, scored on test)\n")
    L.append("| effect | test nrmse | drop vs baseline | delta AIC (train) | parameters (95% CI) |\n|---|---|---|---|---|")
    for c in res["candidates"]:
        ps = "; ".join(f"{k} = {_fmt(v['value'])} [{_fmt(v['ci95'][0])}, {_fmt(v['ci95'][1])}]"
                       for k, v in c["params"].items())
        if c["params_at_bound"]:
            ps += f" (at bound: {', '.join(c['params_at_bound'])})"
        L.append(f"| {c['effect']} | {c['test']['nrmse']:.4f} | {c['test_relative_drop']:.1%} | "
                 f"{c['delta_aic']:.1f} | {ps} |")
    L.append(f"\nNot applicable to this layer: {', '.join(res['not_applicable'])}.\n")
    s = res["selected"]
    L.append("## Selection\n")
    t = res["thresholds"]
    L.append(f"Rule: add the effect with the lowest test nrmse among those that lower it by at least "
             f"{t['select_min_relative_test_drop']:.0%} and lower the train AIC by at least "
             f"{t['select_min_delta_aic']:.0f}; repeat.\n")
    ls = s.get("list_selection")
    if ls is not None and ls["effect"] != s["effect"]:
        L.append(f"List selection: **{ls['effect'] or 'nothing'}** (test nrmse {ls['test']['nrmse']:.4f}); "
                 "after discovery (section below) the model keeps "
                 f"**{s['effect'] or 'no list effect'}**.\n")
    elif s["effect"] is None:
        L.append("**Selected: nothing** - no candidate beats the baseline clearly.\n")
    else:
        L.append(f"**Selected: {s['effect']}** - test {_metric_line(s['test'])} "
                 f"({s['test_relative_drop']:.1%} below the baseline).\n")
        for k, v in s["params"].items():
            L.append(f"- {k} = {_fmt(v['value'])}, 95% CI [{_fmt(v['ci95'][0])}, {_fmt(v['ci95'][1])}]")
    a = res["residual_after_selection"]
    L.append(f"\n## Residual after the selection\n\n- white: {a['white']}; spectrum peak "
             f"{_fmt(a['spectrum_peak_hz'], 3)} Hz; still predictable: {a['predictability']['relative_drop']:.1%}"
             f" (threshold {t['unexplained_min_relative_drop']:.0%})")
    nf = res["residual"].get("noise_floor")
    if nf:
        ab = a.get("above_noise_floor", {})
        L.append(f"- noise floor (test impacts): nrmse {nf['nrmse']:.4f} +/- {nf['uncertainty']:.4f} "
                 f"(measurement noise alone {nf['components']['measurement']:.4f}, input noise "
                 f"{nf['components']['input']:.4f}); selected model {ab.get('ratio', math.nan):.2f}x the floor"
                 + (" - **above it**" if ab.get("above") else " - at the floor"))
    L.append(f"- **unexplained: {res['unexplained']}**"
             + (" - structure remains that no candidate explains" if res["unexplained"] else ""))
    st = res.get("stability")
    if st and st.get("folds"):
        L.append(f"\n## Stability over {st['folds']} folds of the impacts\n")
        L.append(f"The whole selection (the list and, when it ran, discovery) repeated with each fold as the "
                 f"test set; an effect or a discovered term is reported only if it is in at least "
                 f"{st['min_frequency']:.0%} of the folds' final models.\n")
        L.append("| effect / discovered term | in the final model of | chosen by the list alone in | "
                 "parameters over the folds (mean, sd) |\n|---|---|---|---|")
        lf = st.get("list_frequency", {})
        for e, f in st["frequency"].items():
            ps = "; ".join(f"{n} {v['mean']:.4g} ({v['sd']:.2g})" for n, v in st["effect_params"].get(e, {}).items())
            L.append(f"| {e} | {f:.0%} | {lf.get(e, f):.0%} | {ps} |")
        for e, f in st.get("discovered_frequency", {}).items():
            ps = "; ".join(f"{n} {v['mean']:.4g} ({v['sd']:.2g})"
                           for n, v in st.get("discovered_params", {}).get(e, {}).items())
            L.append(f"| discovered: {e} | {f:.0%} | - | {ps} |")
        L.append("")
        L.append("Per fold: " + "; ".join(f"{p['fold'] + 1}: {'+'.join(p['effects']) or 'nothing'}"
                                        + (f" + {', '.join(p['discovered'])}" if p.get("discovered") else "")
                                        + f" ({p['test_nrmse']:.4f})" for p in st["per_fold"]))
        hc = st.get("heldout_check")
        if hc:
            short = lambda es: " + ".join(es) or "the baseline"  # noqa: E731
            L.append(f"\nHeld-out check ({hc['impacts']} impacts, each predicted by the fold that held it out; "
                     f"{len(hc['models'])} models of {', '.join(hc['pool']) or 'no effect'}): best "
                     f"{short(hc['best'])}; the smallest model it is not better than (>= "
                     f"{hc['rule']['min_relative_drop']:.0%} lower with bootstrap confidence) is "
                     f"**{short(hc['reported_model'])}**"
                     + (f"; not needed although in {st['min_frequency']:.0%} of the folds: {', '.join(hc['dropped'])}"
                        if hc["dropped"] else "")
                     + (f"; needed but not in {st['min_frequency']:.0%} of the folds: "
                        f"{', '.join(hc['not_in_enough_folds'])}" if hc["not_in_enough_folds"] else "") + ".")
        for g in st.get("ambiguous", []):
            fr = ", ".join(f"{e} {g['frequency'][e]:.0%}" for e in g["effects"])
            why = ("the held-out impacts cannot separate the model with one from the model with the other"
                   if hc else f"neither is alone in {st['min_frequency']:.0%} of the folds")
            L.append(f"\n**Ambiguous: one of {' or '.join(g['effects'])}** - the folds' final models hold "
                     f"one of them in {g['folds_with_one']:.0%} of the folds ({fr}); {why}: the data support "
                     "one of them, not which (not added to the reported model).")
        if s.get("stability_note"):
            L.append(f"\n{s['stability_note']}.")
        fi = st.get("final_model_fold_intervals", {})
        if fi:
            L.append("\nIntervals of the reported model's parameters (95 %: local Jacobian / impact-level "
                     "jackknife / fold jackknife / around the bootstrap bias-corrected value, with the bias "
                     "against the impact-level sd):\n")
            L.append("| parameter | value | local | robust | fold | bias-corrected | bias / sd |\n"
                     "|---|---|---|---|---|---|---|")
            allp = {**s.get("baseline_params", {}), **s.get("params", {})}
            for n, v in allp.items():
                def f2(ci):
                    return f"[{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "-"
                bs = v.get("bias_over_sd")
                L.append(f"| {n} | {_fmt(v['value'])} | {f2(v.get('ci95'))} | {f2(v.get('ci95_robust'))} | "
                         f"{f2(v.get('ci95_fold'))} | {f2(v.get('ci95_bias_corrected'))} | "
                         f"{'-' if bs is None else f'{bs:+.2f}'} |")
    if s.get("mimic"):
        L.append(f"- note: {s['note']}")
    dsc = res.get("discovery")
    if dsc is not None:
        L.append("\n## Discovery beyond the list (library terms, sparse regression)\n")
        L.append("Method: STLSQ over a library of terms in theta_b, its rate and the inputs (powers, abs and "
                 "signed forms, piecewise and smooth forms, products, delayed and low-passed inputs) on "
                 "the linear sensitivities of the current model; support chosen by cross-validation by "
                 "impact on train; terms refitted in the full model and scored on test with the list's rule.\n")
        L.append(f"Run: {dsc['triggered']} ({dsc.get('trigger')}).\n")
        before, after = dsc["before"], dsc["after"]
        L.append("| model | test nrmse |\n|---|---|")
        L.append(f"| baseline | {res['baseline']['test']['nrmse']:.4f} |")
        L.append(f"| list selection: {before['effect'] or 'nothing'} | {before['test']['nrmse']:.4f} |")
        final = " + ".join(([s["effect"]] if s["effect"] else []) + [t["term"] for t in res["discovered"]]) or "nothing"
        L.append(f"| final: {final} | {after['test']['nrmse']:.4f} |")
        if dsc.get("target_nrmse") is not None:
            L.append(f"\nNoise floor (target) {dsc['target_nrmse']:.4f}: reached = {dsc['reached_target']}.")
        if res["discovered"]:
            L.append("\n| discovered term | coefficient | 95% CI local | impact-level | fold | in folds | unit | "
                     "physical reading |\n|---|---|---|---|---|---|---|---|")
            for t in res["discovered"]:
                def f2(ci):
                    return f"[{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "-"
                fq = t.get("stability")
                L.append(f"| `{t['term']}` | {_fmt(t['coefficient'])} | {f2(t.get('ci95'))} | "
                         f"{f2(t.get('ci95_robust'))} | {f2(t.get('ci95_fold'))} | "
                         f"{'-' if fq is None else f'{fq:.0%}'} | {t.get('unit') or '-'} | {t.get('physics') or '-'} |")
        elif dsc.get("triggered"):
            L.append("\nNothing discovered: no sparse set of library terms beats the model on held-out impacts "
                     "(or none is in enough folds).")
        for p_ in dsc.get("pruned", []):
            L.append(f"- removed list effect `{p_['effect']}`: a stand-in for the discovered terms (test nrmse "
                     f"{p_['relative_change']:+.1%} without it)")
    if "downstream" in res:
        d = res["downstream"]
        L.append("\n## Downstream: theta_b and the risk flag (test impacts)\n")
        L.append(d["text"])
    L.append("\n## Figures\n")
    for p in pngs:
        L.append(f"![{Path(p).stem}]({Path(p).name})")
    return "\n".join(L) + "\n"


def write_diagnosis(run, outdir, figures: bool = True) -> dict:
    """Write ``diagnosis.json``, ``report.md`` and (``figures``) the PNGs into ``outdir``."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    pngs = _figures(run, out) if figures else []
    res = _clean(run.result)
    (out / "diagnosis.json").write_text(json.dumps(res, indent=1, default=_json_default))
    (out / "report.md").write_text(report_markdown(res, pngs))
    return res


def _figures(run, out):
    return figures(run, out)
