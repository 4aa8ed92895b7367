#!/usr/bin/env python3
"""Calibrate the brain-rotation risk flag against DAMAGE / BrIC on measured impacts.

For every measured impact in ``../shared/data/measured`` (or
``$BRAIN_MOTION_MEASURED``) this script

1. loads the reference head kinematics and converts them to the REP-103 head
   frame in SI units (SAE J211 -> REP-103: y and z change sign),
2. filters them with the SAE J211 CFC filter (angular velocity and linear
   acceleration CFC 180; HIC from CFC 1000 where the sample rate allows it,
   otherwise CFC 180) and differentiates the angular velocity by central
   differences,
3. computes the peer metrics (peak |omega| per axis, BrIC and its AIS2+ risk,
   DAMAGE and its AIS2+ risk, HIC15, peak |alpha|, peak |a|),
4. runs the brain model in the three planes (``brain_motion_node.model``:
   ``load_params`` / ``NonlinearBrainModel`` with ``model.planes.plane_params``):
   sagittal (omega_y, alpha_y, f = (a_x, a_z)), coronal (omega_x, alpha_x,
   f = (a_z, a_y)), axial (omega_z, alpha_z, f = (a_y, a_x)), and records each
   plane's peak |theta| and the flag's combined rotation
   sqrt(sum_i (w_i peak_i)^2) (``model.planes.plane_weights``),
5. picks the threshold on the combined rotation that agrees best with the
   label "BrIC AIS2+ risk >= 50%" (best balanced accuracy, then accuracy, the
   midpoint of the widest plateau), reports the agreement with that label and
   with "DAMAGE AIS2+ risk >= 50%" in-sample and held out (repeated stratified
   5-fold cross-validation: the threshold chosen on four folds, scored on the
   fifth), fits BrIC ~ c theta^p for the shape of the risk curve, and
6. writes ``docs/figures/risk_calibration.png`` and, with ``--write-doc``,
   the generated tables into ``docs/risk.md`` between the
   ``<!-- calibration:begin -->`` and ``<!-- calibration:end -->`` markers.

Deterministic (seeded fold draws).  The product's threshold is the one chosen
on all impacts; the cross-validation says how it does on impacts it was not
chosen on.

Usage::

    .venv/bin/python scripts/calibrate_risk.py [--measured DIR] [--write-doc]
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from brain_motion_node.core.risk import (DAMAGE_RISK_50, DAMAGE_RISK_SHAPE, G0_M_S2, OnlineDamage,
                                         bric, bric_risk, damage_risk, hic)

SAE_TO_REP = np.array([1.0, -1.0, -1.0])
"""REP-103 = diag(1, -1, -1) SAE J211 (a proper rotation, so it applies to
angular velocity as well as to linear acceleration)."""


# ----------------------------------------------------------------- filtering

# one CFC implementation in the project: brain_motion_node.core.signal (SAE J211-1)
from brain_motion_node.core.signal import central_difference, cfc_filter  # noqa: E402


# ----------------------------------------------------------------- loading

@dataclass
class Impact:
    """Reference kinematics of one impact, REP-103 head frame, SI units."""
    dataset: str
    name: str
    fs_hz: float
    t_s: np.ndarray          # (N,)
    omega_rad_s: np.ndarray  # (N, 3), unfiltered
    acc_m_s2: np.ndarray     # (N, 3), unfiltered, gravity zeroed by the source
    metrics: dict = field(default_factory=dict)


def load_dts_csv(path: Path) -> Impact:
    """DTS SLICEWare CSV export: header block, 'Data Starts Here', then
    Time + 6 channels.  Channels identified by ISO 13499 code (AV = angular
    velocity deg/s, AC = acceleration g; X/Y/Z in SAE J211 axes); values are
    already in engineering units (checked: they are multiples of the
    per-channel scale factor)."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh))
    hdr = {r[0].strip(): r[1:] for r in rows[:40] if r}
    codes = [c.strip() for c in hdr["ISO Channel Code"]]
    fs = float(hdr["Sample Rate (Hz)"][0])
    start = next(i for i, r in enumerate(rows) if r and r[0].strip() == "Data Starts Here") + 2
    data = np.array([[float(v) for v in r[:7]] for r in rows[start:] if r and r[0].strip()])
    t = data[:, 0]
    col = {c: data[:, 1 + i] for i, c in enumerate(codes) if c}

    def vec(kind):
        return np.stack([col[f"D0HEADCG0000{kind}{ax}" + ("C" if kind == "AV" else "A")]
                         for ax in "XYZ"], axis=1)

    omega = np.deg2rad(vec("AV")) * SAE_TO_REP
    acc = vec("AC") * G0_M_S2 * SAE_TO_REP
    return Impact("DTS headform", path.stem.replace("_UNFILTERED", ""), fs, t, omega, acc)


def load_mouthguard_reference(path: Path):
    """mouthguard_pairs.npz, the Y_* reference sensor (1 kHz, g and rad/s, SAE)."""
    d = np.load(path)
    fs = 1000.0
    out = []
    for i, iid in enumerate(d["impact_id"]):
        omega = np.stack([d[f"Y_vel_{a}"][i] for a in "xyz"], axis=1) * SAE_TO_REP
        acc = np.stack([d[f"Y_lin_{a}"][i] for a in "xyz"], axis=1) * G0_M_S2 * SAE_TO_REP
        t = np.arange(len(omega)) / fs
        out.append(Impact("mouthguard ref", f"mg{int(iid):03d}", fs, t, omega, acc))
    return out


def load_zhan(path: Path, frame: str = "SAE"):
    """zhan_example_kinematics.mat (10 kHz; rad/s, rad/s^2, g).  The file does
    not state its axes; ``frame`` says which to assume (default SAE J211, the
    convention of the same lab's mouthguard data).  Only the sign of the
    sagittal inputs to the brain model depends on it."""
    import scipy.io as sio

    m = sio.loadmat(path, squeeze_me=True, struct_as_record=False)
    flip = SAE_TO_REP if frame == "SAE" else np.ones(3)
    out = []
    for i, imp in enumerate(np.atleast_1d(m["impact"])):
        t = np.asarray(imp.t, float)
        fs = 1.0 / float(np.median(np.diff(t)))
        omega = np.asarray(imp.ang_vel, float) * flip
        acc = np.asarray(imp.lin_acc_CG, float) * G0_M_S2 * flip
        out.append(Impact("Zhan example", f"zhan{i + 1}", round(fs), t, omega, acc))
    return out


def load_all(measured: Path, zhan_frame: str = "SAE"):
    impacts = [load_dts_csv(p) for p in sorted((measured / "dts_headform").glob("*.csv"))]
    impacts += load_mouthguard_reference(measured / "mouthguard_pairs.npz")
    impacts += load_zhan(measured / "zhan_example_kinematics.mat", zhan_frame)
    return impacts


# ----------------------------------------------------------------- metrics

def prepare(imp: Impact):
    """Filtered omega, alpha, acceleration (REP-103, SI) and HIC acceleration."""
    fs = imp.fs_hz
    w = cfc_filter(imp.omega_rad_s, fs, 180.0)
    al = central_difference(w, fs)
    a = cfc_filter(imp.acc_m_s2, fs, 180.0)
    try:
        a_hic = cfc_filter(imp.acc_m_s2, fs, 1000.0)
    except ValueError:
        a_hic = a
    return w, al, a, a_hic


def reference_metrics(imp: Impact) -> dict:
    w, al, a, a_hic = prepare(imp)
    dmg = OnlineDamage()
    t = imp.t_s
    tp = t[0]
    for ti, (x, y, z) in zip(t, al):
        dmg.step(ti - tp, float(x), float(y), float(z))
        tp = ti
    peak_w = np.max(np.abs(w), axis=0)
    b = bric(peak_w)
    D = dmg.value
    # sagittal-only DAMAGE (alpha_x = alpha_z = 0): what a sagittal model can see
    dmg.reset()
    tp = t[0]
    for ti, y in zip(t, al[:, 1]):
        dmg.step(ti - tp, 0.0, float(y), 0.0)
        tp = ti
    D_sag = dmg.value
    return {
        "peak_omega_xyz_rad_s": peak_w,
        "peak_omega_y_rad_s": float(peak_w[1]),
        "peak_alpha_res_rad_s2": float(np.max(np.linalg.norm(al, axis=1))),
        "peak_alpha_y_rad_s2": float(np.max(np.abs(al[:, 1]))),
        "peak_acc_res_g": float(np.max(np.linalg.norm(a, axis=1)) / G0_M_S2),
        "bric": b, "bric_risk": bric_risk(b, "AIS2+"),
        "damage": D, "damage_risk": damage_risk(D, "AIS2+"),
        "damage_sagittal": D_sag,
        "hic15": hic(t, np.linalg.norm(a_hic, axis=1), 0.015),
    }


def load_model(param_set: str = "default"):
    """(params, model class) from brain_motion_node.model, or None if absent."""
    try:
        try:
            from brain_motion_node.model import NonlinearBrainModel, load_params
        except ImportError:
            from brain_motion_node.model.nonlinear import NonlinearBrainModel
            from brain_motion_node.model.params import load_params
        params = load_params(param_set)
    except (ImportError, OSError, ValueError, KeyError) as exc:
        print(f"brain model not usable ({type(exc).__name__}: {exc}); calibration not run",
              file=sys.stderr)
        return None
    return params, NonlinearBrainModel


# each plane's model inputs (brain_motion_node/model/planes.py): rotation axis, and the head
# axes of the model's in-plane specific force (f_x_m, f_z_m)
PLANE_INPUTS = {"sagittal": (1, 0, 2), "coronal": (0, 2, 1), "axial": (2, 1, 0)}


def model_peak_thetas(imp: Impact, model_api) -> tuple:
    """Peak |theta_b| (rad) of the sagittal, coronal and axial models on the impact.

    The source zeroed the accelerometers before the test, so f excludes the
    static 1 g; theta_b is then relative to the pre-impact equilibrium (exact
    for the linearised model, by superposition).
    """
    from brain_motion_node.model.planes import PLANES, plane_params

    params, cls = model_api
    w, al, a, _ = prepare(imp)
    dt = 1.0 / imp.fs_hz
    out = []
    pp = plane_params(params)
    for plane in PLANES:
        r, ix, iz = PLANE_INPUTS[plane]
        model = cls(pp[plane])
        peak = 0.0
        # at rest with the first sample's inputs, then one step per sample
        model.prime(float(w[0, r]), float(al[0, r]), float(a[0, ix]), float(a[0, iz]))
        for wy, ay, fx, fz in zip(w[1:, r], al[1:, r], a[1:, ix], a[1:, iz]):
            theta, _ = model.step(dt, float(wy), float(ay), float(fx), float(fz))
            if not math.isfinite(theta):
                raise FloatingPointError(f"model diverged on {imp.name}")
            peak = max(peak, abs(theta))
        out.append(peak)
    return tuple(out)


def combined_theta(peaks, params) -> float:
    """The flag's combined rotation sqrt(sum (w_i peak_i)^2) (risk.RiskFlag)."""
    from brain_motion_node.model.planes import plane_weights

    w = plane_weights(params)
    return math.sqrt(sum((wi * pi) ** 2 for wi, pi in zip(w, peaks)))


def model_peak_theta(imp: Impact, model_api) -> float:
    """The flag's combined rotation (rad) of the three planes on the impact; the per-plane
    peaks go to ``imp.metrics``."""
    peaks = model_peak_thetas(imp, model_api)
    imp.metrics["peak_theta_planes_rad"] = peaks
    return combined_theta(peaks, model_api[0])


# ----------------------------------------------------------------- calibration

def confusion(pred, label):
    pred = np.asarray(pred, bool)
    label = np.asarray(label, bool)
    tp = int(np.sum(pred & label))
    tn = int(np.sum(~pred & ~label))
    fp = int(np.sum(pred & ~label))
    fn = int(np.sum(~pred & label))
    return tp, fp, fn, tn


def balanced_accuracy(tp, fp, fn, tn):
    sens = tp / (tp + fn) if tp + fn else float("nan")
    spec = tn / (tn + fp) if tn + fp else float("nan")
    return 0.5 * (sens + spec), sens, spec


def choose_threshold(theta, label):
    """Threshold on theta that best reproduces a binary label.

    The labels are very unbalanced (few impacts reach 50% AIS2+ DAMAGE
    risk), so plain accuracy would favour flagging nothing; the criterion is
    the balanced accuracy (mean of sensitivity and specificity, i.e. Youden's
    J + 1/2), ties broken by accuracy.  Candidates are the midpoints between
    consecutive sorted theta values.  Returns ``(threshold, lo, hi)``: the
    midpoint of the interval [lo, hi) of thresholds that give the same best
    score (the interval shows how well the data pin the threshold down).
    """
    th = np.sort(np.unique(theta))
    cands = 0.5 * (th[1:] + th[:-1])
    scores = []
    for c in cands:
        tp, fp, fn, tn = confusion(theta > c, label)
        bal = balanced_accuracy(tp, fp, fn, tn)[0]
        scores.append((-1.0 if math.isnan(bal) else round(bal, 12), round((tp + tn) / len(theta), 12)))
    best = max(scores)
    idx = [i for i, sc in enumerate(scores) if sc == best]
    # the longest run of consecutive optimal candidates = one plateau
    runs, run = [], [idx[0]]
    for i in idx[1:]:
        if i == run[-1] + 1:
            run.append(i)
        else:
            runs.append(run)
            run = [i]
    runs.append(run)
    run = max(runs, key=lambda r: th[r[-1] + 1] - th[r[0]])
    lo, hi = float(th[run[0]]), float(th[run[-1] + 1])
    return 0.5 * (lo + hi), lo, hi


def cross_validate(theta, label, score_labels, k: int = 5, repeats: int = 20, seed: int = 13):
    """Held-out agreement: repeated stratified k-fold, the threshold chosen on k-1 folds
    (:func:`choose_threshold` against ``label``) and scored on the fold left out.

    score_labels: {name: bool array} the held-out predictions are scored against.
    Returns {name: (pooled confusion of every repeat (list), thresholds (list))}: per
    repeat, the confusion summed over its k held-out folds.
    """
    theta = np.asarray(theta, float)
    label = np.asarray(label, bool)
    rng = np.random.default_rng(seed)
    out = {name: [] for name in score_labels}
    thresholds = []
    for _ in range(repeats):
        fold = np.empty(len(theta), int)
        for cls_ in (True, False):
            idx = np.flatnonzero(label == cls_)
            idx = idx[rng.permutation(len(idx))]
            fold[idx] = np.arange(len(idx)) % k
        pred = np.zeros(len(theta), bool)
        for f in range(k):
            test = fold == f
            thr = choose_threshold(theta[~test], label[~test])[0]
            thresholds.append(thr)
            pred[test] = theta[test] > thr
        for name, lab in score_labels.items():
            out[name].append(confusion(pred, lab))
    return out, thresholds


def cv_rates(confs):
    """(mean, min, max) of sensitivity and of specificity over the repeats."""
    sens = np.array([tp / (tp + fn) if tp + fn else np.nan for tp, fp, fn, tn in confs])
    spec = np.array([tn / (tn + fp) if tn + fp else np.nan for tp, fp, fn, tn in confs])
    return ((float(np.mean(sens)), float(np.min(sens)), float(np.max(sens))),
            (float(np.mean(spec)), float(np.min(spec)), float(np.max(spec))))


def fit_power_law(theta, damage):
    """Least squares of log D = log c + p log theta; returns (c, p, r)."""
    x = np.log(theta)
    y = np.log(damage)
    p, logc = np.polyfit(x, y, 1)
    r = float(np.corrcoef(x, y)[0, 1])
    return float(math.exp(logc)), float(p), r


def spearman(x, y):
    rx = np.argsort(np.argsort(x))
    ry = np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


# ----------------------------------------------------------------- report

SYNTHETIC_PULSES = ((5.0, 500.0, "velocity", 1), (60.0, 6000.0, "velocity", 1),
                    (40.0, 6000.0, "velocity", 1), (40.0, 6000.0, "acceleration", 1),
                    (60.0, 6000.0, "velocity", 0), (45.0, 4500.0, "velocity", 2),
                    (20.0, 2000.0, "velocity", 0), (15.0, 1500.0, "velocity", 2))
"""(peak omega rad/s, peak alpha rad/s^2, haversine on, head axis 0 = x coronal, 1 = y
sagittal, 2 = z axial): the test impacts of tests/test_risk.py and tests/test_planes.py."""


def synthetic_rows(model_api, thr, fs_hz=2000.0, t_end_s=0.3):
    """The test impacts: sagittal haversines, peak omega W (rad/s), peak alpha A.

    "velocity": omega = W sin^2(pi t/T), T = pi W / A (accelerates and stops);
    "acceleration": alpha = A sin^2(pi t/T), T = 2 W / A (omega then held at W).
    Returns rows (W, A, kind, axis, T, DAMAGE, BrIC, combined theta, flag).
    """
    params, cls = model_api
    from brain_motion_node.model.planes import PLANES, plane_params
    pp = plane_params(params)
    rows = []
    t = np.arange(0.0, t_end_s, 1.0 / fs_hz)
    for W, A, kind, axis in SYNTHETIC_PULSES:
        if kind == "velocity":
            T = math.pi * W / A
            m = t <= T
            w = np.where(m, W * np.sin(np.pi * t / T) ** 2, 0.0)
            al = np.where(m, A * np.sin(2 * np.pi * t / T), 0.0)
        else:
            T = 2.0 * W / A
            tt = np.minimum(t, T)
            al = np.where(t <= T, A * np.sin(np.pi * t / T) ** 2, 0.0)
            w = A * (tt / 2.0 - T / (4.0 * np.pi) * np.sin(2.0 * np.pi * tt / T))
        dmg = OnlineDamage()
        e = np.zeros(3)
        e[axis] = 1.0
        dmg.step(0.0, *(float(al[0]) * e))
        for ai in al[1:]:
            dmg.step(1.0 / fs_hz, *(float(ai) * e))
        peaks = []
        for plane in PLANES:
            if PLANE_INPUTS[plane][0] != axis:
                peaks.append(0.0)
                continue
            model = cls(pp[plane])
            model.prime(float(w[0]), float(al[0]), 0.0, 0.0)
            peak = 0.0
            for wi, ai in zip(w[1:], al[1:]):
                peak = max(peak, abs(model.step(1.0 / fs_hz, float(wi), float(ai), 0.0, 0.0)[0]))
            peaks.append(peak)
        comb = combined_theta(peaks, params)
        rows.append((W, A, kind, axis, T, dmg.value, bric(float(np.max(w)) * e), comb, comb > thr))
    return rows


BRIC50_AIS2 = 0.602 * math.log(2.0) ** (1.0 / 2.84)
"""BrIC at 50% AIS2+ risk (0.529)."""


def plot(impacts, thr, alt, path: Path):
    """Scatter of peak |theta_b| against DAMAGE and BrIC with the threshold lines.

    alt: {label: threshold} of the alternatives, drawn thin and grey.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11.5, 4.8))
    markers = {"DTS headform": "o", "mouthguard ref": "s", "Zhan example": "^"}
    for ds, mk in markers.items():
        sel = [i for i in impacts if i.dataset == ds]
        if not sel:
            continue
        th = np.array([i.metrics["peak_theta_rad"] for i in sel]) * 1e3
        for ax, key in ((axs[0], "damage"), (axs[1], "bric")):
            ax.scatter(th, [i.metrics[key] for i in sel], marker=mk, s=26,
                       label=f"{ds} (n={len(sel)})", alpha=0.8)
    for ax, yline, ylab in ((axs[0], DAMAGE_RISK_50["AIS2+"], "DAMAGE"),
                            (axs[1], BRIC50_AIS2, "BrIC")):
        ax.axvline(thr * 1e3, color="k", ls="--", lw=1.4,
                   label=f"flag threshold {thr * 1e3:.0f} mrad")
        for (name, v), ls in zip(alt.items(), (":", "-.", (0, (1, 3)))):
            ax.axvline(v * 1e3, color="0.45", ls=ls, lw=1.0, label=f"{name}: {v * 1e3:.0f} mrad")
        ax.axhline(yline, color="r", ls=":", lw=1.2, label=f"{ylab} at 50% AIS2+ risk ({yline:.3f})")
        ax.set_xscale("log")
        ax.set_xlabel(r"combined rotation $\sqrt{\sum_i (w_i \max|\theta_i|)^2}$ (mrad, log scale)")
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left")
    axs[0].set_title("Flag vs DAMAGE", fontsize=10)
    axs[1].set_title("Flag vs BrIC (calibration label)", fontsize=10)
    fig.suptitle("Risk-flag calibration on the 126 measured impacts: the combined rotation "
                 "of the three planes (threshold from all data; held-out scores in docs/risk.md)",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _confusion_rows(L, confusions):
    L.append("| flag / label | TP | FP | FN | TN | accuracy | balanced acc. | sensitivity | specificity |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for name, (tp, fp, fn, tn) in confusions.items():
        bal, sens, spec = balanced_accuracy(tp, fp, fn, tn)
        n = tp + fp + fn + tn
        L.append(f"| {name} | {tp} | {fp} | {fn} | {tn} | {(tp + tn) / n:.3f} | {bal:.3f} | "
                 f"{sens:.3f} | {spec:.3f} |")
    L.append("")


def markdown(impacts, thr, S) -> str:
    L = []
    L.append(f"Generated by `scripts/calibrate_risk.py` ({S['argv']}) on {len(impacts)} measured "
             f"impacts ({S['counts']}); brain model parameter set `{S['params']}`.\n")
    L.append(f"**Chosen threshold: combined rotation of the three planes "
             f"sqrt(sum_i (w_i peak |theta_i|)^2) > {thr * 1e3:.1f} mrad "
             f"({math.degrees(thr):.2f} deg)**, label {S['label_name']}, "
             f"THETA_RISK_SHAPE kappa = {S['kappa']:.2f}.\n")
    L.append("Best-balanced-accuracy threshold by label and by the axes assumed for the Zhan "
             "file (interval: all thresholds with the same score):\n")
    L.append("| label | positives | Zhan as SAE | Zhan as REP-103 |")
    L.append("|---|---|---|---|")
    for name, (npos, a, b) in S["thr_table"].items():
        L.append(f"| {name} | {npos} | {a[0] * 1e3:.1f} mrad [{a[1] * 1e3:.1f}, {a[2] * 1e3:.1f}) | "
                 f"{b[0] * 1e3:.1f} mrad [{b[1] * 1e3:.1f}, {b[2] * 1e3:.1f}) |")
    L.append("")
    L.append(f"Agreement of the chosen threshold (Zhan axes: {S['zhan_frame']}):\n")
    _confusion_rows(L, S["confusions"])
    L.append(f"**Held-out agreement** (cross-validation: stratified {S['cv_k']}-fold, "
             f"{S['cv_repeats']} repeats with different fold draws, seed {S['cv_seed']}; in each "
             f"fold the threshold is chosen on the other folds against the BrIC label, by the "
             f"rule above, and scored on the impacts of the fold; the confusion of the {S['cv_k']} "
             f"held-out folds is pooled per repeat; mean [min, max] over the repeats):\n")
    L.append("| flag | scored against | held-out sensitivity | held-out specificity | "
             "thresholds chosen in the folds |")
    L.append("|---|---|---|---|---|")
    for (flag, lab), (se, sp, ths) in S["cv"].items():
        L.append(f"| {flag} | {lab} | {se[0]:.3f} [{se[1]:.3f}, {se[2]:.3f}] | "
                 f"{sp[0]:.3f} [{sp[1]:.3f}, {sp[2]:.3f}] | "
                 f"{min(ths) * 1e3:.1f} - {max(ths) * 1e3:.1f} mrad |")
    L.append("")
    L.append("Per data set (flag vs the two labels):\n")
    L.append("| data set | n | BrIC label positive | DAMAGE label positive | flag positive | agree BrIC | agree DAMAGE |")
    L.append("|---|---|---|---|---|---|---|")
    for ds, row in S["per_dataset"].items():
        L.append("| " + ds + " | " + " | ".join(str(v) for v in row) + " |")
    L.append("")
    L.append(f"- Spearman rank correlation of the combined rotation with DAMAGE {S['rho_damage']:.3f}, "
             f"with BrIC {S['rho_bric']:.3f}, with the sagittal-only DAMAGE (alpha_x = alpha_z = 0) "
             f"{S['rho_damage_sag']:.3f}, with peak |omega_y| {S['rho_omega_y']:.3f}.")
    L.append(f"- Power-law fits (log-log least squares, theta in rad): BrIC = {S['fit_b'][0]:.4g} "
             f"theta^{S['fit_b'][1]:.3f} (r = {S['fit_b'][2]:.3f}); DAMAGE = {S['fit_d'][0]:.4g} "
             f"theta^{S['fit_d'][1]:.3f} (r = {S['fit_d'][2]:.3f}).")
    nm, noff = S["missed"]
    L.append(f"- BrIC-positive impacts the flag misses: {nm}; in {noff} of them the peak "
             f"|omega_x| or |omega_z| exceeds the peak |omega_y|.")
    for name, (a, b) in S["zhan_frames"].items():
        L.append(f"- {name}: combined rotation {a * 1e3:.1f} mrad with SAE axes, "
                 f"{b * 1e3:.1f} mrad with REP-103 axes.")
    L.append("")
    L.append("Synthetic single-axis pulses (the test impacts of `tests/test_risk.py` and "
             "`tests/test_planes.py`, and the brief's 40 rad/s, 6000 rad/s^2 example; 2 kHz, "
             "models started at rest):\n")
    L.append("| axis (plane) | peak omega rad/s | peak alpha rad/s^2 | haversine on | T ms | "
             "DAMAGE (risk) | BrIC (risk) | combined theta mrad | flag |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    axname = {0: "x (coronal)", 1: "y (sagittal)", 2: "z (axial)"}
    for W, A, kind, axis, T, d, b, th, fl in S["synthetic"]:
        L.append(f"| {axname[axis]} | {W:.0f} | {A:.0f} | {kind} | {T * 1e3:.1f} | "
                 f"{d:.3f} ({damage_risk(d):.2f}) | "
                 f"{b:.3f} ({bric_risk(b):.2f}) | {th * 1e3:.1f} | {'at risk' if fl else 'no'} |")
    L.append("")
    L.append("<details><summary>Per-impact list (126 rows)</summary>\n")
    L.append("| data set | impact | peak omega x / y / z rad/s | peak alpha_y rad/s^2 | peak a g | HIC15 | "
             "BrIC | BrIC risk | DAMAGE | DAMAGE risk | sagittal DAMAGE | peak theta sag / cor / ax mrad | "
             "combined mrad | flag | BrIC label | DAMAGE label |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    yn = lambda b: "yes" if b else "no"
    for i in impacts:
        m = i.metrics
        pw = m["peak_omega_xyz_rad_s"]
        ps = m["peak_theta_planes_rad"]
        L.append(f"| {i.dataset} | {i.name} | {pw[0]:.1f} / {pw[1]:.1f} / {pw[2]:.1f} | "
                 f"{m['peak_alpha_y_rad_s2']:.0f} | {m['peak_acc_res_g']:.1f} | {m['hic15']:.1f} | "
                 f"{m['bric']:.3f} | {m['bric_risk']:.2f} | {m['damage']:.3f} | "
                 f"{m['damage_risk']:.2f} | {m['damage_sagittal']:.3f} | "
                 f"{ps[0] * 1e3:.1f} / {ps[1] * 1e3:.1f} / {ps[2] * 1e3:.1f} | "
                 f"{m['peak_theta_rad'] * 1e3:.1f} | {yn(m['peak_theta_rad'] > thr)} | "
                 f"{yn(m['bric_risk'] >= 0.5)} | {yn(m['damage_risk'] >= 0.5)} |")
    L.append("\n</details>")
    return "\n".join(L)


def write_doc(text: str, doc: Path):
    begin, end = "<!-- calibration:begin -->", "<!-- calibration:end -->"
    s = doc.read_text()
    i, j = s.index(begin), s.index(end)
    doc.write_text(s[:i + len(begin)] + "\n" + text + "\n" + s[j:])


def _missed(impacts, pred, label):
    """(missed positives, how many of them are not sagittal-dominant)."""
    miss = [i for i, p, l in zip(impacts, pred, label) if l and not p]
    off = [i for i in miss if i.metrics["peak_omega_xyz_rad_s"][1]
           < max(i.metrics["peak_omega_xyz_rad_s"][0], i.metrics["peak_omega_xyz_rad_s"][2])]
    return len(miss), len(off)


LABELS = {"bric": "BrIC AIS2+ risk >= 50% (BrIC >= 0.529)",
          "damage": "DAMAGE AIS2+ risk >= 50% (DAMAGE >= 0.42)"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = os.environ.get("BRAIN_MOTION_MEASURED", str(REPO.parent / "shared" / "data" / "measured"))
    ap.add_argument("--measured", default=default, help="measured data folder")
    ap.add_argument("--label", choices=tuple(LABELS), default="bric",
                    help="reference label the threshold is fitted to (default bric; see docs/risk.md)")
    ap.add_argument("--zhan-frame", choices=("SAE", "REP103"), default="SAE",
                    help="axes assumed for zhan_example_kinematics.mat (not stated in the file)")
    ap.add_argument("--params", default="default", help="brain model parameter set")
    ap.add_argument("--figure", default=str(REPO / "docs" / "figures" / "risk_calibration.png"))
    ap.add_argument("--write-doc", action="store_true", help="update the tables in docs/risk.md")
    args = ap.parse_args(argv)

    measured = Path(args.measured)
    if not measured.is_dir():
        print(f"measured data not found at {measured}", file=sys.stderr)
        return 2
    impacts = load_all(measured, args.zhan_frame)
    for imp in impacts:
        imp.metrics = reference_metrics(imp)
    model_api = load_model(args.params)
    if model_api is None:
        for imp in impacts:
            m = imp.metrics
            print(f"{imp.dataset:15s} {imp.name:22s} BrIC {m['bric']:.3f} DAMAGE {m['damage']:.3f} "
                  f"HIC15 {m['hic15']:.1f}")
        print("calibration NOT run: the brain model is missing", file=sys.stderr)
        return 1
    for imp in impacts:
        imp.metrics["peak_theta_rad"] = model_peak_theta(imp, model_api)

    # the Zhan file's axes are unknown: model output under the other assumption
    other = "REP103" if args.zhan_frame == "SAE" else "SAE"
    zi = [k for k, i in enumerate(impacts) if i.dataset == "Zhan example"]
    theta = np.array([i.metrics["peak_theta_rad"] for i in impacts])
    theta_other = theta.copy()
    for k, alt in zip(zi, load_zhan(measured / "zhan_example_kinematics.mat", other)):
        theta_other[k] = model_peak_theta(alt, model_api)
    theta_sae, theta_rep = (theta, theta_other) if args.zhan_frame == "SAE" else (theta_other, theta)
    zhan_frames = {impacts[k].name: (theta_sae[k], theta_rep[k]) for k in zi}

    D = np.array([i.metrics["damage"] for i in impacts])
    B = np.array([i.metrics["bric"] for i in impacts])
    lab = {"bric": np.array([i.metrics["bric_risk"] >= 0.5 for i in impacts]),
           "damage": np.array([i.metrics["damage_risk"] >= 0.5 for i in impacts])}
    thr_table = {LABELS[k]: (int(v.sum()), choose_threshold(theta_sae, v), choose_threshold(theta_rep, v))
                 for k, v in lab.items()}
    thr = choose_threshold(theta, lab[args.label])[0]
    # the other (label, Zhan axes) combinations, for the figure
    alt = {}
    for k, v in lab.items():
        for fr, th in (("SAE", theta_sae), ("REP103", theta_rep)):
            if k == args.label and fr == args.zhan_frame:
                continue
            v_alt = choose_threshold(th, v)[0]
            if abs(v_alt - thr) > 1e-9:     # coincident lines would hide the chosen one
                alt[f"{'BrIC' if k == 'bric' else 'DAMAGE'} label, Zhan {fr}"] = v_alt
    fit_b = fit_power_law(theta, B)
    fit_d = fit_power_law(theta, D)
    p_chosen = (fit_b if args.label == "bric" else fit_d)[1]
    kappa = p_chosen * (2.84 if args.label == "bric" else DAMAGE_RISK_SHAPE)
    pred = theta > thr
    # held-out agreement (cross-validation) of the three-plane flag and, for comparison,
    # of the sagittal-only flag of before (peak |theta| of the sagittal model)
    theta_sag = np.array([i.metrics["peak_theta_planes_rad"][0] for i in impacts])
    cv = {}
    k_cv, rep_cv, seed_cv = 5, 20, 13
    score = {"BrIC label": lab["bric"], "DAMAGE label": lab["damage"]}
    for flag_name, th_arr in (("three planes (combined rotation)", theta),
                              ("sagittal plane only (before issue 13)", theta_sag)):
        res, ths = cross_validate(th_arr, lab[args.label], score, k_cv, rep_cv, seed_cv)
        for lab_name, confs in res.items():
            se, sp = cv_rates(confs)
            cv[(flag_name, lab_name)] = (se, sp, ths)
    per_ds = {}
    for ds in dict.fromkeys(i.dataset for i in impacts):
        sel = np.array([i.dataset == ds for i in impacts])
        per_ds[ds] = (int(sel.sum()), int(lab["bric"][sel].sum()), int(lab["damage"][sel].sum()),
                      int(pred[sel].sum()), int(np.sum(pred[sel] == lab["bric"][sel])),
                      int(np.sum(pred[sel] == lab["damage"][sel])))
    S = {
        "argv": " ".join(["--label", args.label, "--zhan-frame", args.zhan_frame, "--params", args.params]),
        "params": args.params, "zhan_frame": args.zhan_frame, "label_name": LABELS[args.label],
        "counts": ", ".join(f"{ds}: {v[0]}" for ds, v in per_ds.items()),
        "thr_table": thr_table, "kappa": kappa,
        "rho_damage": spearman(theta, D), "rho_bric": spearman(theta, B),
        "rho_damage_sag": spearman(theta, [i.metrics["damage_sagittal"] for i in impacts]),
        "rho_omega_y": spearman(theta, [i.metrics["peak_omega_y_rad_s"] for i in impacts]),
        "fit_b": fit_b, "fit_d": fit_d,
        "confusions": {
            "flag vs BrIC label": confusion(pred, lab["bric"]),
            "flag vs DAMAGE label": confusion(pred, lab["damage"]),
            "BrIC label vs DAMAGE label (peer vs peer)": confusion(lab["bric"], lab["damage"]),
        },
        "per_dataset": per_ds, "zhan_frames": zhan_frames,
        "missed": _missed(impacts, pred, lab["bric"]),
        "synthetic": synthetic_rows(model_api, thr),
        "cv": cv, "cv_k": k_cv, "cv_repeats": rep_cv, "cv_seed": seed_cv,
    }
    plot(impacts, thr, alt, Path(args.figure))
    text = markdown(impacts, thr, S)
    print(text)
    print(f"\nTHETA_THRESHOLD_RAD = {thr:.6g}\nTHETA_RISK_SHAPE = {kappa:.4g}")
    for (flag_name, lab_name), (se, sp, _ths) in cv.items():
        print(f"held-out {flag_name} vs {lab_name}: sensitivity {se[0]:.3f} [{se[1]:.3f}, "
              f"{se[2]:.3f}], specificity {sp[0]:.3f} [{sp[1]:.3f}, {sp[2]:.3f}]")
    if args.write_doc:
        write_doc(text, REPO / "docs" / "risk.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
