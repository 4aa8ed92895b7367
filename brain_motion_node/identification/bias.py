"""Bias of brain-layer estimates from the input pipeline, and intervals corrected for it.

Why. The brain model is driven by skull kinematics *estimated* from the IMU: the gyro is
RTS-smoothed (a zero-phase low-pass, about 220 Hz with the default settings) and the
accelerometer is noisy. Either can bias a least-squares fit (the smoother's band
attenuates theta_s'' at high frequency; noise in the inputs attenuates the gains,
errors-in-variables). Measured on the coverage study (docs/identification.md, "Where the
bias comes from"): with the mouthguard-class noise of the simulations both are below a
third of the estimator's spread, even with 5 x that noise; the zeta bias seen before was
the truth simulator's own input (theta_s'' by central differences). This module is the
check that says so on the user's data (``bias_estimate``, ``bias_over_sd``) and corrects
for it where it is not small (a noisier IMU, a lower rate, a stiffer smoother).

Method: a parametric bootstrap of the bias (Efron & Tibshirani 1993, ch. 10), with the
whole input pipeline in the loop. The bootstrap world takes the smoothed kinematics of
each impact and the raw specific force as the true skull motion and the fitted model as
the true brain; each draw

1. simulates theta_b* = model(theta_hat; those inputs) + white noise (the measurement's
   high-frequency noise level, :func:`measurement_noise`);
2. gives the IMU*: the smoothed gyro back in the sensor frame plus white noise, the raw
   accelerometer plus white noise (levels of :func:`.noise_floor.imu_noise`), so the
   smoother's band acts once more and the inputs carry noise as in the data;
3. prepares the impacts exactly as the fit does (RTS smoother, CG transfer) and takes one
   Gauss-Newton step of the fit from theta_hat on the draw (its own Jacobian, so the
   errors-in-variables attenuation is in it): ``d_b = -(J_b^T J_b)^-1 J_b^T r_b``.

``bias = mean_b d_b``; the corrected estimate is ``theta_hat - bias``. Its interval keeps
the impact-level width (the spread between impacts, :func:`.fitting.robust_cov`) and adds
the Monte Carlo error of the bias estimate: ``sd^2 = sd_robust^2 + var(d_b) / B``,
Student t with impacts - 1 dof. The draws of all B x M impacts run as one batched
prediction with p + 1 parameter sets (no refits), so the cost is about that of B Jacobians.

The one-step form is checked against full refits of the same draws (tests): the bias it
gives agrees to a few per cent of the estimator's spread. What it does not see: errors
that are not in the model's world (a mouthguard's misalignment and mount; the
misspecified scenario of the coverage study) - the sensing layer's corrections are the
way there. The bootstrap truth lacks the content above the smoother's band, so the band
bias is re-created to first order only (the attenuation is a few per mille at the
model's frequencies).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .dataset import Impact
from .noise_floor import hf_noise, imu_noise

__all__ = ["measurement_noise", "bootstrap_bias", "corrected_intervals", "BOOTSTRAP_DRAWS",
           "BOOTSTRAP_DRAWS_DIAGNOSE", "METHOD"]

#: Bootstrap draws of the bias estimate (its Monte Carlo error enters the interval):
#: ``fit``; ``diagnose`` (final model only) uses fewer to keep its time.
BOOTSTRAP_DRAWS = 16
BOOTSTRAP_DRAWS_DIAGNOSE = 8

METHOD = ("parametric bootstrap of the bias with the input pipeline in the loop (smoothed kinematics "
          "and the fitted model as the truth; IMU and measurement noise at their high-frequency "
          "levels; RTS smoother and CG transfer as in the fit; one Gauss-Newton step per draw): "
          "value - bias, impact-level width plus the bias's Monte Carlo error, Student t with "
          "impacts - 1 dof")


def measurement_noise(impacts) -> float:
    """White-noise std of the measured theta_b [rad]: the median over impacts of the
    high-frequency periodogram level (:func:`.noise_floor.hf_noise`), chi-square-median
    corrected as :func:`.noise_floor.imu_noise`."""
    v, d = [], []
    for imp in impacts:
        h = hf_noise(imp.brain, imp.dt_s)
        if math.isfinite(h["sigma"]):
            v.append(h["sigma"] ** 2)
            d.append(h["dof"])
    if not v:
        return 0.0
    k = float(np.median(d))
    return math.sqrt(float(np.median(v)) / (1.0 - 2.0 / (9.0 * k)) ** 3)


def _draw_impacts(problem, impacts, params, config, rng, draws):
    """The B x M bootstrap impacts (named ``<name>@<b>``) of ``problem``'s groups."""
    from ..core.estimation import EstimatorConfig
    from .kinematics import skull_kinematics

    c = config if config is not None else EstimatorConfig()
    R = np.asarray(c.sensor_to_head_rotation, dtype=float)
    by_name = {i.name: i for i in impacts}
    s_imu = imu_noise([by_name[n] for g in problem.groups for n in g.names])
    s_meas = measurement_noise([by_name[n] for g in problem.groups for n in g.names])
    truth = {}
    for g, pred in zip(problem.groups, problem.predict([params])):
        for j, name in enumerate(g.names):
            imp = by_name[name]
            # before the impact's sensing correction: the draws carry it and go through it again
            sk = skull_kinematics(dataclasses.replace(imp, sensing_correction=None), c)
            # sensor-frame gyro of the smoothed head-frame rate (g_head = R g_sensor)
            truth[name] = (sk.omega @ R, pred[0, j, :imp.n])
    out = []
    for b in range(draws):
        for g in problem.groups:
            for name in g.names:
                imp = by_name[name]
                gyro0, th = truth[name]
                e = rng.standard_normal((imp.n, 6)) * s_imu
                brain = th + s_meas * rng.standard_normal(imp.n)
                brain[~np.isfinite(imp.brain)] = np.nan
                out.append(Impact(f"{name}@{b}", imp.t_s, imp.t0_ns, imp.dt_s, gyro0 + e[:, :3],
                                  imp.accel + e[:, 3:], None, None, brain, imp.sensing_correction))
    return out, s_imu, s_meas


def bootstrap_bias(problem, impacts, fitres, config=None, draws: int = BOOTSTRAP_DRAWS, seed: int = 0,
                   refit: bool = False) -> dict | None:
    """Bias of ``fitres`` (fitted on ``problem``, brain layer) from the input pipeline.

    ``impacts``: the :class:`.dataset.Impact` objects ``problem`` was prepared from (the raw
    IMU is needed; matched by name). ``refit=True`` refits every draw fully instead of the
    Gauss-Newton step (the check of the one-step form; slow). Returns ``{"names",
    "estimate" (p,), "draws" (B, p) estimates of the draws, "bias" {name: b}, "mc_sd"
    {name: sd / sqrt(B)}, "noise": {imu, measurement}, "draws_n", "method"}`` or None
    (sensing layer, no free parameters).
    """
    from .brain_layer import prepare_brain
    from .fitting import Problem, fit_model

    names = list(fitres.free)
    if problem.layer != "brain" or not names or draws < 2:
        return None
    rng = np.random.default_rng(seed)
    x = np.array([fitres.params[n] for n in names])
    imps, s_imu, s_meas = _draw_impacts(problem, impacts, fitres.params, config, rng, draws)
    groups = prepare_brain(imps, config)
    boot = Problem("brain", groups, problem.prior, scale=problem.scale)
    draw_of = {}
    for g in groups:
        for nm in g.names:
            draw_of[nm] = int(nm.rsplit("@", 1)[1])
    # row -> draw (rows are impact-major per group, as Problem.impact_index)
    imp_draw = np.array([draw_of[nm] for g in groups for nm in g.names])
    row_draw = imp_draw[boot.impact_index]
    X = np.empty((draws, len(names)))
    if refit:
        for b in range(draws):
            sub = Problem("brain", [_subgroup(g, [i for i, nm in enumerate(g.names) if draw_of[nm] == b])
                                    for g in groups], problem.prior, scale=problem.scale)
            free = [(n, *_bounds(n, fitres.params[n])) for n in names]
            fr = fit_model(sub, free, {k: v for k, v in fitres.params.items() if k not in names},
                           [dict(fitres.params)], keep=1)
            X[b] = [fr.params[n] for n in names]
    else:
        se = np.array([fitres.stderr.get(n, 0.0) or 0.0 for n in names])
        h = np.maximum(1e-6 * np.abs(x), 1e-3 * se)
        h = np.where(h > 0, h, 1e-9)
        sets = [dict(fitres.params)]
        for i, n in enumerate(names):
            sets.append({**fitres.params, n: float(x[i] + h[i])})
        Rb = boot.residual_batch(sets)  # (p + 1, rows)
        J = ((Rb[1:] - Rb[0]) / h[:, None]).T
        r0 = Rb[0]
        for b in range(draws):
            m = row_draw == b
            X[b] = x - np.linalg.lstsq(J[m], r0[m], rcond=None)[0]
    d = X - x
    bias = d.mean(axis=0)
    mc = d.std(axis=0, ddof=1) / math.sqrt(draws)
    return {"names": names, "estimate": x, "draws": X, "bias": dict(zip(names, map(float, bias))),
            "mc_sd": dict(zip(names, map(float, mc))),
            "noise": {"imu": [float(v) for v in s_imu], "measurement_rad": float(s_meas)},
            "draws_n": int(draws), "n_impacts": int(problem.n_impacts), "method": METHOD + (" (full refits)" if refit else "")}


def _bounds(name, value):
    from .candidates import BRAIN_BASE, candidates_for
    b = {n: (lo, hi) for n, _u, lo, hi in BRAIN_BASE}
    for c in candidates_for("brain"):
        for p in c.params:
            b[p.name] = (p.lo, p.hi)
    return b.get(name, (value - 10 * abs(value) - 1.0, value + 10 * abs(value) + 1.0))


def _subgroup(g, idx):
    from .brain_layer import BrainData
    idx = np.asarray(idx, int)
    return BrainData(g.dt_s, [g.names[i] for i in idx], g.n[idx], g.w[idx], g.a[idx], g.df_x[idx],
                     g.df_z[idx], g.f_x[idx], g.f_z[idx], g.meas[idx])


def corrected_intervals(value: float, sd_robust: float, draws: np.ndarray, estimate: float, t: float) -> dict:
    """Bias-corrected value and 95 % interval of one quantity from its bootstrap draws
    (``draws`` (B,) of the quantity, ``estimate`` its fitted value). ``bias_over_sd``: the
    bias against the impact-level sd; below ~0.25 the correction changes little but adds
    its Monte Carlo error (Efron & Tibshirani 1993, 10.6), and the plain ``ci95_robust``
    is as good."""
    d = np.asarray(draws, float) - float(estimate)
    B = d.size
    b = float(d.mean())
    mc = float(d.std(ddof=1) / math.sqrt(B)) if B > 1 else 0.0
    v = float(value) - b
    sd = math.sqrt(max(sd_robust, 0.0) ** 2 + mc * mc)
    return {"value_bias_corrected": v, "bias_estimate": b, "bias_mc_sd": mc,
            "bias_over_sd": b / sd_robust if sd_robust > 0 else math.nan,
            "ci95_bias_corrected": [v - t * sd, v + t * sd]}
