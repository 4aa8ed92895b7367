"""What a sensing error does downstream: theta_b and the risk flag from each skull estimate.

For every test impact of a sensing-layer run, the nonlinear brain model (the node's
parameter set) is driven by three skull kinematics, each processed identically (omega_y
RTS-smoothed for theta_s', theta_s''; f_x, f_z minus their pre-impact mean):

- the reference sensor (the truth of the comparison),
- the baseline estimate from ``/head/imu`` (a rigid sensor at its declared placement),
- the estimate corrected by the selected effect(s).

Reported: per impact the peak sagittal |theta_b| of each, the median relative peak error
against the reference, the sagittal theta_b nrmse against the reference's, and how often
the flag disagrees with the reference's flag. The flag is the node's: the combined rotation
of the three planes (``core.risk.RiskFlag``: sqrt(sum_i (w_i peak |theta_i|)^2), the
planes' models of ``model.planes.PlaneModels`` driven by each axis's smoothed rate and
acceleration and the specific force minus its pre-impact mean) against the threshold.
"""

from __future__ import annotations

import numpy as np

from ..model import load_params
from ..model.planes import PlaneModels, plane_weights
from ..core.risk import THETA_THRESHOLD_RAD
from .brain_layer import BrainData, PRE_IMPACT_S, predict_brain
from .kinematics import rts_smooth_uniform
from ..core.estimation import EstimatorConfig

__all__ = ["downstream"]


def _smoothed(g, chans: np.ndarray, config):
    """Per impact of one sensing group, the RTS-smoothed rate and acceleration of the three
    gyro axes: omega, alpha (M, N, 3), rad/s and rad/s^2 (once: the sagittal model and the
    three planes both use them)."""
    M, N, _ = chans.shape
    om = np.zeros((M, N, 3)); al = np.zeros((M, N, 3))
    for j in range(M):
        n = int(g.n[j])
        for ax in range(3):
            om[j, :n, ax], al[j, :n, ax] = rts_smooth_uniform(
                np.nan_to_num(chans[j, :n, ax]), g.dt_s, config.smoother_jerk_psd_rad2_s5,
                config.gyro_noise_rad_s ** 2, config.initial_alpha_std_rad_s2 ** 2)
    return om, al


def _brain_data(g, chans: np.ndarray, smoothed) -> BrainData:
    """BrainData from six channels (M, N, 6) = omega, f of one sensing group and their
    smoothed rates (:func:`_smoothed`)."""
    M, N, _ = chans.shape
    w = smoothed[0][:, :, 1].copy(); a = smoothed[1][:, :, 1].copy()
    fx = np.zeros((M, N)); fz = np.zeros((M, N))
    for j in range(M):
        n = int(g.n[j])
        fx[j, :n] = np.nan_to_num(chans[j, :n, 3])
        fz[j, :n] = np.nan_to_num(chans[j, :n, 5])
    dfx = np.zeros_like(fx); dfz = np.zeros_like(fz)
    for j in range(M):
        n = int(g.n[j])
        npre = max(1, min(int(round(PRE_IMPACT_S / g.dt_s)), n // 5))
        dfx[j, :n] = fx[j, :n] - fx[j, :npre].mean()
        dfz[j, :n] = fz[j, :n] - fz[j, :npre].mean()
    return BrainData(g.dt_s, g.names, g.n, w, a, dfx, dfz, fx, fz, np.zeros((M, N)))


def _combined_peaks(g, chans: np.ndarray, config, params, smoothed=None) -> np.ndarray:
    """Peak combined rotation (rad, sagittal equivalent) per impact of one group
    (``smoothed``: :func:`_smoothed` of ``chans``, computed here if not given)."""
    models = PlaneModels(params, "nonlinear")
    w = plane_weights(params, "nonlinear")
    oms, als = smoothed if smoothed is not None else _smoothed(g, chans, config)
    out = np.zeros(len(g.names))
    for j in range(len(g.names)):
        n = int(g.n[j])
        npre = max(1, min(int(round(PRE_IMPACT_S / g.dt_s)), n // 5))
        om, al = oms[j, :n], als[j, :n]
        f = np.nan_to_num(chans[j, :n, 3:6])
        df = f - f[:npre].mean(axis=0)
        models.reset()
        models.prime(*om[0], *al[0], *df[0])
        peak = [0.0, 0.0, 0.0]
        for k in range(1, n):
            s = models.step(g.dt_s, *om[k], *al[k], *df[k])
            for i in range(3):
                a = abs(s[2 * i])
                if a > peak[i]:
                    peak[i] = a
        out[j] = float(np.sqrt(sum((wi * pi) ** 2 for wi, pi in zip(w, peak))))
    return out


def downstream(test_problem, base_params: dict, sel_params: dict, brain_params="default",
               threshold_rad: float = THETA_THRESHOLD_RAD, config: EstimatorConfig | None = None) -> dict:
    """theta_b and the flag from reference, baseline and corrected skull estimates."""
    cfg = config or EstimatorConfig()
    p = load_params(brain_params)
    rows = []
    for g in test_problem.groups:
        est_b = test_problem.predict([base_params])[test_problem.groups.index(g)][0]
        est_s = test_problem.predict([sel_params])[test_problem.groups.index(g)][0]
        th, comb = {}, {}
        for key, ch in (("reference", g.ref), ("baseline", est_b), ("selected", est_s)):
            sm = _smoothed(g, ch, cfg)
            th[key] = predict_brain(_brain_data(g, ch, sm), p, [{}])[0]
            comb[key] = _combined_peaks(g, ch, cfg, p, sm)
        for j, name in enumerate(g.names):
            n = int(g.n[j])
            ref = th["reference"][j, :n]
            pk_ref = float(np.max(np.abs(ref)))
            c_ref = float(comb["reference"][j])
            row = {"impact": name, "peak_reference_rad": pk_ref, "combined_reference_rad": c_ref,
                   "flag_reference": c_ref > threshold_rad}
            for key in ("baseline", "selected"):
                y = th[key][j, :n]
                pk = float(np.max(np.abs(y)))
                row[f"peak_{key}_rad"] = pk
                row[f"combined_{key}_rad"] = float(comb[key][j])
                row[f"flag_{key}"] = float(comb[key][j]) > threshold_rad
                row[f"nrmse_{key}"] = float(np.sqrt(np.mean((y - ref) ** 2)) / pk_ref) if pk_ref > 0 else None
            rows.append(row)
    out = {"brain_params": p.name, "threshold_rad": threshold_rad, "per_impact": rows}
    for key in ("baseline", "selected"):
        rel = [abs(r[f"peak_{key}_rad"] - r["peak_reference_rad"]) / r["peak_reference_rad"] for r in rows]
        sgn = [(r[f"peak_{key}_rad"] - r["peak_reference_rad"]) / r["peak_reference_rad"] for r in rows]
        out[key] = {"median_abs_peak_error": float(np.median(rel)), "median_signed_peak_error": float(np.median(sgn)),
                    "median_theta_nrmse": float(np.median([r[f"nrmse_{key}"] for r in rows])),
                    "flag_disagreements": int(sum(r[f"flag_{key}"] != r["flag_reference"] for r in rows))}
    out["flags_reference"] = int(sum(r["flag_reference"] for r in rows))
    out["impacts"] = len(rows)
    b, s = out["baseline"], out["selected"]
    out["text"] = (
        f"Brain model `{p.name}` (nonlinear) driven by each skull estimate, {len(rows)} test impacts, "
        f"flag: combined rotation of the three planes > {threshold_rad:.4g} rad "
        f"({out['flags_reference']} flagged from the reference); peak errors: sagittal theta_b.\n\n"
        f"| skull kinematics | median abs peak theta_b error | median signed | median theta_b nrmse | flag disagreements |\n"
        f"|---|---|---|---|---|\n"
        f"| baseline estimate | {b['median_abs_peak_error']:.1%} | {b['median_signed_peak_error']:+.1%} | "
        f"{b['median_theta_nrmse']:.3f} | {b['flag_disagreements']} |\n"
        f"| corrected (selected effect) | {s['median_abs_peak_error']:.1%} | {s['median_signed_peak_error']:+.1%} | "
        f"{s['median_theta_nrmse']:.3f} | {s['flag_disagreements']} |\n")
    return out
