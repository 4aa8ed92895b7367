"""The noise floor: the test error that no model of the inputs can beat, from the data.

Public API (stable; :mod:`.diagnose` and the discovery stage call it)::

    noise_floor(problem, impacts, params=None, config=None, *, seed=0, n_draws=2000,
                n_input_reps=3) -> dict
    above_floor(test_nrmse, floor) -> dict      # the unexplained rule: {"above": bool, ...}
    hf_noise(x, dt_s, band=HF_BAND) -> dict
    imu_noise(impacts) -> ndarray (6,)

``problem`` is a :class:`.fitting.Problem` (the impacts the error is scored on, e.g. the
test set), ``impacts`` the :class:`.dataset.Impact` objects it was prepared from (same
impacts: the raw IMU is needed for the input noise), ``params`` the model whose input
noise is propagated (default: the prior's baseline; the floor depends on the model only
through how input noise passes through it). The returned dict::

    {"nrmse": x,                 # floor in the layer's metric (brain: median over impacts
                                 # of rmse / peak; sensing: mean over channels of the
                                 # per-channel medians), same definition as the test nrmse
     "uncertainty": u,           # half-width of the central 95 % interval of the floor
     "uncertainty_method": str,
     "components": {"measurement": x, "input": x},   # the floor with one source only
     "hf_whiteness": {...},      # flatness check of the high-frequency band (systematic part)
     "per_channel": {...}        # sensing only
     "method": str}

Method (why it is a floor). Both the compared measurement ``y`` and the inputs carry
sensor noise that is independent of the motion. A model of the inputs can at best
predict the noise-free ``y``, so its residual holds at least (a) the measurement noise
of ``y`` and (b) the noise of the inputs passed through the model:

(a) measurement noise: its level is read where the signal has no power. Brain motion
    and skull kinematics of an impact lie far below the Nyquist frequency, so the top of
    the spectrum, ``HF_BAND`` = 0.8-1.0 of Nyquist, holds (nearly) noise only. For white
    noise the mean periodogram level there is the level of the whole band:
    ``sigma^2 = mean_{k in HF} |Y_k|^2 / N`` (the line through the end points removed
    first, so the record's wrap-around step does not leak into the band). Noise is a
    sensor property, so one level per channel is used: the median over the impacts
    (robust to impacts whose motion reaches into the band), chi-square-median corrected.
(b) input noise: the IMU's own noise (same estimate on the raw gyro and accelerometer
    per axis, :func:`imu_noise`) is added again to copies of the impacts, which are then
    prepared (RTS smoother, CG transfer) and predicted exactly as in the fit; the
    change of the prediction is the input noise's contribution at the model's output,
    with the smoother's and the model's filtering included. Mean over ``n_input_reps``
    independent draws.

Per impact ``floor_i = sqrt(sigma_meas^2 + rms_input_i^2) / peak_i`` (per channel in the
sensing layer), aggregated like the metric. This is the test error the *true* model
would have on these impacts. Part (a) is a strict lower bound for any model of the
inputs; part (b) is the true model's share, which a fitted model can undercut a little
by leaning less on noisy inputs (measured on the simulated null case: floor 0.0056,
measurement part 0.0051, fitted baseline 0.0051). Both parts are reported.

Uncertainty (Monte Carlo, ``n_draws``): each draw perturbs the pooled measurement noise
variance by its chi-square sampling (2 K degrees of freedom per record of K bins, times
2/pi for the median over records), the input
part by the spread of its ``n_input_reps`` draws, multiplies the total by the chi-square
fluctuation of a perfect model's own sample mean square over that impact's n samples
(the floor of *these* impacts, not of the population), and scales all impacts together
by a systematic factor drawn uniformly within the high-frequency band's departure from
flatness (pooled log power ratio of the upper and lower halves of ``HF_BAND``: zero for
white noise; colour or leaking signal widens the interval). ``uncertainty`` is half the
width of the central 95 % interval of the draws.

Limits: the floor assumes noise that is white at least to the top of the band.
Measurements interpolated from a sparse native rate (tagged MRI frames) have no
high-frequency noise on the IMU grid, and the floor then under-states their noise; the
``hf_whiteness`` block shows it (a ratio far from 1).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["noise_floor", "above_floor", "hf_noise", "imu_noise", "flexible_bound", "HF_BAND", "FLEX_TAPS_S"]

#: Band (fractions of Nyquist) whose periodogram level is taken as the white-noise level.
HF_BAND = (0.8, 1.0)


def hf_noise(x, dt_s: float, band=HF_BAND) -> dict:
    """White-noise level of one record from its high-frequency periodogram.

    ``x`` (N,) samples (NaNs dropped: the finite span is used). Returns ``sigma`` (std of
    the white noise over the whole band, x's unit), ``dof`` (2 x bins used), ``p_lo`` and
    ``p_hi`` (mean |X_k|^2 / N in the lower and upper half of ``band``: equal for white
    noise) and ``n`` (samples).
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < 16:
        return {"sigma": math.nan, "dof": 0, "p_lo": math.nan, "p_hi": math.nan, "n": int(n)}
    x = x - np.linspace(x[0], x[-1], n)
    X = np.fft.rfft(x)
    frac = np.arange(X.size) / (n / 2.0)  # f / f_Nyquist
    lo, hi = band
    sel = (frac > lo) & (frac <= hi)
    if n % 2 == 0:
        sel[-1] = False  # the Nyquist bin is real (1 dof): leave it out
    p = np.abs(X[sel]) ** 2 / n
    if p.size < 4:
        return {"sigma": math.nan, "dof": 0, "p_lo": math.nan, "p_hi": math.nan, "n": int(n)}
    half = p.size // 2
    return {"sigma": float(math.sqrt(float(np.mean(p)))), "dof": int(2 * p.size),
            "p_lo": float(np.mean(p[:half])), "p_hi": float(np.mean(p[half:])), "n": int(n)}


def imu_noise(impacts) -> np.ndarray:
    """White-noise std of the IMU per axis (gyro x, y, z rad/s; accelerometer x, y, z
    m/s^2): the median over impacts of :func:`hf_noise` (a sensor property, the same at
    every impact; the median ignores impacts whose motion reaches into the band), corrected
    for the median of a chi-square (Wilson-Hilferty)."""
    out = np.zeros(6)
    for a in range(6):
        v, d = [], []
        for imp in impacts:
            x = imp.gyro[:, a] if a < 3 else imp.accel[:, a - 3]
            h = hf_noise(x, imp.dt_s)
            if math.isfinite(h["sigma"]):
                v.append(h["sigma"] ** 2)
                d.append(h["dof"])
        if v:
            k = float(np.median(d))
            med_over_mean = (1.0 - 2.0 / (9.0 * k)) ** 3
            out[a] = math.sqrt(float(np.median(v)) / med_over_mean)
    return out


def _channels(problem, g):
    """(M, N, C) measured signal of a group and its channel count."""
    meas = problem.measured(g)
    return meas[..., None] if problem.layer == "brain" else meas


def _input_noise_rms(problem, impacts, params, config, rng, reps):
    """Per group (M, C, reps) rms of the prediction change caused by the IMU noise added again."""
    from .fitting import Problem
    from .dataset import Impact
    from .brain_layer import prepare_brain
    from .sensing_layer import prepare_sensing

    by_name = {i.name: i for i in impacts}
    prep = prepare_brain if problem.layer == "brain" else prepare_sensing
    params = dict(params or {})
    out = []
    imu_sigma = imu_noise(impacts)
    for g, pred0 in zip(problem.groups, problem.predict([params])):
        pred0 = pred0[0]
        if problem.layer == "brain":
            pred0 = pred0[..., None]
        M, N, C = pred0.shape
        acc = np.zeros((M, C, reps))
        imps = [by_name[n] for n in g.names]
        for r in range(reps):
            noisy = []
            for imp in imps:
                s = imu_sigma
                e = rng.standard_normal((imp.n, 6)) * s
                noisy.append(Impact(imp.name, imp.t_s, imp.t0_ns, imp.dt_s, imp.gyro + e[:, :3],
                                    imp.accel + e[:, 3:], imp.ref_gyro, imp.ref_accel, imp.brain,
                                    imp.sensing_correction))
            pg = prep(noisy, config)[0]
            sub = Problem(problem.layer, [pg], problem.prior, scale=problem.scale)
            pred1 = sub.predict([params])[0][0]
            if problem.layer == "brain":
                pred1 = pred1[..., None]
            mask = _channels(problem, g)
            for j in range(M):
                n = int(g.n[j])
                for c in range(C):
                    m = np.isfinite(mask[j, :n, c])
                    d = pred1[j, :n, c][m] - pred0[j, :n, c][m]
                    acc[j, c, r] = float(np.sqrt(np.mean(d * d))) if d.size else 0.0
        out.append(acc)
    return out


def _aggregate(layer, per):
    """Floor in the layer's metric from per-impact per-channel values (I, C) (or (D, I, C))."""
    if layer == "brain":
        return np.median(per[..., 0], axis=-1)
    return np.mean(np.median(per, axis=-2), axis=-1)


def noise_floor(problem, impacts, params=None, config=None, *, seed: int = 0, n_draws: int = 2000,
                n_input_reps: int = 3) -> dict:
    """Noise floor of ``problem``'s impacts in the layer's nrmse, with its uncertainty.

    See the module docstring for the method; ``impacts``: the :class:`.dataset.Impact`
    list the problem was prepared from (any superset works: matched by name); ``params``:
    model parameters for the input-noise propagation (None: the prior's baseline).
    ``n_input_reps = 0`` or ``impacts = None`` leaves the input noise out (measurement
    noise only: the strict lower bound).
    """
    rng = np.random.default_rng(seed)
    layer = problem.layer
    inp = (_input_noise_rms(problem, impacts, params, config, rng, n_input_reps)
           if n_input_reps > 0 and impacts is not None else None)
    # per impact and channel: HF noise variance of the measurement, peaks, input part
    var_h, dof_h, var_i, var_i_sd, n_i, peak, plo, phi_ = [], [], [], [], [], [], [], []
    for gi, g in enumerate(problem.groups):
        meas = _channels(problem, g)
        M, _N, C = meas.shape
        for j in range(M):
            n = int(g.n[j])
            rv, rd, ri, ris, rn, rp = [], [], [], [], [], []
            for c in range(C):
                y = meas[j, :n, c]
                h = hf_noise(y, g.dt_s)
                rv.append(h["sigma"] ** 2 if math.isfinite(h["sigma"]) else math.nan)
                rd.append(max(h["dof"], 1))
                plo.append(h["p_lo"])
                phi_.append(h["p_hi"])
                finite = y[np.isfinite(y)]
                rp.append(float(np.max(np.abs(finite))) if finite.size else math.inf)
                rn.append(max(int(finite.size), 1))
                if inp is not None:
                    v = inp[gi][j, c] ** 2
                    ri.append(float(np.mean(v)))
                    ris.append(float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0)
                else:
                    ri.append(0.0)
                    ris.append(0.0)
            var_h.append(rv); dof_h.append(rd); var_i.append(ri); var_i_sd.append(ris)
            n_i.append(rn); peak.append(rp)
    var_h, dof_h = np.array(var_h), np.array(dof_h, dtype=float)
    # the measurement's noise is a sensor property: one level per channel, the median over
    # impacts (robust to impacts whose motion reaches into the band), chi-square median
    # corrected; its sampling: a chi-square with the pooled degrees of freedom
    k = np.median(dof_h, axis=0)
    med_over_mean = (1.0 - 2.0 / (9.0 * k)) ** 3
    pooled = np.nanmedian(var_h, axis=0) / med_over_mean
    # the median of I chi-square estimates has about 2/pi of the mean's efficiency
    dof_pool = np.maximum(1.0, np.sum(dof_h, axis=0) * 2.0 / math.pi)
    var_m = np.broadcast_to(np.nan_to_num(pooled), var_h.shape)
    dof_m = dof_pool
    var_i, var_i_sd = np.array(var_i), np.array(var_i_sd)
    n_i, peak = np.array(n_i, dtype=float), np.array(peak)
    total = var_m + var_i
    floor = float(_aggregate(layer, np.sqrt(total) / peak))
    comp_m = float(_aggregate(layer, np.sqrt(var_m) / peak))
    comp_i = float(_aggregate(layer, np.sqrt(var_i) / peak))

    # systematic: departure of the high-frequency band from flat (pooled over records)
    plo, phi_ = np.array(plo), np.array(phi_)
    ok = np.isfinite(plo) & np.isfinite(phi_)
    ratio = float(np.sum(plo[ok]) / np.sum(phi_[ok])) if ok.any() and np.sum(phi_[ok]) > 0 else math.nan
    # the ratio's own sampling spread for white noise (so pure sampling is not counted twice)
    k_tot = float(np.sum(dof_h)) / 2.0
    sys_rel = abs(math.log(ratio)) if math.isfinite(ratio) and ratio > 0 else 0.0
    sys_rel = max(0.0, sys_rel - 2.0 * math.sqrt(4.0 / max(k_tot, 1.0)))

    D = int(n_draws)
    chi_m = (rng.chisquare(dof_m, size=(D,) + dof_m.shape) / dof_m)[:, None, :]
    vi = np.clip(var_i + var_i_sd * rng.standard_normal((D,) + var_i.shape), 0.0, None)
    own = rng.chisquare(n_i, size=(D,) + n_i.shape) / n_i
    sysf = np.exp(sys_rel * rng.uniform(-1.0, 1.0, size=(D, 1, 1)))
    draws = _aggregate(layer, np.sqrt((var_m * chi_m * sysf + vi) * own) / peak)
    lo, hi = np.percentile(draws, [2.5, 97.5])
    out = {
        "nrmse": floor,
        "uncertainty": float(0.5 * (hi - lo)),
        "ci95": [float(lo), float(hi)],
        "uncertainty_method": (f"Monte Carlo ({D} draws): chi-square sampling of each impact's "
                               "high-frequency noise estimate, spread of the input-noise draws, "
                               "chi-square fluctuation of a perfect model's own mean square over "
                               "each impact, and a common systematic factor within the band's "
                               "departure from flatness; half-width of the central 95 % interval"),
        "components": {"measurement": comp_m, "input": comp_i},
        "hf_whiteness": {"band_of_nyquist": list(HF_BAND), "power_ratio_lower_over_upper_half": ratio,
                         "systematic_relative_variance": sys_rel},
        "method": ("white-noise level of the measurement from its periodogram above 0.6 x Nyquist, "
                   "plus the IMU's own noise (same estimate) propagated through the smoother and the "
                   "model by re-adding it to the impacts; per impact sqrt(sum of variances) / peak, "
                   "aggregated like the test nrmse"),
        "impacts": int(peak.shape[0]),
    }
    if layer == "sensing":
        from .sensing_layer import CHANNELS
        per = np.sqrt(total) / peak
        out["per_channel"] = {ch: float(np.median(per[:, c])) for c, ch in enumerate(CHANNELS)}
    return out


def above_floor(test_nrmse: float, floor: dict) -> dict:
    """The noise-floor rule of ``unexplained``: a model's test nrmse stands above the floor
    (a :func:`noise_floor` dict of the same impacts) by more than the floor's uncertainty."""
    excess = float(test_nrmse - floor["nrmse"])
    return {"test_nrmse": float(test_nrmse), "floor": floor["nrmse"], "uncertainty": floor["uncertainty"],
            "excess": excess, "ratio": float(test_nrmse / floor["nrmse"]) if floor["nrmse"] > 0 else math.inf,
            "above": bool(excess > floor["uncertainty"])}


#: Half-length of the flexible model's non-causal FIR, s (+/- 20 ms: longer than the
#: impulse response of the band limits and the mount the list holds).
FLEX_TAPS_S = 0.02
#: At most this many taps per channel: at 1 kHz every sample of +/- 20 ms; at higher rates
#: the taps are spaced evenly (10 kHz: every 10th sample), so that the least-squares problem
#: does not grow with the rate (12 x 401 columns at 10 kHz took 15 s for two impacts).
FLEX_MAX_TAPS = 41


def flexible_bound(train, test, taps_s: float = FLEX_TAPS_S, ridge: float = 1e-6) -> dict | None:
    """The other side of the floor (sensing layer): a flexible linear model of the inputs
    fitted on ``train`` and scored on ``test`` in the layer's metric.

    Every reference channel is a non-causal FIR (+/- ``taps_s``) of all twelve estimated
    channels (omega, alpha, f, df/dt), fitted by least squares (relative ridge ``ridge``
    on the standardised columns) over all train samples: a superset of every linear,
    time-invariant sensor effect (gain, misalignment, lever arm at small rates, band
    limits, mount dynamics, delays within the taps, cross-axis leaks). Its test error is
    an *upper* bound of the floor that is reached only when what is missing is linear and
    time-invariant; a model of the inputs above it misses linear structure, and what it
    leaves is content the two sensors do not share linearly (nonlinear, differing per
    impact, or noise). Brain layer: ``None`` (not defined there)."""
    if train.layer != "sensing":
        return None
    from .sensing_layer import CHANNELS

    def design(g):
        M, N, C = g.est.shape
        L = int(round(taps_s / g.dt_s))
        step = max(1, math.ceil((2 * L + 1) / FLEX_MAX_TAPS))
        lags = [i * step for i in range(-(L // step), L // step + 1)]
        X = np.zeros((M, N, C * len(lags)))
        k = 0
        for c in range(C):
            x = g.est[..., c]
            for lag in lags:
                if lag >= 0:
                    X[:, lag:, k] = x[:, :N - lag]
                else:
                    X[:, :N + lag, k] = x[:, -lag:]
                k += 1
        return X
    gram, rhs = None, None
    for g in train.groups:
        X = design(g)
        if gram is None:
            gram = np.zeros((6, X.shape[2], X.shape[2]))
            rhs = np.zeros((6, X.shape[2]))
        mask = np.isfinite(g.ref)
        common = mask.all(axis=-1)
        A = X[common]
        G = A.T @ A  # one Gram for the samples every channel has
        rhs += (A.T @ g.ref[common]).T
        for c in range(6):
            gram[c] += G
            extra = mask[..., c] & ~common
            if extra.any():
                Ae = X[extra]
                gram[c] += Ae.T @ Ae
                rhs[c] += Ae.T @ g.ref[..., c][extra]
    W = []
    for c in range(6):
        d = np.sqrt(np.maximum(np.diag(gram[c]), 1e-300))
        G = gram[c] / np.outer(d, d)
        w = np.linalg.solve(G + ridge * np.trace(G) / G.shape[0] * np.eye(G.shape[0]), rhs[c] / d) / d
        W.append(w)
    per = []
    for g in test.groups:
        X = design(g)
        for j in range(X.shape[0]):
            row = []
            for c in range(6):
                m = np.isfinite(g.ref[j, :, c])
                r = X[j][m] @ W[c] - g.ref[j, m, c]
                pk = float(np.max(np.abs(g.ref[j, m, c])))
                row.append(float(np.sqrt(np.mean(r ** 2))) / pk if pk > 0 else math.inf)
            per.append(row)
    med = np.median(np.array(per), axis=0)
    return {"nrmse": float(np.mean(med)), "per_channel": {ch: float(v) for ch, v in zip(CHANNELS, med)},
            "taps_s": taps_s, "max_taps_per_channel": FLEX_MAX_TAPS,
            "parameters_per_channel": int(len(W[0])),
            "method": "non-causal FIR of the 12 estimated channels per reference channel, least squares on "
                      "train, scored on test: an upper bound of the floor, reached only if what is missing is "
                      "linear and time-invariant"}
