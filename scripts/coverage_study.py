#!/usr/bin/env python3
"""Do the 95 % intervals of ``brain-motion fit`` cover the truth? A simulation study.

    .venv/bin/python scripts/coverage_study.py [--replicates 40] [--impacts 24] [--folds 5] [--seed 0] [--out FILE.json]

Truth: the constrained nonlinear brain model with subject1's geometry (m, I, d_x, d_z,
alpha, beta) and k, c set so that f_n = 15.0 Hz and zeta = 0.25 exactly, no effect
(:func:`brain_motion_node.identification.truth_sim.brain_truth`, RK4, 4 substeps).
Skull kinematics: the reference channels of the measured mouthguard pairs (all 100
impacts; seeded synthetic pulses without the measured data). Every replicate draws
``--impacts`` of them at random and new noise (brain 1e-3 rad, gyro 0.07 rad/s,
accelerometer 0.6 m/s^2, as in ``truth_sim``), and is fitted as ``brain-motion fit`` does
(the time-domain baseline with the truth's fixed parameters as the prior, the K fold
refits, the bootstrap bias correction). For f_n and zeta and each interval kind (``ci95``
local, ``ci95_robust`` impact-cluster, ``ci95_fold`` fold jackknife, ``ci95_bias_corrected``)
it counts how often the interval holds
the truth, with a 95 % Clopper-Pearson interval of that rate.

``--imu mouthguard``: the fit's IMU is the mouthguard's own channels of the same impacts
(real sensor errors; the truth stays driven by the reference). ``--imu
mouthguard_corrected``: those channels corrected by the sensing layer fitted on the OTHER
half of the pairs (the halves of :func:`.dataset.disjoint_parts`; no impact corrects
itself): ``--correction selected`` takes the effects and parameters the sensing diagnosis
of that half reports (``brain-motion diagnose``'s :func:`.diagnose.run_layer`, its
``selected``), the other choices fit a fixed set of effects on it; the correction is
applied as ``fit --sensing-correction`` applies it (:mod:`.sensing_correction`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.bias import BOOTSTRAP_DRAWS  # noqa: E402
from brain_motion_node.identification.dataset import Impact  # noqa: E402
from brain_motion_node.identification.fit import fit_brain_baseline  # noqa: E402
from brain_motion_node.identification.truth_sim import (ACCEL_NOISE_M_S2, BRAIN_NOISE_RAD,  # noqa: E402
                                                        GYRO_NOISE_RAD_S, _specific_force, brain_truth,
                                                        load_skull_kinematics, synthetic_kinematics)
from brain_motion_node.model import load_params  # noqa: E402

F_N_HZ, ZETA = 15.0, 0.25
KINDS = ("ci95", "ci95_robust", "ci95_fold", "ci95_bias_corrected")


def truth_params():
    """subject1's geometry with k, c giving f_n = 15.0 Hz and zeta = 0.25."""
    p = load_params("subject1")
    w = 2.0 * math.pi * F_N_HZ
    k = w * w * p.I_cor
    c = 2.0 * ZETA * math.sqrt(k * p.I_cor)
    q = dataclasses.replace(p, k=k, c=c, name="truth_15hz")
    assert abs(q.f_n_hz - F_N_HZ) < 1e-9 and abs(q.zeta - ZETA) < 1e-9
    return q


def clopper_pearson(x: int, n: int, level=0.95):
    from scipy import stats
    a = (1 - level) / 2
    lo = 0.0 if x == 0 else float(stats.beta.ppf(a, x, n - x + 1))
    hi = 1.0 if x == n else float(stats.beta.ppf(1 - a, x + 1, n - x))
    return [lo, hi]


def five_point_alpha(omega, dt):
    """d omega / dt by the 5-point central stencil (error O(dt^4); np.gradient's 3-point
    form at the two samples next to each end)."""
    a = np.gradient(omega, dt, axis=0)
    a[2:-2] = (-omega[4:] + 8.0 * omega[3:-1] - 8.0 * omega[1:-3] + omega[:-4]) / (12.0 * dt)
    return a


def make_truth_bank(truth, n_kin: int = 100, alpha: str = "five_point"):
    """The skull kinematics and the true theta_b of every impact.

    ``alpha``: how the truth's theta_s'' is made from the sampled omega. "five_point" (the
    default): the 5-point derivative (relative error (2 pi f dt)^4 / 30: 1.3e-4 at 40 Hz), so the truth
    is driven by d omega / dt as a real head is. "central": ``truth_sim``'s central
    differences, which attenuate theta_s'' by (2 pi f dt)^2 / 6 (0.15 % at 15 Hz, 1 % at
    40 Hz): the estimator, which differentiates through the smoother, then sees a slightly
    different input than the truth did, and zeta comes out +0.00016 high (1.2 sd;
    docs/identification.md, "Where the bias comes from")."""
    kin = load_skull_kinematics(n_impacts=n_kin, stride=1) or synthetic_kinematics(n_kin)
    if alpha == "five_point":
        for k in kin:
            k["alpha"] = five_point_alpha(k["omega"], float(k["t"][1] - k["t"][0]))
    elif alpha != "central":
        raise ValueError(f"alpha must be five_point or central, not {alpha!r}")
    return kin, [brain_truth(k, None, {}, params=truth) for k in kin]


def mouthguard_imu(kin):
    """The mouthguard's own channels (X_*) of the same impacts, head frame, SI: an IMU with
    real sensor errors (misalignment, mount, filtering) while the truth is driven by the
    reference (Y_*) - a model that is not right."""
    import os
    d = np.load(Path(os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
                / "mouthguard_pairs.npz")
    flip = np.array([1.0, -1.0, -1.0])
    out = []
    for i in range(len(kin)):
        w = np.stack([d[f"X_vel_{a}"][i] for a in "xyz"], axis=1) * flip
        a = np.stack([d[f"X_lin_{a}"][i] for a in "xyz"], axis=1) * flip * 9.80665
        k = dict(kin[i])
        k["acc"] = a
        out.append((w, _specific_force(k)))
    return out


#: --correction: which sensing effects correct the mouthguard (fitted on the other half)
CORRECTIONS = {"selected": None,  # what the sensing diagnosis of the other half reports (its `selected`)
               "misalignment": ("sensor_misalignment",),
               "misalignment+bandwidth_zero_phase": ("sensor_misalignment", "sensor_bandwidth_zero_phase"),
               "misalignment+gain+bandwidth_zero_phase": ("sensor_misalignment", "sensor_gain",
                                                          "sensor_bandwidth_zero_phase"),
               "misalignment+gain": ("sensor_misalignment", "sensor_gain"),
               "misalignment+lever_arm+bandwidth_zero_phase": ("sensor_lever_arm", "sensor_misalignment",
                                                               "sensor_bandwidth_zero_phase")}


def _measured_dir() -> Path:
    import os
    return Path(os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")


def sensing_halves(measured=None):
    """The 100 mouthguard pairs as ``brain-motion diagnose`` reads them (imported into bags
    in a temporary folder, :func:`.dataset.pair_impacts`), in the two disjoint halves of
    :func:`.dataset.disjoint_parts` (those of scripts/real_pairs_loop.py and the halves
    test), and the npz row of each impact name."""
    import tempfile

    from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts
    npz = Path(measured or _measured_dir()) / "mouthguard_pairs.npz"
    ids = np.load(npz)["impact_id"].tolist()
    with tempfile.TemporaryDirectory() as tmp:
        imps = pair_impacts(npz, tmp)  # the reader of scripts/real_pairs_loop.py
    row = {i.name: ids.index(int(i.name.split("_")[1].split("#")[0])) for i in imps}
    return disjoint_parts(imps, 2), row


def fit_correction(imps, which: str, folds: int = 5) -> dict:
    """The sensing correction fitted on ``imps`` (sensing impacts): ``which`` = "selected":
    the whole sensing diagnosis (:func:`.diagnose.run_layer` as ``brain-motion diagnose``
    runs it: the usual hash split, list, floor, discovery, ``folds``-fold stability), its
    reported selection read by :func:`.sensing_correction.correction_from_diagnosis`;
    otherwise the fixed set of effects ``CORRECTIONS[which]`` fitted jointly on all of
    ``imps`` (each effect's start from its own fit, as scripts/real_pairs_loop.py's
    combinations)."""
    from brain_motion_node.identification.candidates import candidates_for
    from brain_motion_node.identification.sensing_correction import APPLICABLE, correction_from_diagnosis
    t = time.perf_counter()
    if CORRECTIONS[which] is None:
        from brain_motion_node.identification.dataset import split_impacts
        from brain_motion_node.identification.diagnose import run_layer
        r = run_layer("sensing", *split_impacts(imps), folds=folds).result
        c = correction_from_diagnosis({"layer": "sensing", "selected": r["selected"]})
        c["test_nrmse"] = {"baseline": r["baseline"]["test"]["nrmse"], "selected": r["selected"]["test"]["nrmse"]}
        c["unexplained"] = r["unexplained"]
    else:
        from brain_motion_node.identification.fitting import Problem, fit_model, start_grid
        from brain_motion_node.identification.sensing_layer import prepare_sensing
        from brain_motion_node.model import load_params
        C = {c.name: c for c in candidates_for("sensing")}
        prob = Problem("sensing", prepare_sensing(imps), load_params("default"))
        start = {}
        for n in CORRECTIONS[which]:
            start = dict(fit_model(prob, [(p.name, p.lo, p.hi) for p in C[n].params], dict(start),
                                   start_grid(C[n].params), max_nfev=40).params)
        fr = fit_model(prob, [(p.name, p.lo, p.hi) for n in CORRECTIONS[which] for p in C[n].params], {}, [start])
        c = {"effects": list(CORRECTIONS[which]), "source": f"fixed set fitted on {len(imps)} impacts",
             "params": {k: float(fr.params[k]) for e in CORRECTIONS[which] for k in APPLICABLE[e]},
             "train_nrmse": {"baseline": prob.metrics({})["nrmse"], "selected": prob.metrics(fr.params)["nrmse"]}}
    c["elapsed_s"] = time.perf_counter() - t
    return c


def half_corrections(which: str, measured=None, cache=None, folds: int = 5) -> dict:
    """For each half of :func:`sensing_halves` the correction fitted on the OTHER half
    (no impact corrects itself): ``{"which", "names": [half 0 names, half 1 names],
    "corrections": [for half 0 (fitted on half 1), for half 1 (fitted on half 0)],
    "row_correction": {npz row: params}}``. ``cache``: a JSON file read if it holds this
    ``which``, else written (the diagnosis runs take minutes)."""
    if cache and Path(cache).is_file():
        d = json.loads(Path(cache).read_text())
        if d.get("which") == which:
            d["row_correction"] = {int(k): v for k, v in d["row_correction"].items()}
            return d
    halves, row = sensing_halves(measured)
    corr = [fit_correction(halves[1 - h], which, folds) for h in range(2)]
    d = {"which": which, "names": [[i.name for i in h] for h in halves], "corrections": corr,
         "row_correction": {row[i.name]: corr[h]["params"] for h in range(2) for i in halves[h]}}
    if cache:
        Path(cache).write_text(json.dumps(d, indent=1))
    return d


def mouthguard_corrected_imu(kin, corrections):
    """:func:`mouthguard_imu` with each impact's sensing correction (fitted on the other
    half, :func:`half_corrections`) as its ``sensing_correction``: the misalignment
    rotation, gain and band limits applied to its smoothed kinematics
    (:func:`.sensing_correction.apply_to_kinematics`; the rotation is what the node's
    ``sensor_to_head_rotation`` does, to rounding - tests - but the two halves have two
    rotations and one fit sees both)."""
    rc = corrections["row_correction"]
    return [(w, f, dict(rc[i])) for i, (w, f) in enumerate(mouthguard_imu(kin))]


def hybrid_imu(kin, corrections, reference: str):
    """Where the corrected mouthguard's bias comes from: one group of channels from the
    reference (the truth's own kinematics, noise-free), the other from the corrected
    mouthguard. ``reference`` = "rotation": omega from the reference, the specific force the
    corrected mouthguard's (its smoothed, corrected f_cg, given to the fit as the IMU); "force":
    the other way round. (Smoothing the corrected mouthguard's kinematics a second time
    changes the f_n bias of the fully corrected case by < 0.001 Hz, measured on 8 replicates.)"""
    from brain_motion_node.identification.kinematics import skull_kinematics
    out = []
    for i, (w, f, c) in enumerate(mouthguard_corrected_imu(kin, corrections)):
        k = kin[i]
        sk = skull_kinematics(Impact("hybrid", k["t"], 0, float(k["t"][1] - k["t"][0]), w, f, sensing_correction=c))
        if reference == "rotation":
            out.append((k["omega"].copy(), sk.f_cg))
        elif reference == "force":
            out.append((sk.omega, _specific_force(k)))
        else:
            raise ValueError(f"reference must be rotation or force, not {reference!r}")
    return out


def replicate(r, kin, theta, truth, n_impacts, folds, seed, imu=None, bias_draws=BOOTSTRAP_DRAWS,
              imu_noise_scale=1.0, config=None):
    """One replicate: ``n_impacts`` drawn impacts with new noise, fitted as ``brain-motion
    fit`` does (:func:`.fit.fit_brain_baseline`); returns its ``derived`` block."""
    rng = np.random.default_rng([seed, r])
    idx = rng.choice(len(kin), size=n_impacts, replace=False)
    imps = []
    for j, i in enumerate(idx):
        k = kin[i]
        n = k["t"].size
        corr = None
        if imu is None:
            gyro = k["omega"] + rng.normal(0.0, GYRO_NOISE_RAD_S * imu_noise_scale, (n, 3))
            acc = _specific_force(k) + rng.normal(0.0, ACCEL_NOISE_M_S2 * imu_noise_scale, (n, 3))
        else:
            gyro, acc, *rest = imu[i]
            corr = rest[0] if rest else None
        th = theta[i] + rng.normal(0.0, BRAIN_NOISE_RAD, n)
        imps.append(Impact(f"rep{r}#{j}", k["t"].copy(), 0, float(k["t"][1] - k["t"][0]), gyro, acc,
                           brain=th, sensing_correction=corr))
    return fit_brain_baseline(imps, truth, config, folds, bias_draws, seed=r)[4]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--replicates", type=int, default=40)
    ap.add_argument("--impacts", type=int, default=24)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--bias-draws", type=int, default=BOOTSTRAP_DRAWS,
                    help="bootstrap draws of the bias correction (0: off)")
    ap.add_argument("--imu-noise-scale", type=float, default=1.0,
                    help="white IMU noise times this (model-right scenario)")
    ap.add_argument("--smoother-jerk-psd", type=float, default=None,
                    help="the RTS smoother's jerk PSD, rad^2/s^5 (default: the estimator's, 1e8; 1e5 puts "
                         "its corner near 40 Hz, a band that biases the fit)")
    ap.add_argument("--alpha", choices=("five_point", "central"), default="five_point",
                    help="the truth's theta_s'' from omega: 5-point derivative (default) or truth_sim's "
                         "central differences (the study before this change)")
    ap.add_argument("--imu", choices=("white", "mouthguard", "mouthguard_corrected"), default="white",
                    help="white: the truth's kinematics + white noise (the model is right); mouthguard: "
                         "the mouthguard's own channels of the same impacts (real sensor errors); "
                         "mouthguard_corrected: those channels corrected by the sensing layer's model "
                         "fitted on the other half of the pairs (--correction)")
    ap.add_argument("--correction", choices=tuple(CORRECTIONS), default="selected",
                    help="mouthguard_corrected: the effects of the correction: what the sensing diagnosis "
                         "of the other half selects (default), or a fixed set fitted on it")
    ap.add_argument("--reference-channels", choices=("rotation", "force"), default=None,
                    help="mouthguard_corrected: take these channels from the reference (noise-free) and the "
                         "others from the corrected mouthguard (where the bias left comes from)")
    ap.add_argument("--correction-cache", default=None, metavar="FILE.json",
                    help="read the fitted corrections from this file if it holds --correction's, else write them")
    a = ap.parse_args(argv)
    truth = truth_params()
    config = None
    if a.smoother_jerk_psd is not None:
        from brain_motion_node.core.estimation import EstimatorConfig
        config = EstimatorConfig(smoother_jerk_psd_rad2_s5=a.smoother_jerk_psd)
    t0 = time.perf_counter()
    kin, theta = make_truth_bank(truth, alpha=a.alpha)
    imu, corrections = None, None
    if a.imu == "mouthguard":
        imu = mouthguard_imu(kin)
    elif a.imu == "mouthguard_corrected":
        corrections = half_corrections(a.correction, cache=a.correction_cache, folds=a.folds)
        for h, c in enumerate(corrections["corrections"]):
            print(f"half {h}: correction fitted on half {1 - h}: {'+'.join(c['effects']) or 'nothing'} "
                  + ", ".join(f"{k} {v:.4g}" for k, v in c["params"].items()) + f" ({c['elapsed_s']:.0f} s)",
                  flush=True)
        imu = (hybrid_imu(kin, corrections, a.reference_channels) if a.reference_channels
               else mouthguard_corrected_imu(kin, corrections))
    print(f"truth: f_n {truth.f_n_hz:.3f} Hz, zeta {truth.zeta:.3f} (k {truth.k:.3f}, c {truth.c:.4f}); "
          f"{len(kin)} kinematics ({kin[0]['source'].split(' ')[0]}), truth bank {time.perf_counter() - t0:.1f} s")
    hits = {q: {k: 0 for k in KINDS} for q in ("f_n_hz", "zeta")}
    rows = []
    for r in range(a.replicates):
        t = time.perf_counter()
        d = replicate(r, kin, theta, truth, a.impacts, a.folds, a.seed, imu, a.bias_draws, a.imu_noise_scale, config)
        row = {"replicate": r}
        for q, tv in (("f_n_hz", F_N_HZ), ("zeta", ZETA)):
            row[q] = d[q]["value"]
            if "value_bias_corrected" in d[q]:
                row[q + "_bias_corrected"] = d[q]["value_bias_corrected"]
                row[q + "_bias_estimate"] = d[q]["bias_estimate"]
            for k in KINDS:
                ci = d[q].get(k)
                if ci is None:
                    continue
                inside = ci[0] <= tv <= ci[1]
                hits[q][k] += int(inside)
                row[f"{q}_{k}"] = ci
        rows.append(row)
        print(f"rep {r:3d}: f_n {d['f_n_hz']['value']:.3f} local {d['f_n_hz']['ci95']} robust "
              f"{[round(x, 3) for x in d['f_n_hz']['ci95_robust']]}  zeta {d['zeta']['value']:.4f} "
              f"({time.perf_counter() - t:.1f} s)", flush=True)
    R = a.replicates
    summary = {"truth": {"f_n_hz": F_N_HZ, "zeta": ZETA}, "replicates": R, "impacts": a.impacts,
               "folds": a.folds, "seed": a.seed, "imu": a.imu, "alpha": a.alpha,
               "bias_draws": a.bias_draws, "imu_noise_scale": a.imu_noise_scale,
               "smoother_jerk_psd": a.smoother_jerk_psd, "coverage": {}}
    if corrections is not None:
        summary["correction"] = {"which": a.correction, "reference_channels": a.reference_channels,
                                 "per_half": [{k: v for k, v in c.items()} for c in corrections["corrections"]]}
    for q in hits:
        vals = np.array([row[q] for row in rows])
        summary["coverage"][q] = {"mean_estimate": float(vals.mean()), "sd_estimate": float(vals.std(ddof=1)),
                                  "bias": float(vals.mean() - (F_N_HZ if q == "f_n_hz" else ZETA))}
        if a.bias_draws >= 2:
            bc = np.array([row[q + "_bias_corrected"] for row in rows])
            be = np.array([row[q + "_bias_estimate"] for row in rows])
            summary["coverage"][q].update({
                "bias_corrected": {"mean_estimate": float(bc.mean()), "sd_estimate": float(bc.std(ddof=1)),
                                   "bias": float(bc.mean() - (F_N_HZ if q == "f_n_hz" else ZETA))},
                "bias_estimate": {"mean": float(be.mean()), "sd": float(be.std(ddof=1))}})
        for k in KINDS:
            if (k == "ci95_fold" and a.folds < 2) or (k == "ci95_bias_corrected" and a.bias_draws < 2):
                continue
            summary["coverage"][q][k] = {"covered": hits[q][k], "rate": hits[q][k] / R,
                                         "rate_ci95": clopper_pearson(hits[q][k], R)}
    summary["elapsed_s"] = time.perf_counter() - t0
    print(json.dumps(summary["coverage"], indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps({"summary": summary, "replicates": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
