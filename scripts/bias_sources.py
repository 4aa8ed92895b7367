#!/usr/bin/env python3
"""Where does the bias of the brain fit come from? Paired fits on the coverage study's truth.

    .venv/bin/python scripts/bias_sources.py [--sets 8] [--alpha five_point|central] [--smoother-jerk-psd Q]

The truth of ``scripts/coverage_study.py`` (f_n 15.0 Hz, zeta 0.25, no effect, measured skull
kinematics). For each of ``--sets`` draws of 24 impacts the fit of ``brain-motion fit``
(time-domain baseline) is run on the same impacts with the error sources switched on one
at a time:

- ``direct``: the truth's own inputs (omega, theta_s'', specific force) fed to the model,
  no IMU, no smoother, no noise: what the integrator and the model's discretisation leave;
- ``smoother``: noise-free IMU through the RTS smoother and CG transfer, noise-free theta_b:
  the smoother's band (and the truth's input form, ``--alpha``);
- ``+imu_noise``: as ``smoother`` with white IMU noise (gyro 0.07 rad/s, accelerometer
  0.6 m/s^2): adds the errors-in-variables part;
- ``+brain_noise``: as ``smoother`` with white theta_b noise (1e-3 rad) only;
- ``both``: the coverage study's data.

Prints the mean error of f_n and zeta over the sets with its standard error, and the
bootstrap's bias estimate (:func:`brain_motion_node.identification.bias.bootstrap_bias`) on
the ``both`` data.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.brain_layer import PRE_IMPACT_S, BrainData  # noqa: E402
from brain_motion_node.identification.dataset import Impact  # noqa: E402
from brain_motion_node.identification.fit import fit_brain_baseline  # noqa: E402
from brain_motion_node.identification.truth_sim import (ACCEL_NOISE_M_S2, BRAIN_NOISE_RAD,  # noqa: E402
                                                        GYRO_NOISE_RAD_S, _specific_force)

spec = importlib.util.spec_from_file_location("coverage_study", REPO / "scripts" / "coverage_study.py")
cs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cs)

VARIANTS = ("direct", "smoother", "+imu_noise", "+brain_noise", "both")


def direct_fit(kin, theta, idx, truth):
    """The model fed the truth's own inputs (no IMU, no smoother, no noise)."""
    from brain_motion_node.identification.diagnose import fit_baseline
    from brain_motion_node.identification.fit import derived_brain
    from brain_motion_node.identification.fitting import Problem
    M = len(idx)
    N = max(kin[i]["t"].size for i in idx)
    arr = {k: np.zeros((M, N)) for k in ("w", "a", "df_x", "df_z", "f_x", "f_z")}
    meas = np.full((M, N), np.nan)
    for j, i in enumerate(idx):
        k = kin[i]
        n = k["t"].size
        f = _specific_force(k)
        npre = max(1, min(int(round(PRE_IMPACT_S / 1e-3)), n // 5))
        arr["w"][j, :n] = k["omega"][:, 1]
        arr["a"][j, :n] = k["alpha"][:, 1]
        arr["f_x"][j, :n] = f[:, 0]
        arr["f_z"][j, :n] = f[:, 2]
        arr["df_x"][j, :n] = f[:, 0] - f[:npre, 0].mean()
        arr["df_z"][j, :n] = f[:, 2] - f[:npre, 2].mean()
        meas[j, :n] = theta[i]
    g = BrainData(1e-3, [f"d#{i}" for i in idx], np.array([kin[i]["t"].size for i in idx]), **arr, meas=meas)
    prob = Problem("brain", [g], truth)
    return derived_brain(truth, fit_baseline(prob, truth), None, n_impacts=M)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=int, default=8)
    ap.add_argument("--alpha", choices=("five_point", "central"), default="five_point")
    ap.add_argument("--smoother-jerk-psd", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    config = None
    if a.smoother_jerk_psd is not None:
        from brain_motion_node.core.estimation import EstimatorConfig
        config = EstimatorConfig(smoother_jerk_psd_rad2_s5=a.smoother_jerk_psd)
    truth = cs.truth_params()
    t0 = time.perf_counter()
    kin, theta = cs.make_truth_bank(truth, alpha=a.alpha)
    err = {v: [] for v in VARIANTS}
    boot = []
    for s in range(a.sets):
        idx = np.random.default_rng([a.seed, s]).choice(len(kin), 24, replace=False)
        for v in VARIANTS:
            rng = np.random.default_rng([a.seed + 1, s])
            if v == "direct":
                d = direct_fit(kin, theta, idx, truth)
            else:
                imu_n = v in ("+imu_noise", "both")
                th_n = v in ("+brain_noise", "both")
                imps = []
                for j, i in enumerate(idx):
                    k = kin[i]
                    n = k["t"].size
                    gyro = k["omega"] + (rng.normal(0, GYRO_NOISE_RAD_S, (n, 3)) if imu_n else 0.0)
                    acc = _specific_force(k) + (rng.normal(0, ACCEL_NOISE_M_S2, (n, 3)) if imu_n else 0.0)
                    th = theta[i] + (rng.normal(0, BRAIN_NOISE_RAD, n) if th_n else 0.0)
                    imps.append(Impact(f"s{s}#{j}", k["t"].copy(), 0, 1e-3, gyro, acc, brain=th))
                d = fit_brain_baseline(imps, truth, config, folds=0, bias_draws=16 if v == "both" else 0, seed=s)[4]
                if v == "both":
                    boot.append((d["f_n_hz"]["bias_estimate"], d["zeta"]["bias_estimate"]))
            err[v].append((d["f_n_hz"]["value"] - cs.F_N_HZ, d["zeta"]["value"] - cs.ZETA))
    print(f"alpha {a.alpha}, smoother jerk PSD {a.smoother_jerk_psd or 'default (1e8)'}, {a.sets} sets of 24 "
          f"impacts ({time.perf_counter() - t0:.0f} s)")
    print(f"{'variant':14s} {'f_n error [Hz]':>24s} {'zeta error':>26s}")
    for v in VARIANTS:
        e = np.array(err[v])
        se = e.std(axis=0, ddof=1) / np.sqrt(len(e))
        print(f"{v:14s} {e[:, 0].mean():+12.5f} +/- {se[0]:.5f} {e[:, 1].mean():+14.6f} +/- {se[1]:.6f}")
    b = np.array(boot)
    print(f"{'bootstrap est.':14s} {b[:, 0].mean():+12.5f} +/- {b[:, 0].std(ddof=1) / np.sqrt(len(b)):.5f} "
          f"{b[:, 1].mean():+14.6f} +/- {b[:, 1].std(ddof=1) / np.sqrt(len(b)):.6f}   (on 'both')")
    return 0


if __name__ == "__main__":
    sys.exit(main())
