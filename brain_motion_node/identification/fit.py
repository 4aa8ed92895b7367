"""``fit``: identify the baseline of a layer from all impacts, with confidence intervals.

Brain layer
    - Time domain: least squares over impacts (:func:`.diagnose.fit_baseline`: the
      nonlinear constrained model, k, c, d_x, d_z free). The data fix ``k / I_cor``,
      ``c / I_cor`` and the input gains far better than k and c themselves (k and the
      CoR offset trade off through ``I_cor``), so the identifiable combinations
      ``f_n = sqrt(k / I_cor) / 2 pi`` and ``zeta = c / (2 sqrt(k I_cor))`` are reported
      with delta-method CIs beside them.
    - Frequency domain (seed A.11): the empirical transmissibility
      ``T(f) = |sum_i conj(A_i) Theta_i| / sum_i |A_i|^2`` (H1 estimate over impacts, A the
      spectrum of the skull's theta_s'', Theta of the measured theta_b) and the coherence;
      ``|G| / |omega_n^2 - omega^2 + 2 j zeta omega_n omega|`` is fitted to log T over the
      bins with coherence >= 0.5 in 2-80 Hz (least squares, CIs with the bins spaced by the
      record's 1/T as independent), and ``k = omega_n^2 I_cor``, ``c = 2 zeta omega_n I_cor``
      with the time-domain I_cor.
    - Writes ``OUTDIR/fitted_params.yaml`` (the format of ``brain_motion_node/params``:
      :func:`brain_motion_node.model.load_params` and the node's ``model_params`` accept
      it), ``OUTDIR/fit.json`` and ``OUTDIR/transmissibility.png``.

Sensing layer
    - Time domain: the sensor placement (``sensor_lever_arm`` + ``sensor_misalignment``,
      6 parameters) fitted over impacts; written as a ROS params file
      ``OUTDIR/sensor_params.yaml`` (``estimator.lever_arm_m``,
      ``estimator.sensor_to_head_rotation``) for the node and ``brain-motion evaluate``.
    - Frequency domain: per channel the H1 gain ``|S_er / S_ee|`` (estimate -> reference)
      and coherence, band-averaged (10-40, 40-100, 100-200 Hz).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ..core.estimation import EstimatorConfig
from ..model import load_params
from .brain_layer import prepare_brain, with_params
from .candidates import BRAIN_BASE, CANDIDATES
from .dataset import detect_layer, load_impacts, usable
from .diagnose import fit_baseline, _fit_candidate, _param_report, _metric_summary
from .bias import BOOTSTRAP_DRAWS, bootstrap_bias, corrected_intervals
from .bias import METHOD as BIAS_METHOD
from .fitting import Problem, fit_model
from .sensing_layer import CHANNELS, _rodrigues, prepare_sensing

__all__ = ["fit", "transmissibility_fit", "derived_brain", "fold_refits", "fit_brain_baseline", "INTERVALS_NOTE"]

INTERVALS_NOTE = {
    "ci95": "local: Jacobian covariance x q (samples correlated over q = fs / 200 Hz); assumes the model "
            "and its fixed parameters are right",
    "ci95_robust": "impact-level: linearised delete-one-impact jackknife (cluster-robust CR3); only "
                   "impacts independent, the model may be wrong; Student t with impacts - 1 dof",
    "ci95_fold": "delete-a-fold jackknife over the K fold refits; Student t with K - 1 dof",
    "ci95_bias_corrected": "around value_bias_corrected = value - bias_estimate (brain layer): " + BIAS_METHOD,
    "coverage": "docs/identification.md, 'Intervals that cover the truth' (scripts/coverage_study.py)"}


def derived_brain(prior, fitres, fold_params=None, n_impacts=None, boot=None) -> dict:
    """f_n [Hz], zeta [-], I_cor [kg m^2] of the fitted baseline with 95 % intervals:
    ``ci95`` local (delta method on the Jacobian covariance), ``ci95_robust`` (delta
    method on the impact-level jackknife covariance, Student t with impacts - 1 dof),
    given ``fold_params`` (the baseline refitted on each of K fold train sets),
    ``ci95_fold`` (delete-a-group jackknife, t with K - 1 dof) and, given ``boot``
    (:func:`.bias.bootstrap_bias` of ``fitres``), ``value_bias_corrected``,
    ``bias_estimate``, ``bias_mc_sd`` and ``ci95_bias_corrected`` (the quantity of each
    bootstrap draw; the impact-level width plus the bias's Monte Carlo error)."""
    from scipy import stats

    from .fitting import robust_t
    names = fitres.free

    def q(x):
        p = with_params(prior, dict(zip(names, x)))
        return np.array([p.f_n_hz, p.zeta, p.I_cor])

    keys = ("f_n_hz", "zeta", "I_cor")
    x = np.array([fitres.params[n] for n in names])
    f0 = q(x)
    out = {k: {"value": float(v), "ci95": None} for k, v in zip(keys, f0)}
    G = np.empty((3, len(x)))
    for i in range(len(x)):
        h = 1e-6 * max(abs(x[i]), 1e-4)
        xp = x.copy()
        xp[i] += h
        G[:, i] = (q(xp) - f0) / h
    t_rob = robust_t(n_impacts or 3)
    sd_rob = {}
    for cov, label, t in ((fitres.cov, "ci95", 1.96), (fitres.cov_robust, "ci95_robust", t_rob)):
        if cov is None:
            continue
        C = G @ cov @ G.T
        for k, v, var in zip(keys, f0, np.diag(C)):
            sd = math.sqrt(max(var, 0.0))
            out[k][label] = [float(v - t * sd), float(v + t * sd)]
            if label == "ci95_robust":
                sd_rob[k] = sd
    if boot is not None and sd_rob:
        D = np.array([q(np.array([dict(zip(boot["names"], xb))[n] for n in names])) for xb in boot["draws"]])
        for i, (k, v) in enumerate(zip(keys, f0)):
            out[k].update(corrected_intervals(v, sd_rob[k], D[:, i], v, t_rob))
    if fold_params:
        K = len(fold_params)
        vals = np.array([q(np.array([fp[n] for n in names])) for fp in fold_params])
        t = float(stats.t.ppf(0.975, K - 1))
        for i, (k, v) in enumerate(zip(keys, f0)):
            sd = math.sqrt((K - 1) / K * float(np.sum((vals[:, i] - vals[:, i].mean()) ** 2)))
            out[k]["ci95_fold"] = [float(v - t * sd), float(v + t * sd)]
            out[k]["fold_values"] = vals[:, i].tolist()
    return out


def fold_refits(imps, layer, prior, config, folds, start):
    """The baseline refitted on the train part of each of K folds (fold k left out; folds as
    in :func:`.diagnose.fold_assignment`), from ``start``: list of param dicts."""
    from .diagnose import fold_assignment
    fa = fold_assignment(imps, folds)
    out = []
    for k in range(folds):
        tr = [i for i, f in zip(imps, fa) if f != k]
        prob = Problem(layer, prepare_brain(tr, config), prior)
        free = [(n, lo, hi) for n, _u, lo, hi in BRAIN_BASE]
        out.append(fit_model(prob, free, {}, [{n: start[n] for n, *_r in free}]).params)
    return out


def fit_brain_baseline(imps, prior, config=None, folds: int = 5, bias_draws: int = BOOTSTRAP_DRAWS,
                       seed: int = 0):
    """The brain baseline of ``fit`` on the impacts ``imps`` with all its intervals:
    ``(problem, fitres, fold_params or None, boot or None, derived)``."""
    prob = Problem("brain", prepare_brain(imps, config), prior)
    base = fit_baseline(prob, prior)
    k = min(int(folds or 0), len(imps) // 2)
    fps = fold_refits(imps, "brain", prior, config, k, base.params) if k >= 2 else None
    boot = bootstrap_bias(prob, imps, base, config, draws=bias_draws, seed=seed) if bias_draws >= 2 else None
    derived = derived_brain(prior, base, fps, n_impacts=len(imps), boot=boot)
    return prob, base, fps, boot, derived


def transmissibility_fit(groups, I_cor: float, band=(2.0, 80.0), min_coherence=0.5) -> dict:
    """Empirical theta_b / theta_s'' transmissibility over impacts and its 1-DOF fit."""
    dt = groups[0].dt_s
    N = max(g.a.shape[1] for g in groups)
    nfft = 1 << int(math.ceil(math.log2(4 * N)))
    Saa = np.zeros(nfft // 2 + 1)
    Stt = np.zeros(nfft // 2 + 1)
    Sat = np.zeros(nfft // 2 + 1, dtype=complex)
    for g in groups:
        for j in range(g.a.shape[0]):
            n = int(g.n[j])
            th = np.nan_to_num(g.meas[j, :n])
            A = np.fft.rfft(g.a[j, :n], nfft)
            T = np.fft.rfft(th, nfft)
            Saa += np.abs(A) ** 2
            Stt += np.abs(T) ** 2
            Sat += np.conj(A) * T
    f = np.fft.rfftfreq(nfft, dt)
    H = np.abs(Sat) / np.maximum(Saa, 1e-300)
    coh = np.abs(Sat) ** 2 / np.maximum(Saa * Stt, 1e-300)
    sel = (f >= band[0]) & (f <= band[1]) & (coh >= min_coherence)
    out = {"f_hz": f.tolist(), "T": H.tolist(), "coherence": coh.tolist(), "band_hz": list(band),
           "min_coherence": min_coherence, "bins_used": int(sel.sum())}
    if sel.sum() < 5:
        out["error"] = "fewer than 5 coherent bins in the band"
        return out
    w = 2 * math.pi * f[sel]
    y = np.log(H[sel])

    def model(x):
        fn, z, lg = x
        wn = 2 * math.pi * fn
        return lg - 0.5 * np.log((wn * wn - w * w) ** 2 + (2 * z * wn * w) ** 2)

    # start from the peak
    fpk = float(f[sel][np.argmax(H[sel])])
    best = None
    for fn0 in (fpk, 10.0, 20.0):
        for z0 in (0.15, 0.4):
            x0 = np.array([fn0, z0, math.log(max(H[sel].max(), 1e-12) * (2 * math.pi * fn0) ** 2 * 2 * z0)])
            sol = least_squares(lambda x: model(x) - y, x0, bounds=([1.0, 0.01, -50], [200.0, 3.0, 50]))
            if best is None or sol.cost < best.cost:
                best = sol
    fn, z, lg = best.x
    # independent bins: the record length T_rec = N dt resolves 1 / T_rec
    q = max(1.0, nfft / N)
    r = best.fun
    n = r.size
    cov = np.linalg.pinv(best.jac.T @ best.jac) * (r @ r) / max(n - 3, 1) * q
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    wn = 2 * math.pi * fn
    out.update({
        "f_n_hz": {"value": float(fn), "ci95": [float(fn - 1.96 * sd[0]), float(fn + 1.96 * sd[0])]},
        "zeta": {"value": float(z), "ci95": [float(z - 1.96 * sd[1]), float(z + 1.96 * sd[1])]},
        "gain": {"value": float(math.exp(lg)), "unit": "- (theta_b'' per theta_s'' at high frequency)"},
        "k": {"value": float(wn * wn * I_cor),
              "ci95": [float((2 * math.pi * (fn - 1.96 * sd[0])) ** 2 * I_cor),
                       float((2 * math.pi * (fn + 1.96 * sd[0])) ** 2 * I_cor)], "unit": "N m/rad"},
        "c": {"value": float(2 * z * wn * I_cor), "unit": "N m s/rad"},
        "I_cor_used": I_cor,
        "fit_rms_log": float(math.sqrt(np.mean(r ** 2))),
        "T_fit": np.exp(model(best.x)).tolist(), "f_fit_hz": f[sel].tolist(),
    })
    return out


def _yaml_brain(prior, fitres, derived, freq, src) -> str:
    p = with_params(prior, fitres.params)
    L = [f"# Brain-skull model parameters identified by `brain-motion fit` from {src}.",
         "# Time-domain least squares over impacts (nonlinear constrained model, k, c, d_x, d_z",
         f"# free; m, I, alpha, beta, g, gravity_n, C from the prior set {prior.name!r}).",
         "# 95% confidence intervals (correlated-residual corrected, docs/identification.md):"]
    for n in fitres.free:
        ci = fitres.ci95[n]
        L.append(f"#   {n}: [{ci[0]:.6g}, {ci[1]:.6g}]")
    L.append("# Identifiable combinations: " + ", ".join(
        f"{k} = {v['value']:.4g}" + (f" [{v['ci95'][0]:.4g}, {v['ci95'][1]:.4g}]" if v.get("ci95") else "")
        for k, v in derived.items()))
    if "f_n_hz" in freq:
        L.append(f"# Frequency domain (transmissibility, {freq['bins_used']} bins): f_n = "
                 f"{freq['f_n_hz']['value']:.4g} Hz, zeta = {freq['zeta']['value']:.3g}, "
                 f"k = {freq['k']['value']:.4g} N m/rad, c = {freq['c']['value']:.4g} N m s/rad")
    L.append("name: fitted")
    L.append(f'description: "identified by brain-motion fit from {Path(str(src)).name}"')
    for k in ("m", "I", "d_x", "d_z", "k", "c", "alpha", "beta", "g"):
        L.append(f"{k}: {float(getattr(p, k))!r}")
    L.append(f"gravity_n: [{float(p.gravity_n[0])!r}, {float(p.gravity_n[1])!r}]")
    if p.C is not None:
        L.append(f"C: {float(p.C)!r}")
    return "\n".join(L) + "\n"


def _plot_transmissibility(freq, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..evaluation.report import save_png
    f = np.array(freq["f_hz"])
    m = (f > 0) & (f <= 120)
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].semilogy(f[m], np.array(freq["T"])[m], label="empirical H1")
    if "T_fit" in freq:
        ax[0].semilogy(freq["f_fit_hz"], freq["T_fit"], "--",
                       label=f"1-DOF fit: f_n {freq['f_n_hz']['value']:.1f} Hz, zeta {freq['zeta']['value']:.2f}")
    ax[0].set_ylabel("|theta_b / theta_s''| [s^2]")
    ax[0].legend(fontsize=8)
    ax[1].plot(f[m], np.array(freq["coherence"])[m])
    ax[1].axhline(freq["min_coherence"], color="k", lw=0.5)
    ax[1].set_ylabel("coherence")
    ax[1].set_xlabel("frequency [Hz]")
    fig.suptitle("transmissibility of the brain-skull system (all impacts)")
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def fit(path, outdir, layer=None, prior="default", config: EstimatorConfig | None = None,
        progress=None, folds: int = 5, bias_draws: int = BOOTSTRAP_DRAWS, sensing_correction=None) -> dict:
    """Identify the baseline of the layer from every usable impact under ``path``; write
    the params file, ``fit.json`` and a figure into ``outdir``. Returns the json dict.

    ``sensing_correction`` (brain layer): a sensing diagnosis's selection
    (:func:`.sensing_correction.correction_from_diagnosis`) applied to the IMU's kinematics
    before the fit: its placement composed into the config's ``sensor_to_head_rotation`` and
    ``lever_arm_m``, its gain and band limits applied to the smoothed kinematics."""
    log = progress or (lambda s: None)
    impacts = load_impacts(path)
    layer = detect_layer(impacts, layer)
    imps = usable(impacts, layer)
    config = config or EstimatorConfig()
    corr_json = None
    if sensing_correction is not None:
        if layer != "brain":
            raise ValueError("a sensing correction applies to the brain layer (bags with "
                             "/head/brain_rotation_measured), not to the sensing layer")
        from .sensing_correction import correct_impacts
        imps, config = correct_impacts(imps, sensing_correction["params"], config)
        corr_json = {"source": sensing_correction.get("source"), "effects": sensing_correction["effects"],
                     "params": sensing_correction["params"],
                     "estimator": {"sensor_to_head_rotation": [list(r) for r in config.sensor_to_head_rotation],
                                   "lever_arm_m": list(config.lever_arm_m)},
                     "applied_to_kinematics": (imps[0].sensing_correction or {}) if imps else {},
                     "note": "estimator: what a node params file carries; applied_to_kinematics: "
                             "offline only (the node has no parameter for it)"}
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    prior = load_params(prior or "default")
    if layer == "brain":
        prob, base, fps, boot, derived = fit_brain_baseline(imps, prior, config, folds, bias_draws)
        groups = prob.groups
        p = with_params(prior, base.params)
        freq = transmissibility_fit(groups, p.I_cor)
        yaml_path = out / "fitted_params.yaml"
        yaml_path.write_text(_yaml_brain(prior, base, derived, freq, path))
        load_params(yaml_path)  # what we write must load
        _plot_transmissibility(freq, out / "transmissibility.png")
        res = {"layer": "brain", "impacts": len(imps),
               "time_domain": {"params": _param_report(base, robust=True, fold_params=fps, boot=boot),
                               "derived": derived,
                               "bias": None if boot is None else {k: boot[k] for k in ("noise", "draws_n", "method")},
                               "intervals": INTERVALS_NOTE,
                               "fit": _metric_summary(prob.metrics(base.params)), "aic": base.aic},
               "frequency_domain": {k: v for k, v in freq.items() if k not in ("f_hz", "T", "coherence",
                                                                                  "T_fit", "f_fit_hz")},
               "params_file": str(yaml_path)}
        if corr_json is not None:
            # the part of the correction the node applies online: its placement parameters
            sp = out / "sensor_params.yaml"
            _write_sensor_params(sp, f"corrected by the sensing diagnosis {corr_json['source']} "
                                 "(`brain-motion fit --sensing-correction`); its gain and band limits "
                                 "are offline only", config.sensor_to_head_rotation, config.lever_arm_m)
            corr_json["sensor_params_file"] = str(sp)
            res["sensing_correction"] = corr_json
        log(f"fit: f_n {derived['f_n_hz']['value']:.2f} Hz, zeta {derived['zeta']['value']:.3f} -> {yaml_path}")
    else:
        groups = prepare_sensing(imps, config)
        prob = Problem("sensing", groups)
        base = fit_model(prob, [], {}, [{}])
        cand = {c.name: c for c in CANDIDATES}
        r1 = _fit_candidate(prob, base, cand["sensor_lever_arm"])
        placement = _fit_candidate(prob, r1, cand["sensor_misalignment"])
        P = placement.params
        R = _rodrigues(np.array([P["phix_rad"], P["phiy_rad"], P["phiz_rad"]]))
        R0 = np.asarray(config.sensor_to_head_rotation, dtype=float)
        r0 = np.asarray(config.lever_arm_m, dtype=float)
        Rn = R @ R0
        rn = R @ (r0 + np.array([P["rx_m"], P["ry_m"], P["rz_m"]]))
        yaml_path = out / "sensor_params.yaml"
        _write_sensor_params(yaml_path, f"identified by `brain-motion fit` (sensing layer) from {path}", Rn, rn)
        spectra = _sensing_gains(groups)
        res = {"layer": "sensing", "impacts": len(imps),
               "time_domain": {"params": _param_report(placement, robust=True),
                               "intervals": INTERVALS_NOTE,
                               "baseline_fit": _metric_summary(prob.metrics(base.params)),
                               "fit": _metric_summary(prob.metrics(placement.params)),
                               "sensor_to_head_rotation": Rn.tolist(), "lever_arm_m": rn.tolist()},
               "frequency_domain": spectra, "params_file": str(yaml_path)}
        log(f"fit: placement -> {yaml_path}")
    (out / "fit.json").write_text(json.dumps(res, indent=1, default=float))
    return res


def _write_sensor_params(path, what: str, R, r) -> None:
    """A node params file holding only the sensor placement (``estimator.*``)."""
    Path(path).write_text(
        f"# Sensor placement {what}.\n"
        "# Use: brain-motion evaluate BAGS --params THIS_FILE, or merge into the node's params file.\n"
        "brain_motion:\n  ros__parameters:\n    estimator:\n"
        f"      sensor_to_head_rotation: [{', '.join(f'{v:.9g}' for v in np.asarray(R).ravel())}]\n"
        f"      lever_arm_m: [{', '.join(f'{v:.9g}' for v in np.asarray(r).ravel())}]\n")


def _sensing_gains(groups, bands=((10, 40), (40, 100), (100, 200))) -> dict:
    out = {}
    for c, ch in enumerate(CHANNELS):
        See = Sre = Srr = 0.0
        for g in groups:
            N = g.est.shape[1]
            nfft = 1 << int(math.ceil(math.log2(2 * N)))
            for j in range(g.est.shape[0]):
                n = int(g.n[j])
                e = g.est[j, :n, c if c < 3 else c + 3]
                r = np.nan_to_num(g.ref[j, :n, c])
                E = np.fft.rfft(e, nfft)
                Rf = np.fft.rfft(r, nfft)
                See = See + np.abs(E) ** 2
                Srr = Srr + np.abs(Rf) ** 2
                Sre = Sre + np.conj(E) * Rf
            f = np.fft.rfftfreq(nfft, g.dt_s)
        gain = np.abs(Sre) / np.maximum(See, 1e-300)
        coh = np.abs(Sre) ** 2 / np.maximum(See * Srr, 1e-300)
        out[ch] = {f"{a}-{b} Hz": {"gain_ref_over_est": float(np.mean(gain[(f >= a) & (f < b)])),
                                   "coherence": float(np.mean(coh[(f >= a) & (f < b)]))}
                   for a, b in bands}
    return out
