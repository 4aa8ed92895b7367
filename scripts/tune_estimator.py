#!/usr/bin/env python3
"""Tune and evaluate the skull angular-acceleration estimators on the DTS headform impacts.

Source of every number and figure in ``docs/estimation.md``::

    .venv/bin/python scripts/tune_estimator.py \
        [--data-dir ../shared/data/measured/dts_headform] [--figures docs/figures]

Procedure (deterministic; the noise generator is seeded per file and rate):

1. Read the 24 DTS SLICEWare CSVs (20 kHz, head CG, head frame).
2. Reference angular acceleration at 20 kHz: CFC 180 (zero-phase SAE J211,
   -3 dB at 300 Hz) on the 20 kHz angular velocity, then central difference.
   A wider CFC 600 reference is reported as a sensitivity check.
3. Decimate the angular velocity to 1, 2, 4 kHz (``scipy.signal.resample_poly``,
   zero-phase FIR anti-alias, so any lag measured belongs to the estimator) and
   add seeded white noise with the standard deviation of the decimated record's
   own pre-impact noise floor (t < -5 ms), per axis: an independent second
   sensor as noisy as the DTS ARS, so the estimate does not share all of its
   noise with the reference.
4. Estimators: (a) the causal Kalman filter (``SkullKinematicsFilter``),
   (b) the RTS smoother (``smooth_offline``), (c) the usual practice: CFC 180
   filtered gyro + central difference (offline, zero phase), (d) its causal
   counterpart: 4th-order Butterworth at 300 Hz forward only + backward difference. (a) and (b) get the pre-impact noise
   variance of their input as measurement variance (as a message covariance).
5. Split by file name (sorted; even positions tune, odd positions test). The
   jerk spectral density q is tuned on a log grid to minimise the mean
   normalised RMSE over the tuning files.

Metrics per impact, over t in [-10, 60] ms, all three axes:
RMSE (rad/s^2) and NRMSE (RMSE / peak resultant reference, %); peak error of
the resultant |alpha| (rad/s^2 and % of the reference peak); lag (ms, lag of
the cross-correlation maximum with the reference on the dominant axis, the
estimate linearly interpolated to 20 kHz; > 0 means the estimate is late).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np
from scipy import signal as sps

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from brain_motion_node.core.estimation import (EstimatorConfig, SkullKinematicsFilter,
                                               smooth_offline)
from brain_motion_node.importers.dts import read_dts_csv  # noqa: E402
from brain_motion_node.core.signal import central_difference, cfc_filter  # noqa: E402

RATES_HZ = (1000, 2000, 4000)
WINDOW_S = (-0.010, 0.060)
PRE_IMPACT_END_S = -0.005
Q_GRID = np.logspace(6.0, 11.0, 21)
SEED = 20240523
MAX_LAG_S = 0.005


def default_data_dir():
    env = os.environ.get("BRAIN_MOTION_MEASURED")
    base = env if env else os.path.join(REPO, "..", "shared", "data", "measured")
    return os.path.join(base, "dts_headform")


def load_impacts(data_dir):
    """Read every CSV; returns a list of dicts sorted by file name."""
    files = sorted(glob.glob(os.path.join(data_dir, "*.csv")))
    if not files:
        raise SystemExit(f"no DTS CSV files in {data_dir}")
    impacts = []
    for f in files:
        rec = read_dts_csv(f)
        fs = rec.sample_rate_hz
        ref = central_difference(cfc_filter(rec.angular_velocity_rad_s, fs, 180), fs)
        ref600 = central_difference(cfc_filter(rec.angular_velocity_rad_s, fs, 600), fs)
        impacts.append(
            dict(
                name=os.path.basename(f).replace("_UNFILTERED.csv", ""),
                rec=rec,
                ref=ref,
                ref600=ref600,
            )
        )
    return impacts


def decimate(impact, rate_hz, index):
    """Decimated, noise-added gyro of one impact at one rate (seeded)."""
    rec = impact["rec"]
    fs = rec.sample_rate_hz
    q = int(round(fs / rate_hz))
    w = sps.resample_poly(rec.angular_velocity_rad_s, 1, q, axis=0)
    t = rec.t_s[::q][: w.shape[0]]
    w = w[: t.shape[0]]
    pre = t < PRE_IMPACT_END_S
    sigma_floor = w[pre].std(axis=0)
    rng = np.random.default_rng([SEED, index, int(rate_hz)])
    noisy = w + rng.standard_normal(w.shape) * sigma_floor
    var = noisy[pre].var(axis=0)
    return dict(t=t, q=q, gyro=noisy, var=var, sigma_floor=sigma_floor)


def run_kf(t, gyro, var, jerk_psd):
    flt = SkullKinematicsFilter(jerk_psd, float(np.mean(var)), 1000.0**2)
    alpha = np.empty_like(gyro)
    dts = np.diff(t, prepend=t[0])
    vlist = [float(v) for v in var]
    for k in range(t.shape[0]):
        flt.step(float(dts[k]), gyro[k].tolist(), vlist)
        alpha[k] = flt.alpha
    return alpha


def run_rts(t, gyro, var, jerk_psd):
    cfg = EstimatorConfig(smoother_jerk_psd_rad2_s5=float(jerk_psd))
    _, alpha = smooth_offline(t, gyro, cfg, gyro_var=var)
    return alpha


def run_cfc(t, gyro, rate_hz):
    return central_difference(cfc_filter(gyro, rate_hz, 180), rate_hz)


def run_causal_butter(t, gyro, rate_hz):
    """Causal counterpart of the usual practice: 4th-order Butterworth, -3 dB at 300 Hz
    (as CFC 180), run forward only, then a backward difference."""
    b, a = sps.butter(4, 300.0, fs=rate_hz)
    g = sps.lfilter(b, a, gyro - gyro[0], axis=0) + gyro[0]
    d = np.zeros_like(g)
    d[1:] = np.diff(g, axis=0) * rate_hz
    return d


def metrics(impact, dec, alpha_est, ref_key="ref"):
    rec = impact["rec"]
    ref_full = impact[ref_key]
    t_full = rec.t_s
    t = dec["t"]
    ref = ref_full[:: dec["q"]][: t.shape[0]]
    win = (t >= WINDOW_S[0]) & (t <= WINDOW_S[1])
    err = alpha_est[win] - ref[win]
    rmse = float(np.sqrt(np.mean(err**2)))
    win_full = (t_full >= WINDOW_S[0]) & (t_full <= WINDOW_S[1])
    res_ref_full = np.linalg.norm(ref_full[win_full], axis=1)
    peak_ref = float(res_ref_full.max())
    peak_est = float(np.linalg.norm(alpha_est[win], axis=1).max())
    # lag on the dominant axis, at 20 kHz resolution
    axis = int(np.argmax(np.abs(ref_full[win_full]).max(axis=0)))
    tf = t_full[win_full]
    est_up = np.interp(tf, t, alpha_est[:, axis])
    r = ref_full[win_full, axis]
    n_lag = int(round(MAX_LAG_S * rec.sample_rate_hz))
    lags = np.arange(-n_lag, n_lag + 1)
    m = len(r)
    xc = np.array(
        [
            np.dot(est_up[max(0, L) : m + min(0, L)], r[max(0, -L) : m - max(0, L)])
            for L in lags
        ]
    )
    lag_s = float(lags[int(np.argmax(xc))]) / rec.sample_rate_hz
    return dict(
        rmse=rmse,
        nrmse_pct=100.0 * rmse / peak_ref,
        peak_ref=peak_ref,
        peak_err=peak_est - peak_ref,
        peak_err_pct=100.0 * (peak_est - peak_ref) / peak_ref,
        lag_ms=1e3 * lag_s,
    )


def summarize(rows):
    a = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    return dict(
        rmse=float(a["rmse"].mean()),
        nrmse_pct=float(a["nrmse_pct"].mean()),
        peak_err=float(a["peak_err"].mean()),
        peak_err_pct=float(a["peak_err_pct"].mean()),
        abs_peak_err_pct=float(np.abs(a["peak_err_pct"]).mean()),
        lag_ms=float(a["lag_ms"].mean()),
        n=len(rows),
    )


def tuning_curves(impacts, decs, idx, rate, method):
    """Mean NRMSE over impacts ``idx`` for every q in Q_GRID."""
    run = run_kf if method == "kf" else run_rts
    out = []
    for q in Q_GRID:
        vals = []
        for i in idx:
            d = decs[i][rate]
            vals.append(metrics(impacts[i], d, run(d["t"], d["gyro"], d["var"], q))["nrmse_pct"])
        out.append(float(np.mean(vals)))
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-dir", default=default_data_dir())
    ap.add_argument("--figures", default=os.path.join(REPO, "docs", "figures"))
    ap.add_argument("--json", default=None, help="also write all numbers to this JSON file")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)

    impacts = load_impacts(args.data_dir)
    train = list(range(0, len(impacts), 2))
    test = list(range(1, len(impacts), 2))
    decs = [{rate: decimate(imp, rate, i) for rate in RATES_HZ} for i, imp in enumerate(impacts)]
    print(f"# {len(impacts)} impacts; tune: {[impacts[i]['name'] for i in train]}")
    print(f"# test: {[impacts[i]['name'] for i in test]}")
    for rate in RATES_HZ:
        s = np.array([decs[i][rate]["sigma_floor"] for i in range(len(impacts))])
        v = np.array([np.sqrt(decs[i][rate]["var"]) for i in range(len(impacts))])
        print(
            f"# {rate} Hz: DTS pre-impact gyro noise floor (rad/s) mean {s.mean():.4f} "
            f"[{s.min():.4f}, {s.max():.4f}]; input noise incl. added: mean {v.mean():.4f}"
        )
    peaks = np.array([np.linalg.norm(imp["ref"], axis=1).max() for imp in impacts])
    print(f"# reference (CFC 180) peak resultant alpha, rad/s^2: median {np.median(peaks):.0f} "
          f"range [{peaks.min():.0f}, {peaks.max():.0f}]")
    for key, name in (("ref", "CFC 180"), ("ref600", "CFC 600")):
        floor = [np.sqrt(np.mean(imp[key][imp["rec"].t_s < PRE_IMPACT_END_S] ** 2)) for imp in impacts]
        print(f"# reference {name} pre-impact RMS (noise floor) per axis, rad/s^2: mean {np.mean(floor):.0f}")

    curves = {}
    best = {}
    for method in ("kf", "rts"):
        for rate in RATES_HZ:
            tr = tuning_curves(impacts, decs, train, rate, method)
            te = tuning_curves(impacts, decs, test, rate, method)
            curves[(method, rate)] = (tr, te)
            best[(method, rate)] = float(Q_GRID[int(np.argmin(tr))])
            print(f"# tuned q ({method}, {rate} Hz) = {best[(method, rate)]:.3g} rad^2/s^5, "
                  f"train NRMSE {tr.min():.1f} %")
    # one default for all rates: minimise the sum over rates of the tuning NRMSE
    total_kf = sum(curves[("kf", r)][0] for r in RATES_HZ)
    q_default = float(Q_GRID[int(np.argmin(total_kf))])
    total_rts = sum(curves[("rts", r)][0] for r in RATES_HZ)
    q_default_rts = float(Q_GRID[int(np.argmin(total_rts))])
    print(f"# default q (KF, all rates) = {q_default:.3g}; (RTS, all rates) = {q_default_rts:.3g}")

    results = {}
    for ref_key, ref_name in (("ref", "CFC 180 reference"), ("ref600", "CFC 600 reference")):
        print(f"\n### Test impacts ({len(test)}), {ref_name}\n")
        print("| rate | method | q (rad^2/s^5) | RMSE (rad/s^2) | NRMSE (%) | peak err (rad/s^2) "
              "| peak err (%) | mean abs peak err (%) | lag (ms) |")
        print("|---|---|---|---|---|---|---|---|---|")
        for rate in RATES_HZ:
            for label, fn, q in (
                ("KF causal", run_kf, q_default),
                ("RTS smoother", run_rts, q_default_rts),
                ("CFC 180 + central diff. (offline)", run_cfc, None),
                ("Butterworth-4 300 Hz + backward diff. (causal)", run_causal_butter, None),
            ):
                rows = []
                for i in test:
                    d = decs[i][rate]
                    est = fn(d["t"], d["gyro"], rate) if q is None else fn(d["t"], d["gyro"], d["var"], q)
                    rows.append(metrics(impacts[i], d, est, ref_key))
                s = summarize(rows)
                results[(ref_key, rate, label)] = s
                qs = "-" if q is None else f"{q:.3g}"
                print(f"| {rate} Hz | {label} | {qs} | {s['rmse']:.0f} | {s['nrmse_pct']:.1f} | "
                      f"{s['peak_err']:+.0f} | {s['peak_err_pct']:+.1f} | {s['abs_peak_err_pct']:.1f} | "
                      f"{s['lag_ms']:+.2f} |")

    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                dict(
                    q_grid=Q_GRID.tolist(),
                    q_default=q_default,
                    q_default_rts=q_default_rts,
                    best={f"{m}_{r}": v for (m, r), v in best.items()},
                    curves={f"{m}_{r}": [a.tolist(), b.tolist()] for (m, r), (a, b) in curves.items()},
                    results={f"{k[0]}_{k[1]}_{k[2]}": v for k, v in results.items()},
                ),
                fh,
                indent=1,
            )
    if not args.no_plots:
        plot(args.figures, impacts, decs, test, curves, q_default, q_default_rts)


def plot(fig_dir, impacts, decs, test, curves, q_default, q_default_rts):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(fig_dir, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colors = {1000: "tab:blue", 2000: "tab:orange", 4000: "tab:green"}
    for ax, method, title, qd in (
        (axes[0], "kf", "causal Kalman filter", q_default),
        (axes[1], "rts", "RTS smoother", q_default_rts),
    ):
        for rate in RATES_HZ:
            tr, te = curves[(method, rate)]
            ax.semilogx(Q_GRID, tr, "-o", ms=3, color=colors[rate], label=f"{rate // 1000} kHz tune")
            ax.semilogx(Q_GRID, te, "--", color=colors[rate], label=f"{rate // 1000} kHz test")
        ax.axvline(qd, color="k", lw=0.8, ls=":")
        ax.set_title(f"{title} (default q = {qd:.2g})")
        ax.set_xlabel("angular jerk spectral density q (rad$^2$/s$^5$)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("mean NRMSE of angular acceleration (%)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Process-noise tuning on DTS headform impacts (reference: 20 kHz CFC 180)")
    fig.tight_layout()
    fig.savefig(os.path.join(fig_dir, "estimation_tuning.png"), dpi=110)
    plt.close(fig)

    # one test impact, the one with the largest reference peak
    i = max(test, key=lambda k: np.linalg.norm(impacts[k]["ref"], axis=1).max())
    imp = impacts[i]
    rec = imp["rec"]
    axis = int(np.argmax(np.abs(imp["ref"]).max(axis=0)))
    fig, axes = plt.subplots(len(RATES_HZ), 1, figsize=(10, 9), sharex=True)
    for ax, rate in zip(axes, (4000, 2000, 1000)):
        d = decs[i][rate]
        kf = run_kf(d["t"], d["gyro"], d["var"], q_default)
        rts = run_rts(d["t"], d["gyro"], d["var"], q_default_rts)
        cfc = run_cfc(d["t"], d["gyro"], rate)
        ax.plot(rec.t_s * 1e3, imp["ref"][:, axis], "k", lw=2.0, label="reference (20 kHz, CFC 180)")
        ax.plot(d["t"] * 1e3, kf[:, axis], color="tab:red", lw=1.0, label="KF (causal)")
        ax.plot(d["t"] * 1e3, rts[:, axis], color="tab:blue", lw=1.0, label="RTS smoother")
        ax.plot(d["t"] * 1e3, cfc[:, axis], color="tab:green", lw=1.0, ls="--",
                label="CFC 180 + central diff. (offline)")
        bw = run_causal_butter(d["t"], d["gyro"], rate)
        ax.plot(d["t"] * 1e3, bw[:, axis], color="0.5", lw=0.8, ls=":", label="Butterworth 300 Hz causal")
        ax.set_ylabel(f"alpha_{'xyz'[axis]} (rad/s$^2$)")
        ax.set_title(f"{imp['name']}, {rate // 1000} kHz input (decimated + noise)", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.set_xlim(-10, 40)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (ms)")
    fig.tight_layout()
    fig.savefig(os.path.join(fig_dir, "estimation_timeseries.png"), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
