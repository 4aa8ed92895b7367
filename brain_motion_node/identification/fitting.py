"""Least-squares identification over impacts, with confidence intervals and AIC.

For a model with free parameters ``x`` (p of them) the residual vector stacks, over the
impacts and samples where the measurement exists, ``(pred - meas) / scale`` (``scale``:
the RMS of the measurement over the training impacts, per channel, so that every channel
weighs the same). ``scipy.optimize.least_squares`` (trust-region reflective, bounds)
minimises ``RSS = sum r^2`` from several starts; the Jacobian is a forward difference
whose p + 1 parameter sets are evaluated in one batch.

Statistics (residual samples are correlated: the measurement is sampled far above the
bandwidth of the errors, so ``n`` samples carry about ``n_eff = n / q`` independent ones,
``q = max(1, round(fs / FS_EFF_HZ))``)::

    cov(x) = RSS / (n - p) * (J^T J)^-1 * q          (parameter units)
    CI95   = x -/+ 1.96 sqrt(diag cov)
    AIC    = n_eff ln(RSS / n) + 2 p
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from .brain_layer import predict_brain
from .sensing_layer import CHANNELS, predict_sensing

__all__ = ["Problem", "FitResult", "fit_model", "FS_EFF_HZ", "robust_cov", "robust_t"]

#: Rate of independent residual information assumed for n_eff and the whiteness test, Hz.
FS_EFF_HZ = 200.0


class Problem:
    """The data of one layer (train or test groups) and its forward model.

    ``layer``: "brain" (groups of :class:`.brain_layer.BrainData`, ``prior`` a
    BrainParams) or "sensing" (groups of :class:`.sensing_layer.SensingData`).
    ``scale``: per-channel residual scale (computed from these groups if None).
    """

    def __init__(self, layer: str, groups: list, prior=None, scale=None):
        self.layer = layer
        self.groups = groups
        self.prior = prior
        self._masks = [g.mask for g in groups]
        if scale is None:
            if layer == "brain":
                vals = np.concatenate([g.meas[m] for g, m in zip(groups, self._masks)])
                scale = np.array([math.sqrt(float(np.mean(vals ** 2))) or 1.0])
            else:
                s = []
                for c in range(6):
                    vals = np.concatenate([g.ref[..., c][m[..., c]] for g, m in zip(groups, self._masks)])
                    s.append(math.sqrt(float(np.mean(vals ** 2))) or 1.0)
                scale = np.array(s)
        self.scale = np.asarray(scale, dtype=float)
        self.n = int(sum(int(m.sum()) for m in self._masks))
        # residual_batch's rows: the measured elements of each group (flat, in the boolean
        # mask's order), their measurements and scales, gathered once
        self._rows = []
        for g, m in zip(groups, self._masks):
            idx = np.flatnonzero(m)
            sc = self.scale[0] if layer == "brain" else \
                np.broadcast_to(self.scale, m.shape).reshape(-1)[idx]
            self._rows.append((idx, self.measured(g).reshape(-1)[idx], sc))
        # impact index of every element of residual_batch's rows (impact-major per group):
        # the clusters of the impact-robust covariance
        ids, base = [], 0
        for m in self._masks:
            cnt = m.reshape(m.shape[0], -1).sum(axis=1)
            ids.append(np.repeat(np.arange(m.shape[0]) + base, cnt))
            base += m.shape[0]
        self.impact_index = np.concatenate(ids) if ids else np.zeros(0, int)
        self.n_impacts = base
        fs = 1.0 / groups[0].dt_s
        self.q = max(1, int(round(fs / FS_EFF_HZ)))
        self.n_eff = max(1.0, self.n / self.q)

    # -- forward model --------------------------------------------------------------
    def predict(self, param_sets: list[dict]) -> list[np.ndarray]:
        """Per group: (S, M, N) brain or (S, M, N, 6) sensing predictions."""
        if self.layer == "brain":
            return [predict_brain(g, self.prior, param_sets) for g in self.groups]
        return [predict_sensing(g, param_sets) for g in self.groups]

    def measured(self, g) -> np.ndarray:
        return g.meas if self.layer == "brain" else g.ref

    def residual_batch(self, param_sets: list[dict]) -> np.ndarray:
        """(S, n) normalised residuals ``(pred - meas) / scale`` at the measured samples."""
        out = []
        for (idx, meas, scale), pred in zip(self._rows, self.predict(param_sets)):
            # the measured elements first, then the arithmetic (the same values as on the
            # whole padded arrays, masked after)
            out.append((pred.reshape(pred.shape[0], -1).take(idx, axis=1) - meas) / scale)
        return np.concatenate(out, axis=1)

    def residuals(self, params: dict) -> list[np.ndarray]:
        """Per group, the residual ``pred - meas`` in SI units (NaN where not measured)."""
        return [p[0] - self.measured(g) for g, p in zip(self.groups, self.predict([params]))]

    def metrics(self, params: dict) -> dict:
        """Error metrics of ``params`` over these impacts (see docs/identification.md)."""
        per = []
        for g, res in zip(self.groups, self.residuals(params)):
            meas = self.measured(g)
            for j, name in enumerate(g.names):
                n = int(g.n[j])
                if self.layer == "brain":
                    m = np.isfinite(meas[j, :n])
                    rmse = float(np.sqrt(np.mean(res[j, :n][m] ** 2)))
                    peak = float(np.max(np.abs(meas[j, :n][m])))
                    per.append({"impact": name, "rmse": rmse, "nrmse": rmse / peak if peak > 0 else math.inf,
                                "peak": peak})
                else:
                    row = {"impact": name, "channels": {}}
                    for c, ch in enumerate(CHANNELS):
                        m = np.isfinite(meas[j, :n, c])
                        rmse = float(np.sqrt(np.mean(res[j, :n, c][m] ** 2)))
                        peak = float(np.max(np.abs(meas[j, :n, c][m])))
                        row["channels"][ch] = {"rmse": rmse, "nrmse": rmse / peak if peak > 0 else math.inf,
                                               "peak": peak}
                    row["nrmse"] = float(np.mean([v["nrmse"] for v in row["channels"].values()]))
                    per.append(row)
        if self.layer == "brain":
            return {"rmse": float(np.median([p["rmse"] for p in per])),
                    "nrmse": float(np.median([p["nrmse"] for p in per])), "per_impact": per}
        chans = {}
        for ch in CHANNELS:
            chans[ch] = {"rmse": float(np.median([p["channels"][ch]["rmse"] for p in per])),
                         "nrmse": float(np.median([p["channels"][ch]["nrmse"] for p in per]))}
        return {"nrmse": float(np.mean([v["nrmse"] for v in chans.values()])), "channels": chans,
                "rmse": {ch: v["rmse"] for ch, v in chans.items()}, "per_impact": per}


@dataclass
class FitResult:
    """Outcome of :func:`fit_model`: ``params`` (fixed + fitted), ``free`` names, ``ci95``
    {name: [lo, hi]}, ``stderr``, ``rss``, ``n``, ``n_eff``, ``aic``, ``success``, ``message``."""

    params: dict
    free: list
    ci95: dict = field(default_factory=dict)
    stderr: dict = field(default_factory=dict)
    rss: float = math.nan
    n: int = 0
    n_eff: float = 0.0
    aic: float = math.nan
    success: bool = False
    message: str = ""
    at_bound: list = field(default_factory=list)
    cov: object = None
    #: impact-level intervals (linearised delete-one-impact jackknife): residuals correlated
    #: within an impact, independent between impacts, model possibly wrong (:func:`robust_cov`)
    ci95_robust: dict = field(default_factory=dict)
    stderr_robust: dict = field(default_factory=dict)
    cov_robust: object = None


def fit_model(problem: Problem, free: list[tuple], fixed: dict, starts: list[dict],
              max_nfev: int = 200, keep: int = 2) -> FitResult:
    """Fit the parameters ``free`` = [(name, lo, hi), ...] with ``fixed`` held.

    ``starts``: start dicts (name -> value); if there are more than ``keep``, all are
    evaluated in one batch and the ``keep`` with the lowest RSS are fitted; the lowest
    final RSS wins.
    A model without free parameters is just evaluated.
    """
    names = [f[0] for f in free]
    lo = np.array([f[1] for f in free], dtype=float)
    hi = np.array([f[2] for f in free], dtype=float)

    def sets(X):
        return [{**fixed, **dict(zip(names, map(float, x)))} for x in X]

    if not names:
        r = problem.residual_batch([dict(fixed)])[0]
        rss = float(r @ r)
        return FitResult(dict(fixed), [], rss=rss, n=problem.n, n_eff=problem.n_eff,
                         aic=problem.n_eff * math.log(rss / problem.n), success=True, message="no free parameters")

    span = hi - lo

    def steps(x):
        h = 1e-6 * np.maximum(np.abs(x), 1e-3 * span)
        return np.where(x + h > hi, -h, h)

    def fun(x):
        return problem.residual_batch(sets([x]))[0]

    def jac(x):
        h = steps(x)
        X = np.vstack([x] + [x + np.eye(len(x))[i] * h[i] for i in range(len(x))])
        R = problem.residual_batch(sets(X))
        return ((R[1:] - R[0]) / h[:, None]).T

    X0 = [np.clip(np.array([float(st.get(n, fixed.get(n, 0.5 * (a + b)))) for n, a, b in free]),
                  lo + 1e-9 * span, hi - 1e-9 * span) for st in starts]
    if len(X0) > keep:
        # screen the starts in one batch; fit from the best few
        R0 = problem.residual_batch(sets(X0))
        rss0 = np.where(np.all(np.isfinite(R0), axis=1), np.sum(R0 * R0, axis=1), np.inf)
        X0 = [X0[i] for i in np.argsort(rss0)[:keep]]
    best = None
    last = ""
    for x0 in X0:
        try:
            sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev,
                                method="trf", ftol=1e-7, xtol=1e-7, gtol=1e-8)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
            last = str(exc)
            continue
        rss = float(sol.fun @ sol.fun)
        if not math.isfinite(rss):
            continue
        if best is None or rss < best[1]:
            best = (sol, rss)
    if best is None:
        return FitResult(dict(fixed), names, message=f"every start failed ({last})")
    sol, rss = best
    x = sol.x
    n, p = problem.n, len(names)
    J = sol.jac
    ci, se = {}, {}
    try:
        cov = np.linalg.pinv(J.T @ J) * (rss / max(n - p, 1)) * problem.q
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        cov = None
        sd = np.full(p, math.nan)
    for i, nm in enumerate(names):
        se[nm] = float(sd[i])
        ci[nm] = [float(x[i] - 1.96 * sd[i]), float(x[i] + 1.96 * sd[i])]
    at_bound = [nm for i, nm in enumerate(names)
                if min(x[i] - lo[i], hi[i] - x[i]) < 1e-4 * span[i]]
    params = {**fixed, **dict(zip(names, map(float, x)))}
    aic = problem.n_eff * math.log(rss / n) + 2 * p
    res = FitResult(params, names, ci, se, rss, n, problem.n_eff, aic, bool(sol.success),
                    str(sol.message), at_bound, cov)
    cr = robust_cov(J, sol.fun, problem.impact_index, problem.n_impacts)
    if cr is not None:
        res.cov_robust = cr
        sdr = np.sqrt(np.clip(np.diag(cr), 0.0, None))
        t = robust_t(problem.n_impacts)
        for i, nm in enumerate(names):
            res.stderr_robust[nm] = float(sdr[i])
            res.ci95_robust[nm] = [float(x[i] - t * sdr[i]), float(x[i] + t * sdr[i])]
    return res


def robust_t(n_impacts: int) -> float:
    """97.5 % quantile of Student's t with (impacts - 1) degrees of freedom."""
    from scipy import stats
    return float(stats.t.ppf(0.975, max(n_impacts - 1, 1)))


def robust_cov(J: np.ndarray, r: np.ndarray, impact_index: np.ndarray, n_impacts: int):
    """Impact-level covariance of a least-squares estimate: the linearised delete-one-impact
    jackknife (cluster-robust "CR3")::

        A = J^T J,   A_g = A - J_g^T J_g,   d_g = A_g^-1 J_g^T r_g   (the shift of the
        estimate when impact g is left out, one Gauss-Newton step),
        cov = (G - 1) / G  sum_g (d_g - mean d)(d_g - mean d)^T

    Only impacts are taken as independent: residuals correlated within an impact (noise
    passed through the smoother and the model) and a model that is not exactly right enter
    through the per-impact shifts. It is the linearisation of refitting without each
    impact, and more conservative than the plain sandwich ``A^-1 (sum_g s_g s_g^T) A^-1``
    with few impacts. None if fewer than 3 impacts or J is empty.
    """
    G = int(n_impacts)
    if G < 3 or J.size == 0 or J.shape[0] != impact_index.size:
        return None
    p = J.shape[1]
    idx = np.asarray(impact_index)
    if np.any(idx[1:] < idx[:-1]):  # rows grouped by impact (the residual's order already is)
        order = np.argsort(idx, kind="stable")
        idx, J, r = idx[order], J[order], r[order]
    # per impact, over its contiguous rows: one small product each (np.add.at of the
    # (rows, p, p) outer products took a fifth of a sensing diagnosis)
    bounds = np.searchsorted(idx, np.arange(G + 1))
    S = np.zeros((G, p))
    H = np.zeros((G, p, p))
    for g in range(G):
        Jg = J[bounds[g]:bounds[g + 1]]
        S[g] = Jg.T @ r[bounds[g]:bounds[g + 1]]
        H[g] = Jg.T @ Jg
    A = H.sum(axis=0)
    D = np.zeros((G, p))
    for g in range(G):
        try:
            D[g] = np.linalg.lstsq(A - H[g], S[g], rcond=None)[0]
        except np.linalg.LinAlgError:
            return None
    D -= D.mean(axis=0)
    return (G - 1.0) / G * (D.T @ D)


def start_grid(params) -> list[dict]:
    """Cartesian product of the start values of candidate parameters (as dicts)."""
    names = [p.name for p in params]
    return [dict(zip(names, combo)) for combo in itertools.product(*[p.starts for p in params])]
