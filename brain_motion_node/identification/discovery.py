"""Open-ended discovery: the smallest set of library terms that explains what the list leaves.

After the list-based selection (:mod:`.diagnose`) the remaining residual may still hold
structure (an effect outside the list, or one a list effect only resembles). This module
searches the library of :mod:`.terms` for the fewest terms that explain it, in four steps:

1. **Linear sensitivities** (output error). Around the current model, a small extra
   moment ``xi phi(t)`` on the left of the brain's equation changes the prediction by
   ``dtheta = -xi G[phi / I_cor]``, ``G`` the model's linearised section
   ``1 / (s^2 + c/I_cor s + k/I_cor)`` (exact FOH, :mod:`.lti`), with ``phi`` evaluated on
   the *predicted* state (noise-free). The residual ``meas - pred`` is regressed on these
   columns plus, unpenalised, the sensitivities of the baseline's own parameters (k, c and
   the three input gains), so a term is not credited with what a refit of k or c would do.
   Sensing layer: the terms are additive per channel, the columns are the term signals.
2. **Sequential thresholding** (STLSQ, Brunton et al. 2016) on standardised columns over a
   path of thresholds gives candidate supports of at most ``MAX_TERMS`` terms; each is
   scored by ``CV_FOLDS``-fold cross-validation **by impact within train** (median
   per-impact nrmse, the layer's metric). The smallest support within ``CV_TOL`` of the
   best CV error is kept, if it beats the empty support by ``MIN_CV_DROP``; else nothing
   is discovered.
3. **Nonlinear refit** on train: the terms (coefficients, and shape parameters where the
   kind has one) are added to the full model of the layer (:mod:`.brain_layer`,
   :mod:`.sensing_layer`) and fitted jointly with its free parameters; scored on the
   held-out test impacts. Accepted with the list's own rule (test nrmse lower by
   ``SELECT_MIN_DROP`` and train AIC lower by ``SELECT_MIN_DAIC``).
4. **Pruning**: each list effect of the selection is dropped in turn and the model
   refitted; if the test nrmse rises by less than ``PRUNE_TOL`` the effect was standing in
   for the discovered term (a *mimic*) and is removed.

Up to ``MAX_ROUNDS`` rounds. ``target_nrmse`` (the noise floor, with ``target_unc``) says
whether the final test error is back at the floor (``reached_target``).

``method="equation_error"`` is the SINDy form (regress the residual *acceleration*
``theta'' - f(theta, theta', u)`` of the smoothed measurement, Savitzky-Golay
derivatives, on the terms evaluated on the measured state); it is kept for the comparison
in ``bench/bench_discovery.py`` (docs/identification.md says which is better and why).
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
from scipy import signal

from .brain_layer import BASE_PARAMS, EFFECT_DEFAULTS
from .candidates import BRAIN_BASE, candidates_for, public_name
from .fitting import fit_model
from .lti import filter_section
from .terms import (BRAIN_KINDS, SENSING_SOURCES, lowpass1, sensing_formula, sensing_term_signal)

__all__ = ["discover", "stlsq", "brain_library", "sensing_library", "MAX_TERMS", "MIN_CV_DROP",
           "CV_TOL", "PRUNE_TOL", "CV_FOLDS"]

MAX_TERMS = 4
MIN_CV_DROP = 0.10
CV_TOL = 0.02
PRUNE_TOL = 0.03
CV_FOLDS = 4
MAX_ROUNDS = 2
N_LAMBDA = 40


# ------------------------------------------------------------------ sparse regression

def stlsq(Xp: np.ndarray, y: np.ndarray, lam: float, Xu: np.ndarray | None = None,
          max_iter: int = 20) -> np.ndarray:
    """Sequentially thresholded least squares: boolean support over the columns of ``Xp``.

    ``Xp`` (n, p) standardised penalised columns, ``Xu`` (n, u) unpenalised ones (always
    in), ``lam`` the threshold on abs(coefficient) of the standardised columns.
    """
    A = Xp if Xu is None else np.hstack([Xp, Xu])
    return _stlsq_gram(A.T @ A, A.T @ y, Xp.shape[1], lam, max_iter)


def _solve(G, b, idx):
    if not len(idx):
        return np.zeros(0)
    Gs = G[np.ix_(idx, idx)]
    try:
        return np.linalg.solve(Gs + 1e-12 * np.trace(Gs) / len(idx) * np.eye(len(idx)), b[idx])
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(Gs, b[idx], rcond=None)[0]


def _stlsq_gram(G, b, p, lam, max_iter=20):
    """STLSQ on the normal equations (``G = A^T A``, ``b = A^T y``, first ``p`` columns
    penalised, the rest always in)."""
    u = np.arange(p, G.shape[0])
    sup = np.ones(p, dtype=bool)
    for _ in range(max_iter):
        idx = np.concatenate([np.nonzero(sup)[0], u])
        beta = _solve(G, b, idx)[:int(sup.sum())]
        new = sup.copy()
        new[sup] = np.abs(beta) >= lam
        if np.array_equal(new, sup) or not new.any():
            sup = new
            break
        sup = new
    return sup


class _Grams:
    """Per-impact normal-equation pieces of ``A = [Z, Xu]``: cross-validation without
    touching the rows again (held-out ``e^T e = y^T y - 2 beta^T b + beta^T G beta``)."""

    def __init__(self, A, y, rows_of, peaks, folds):
        self.G = np.stack([A[r].T @ A[r] for r in rows_of])
        self.b = np.stack([A[r].T @ y[r] for r in rows_of])
        self.yy = np.array([float(y[r] @ y[r]) for r in rows_of])
        self.n = np.array([len(r) for r in rows_of], dtype=float)
        self.peaks = peaks
        imp = np.arange(len(rows_of))
        self.folds = [imp[k::folds] for k in range(folds)]
        self.Gt, self.bt = self.G.sum(0), self.b.sum(0)

    def cv(self, idx):
        per = []
        if len(idx):
            # every impact's sub-blocks in one fancy index (np.ix_ per impact cost more than
            # the arithmetic); the same products as before, so the same numbers
            bs = self.b[:, idx]
            Gs = self.G[:, idx][:, :, idx]
        for te in self.folds:
            G = self.Gt - self.G[te].sum(0)
            b = self.bt - self.b[te].sum(0)
            beta = _solve(G, b, idx)
            for i in te:
                if len(idx):
                    ee = self.yy[i] - 2 * beta @ bs[i] + beta @ Gs[i] @ beta
                else:
                    ee = self.yy[i]
                per.append(math.sqrt(max(ee, 0.0) / self.n[i]) / self.peaks[i])
        return float(np.median(per))


def sparse_search(Xp, y, rows_of, peaks, Xu=None, max_terms=MAX_TERMS, folds=CV_FOLDS):
    """STLSQ path + CV by impact. Returns (support or None, path list, cv of the empty support)."""
    sd = Xp.std(axis=0)
    ok = sd > 0
    Z = Xp[:, ok] / sd[ok]
    okidx = np.nonzero(ok)[0]
    Xu = Xu if Xu is not None and Xu.shape[1] else np.zeros((Xp.shape[0], 0))
    A = np.hstack([Z, Xu])
    p = Z.shape[1]
    u = np.arange(p, A.shape[1])
    gr = _Grams(A, y, rows_of, peaks, folds)
    beta_full = _solve(gr.Gt, gr.bt, np.arange(A.shape[1]))[:p]
    top = float(np.max(np.abs(beta_full))) if beta_full.size else 0.0
    cv0 = gr.cv(u)
    path, seen = [], set()
    if top <= 0:
        return None, path, cv0
    for lam in top * np.geomspace(0.95, 1e-3, N_LAMBDA):
        sup = _stlsq_gram(gr.Gt, gr.bt, p, lam)
        key = tuple(np.nonzero(sup)[0])
        if not key or key in seen or len(key) > max_terms:
            continue
        seen.add(key)
        path.append({"support": [int(okidx[i]) for i in key], "lambda": float(lam),
                     "cv_nrmse": gr.cv(np.concatenate([np.array(key, int), u]))})
    # exhaustive supports of one and two terms beside the STLSQ path: thresholding can
    # miss the single column that explains most when library columns are correlated
    for size in (1, 2):
        for key in itertools.combinations(range(p), size):
            if key in seen:
                continue
            seen.add(key)
            path.append({"support": [int(okidx[i]) for i in key], "lambda": None,
                         "cv_nrmse": gr.cv(np.concatenate([np.array(key, int), u]))})
    if not path:
        return None, path, cv0
    path.sort(key=lambda q: q["cv_nrmse"])
    best = min(q["cv_nrmse"] for q in path)
    good = [q for q in path if q["cv_nrmse"] <= best * (1.0 + CV_TOL)]
    good.sort(key=lambda q: (len(q["support"]), q["cv_nrmse"]))
    pick = good[0]
    if (cv0 - pick["cv_nrmse"]) / cv0 < MIN_CV_DROP:
        return None, path, cv0
    return pick["support"], path, cv0


# ------------------------------------------------------------------ brain library

def _icor(prior, params):
    dx, dz = params.get("d_x", prior.d_x), params.get("d_z", prior.d_z)
    return prior.I + prior.m * ((prior.alpha - dz) ** 2 + (prior.beta + dx) ** 2)


def brain_library(problem, params: dict, exclude=()):
    """Library columns of the brain layer around ``params``.

    Returns (columns: list of dicts {key, kind, sh, text}, Xp (n, p), Xu (n, 5), y (n,),
    rows_of (per impact row indices), peaks (per impact max abs measured)).
    """
    prior = problem.prior
    Icor = _icor(prior, params)
    a0, a1 = params.get("k", prior.k) / Icor, params.get("c", prior.c) / Icor
    preds = problem.predict([params])
    th_peak = max(float(np.nanmax(np.abs(p[0]))) for p in preds)
    specs = []
    for kind in BRAIN_KINDS.values():
        if kind.name in exclude:
            continue
        if kind.shape is None:
            specs.append((kind, None))
        else:
            grid = kind.shape[2]
            if kind.name == "stiffness_piecewise":
                grid = tuple(g * th_peak for g in grid)
            if kind.name == "damping_coulomb":
                om_peak = max(float(np.nanmax(np.abs(np.gradient(p[0], problem.groups[0].dt_s, axis=-1))))
                              for p in preds)
                grid = tuple(g * om_peak for g in grid)
            specs += [(kind, s) for s in grid]
    cols = [{"kind": k.name, "sh": s, "text": k.text(s)} for k, s in specs]
    Xp_parts, Xu_parts, y_parts, rows_of, peaks = [], [], [], [], []
    row0 = 0
    for g, pred in zip(problem.groups, preds):
        dt = g.dt_s
        th = pred[0] - params.get("theta0_rad", 0.0)
        om = np.gradient(th, dt, axis=-1)

        def G(phi):
            return filter_section(phi / Icor, a0, a1, dt)

        m = np.isfinite(g.meas)
        y = (g.meas - pred[0])[m]
        lib = []
        for kind, s in specs:
            if kind.where == "state":
                phi = kind.f(th, om, s)
            elif kind.where == "memory":
                phi = th - lowpass1(th, s, dt)
            elif kind.where == "state_input":
                phi = th * g.a
            else:
                phi = kind.g(g, s)
            lib.append(-G(phi)[m])
        base = [-G(th)[m], -G(om)[m], G(g.a)[m], G(g.df_x)[m], G(g.df_z)[m]]
        Xp_parts.append(np.stack(lib, axis=1))
        Xu_parts.append(np.stack(base, axis=1))
        y_parts.append(y)
        for j in range(g.meas.shape[0]):
            nj = int(m[j].sum())
            rows_of.append(np.arange(row0, row0 + nj))
            peaks.append(float(np.nanmax(np.abs(g.meas[j]))))
            row0 += nj
    return cols, np.concatenate(Xp_parts), np.concatenate(Xu_parts), np.concatenate(y_parts), rows_of, \
        np.array(peaks)


def brain_library_equation_error(problem, params: dict, exclude=(), window: int = 15, order: int = 3):
    """The same library in the SINDy form: residual acceleration of the smoothed measurement.

    theta, theta', theta'' from a Savitzky-Golay smoother of the measured theta_b;
    target ``theta'' - f(theta, theta', u)`` (the current model's acceleration);
    columns ``-phi(theta, theta', u) / I_cor`` on the measured state.
    """
    from .brain_layer import _accel_full, _equilibria, PRE_IMPACT_S
    prior = problem.prior
    Icor = _icor(prior, params)
    cols, _Xp, _Xu, _y, _r, _p = brain_library(problem, params, exclude)
    P = {k: np.array([[float(params.get(k, getattr(prior, k) if k in BASE_PARAMS else EFFECT_DEFAULTS.get(k, 0.0)))]])
         for k in ("k", "c", "d_x", "d_z", "k3", "c2")}
    P.update({"m": prior.m, "I": prior.I, "alpha": prior.alpha, "beta": prior.beta,
              "d2": P["d_x"] ** 2 + P["d_z"] ** 2, "ab2": prior.alpha ** 2 + prior.beta ** 2,
              "has_nl": bool(P["k3"][0, 0] != 0 or P["c2"][0, 0] != 0)})
    Xp_parts, Xu_parts, y_parts, rows_of, peaks = [], [], [], [], []
    row0 = 0
    for g in problem.groups:
        dt = g.dt_s
        meas = np.where(np.isfinite(g.meas), g.meas, 0.0) - params.get("theta0_rad", 0.0)
        th = signal.savgol_filter(meas, window, order, axis=-1)
        om = signal.savgol_filter(meas, window, order, deriv=1, delta=dt, axis=-1)
        acc = signal.savgol_filter(meas, window, order, deriv=2, delta=dt, axis=-1)
        npre = [max(1, min(int(round(PRE_IMPACT_S / dt)), int(n) // 5)) for n in g.n]
        th_eq = _equilibria(g, P, npre)[0][:, None]
        f = _accel_full(th_eq + th, om, g.w, g.a, g.f_x, g.f_z, P)
        m = np.isfinite(g.meas)
        m[:, :window] = False
        y = (acc - f)[m]
        lib = []
        for c in cols:
            kind = BRAIN_KINDS[c["kind"]]
            if kind.where == "state":
                phi = kind.f(th, om, c["sh"])
            elif kind.where == "memory":
                phi = th - lowpass1(th, c["sh"], dt)
            elif kind.where == "state_input":
                phi = th * g.a
            else:
                phi = kind.g(g, c["sh"])
            lib.append((-phi / Icor)[m])
        Xp_parts.append(np.stack(lib, axis=1))
        Xu_parts.append(np.stack([(-th / Icor)[m], (-om / Icor)[m], g.a[m], g.df_x[m], g.df_z[m]], axis=1))
        y_parts.append(y)
        for j in range(g.meas.shape[0]):
            nj = int(m[j].sum())
            rows_of.append(np.arange(row0, row0 + nj))
            peaks.append(float(np.max(np.abs(acc[j][m[j]]))))
            row0 += nj
    return cols, np.concatenate(Xp_parts), np.concatenate(Xu_parts), np.concatenate(y_parts), rows_of, \
        np.array(peaks)


# ------------------------------------------------------------------ sensing library

SENSING_LP_HZ = (50.0, 100.0, 200.0)
SENSING_DELAY_MS = (1.0, 2.0, 4.0)


def sensing_term_ids(channel: str) -> list[str]:
    ids = [s for s, _i in SENSING_SOURCES]
    ids += [f"omega_{a}*omega_{b}" for i, a in enumerate("xyz") for b in "xyz"[i:]]
    ids += [f"lp{int(fc)}({channel})" for fc in SENSING_LP_HZ]
    ids += [f"dl{int(ms)}({channel})" for ms in SENSING_DELAY_MS]
    ids.append(f"cube({channel})")
    return ids


def sensing_library(problem, params: dict, c: int):
    """Columns of channel ``c``: (ids, Xp, y, rows_of, peaks)."""
    from .sensing_layer import CHANNELS
    ch = CHANNELS[c]
    ids = sensing_term_ids(ch)
    preds = problem.predict([params])
    Xs, ys, rows_of, peaks = [], [], [], []
    row0 = 0
    for g, pred in zip(problem.groups, preds):
        m = np.isfinite(g.ref[..., c])
        Xs.append(np.stack([sensing_term_signal(g.est, t, g.dt_s)[m] for t in ids], axis=1))
        ys.append((g.ref[..., c] - pred[0][..., c])[m])
        for j in range(g.ref.shape[0]):
            nj = int(m[j].sum())
            rows_of.append(np.arange(row0, row0 + nj))
            peaks.append(float(np.nanmax(np.abs(g.ref[j, :, c]))))
            row0 += nj
    return ids, np.concatenate(Xs), np.concatenate(ys), rows_of, np.array(peaks)


# ------------------------------------------------------------------ the loop

def _free_bounds(problem):
    bounds = {n: (lo, hi) for n, _u, lo, hi in BRAIN_BASE}
    for c in candidates_for(problem.layer):
        for p in c.params:
            bounds[p.name] = (p.lo, p.hi)
    return bounds


def _coef_bound(beta):
    return max(50.0 * abs(beta), 1e-9)


def _brain_search(train, params, exclude, method):
    lib = brain_library_equation_error if method == "equation_error" else brain_library
    cols, Xp, Xu, y, rows_of, peaks = lib(train, params, exclude)
    sup, path, cv0 = sparse_search(Xp, y, rows_of, peaks, Xu)
    info = {"library_size": len(cols), "cv_nrmse_empty": cv0,
            "path": [{"terms": [cols[i]["text"] for i in p["support"]], "cv_nrmse": p["cv_nrmse"]}
                     for p in path[:12]]}
    if sup is None:
        return [], info, None
    # several shapes of one kind (e.g. Maxwell branches at 3, 6, 12, 25 ms) often stand for
    # one term at a shape between them: the refit (shapes free) first tries one term per
    # kind, the shape whose single-term CV is best
    single = {}
    for q in path:
        if len(q["support"]) == 1:
            i = q["support"][0]
            single[i] = q["cv_nrmse"]
    best_of_kind = {}
    for i in sup:
        k = cols[i]["kind"]
        if k not in best_of_kind or single.get(i, math.inf) < single.get(best_of_kind[k], math.inf):
            best_of_kind[k] = i
    reduced = [i for i in sup if best_of_kind[cols[i]["kind"]] == i]
    info["reduced"] = [cols[i]["text"] for i in reduced] if len(reduced) < len(sup) else None
    return _terms_of(cols, Xp, Xu, y, sup), info, (_terms_of(cols, Xp, Xu, y, reduced)
                                                    if len(reduced) < len(sup) else None)


def _terms_of(cols, Xp, Xu, y, sup):
    """Library terms of a support with their least-squares coefficients as refit starts."""
    X = np.hstack([Xp[:, sup], Xu])
    beta = np.linalg.lstsq(X, y, rcond=None)[0][:len(sup)]
    terms, used = [], {}
    for i, b in zip(sup, beta):
        c = cols[i]
        k = used.get(c["kind"], 0)
        used[c["kind"]] = k + 1
        terms.append({**c, "key": f"{c['kind']}#{k}", "start": float(b)})
    return terms


def _brain_free_for(terms):
    free, start = [], {}
    for t in terms:
        kind = BRAIN_KINDS[t["kind"]]
        b = _coef_bound(t["start"])
        free.append(("xi:" + t["key"], -b, b))
        start["xi:" + t["key"]] = t["start"]
        if kind.shape is not None:
            lo, hi = kind.shape[3], kind.shape[4]
            if kind.name == "stiffness_piecewise":
                lo, hi = 0.0, 2.0 * max(t["sh"], 1e-6) / 0.2  # up to the peak (grid in peak units)
                hi = max(hi, 1.5 * t["sh"])
            if kind.name == "damping_coulomb":
                lo, hi = 1e-3 * t["sh"], 10.0 * t["sh"]
            free.append(("sh:" + t["key"], lo, hi))
            start["sh:" + t["key"]] = t["sh"]
    return free, start


def _sensing_search(train, params):
    from .sensing_layer import CHANNELS
    terms, info = [], {"library_size": 0, "channels": {}}
    for c, ch in enumerate(CHANNELS):
        ids, Xp, y, rows_of, peaks = sensing_library(train, params, c)
        info["library_size"] += len(ids)
        ok = np.isfinite(y)
        sup, path, cv0 = sparse_search(Xp, y, rows_of, peaks)
        info["channels"][ch] = {"cv_nrmse_empty": cv0, "path": [
            {"terms": [ids[i] for i in p["support"]], "cv_nrmse": p["cv_nrmse"]} for p in path[:8]]}
        if sup is None:
            continue
        beta = np.linalg.lstsq(Xp[:, sup][ok], y[ok], rcond=None)[0]
        for i, b in zip(sup, beta):
            terms.append({"key": f"{ch}:{ids[i]}", "channel": ch, "id": ids[i],
                          "text": f"{ch} += xi {sensing_formula(ids[i])}", "start": float(b)})
    return terms, info


def _refit(train, current, free_extra, start_extra, drop_params=()):
    """Refit ``current`` (minus ``drop_params``) with the extra free parameters on train."""
    bounds = _free_bounds(train)
    bounds.update(getattr(current, "bounds", None) or {})
    extra = {n for n, _lo, _hi in free_extra}
    free = [(n, *bounds[n]) for n in current.free if n not in drop_params and n not in extra]
    free += list(free_extra)
    start = {k: v for k, v in current.params.items() if k not in drop_params}
    start.update(start_extra)
    fr = fit_model(train, free, {}, [start], max_nfev=60)
    fr.bounds = {n: (lo, hi) for n, lo, hi in free}
    return fr


def _term_report(fr, t, layer):
    key = t["key"]
    name = "xi:" + key
    out = {"term": None, "coefficient": float(fr.params[name]), "ci95": fr.ci95.get(name),
           "param": name}
    if layer == "brain":
        kind = BRAIN_KINDS[t["kind"]]
        sh = fr.params.get("sh:" + key)
        out["term"] = kind.text(sh)
        out["unit"] = kind.unit
        out["physics"] = kind.physics
        out["kind"] = kind.name
        if sh is not None:
            out["shape"] = {"name": kind.shape[0], "unit": kind.shape[1], "value": float(sh),
                            "ci95": fr.ci95.get("sh:" + key)}
        out["formula"] = f"+ {out['coefficient']:.4g} {out['term']} on the left of the equation of motion"
    else:
        out["term"] = t["text"]
        src = t["id"]
        out["unit"] = "-"
        out["physics"] = _sensing_physics(t["channel"], src)
        out["kind"] = src
    return out


def _sensing_physics(ch, src):
    if src.startswith("lp"):
        return ("the reference channel is low-passed relative to the IMU's (the two sensors filtered "
                "differently, or the reference's own bandwidth)")
    if src.startswith("dl"):
        return "a time offset between the two sensors' channels"
    if "*" in src:
        return "a rate-product term (centripetal acceleration of an undeclared offset, or gyro cross-coupling)"
    if src.startswith("cube"):
        return "a cubic sensitivity nonlinearity"
    if ch.startswith("omega") and src.startswith("f_"):
        return "gyro g-sensitivity: linear acceleration leaks into the rate channel"
    if ch.startswith("omega") and src.startswith("omega"):
        return "cross-axis sensitivity / misalignment of the gyro"
    if ch.startswith("f") and src.startswith("alpha"):
        return "tangential acceleration of an undeclared lever arm"
    if ch.startswith("f") and src.startswith("f"):
        return "cross-axis sensitivity / misalignment of the accelerometer"
    return None


def _effect_param_names(layer, effect_names):
    cands = {c.name: c for c in candidates_for(layer)}
    out = []
    for n in effect_names:
        c = cands.get(n) or next(cc for cc in cands.values() if public_name(cc) == n)
        out += [p.name for p in c.params]
    return out


def discover(train, test, current, chosen: list, metric_fn=None, target_nrmse: float | None = None,
             target_unc: float = 0.0, method: str = "output_error", min_drop: float = 0.10,
             min_daic: float = 10.0, progress=None, baseline=None) -> dict:
    """Search the library from the list selection ``current`` and, when the list selected
    something and ``baseline`` is given, also from the baseline (a list effect that only
    resembles the truth can leave a residual the library cannot undo); the start whose
    final model has the lower test nrmse wins (a tie within ``PRUNE_TOL``: the one with
    fewer effects and terms). See :func:`_discover_from` for the returned dict."""
    t0 = time.perf_counter()
    log = progress or (lambda s: None)
    runs = [_discover_from(train, test, current, chosen, target_nrmse, target_unc, method, min_drop,
                           min_daic, log)]
    runs[0]["start"] = "list selection"
    # the baseline start only when the list start kept a list effect beside new terms (a
    # possible mixture of a mimic and its correction), or found nothing while the error
    # stays above the noise floor (when one is given)
    first = runs[0]
    mixture = bool(first["chosen"] and first["terms"])
    stuck = bool(not first["terms"] and first["reached_target"] is False)
    if chosen and baseline is not None and (mixture or stuck):
        log("discovery from the baseline (without the list effects)")
        alt = _discover_from(train, test, baseline, [], target_nrmse, target_unc, method, min_drop,
                             min_daic, log)
        alt["start"] = "baseline"
        # the baseline start must beat the list selection by the list's own rule to replace it
        lt = runs[0]["test"]["nrmse"]
        if alt["terms"] and (alt["test"]["nrmse"] < lt * (1.0 - PRUNE_TOL) or (
                alt["test"]["nrmse"] < lt * (1.0 + PRUNE_TOL)
                and len(alt["terms"]) < len(runs[0]["terms"]) + len(runs[0]["chosen"]))):
            alt["pruned"] = [{"effect": e, "test_nrmse_without": alt["test"]["nrmse"],
                              "relative_change": alt["test"]["nrmse"] / lt - 1.0}
                             for e in chosen] + alt["pruned"]
            runs.insert(0, alt)
    out = runs[0]
    out["alternatives"] = [{"start": r["start"], "terms": [t["term"] for t in r["terms"]], "effects": r["chosen"],
                            "test_nrmse": r["test"]["nrmse"]} for r in runs]
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def _discover_from(train, test, current, chosen, target_nrmse, target_unc, method, min_drop, min_daic,
                   log) -> dict:
    """Search the library for the terms the model ``current`` (FitResult, with the list
    effects ``chosen`` by internal name) lacks; returns a dict:

    ``fit`` (final FitResult), ``chosen`` (list effects kept), ``terms`` (json list
    {term, coefficient, ci95, physics, ...}), ``pruned`` (list effects removed as mimics),
    ``rounds`` (per round: search path, refit test nrmse, accepted), ``test`` (metrics of
    the final model), ``reached_target`` (None without a target), ``elapsed_s``.
    """
    t0 = time.perf_counter()
    layer = train.layer
    cur, cur_test = current, test.metrics(current.params)
    cur_chosen = list(chosen)
    terms_all, rounds, pruned = [], [], []
    for rnd in range(MAX_ROUNDS):
        if layer == "brain":
            exclude = {"stiffness_cubic"} if "stiffness_cubic" in cur_chosen else set()
            if "damping_quadratic" in cur_chosen:
                exclude.add("damping_quadratic")
            exclude |= {t["kind"] for t in terms_all}
            terms, info, reduced = _brain_search(train, cur.params, exclude, method)
            for t in terms + (reduced or []):  # unique keys across rounds
                k = sum(1 for u in terms_all if u["kind"] == t["kind"])
                t["key"] = f"{t['kind']}#{k + int(t['key'].split('#')[1])}"
            free_extra, start_extra = _brain_free_for(terms)
            if reduced:
                fr = _refit(train, cur, *_brain_free_for(reduced))
                te = test.metrics(fr.params)
                if (1.0 - te["nrmse"] / cur_test["nrmse"] >= min_drop and cur.aic - fr.aic >= min_daic):
                    log(f"discovery: one term per kind suffices: {[t['text'] for t in reduced]}")
                    terms, free_extra, start_extra = reduced, None, (fr, te)
        else:
            terms, info = _sensing_search(train, cur.params)
            known = {t["key"] for t in terms_all}
            terms = [t for t in terms if t["key"] not in known]
            free_extra = [("xi:" + t["key"], -_coef_bound(t["start"]), _coef_bound(t["start"])) for t in terms]
            start_extra = {"xi:" + t["key"]: t["start"] for t in terms}
        rec = {"round": rnd + 1, "search": info, "proposed": [t["text"] for t in terms]}
        rounds.append(rec)
        if not terms:
            rec["accepted"] = False
            break
        if free_extra is None:  # already refitted (reduced support)
            fr, te = start_extra
        else:
            fr = _refit(train, cur, free_extra, start_extra)
            te = test.metrics(fr.params)
        drop = 1.0 - te["nrmse"] / cur_test["nrmse"]
        daic = cur.aic - fr.aic
        rec.update({"test_nrmse": te["nrmse"], "test_relative_drop": drop, "delta_aic": daic})
        log(f"discovery round {rnd + 1}: {rec['proposed']} test nrmse {cur_test['nrmse']:.4f} -> "
            f"{te['nrmse']:.4f} ({drop:.1%}), dAIC {daic:.1f}")
        if not (drop >= min_drop and daic >= min_daic):
            rec["accepted"] = False
            break
        rec["accepted"] = True
        cur, cur_test = fr, te
        terms_all += terms
        # prune list effects the discovered terms make redundant (mimics)
        for eff in list(cur_chosen):
            names = _effect_param_names(layer, [eff])
            fr2 = _refit(train, cur, [], {}, drop_params=names)
            te2 = test.metrics(fr2.params)
            rel = te2["nrmse"] / cur_test["nrmse"] - 1.0
            if rel < PRUNE_TOL:
                log(f"  pruned {eff}: test nrmse {cur_test['nrmse']:.4f} -> {te2['nrmse']:.4f} without it")
                pruned.append({"effect": eff, "test_nrmse_without": te2["nrmse"], "relative_change": rel})
                cur_chosen.remove(eff)
                cur, cur_test = fr2, te2
        # drop discovered terms whose removal costs less than PRUNE_TOL (smallest set)
        if len(terms_all) > 1 and layer == "brain":
            for t in list(terms_all):
                names = ["xi:" + t["key"], "sh:" + t["key"]]
                fr2 = _refit(train, cur, [], {}, drop_params=names)
                te2 = test.metrics(fr2.params)
                if te2["nrmse"] / cur_test["nrmse"] - 1.0 < PRUNE_TOL:
                    terms_all.remove(t)
                    cur, cur_test = fr2, te2
    reports = [_term_report(cur, t, layer) for t in terms_all]
    reached = None
    if target_nrmse is not None:
        reached = bool(cur_test["nrmse"] <= target_nrmse + target_unc)
    return {"fit": cur, "chosen": cur_chosen, "terms": reports, "pruned": pruned, "rounds": rounds,
            "test": cur_test, "method": method, "reached_target": reached,
            "target_nrmse": target_nrmse, "elapsed_s": time.perf_counter() - t0}
