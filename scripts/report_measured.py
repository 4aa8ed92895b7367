#!/usr/bin/env python3
"""Report of the measured impacts: import every measured set, evaluate it, compare, plot.

Usage (from the repo root)::

    .venv/bin/python scripts/report_measured.py                       # -> out/measured/report.md
    .venv/bin/python scripts/report_measured.py --docs-figures docs/figures   # also refresh docs/figures/measured_*.png
    .venv/bin/python scripts/report_measured.py --measured DIR -o OUT --limit 4 --jobs 4

Inputs: the read-only folder ``--measured`` (default ``$BRAIN_MOTION_MEASURED`` or
``<repo>/../shared/data/measured``; see its SOURCES.md). Nothing from it is written into
the repository: the converted bags go to ``OUT/bags/`` (keep OUT outside the repo's
committed files; ``out/`` is the project's scratch folder).

Steps:

1. import with the project's importers (``brain_motion_node.importers``):
   ``dts_headform/*.csv`` -> ``OUT/bags/dts/``, ``mouthguard_pairs.npz`` -> ``OUT/bags/mouthguard/``
   (mouthguard on /head/imu) and ``OUT/bags/mouthguard_reference/`` (the paired reference
   sensor on /head/imu), ``zhan_example_kinematics.mat`` -> ``OUT/bags/zhan/``;
2. ``evaluate`` each set (the node's per-sample pipeline, offline) into ``OUT/eval/<set>/``
   (each with its own report.md and per-impact figures);
3. write ``OUT/report.md`` and ``OUT/figures/``: peak theta_b per set against the flag
   threshold, mouthguard-driven vs reference-driven estimates of the same impacts, and
   one example time series per source.

Exit status 0 on success, 2 (one line on stderr) when the measured folder is missing.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from brain_motion_node.io import cdr  # noqa: E402
from brain_motion_node.io.bags import IMU_TOPIC, IMU_TYPE, read_messages  # noqa: E402
from brain_motion_node.evaluation.evaluate import evaluate  # noqa: E402
from brain_motion_node.importers.dts_bag import dts_series  # noqa: E402
from brain_motion_node.importers.kinematics_mat import import_kinematics_mat  # noqa: E402
from brain_motion_node.importers.mouthguard import read_mouthguard_pairs  # noqa: E402
from brain_motion_node.importers.to_bag import ImporterError, write_series_bag  # noqa: E402
from brain_motion_node.core.pipeline import PipelineConfig  # noqa: E402
from brain_motion_node.evaluation.report import load_outputs  # noqa: E402

SETS = ("dts", "mouthguard", "mouthguard_reference", "zhan")
LABELS = {
    "dts": "DTS headform (CG, 20 kHz)",
    "mouthguard": "mouthguard (1 kHz)",
    "mouthguard_reference": "mouthguard's reference (1 kHz)",
    "zhan": "Zhan example (CG, 10 kHz)",
}
#: Pipeline parameters of this report. The sets are processed lab data whose sensor ranges
#: SOURCES.md does not give, and several exceed the default 2000 deg/s gyro full scale
#: (the mouthguard pairs and the Zhan example reach 40-55 rad/s) without being clipped: with
#: the default, those samples would be treated as saturated and bridged by the filter.
#: Saturation detection is therefore switched off here (full scales far above any value);
#: the report counts the samples the default would have flagged.
REPORT_PARAMS = {"estimator.gyro_full_scale_rad_s": 1.0e6, "estimator.accel_full_scale_m_s2": 1.0e8}
DOC_FIGURES = ("measured_peak_theta.png", "measured_mouthguard_vs_reference.png",
               "measured_examples.png")


def default_measured() -> str:
    return os.environ.get("BRAIN_MOTION_MEASURED") or str(REPO.parent / "shared" / "data" / "measured")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# -- 1. import -------------------------------------------------------------------------
def import_all(measured: Path, bags: Path, limit: int | None, log) -> dict:
    """Convert the measured sets into ``bags/<set>/``; returns {set: [bag paths]}."""
    out = {s: [] for s in SETS}
    problems = []
    csvs = sorted(glob.glob(str(measured / "dts_headform" / "*.csv")))[:limit]
    for f in csvs:
        try:
            s = dts_series(f)
            out["dts"].append(write_series_bag(bags / "dts" / f"{s.name}.mcap", s, source_path=f))
        except ImporterError as exc:
            problems.append(str(exc))
    npz = measured / "mouthguard_pairs.npz"
    if npz.exists():
        for which, as_ref in (("mouthguard", False), ("mouthguard_reference", True)):
            try:
                series = read_mouthguard_pairs(npz, reference_as_imu=as_ref)[:limit]
            except ImporterError as exc:
                problems.append(str(exc))
                break
            for s in series:
                out[which].append(write_series_bag(bags / which / f"{s.name}.mcap", s, source_path=npz))
    mat = measured / "zhan_example_kinematics.mat"
    if mat.exists():
        try:
            out["zhan"] = import_kinematics_mat(mat, bags / "zhan", prefix="measured_zhan")[:limit]
        except ImporterError as exc:
            problems.append(str(exc))
    for s in SETS:
        log(f"imported {len(out[s])} bag(s) -> {bags / s}")
    for p in problems:
        log(f"import problem: {p}")
    return out


# -- 2. evaluate ------------------------------------------------------------------------
def evaluate_all(bags: dict, bag_root: Path, eval_root: Path, config: PipelineConfig, jobs: int,
                 log) -> dict:
    summaries = {}
    for s in SETS:
        if not bags[s]:
            continue
        summaries[s] = evaluate(str(bag_root / s), str(eval_root / s), config, jobs=jobs)
        n = len(summaries[s]["impacts"])
        log(f"evaluated {s}: {len(summaries[s]['bags'])} bag(s), {n} impact(s)")
    return summaries


def _main_impacts(summary: dict) -> dict:
    """bag name -> the impact with the largest peak theta in that bag (one per bag)."""
    best = {}
    for imp in summary["impacts"]:
        b = imp["bag"]
        if b not in best or imp["peak_theta_rad"] > best[b]["peak_theta_rad"]:
            best[b] = imp
    return best


def _input_series(bag: Path):
    """t (s), gyro (N,3) rad/s, accel (N,3) m/s^2 of /head/imu."""
    t, w, a = [], [], []
    for m in read_messages(bag, {IMU_TOPIC: IMU_TYPE}):
        s = cdr.decode_imu(m.data)
        t.append(s.stamp_ns * 1e-9)
        w.append(s.angular_velocity)
        a.append(s.linear_acceleration)
    return np.asarray(t), np.asarray(w), np.asarray(a)


# -- 3. compare and plot ---------------------------------------------------------------
def pair_stats(summaries: dict, eval_root: Path, bag_root: Path) -> dict:
    """Mouthguard-driven vs reference-driven estimates of the same impacts."""
    if "mouthguard" not in summaries or "mouthguard_reference" not in summaries:
        return {}
    mg = _main_impacts(summaries["mouthguard"])
    ref = _main_impacts(summaries["mouthguard_reference"])
    names = sorted(set(mg) & set(ref))
    rows = []
    for b in names:
        om = load_outputs(eval_root / "mouthguard" / f"{b}.mcap")
        orf = load_outputs(eval_root / "mouthguard_reference" / f"{b}.mcap")
        n = min(len(om["theta"]), len(orf["theta"]))
        same_t = n > 0 and np.array_equal(om["stamp_ns"][:n], orf["stamp_ns"][:n])
        th_m, th_r = om["theta"][:n], orf["theta"][:n]
        rng = float(np.max(np.abs(th_r))) if n else 0.0
        nrmse = float(np.sqrt(np.mean((th_m - th_r) ** 2)) / rng) if (same_t and rng > 0) else float("nan")
        _, wm, _ = _input_series(bag_root / "mouthguard" / f"{b}.mcap")
        _, wr, _ = _input_series(bag_root / "mouthguard_reference" / f"{b}.mcap")
        rows.append({
            "bag": b,
            "peak_theta_mg": mg[b]["peak_theta_rad"], "peak_theta_ref": ref[b]["peak_theta_rad"],
            "peak_wy_mg": float(np.max(np.abs(wm[:, 1]))), "peak_wy_ref": float(np.max(np.abs(wr[:, 1]))),
            "flag_mg": bool(mg[b]["at_risk"]), "flag_ref": bool(ref[b]["at_risk"]),
            "theta_nrmse": nrmse,
        })
    if not rows:
        return {}
    ratio_th = np.array([r["peak_theta_mg"] / r["peak_theta_ref"] for r in rows if r["peak_theta_ref"] > 0])
    ratio_w = np.array([r["peak_wy_mg"] / r["peak_wy_ref"] for r in rows if r["peak_wy_ref"] > 0])
    nr = np.array([r["theta_nrmse"] for r in rows if math.isfinite(r["theta_nrmse"])])
    agree = sum(r["flag_mg"] == r["flag_ref"] for r in rows)
    return {
        "rows": rows, "n": len(rows),
        "median_peak_theta_ratio": float(np.median(ratio_th)) if ratio_th.size else float("nan"),
        "iqr_peak_theta_ratio": [float(x) for x in np.percentile(ratio_th, [25, 75])] if ratio_th.size else [],
        "median_peak_wy_ratio": float(np.median(ratio_w)) if ratio_w.size else float("nan"),
        "median_theta_nrmse": float(np.median(nr)) if nr.size else float("nan"),
        "flag_agreement": agree,
        "flags_mg": sum(r["flag_mg"] for r in rows), "flags_ref": sum(r["flag_ref"] for r in rows),
    }


def plot_peaks(summaries: dict, thr: float, png: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    rng = np.random.default_rng(0)  # jitter only
    keys = [s for s in SETS if s in summaries]
    for i, s in enumerate(keys):
        peaks = np.array([imp["peak_theta_rad"] for imp in _main_impacts(summaries[s]).values()]) * 1e3
        flagged = np.array([imp["at_risk"] for imp in _main_impacts(summaries[s]).values()], bool)
        x = i + rng.uniform(-0.18, 0.18, peaks.size)
        ax.scatter(x[~flagged], peaks[~flagged], s=14, color="C0", alpha=0.7,
                   label="not flagged" if i == 0 else None)
        ax.scatter(x[flagged], peaks[flagged], s=18, color="C3", alpha=0.9, marker="^",
                   label="flagged" if flagged.any() else None)
        if peaks.size:
            ax.hlines(np.median(peaks), i - 0.3, i + 0.3, color="k", lw=1.5)
    ax.axhline(thr * 1e3, color="C3", ls="--", lw=1, label=f"flag threshold {thr * 1e3:.0f} mrad")
    ax.set_xticks(range(len(keys)))
    ax.set_xticklabels([f"{LABELS[s]}\nn={len(_main_impacts(summaries[s]))}" for s in keys], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("peak |theta_b| per impact [mrad] (log)")
    ax.set_title("Estimated peak relative brain rotation, measured impacts (black bar: median)")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), fontsize=8, loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)


def plot_pairs(stats: dict, thr: float, png: Path) -> None:
    plt = _plt()
    rows = stats["rows"]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, key, unit, scale, title in (
            (axs[0], "wy", "rad/s", 1.0, "input: peak |omega_y| (sagittal)"),
            (axs[1], "theta", "mrad", 1e3, "output: estimated peak |theta_b|")):
        ref = np.array([r[f"peak_{key}_ref"] for r in rows]) * scale
        mg = np.array([r[f"peak_{key}_mg"] for r in rows]) * scale
        ax.scatter(ref, mg, s=14, alpha=0.7)
        hi = max(float(ref.max()), float(mg.max())) * 1.05
        ax.plot([0, hi], [0, hi], "k--", lw=1, label="1:1")
        if key == "theta":
            ax.axvline(thr * 1e3, color="C3", ls=":", lw=1)
            ax.axhline(thr * 1e3, color="C3", ls=":", lw=1, label="flag threshold")
        ax.set_xlim(0, hi)
        ax.set_ylim(0, hi)
        ax.set_xlabel(f"reference sensor [{unit}]")
        ax.set_ylabel(f"mouthguard [{unit}]")
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle(f"Same {stats['n']} impacts, mouthguard vs reference sensor: median ratio "
                 f"omega_y {stats['median_peak_wy_ratio']:.2f}, theta_b {stats['median_peak_theta_ratio']:.2f}",
                 fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)


def plot_examples(summaries: dict, eval_root: Path, bag_root: Path, thr: float, png: Path) -> list:
    """Per source, the impact with the largest peak theta: input omega_y and theta_b."""
    plt = _plt()
    picks = []
    for s in ("dts", "mouthguard", "zhan"):
        if s in summaries and summaries[s]["impacts"]:
            imp = max(_main_impacts(summaries[s]).values(), key=lambda d: d["peak_theta_rad"])
            picks.append((s, imp))
    if not picks:
        return []
    fig, axs = plt.subplots(2, len(picks), figsize=(4.2 * len(picks), 6), squeeze=False)
    for j, (s, imp) in enumerate(picks):
        b = imp["bag"]
        t, w, _a = _input_series(bag_root / s / f"{b}.mcap")
        out = load_outputs(eval_root / s / f"{b}.mcap")
        ax = axs[0, j]
        ax.plot(t, w[:, 1], lw=1, label=f"/head/imu ({s})")
        if s == "mouthguard":
            tr, wr, _ = _input_series(bag_root / "mouthguard_reference" / f"{b}.mcap")
            ax.plot(tr, wr[:, 1], lw=1, color="k", alpha=0.7, label="reference sensor")
        ax.plot(out["t"], out["skull_angular_velocity"], lw=1, ls="--", color="C1",
                label="estimated skull omega_y")
        ax.set_title(f"{LABELS[s]}\n{b}", fontsize=9)
        ax.set_ylabel("omega_y [rad/s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax = axs[1, j]
        ax.plot(out["t"], out["theta"] * 1e3, lw=1.2, color="C2", label="theta_b (mouthguard)" if s == "mouthguard" else "theta_b")
        if s == "mouthguard":
            oref = load_outputs(eval_root / "mouthguard_reference" / f"{b}.mcap")
            ax.plot(oref["t"], oref["theta"] * 1e3, lw=1, color="k", alpha=0.7, label="theta_b (reference)")
        ax.axhline(thr * 1e3, color="C3", ls="--", lw=1, label="flag threshold")
        ax.axhline(-thr * 1e3, color="C3", ls="--", lw=1)
        ax.set_xlabel("stamp [s] (source t = 0 at 1 s)")
        ax.set_ylabel("theta_b [mrad]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return [(s, imp["bag"]) for s, imp in picks]


def count_over_default_full_scale(bag_paths) -> tuple[int, int, int]:
    """(samples, samples with a gyro or accel component >= the default saturation level)."""
    d = PipelineConfig().estimator
    gsat = d.saturation_fraction * d.gyro_full_scale_rad_s if d.gyro_full_scale_rad_s > 0 else np.inf
    asat = d.saturation_fraction * d.accel_full_scale_m_s2
    n = ng = na = 0
    for b in bag_paths:
        _t, w, a = _input_series(Path(b))
        n += len(w)
        ng += int(np.sum(np.any(np.abs(w) >= gsat, axis=1)))
        na += int(np.sum(np.any(np.abs(a) >= asat, axis=1)))
    return n, ng, na


def _set_row(s: str, summary: dict, thr: float, over: tuple) -> str:
    imps = list(_main_impacts(summary).values())
    th = np.array([i["peak_theta_rad"] for i in imps]) * 1e3
    w = np.array([i["peak_angular_velocity_rad_s"] for i in imps])
    al = np.array([i["peak_angular_acceleration_rad_s2"] for i in imps])
    lin = np.array([i["peak_linear_acceleration_m_s2"] for i in imps]) / 9.80665
    flagged = sum(bool(i["at_risk"]) for i in imps)
    incomplete = sum(not i["complete"] for i in imps)
    errors = sum(1 for b in summary["bags"] if "error" in b)
    return (f"| {LABELS[s]} | {len(summary['bags'])} | {errors} | {len(imps)} | {incomplete} | "
            f"{np.median(th):.1f} | {th.max():.1f} | {flagged} | {np.median(w):.1f} | "
            f"{np.median(al):.0f} | {np.median(lin):.1f} | {over[1]} of {over[0]} |")


def write_report(out: Path, measured: Path, summaries: dict, stats: dict, examples: list,
                 thr: float, model: str, over: dict) -> Path:
    L = ["# Measured impacts: import + offline evaluation", "",
         f"Generated by `python scripts/report_measured.py` from `{measured}` (see its SOURCES.md).",
         f"Model `{model}`; flag when peak |theta_b| > {thr * 1e3:.1f} mrad (docs/risk.md).",
         "Pipeline defaults except saturation detection, switched off for these processed lab "
         "sets (" + ", ".join(f"`{k}: {v:g}`" for k, v in REPORT_PARAMS.items()) + "): they exceed "
         "the default 2000 deg/s gyro range without being clipped; the last column counts the "
         "samples the default range would have treated as saturated.",
         "Per-set evaluation reports with per-impact figures: "
         + ", ".join(f"[`eval/{s}/report.md`](eval/{s}/report.md)" for s in summaries) + ".", "",
         "## Per set", "",
         "Medians over impacts (one impact per bag: the one with the largest peak theta_b). "
         "Peak omega, alpha and a are the estimator's skull kinematics; peak a is 0 when the "
         "estimator found no quiet pre-impact baseline to remove gravity/bias. 'incomplete': "
         "the record ends before the segmenter's quiet time (DTS records end 0.1 s after "
         "the trigger; the mouthguard windows are 0.195 s long).", "",
         "| set | bags | unusable | impacts | incomplete | median peak theta [mrad] | max [mrad] | "
         "flagged | median peak omega [rad/s] | median peak alpha [rad/s^2] | median peak a [g] | "
         "samples over default gyro range |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    L += [_set_row(s, summaries[s], thr, over[s]) for s in SETS if s in summaries]
    L += ["", "![peak theta per set](figures/measured_peak_theta.png)", ""]
    if stats:
        q = stats["iqr_peak_theta_ratio"]
        L += ["## Mouthguard vs its reference sensor (same impacts)", "",
              f"- impacts paired: {stats['n']}",
              f"- median ratio of input peak |omega_y|, mouthguard / reference: {stats['median_peak_wy_ratio']:.3f}",
              f"- median ratio of estimated peak |theta_b|, mouthguard / reference: "
              f"{stats['median_peak_theta_ratio']:.3f} (IQR {q[0]:.3f}-{q[1]:.3f})" if q else "",
              f"- median NRMSE of the theta_b time series (normalised by the reference's peak): "
              f"{stats['median_theta_nrmse']:.3f}",
              f"- flag raised: mouthguard {stats['flags_mg']}, reference {stats['flags_ref']}; "
              f"same decision on {stats['flag_agreement']} of {stats['n']}", "",
              "![mouthguard vs reference](figures/measured_mouthguard_vs_reference.png)", ""]
    if examples:
        L += ["## Examples (largest peak theta_b of each source)", "",
              "Top: sagittal angular velocity as imported (and, for the mouthguard, its reference "
              "sensor) with the estimator's skull omega_y; bottom: the estimated theta_b and the "
              "flag threshold.", "",
              "Bags: " + ", ".join(f"{s}/{b}" for s, b in examples), "",
              "![examples](figures/measured_examples.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(L) + "\n")
    (out / "report.json").write_text(json.dumps(
        {"pairs": {k: v for k, v in stats.items() if k != "rows"} if stats else {},
         "pairs_rows": stats.get("rows", []) if stats else [],
         "sets": {s: {"bags": len(summaries[s]["bags"]), "impacts": len(summaries[s]["impacts"]),
                      "samples": over[s][0], "samples_over_default_gyro_range": over[s][1],
                      "samples_over_default_accel_range": over[s][2],
                      "flagged": sum(bool(i["at_risk"]) for i in _main_impacts(summaries[s]).values())}
                  for s in summaries},
         "parameters": REPORT_PARAMS}, indent=1))
    return path


def run(measured: str, out: str, limit: int | None = None, jobs: int = 1,
        docs_figures: str | None = None, log=print) -> Path:
    """Import, evaluate and report; returns the report path."""
    measured_p, out_p = Path(measured), Path(out)
    if not measured_p.is_dir():
        raise FileNotFoundError(f"{measured}: measured-data folder not found (set BRAIN_MOTION_MEASURED)")
    bag_root, eval_root, fig = out_p / "bags", out_p / "eval", out_p / "figures"
    for d in (bag_root, eval_root):
        if d.exists():
            shutil.rmtree(d)  # a fresh run: no stale bags from a larger --limit
    bags = import_all(measured_p, bag_root, limit, log)
    config = PipelineConfig.from_flat(REPORT_PARAMS)
    summaries = evaluate_all(bags, bag_root, eval_root, config, jobs, log)
    thr = config.theta_threshold_rad
    stats = pair_stats(summaries, eval_root, bag_root)
    if summaries:
        plot_peaks(summaries, thr, fig / "measured_peak_theta.png")
    if stats:
        plot_pairs(stats, thr, fig / "measured_mouthguard_vs_reference.png")
    examples = plot_examples(summaries, eval_root, bag_root, thr, fig / "measured_examples.png")
    from brain_motion_node.core.pipeline import Pipeline
    over = {s: count_over_default_full_scale(bags[s]) for s in summaries}
    report = write_report(out_p, measured_p, summaries, stats, examples, thr,
                          Pipeline(config).model_name, over)
    if docs_figures:
        d = Path(docs_figures)
        d.mkdir(parents=True, exist_ok=True)
        for name in DOC_FIGURES:
            if (fig / name).exists():
                shutil.copy2(fig / name, d / name)
    log(f"report: {report}")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--measured", default=default_measured(), help="measured-data folder")
    ap.add_argument("-o", "--output", default=str(REPO / "out" / "measured"))
    ap.add_argument("--limit", type=int, default=None, help="at most N files/impacts per set")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--docs-figures", default=None, metavar="DIR",
                    help="also copy " + ", ".join(DOC_FIGURES) + " there (docs/figures)")
    a = ap.parse_args(argv)
    try:
        run(a.measured, a.output, a.limit, a.jobs, a.docs_figures)
    except FileNotFoundError as exc:
        print(f"report_measured: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
