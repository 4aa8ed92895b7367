"""Brain layer: the constrained 1-DOF brain model and its candidate effects, batched.

Inputs of an impact (head frame, on the impact grid): the smoothed skull sagittal
angular velocity ``w = theta_s'`` [rad/s] and acceleration ``a = theta_s''``
[rad/s^2], and the specific force at the CG ``f_x, f_z`` [m/s^2] minus its pre-impact
mean (``df_x, df_z``): the model is linearised about the pre-impact equilibrium
(gravity included) and ``theta_b`` is measured relative to it.

Baseline (the constrained model of Laksari et al. 2015 linearised about rest, see
:mod:`brain_motion_node.model.params`)::

    I_cor theta'' + c theta' + k theta = b_theta a + b_fx df_x + b_fz df_z

with ``k, c, d_x, d_z`` free (``m, I, alpha, beta`` from the prior parameter set; the
data fix only ``k / I_cor``, ``c / I_cor`` and the input gains). Candidate effects add

- ``stiffness_cubic``:   ``+ k3 theta^3`` on the left [k3: N m/rad^3]
- ``damping_quadratic``: ``+ c2 |theta'| theta'`` on the left [c2: N m s^2/rad^2]
- ``second_mode``:       output ``+ theta_2``, ``theta_2'' + 2 zeta2 w2 theta_2' + w2^2 theta_2 = g2 a``
                         [g2: -, f2 = w2 / 2 pi: Hz, zeta2: -]
- ``input_delay``:       output ``theta(t - tau)`` (measurement lags the IMU by tau) [s]
- ``gravity_preload``:   output ``+ theta0``: a constant moment ``M0 = k theta0`` loads the
                         spring and is absent from the measurement's zero [rad]

Linear pieces run through exact FOH ``lfilter`` sections (:mod:`.lti`); with ``k3`` or
``c2`` non-zero the model is stepped with the same exact FOH step and the nonlinear
moment as an input, predictor-corrector (trapezoidal in the nonlinear term, second
order), vectorised over parameter sets and impacts. ``model="nonlinear"`` (the default, the
baseline) integrates the full equation of motion of
:mod:`brain_motion_node.model.dynamics`; ``model="linear"`` is its linearisation, used
only to report how much the nonlinearity matters.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core import kernels
from ..model import BrainParams
from ..model.dynamics import theta_b_ddot
from .kinematics import skull_kinematics
from .lti import discrete_step_floats, filter_section
from .terms import BrainMoment, brain_terms_in

__all__ = ["BrainData", "prepare_brain", "predict_brain", "BASE_PARAMS", "EFFECT_DEFAULTS",
           "with_params", "PRE_IMPACT_S", "shift"]

#: Free parameters of the baseline.
BASE_PARAMS = ("k", "c", "d_x", "d_z")
#: Effect parameters and the value that means "effect absent".
EFFECT_DEFAULTS = {"k3": 0.0, "c2": 0.0, "g2": 0.0, "f2_hz": 30.0, "zeta2": 0.2,
                   "tau_s": 0.0, "theta0_rad": 0.0}
#: Length of the pre-impact window whose mean specific force is the equilibrium load, s.
PRE_IMPACT_S = 0.003


@dataclass
class BrainData:
    """The impacts of one grid interval, padded to a common length N.

    w, a, df_x, df_z, f_x, f_z : (M, N) inputs (see module doc); meas : (M, N) measured
    theta_b [rad], NaN where not measured or padded; dt_s; names; n (M,) lengths.
    """

    dt_s: float
    names: list
    n: np.ndarray
    w: np.ndarray
    a: np.ndarray
    df_x: np.ndarray
    df_z: np.ndarray
    f_x: np.ndarray
    f_z: np.ndarray
    meas: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.meas)


def prepare_brain(impacts, config=None) -> list[BrainData]:
    """Smoothed inputs and measurements of brain-layer impacts, grouped by grid interval."""
    groups: dict[int, list] = {}
    for imp in impacts:
        groups.setdefault(int(round(imp.dt_s * 1e9)), []).append(imp)
    out = []
    for _key, imps in sorted(groups.items()):
        dt = imps[0].dt_s
        N = max(i.n for i in imps)
        M = len(imps)
        arr = {k: np.zeros((M, N)) for k in ("w", "a", "df_x", "df_z", "f_x", "f_z")}
        meas = np.full((M, N), np.nan)
        for j, imp in enumerate(imps):
            sk = skull_kinematics(imp, config)
            n = imp.n
            npre = max(1, min(int(round(PRE_IMPACT_S / dt)), n // 5))
            arr["w"][j, :n] = sk.omega[:, 1]
            arr["a"][j, :n] = sk.alpha[:, 1]
            arr["f_x"][j, :n] = sk.f_cg[:, 0]
            arr["f_z"][j, :n] = sk.f_cg[:, 2]
            arr["df_x"][j, :n] = sk.f_cg[:, 0] - sk.f_cg[:npre, 0].mean()
            arr["df_z"][j, :n] = sk.f_cg[:, 2] - sk.f_cg[:npre, 2].mean()
            meas[j, :n] = imp.brain
        out.append(BrainData(dt, [i.name for i in imps], np.array([i.n for i in imps]), **arr,
                             meas=meas))
    return out


def with_params(prior: BrainParams, values: dict) -> BrainParams:
    """``prior`` with the base parameters in ``values`` replaced."""
    return dataclasses.replace(prior, **{k: float(values[k]) for k in BASE_PARAMS if k in values})



def _accel_full(th, om, w, a, fx, fz, P, em=None):
    """Vectorised theta_b'' of the nonlinear constrained model plus the candidate moments.

    :func:`brain_motion_node.model.dynamics.theta_b_ddot` rewritten with
    ``u = d_x sin - d_z cos``, ``v = d_x cos + d_z sin`` (so ``J = (alpha + u, beta + v)``,
    ``J' = (v, -u)``, ``rho = (alpha theta - v, beta theta + u)``)::

        J . J'        = alpha v - beta u                     = -B
        J_x rho_z - J_z rho_x = A + theta B + d^2,           A = alpha u + beta v, B = beta u - alpha v
        J . rho       = theta (alpha^2 + beta^2 + A) + B
        M = I + m |J|^2

    Arguments broadcast; ``P`` holds (S, 1) arrays (and ``d2 = d_x^2 + d_z^2``,
    ``ab2 = alpha^2 + beta^2``).
    """
    sn = np.sin(th)
    co = np.cos(th)
    al, be = P["alpha"], P["beta"]
    u = P["d_x"] * sn - P["d_z"] * co
    v = P["d_x"] * co + P["d_z"] * sn
    jx = al + u
    jz = be + v
    A = al * u + be * v
    B = be * u - al * v
    br = (a * (A + th * B + P["d2"]) - B * om * om - w * w * (th * (P["ab2"] + A) + B)
          + jx * fx + jz * fz)
    rhs = -P["k"] * th - P["c"] * om - P["I"] * a - P["m"] * br
    if P["has_nl"]:
        rhs = rhs - P["k3"] * th * th * th - P["c2"] * np.abs(om) * om
    if em is not None:
        rhs = rhs - em  # library terms of discovery (:mod:`.terms`)
    return rhs / (P["I"] + P["m"] * (jx * jx + jz * jz))


def _nonlinear_full(data, P, a0, a1, v, th_eq, extra=None):
    """theta_b - theta_eq (S, M, N) of the nonlinear model plus candidate moments.

    The exact FOH step of the linearised model (``a0, a1``, input ``v``, all (S, 1) /
    (S, M, N)) carries the state; the remainder ``F(theta, theta', inputs) - (-a0 phi
    - a1 phi' + v)`` of the full equation of motion enters as an extra FOH input,
    evaluated by predictor-corrector (trapezoidal, PEC, second order; the remainder is a
    few per cent of the linear terms at these amplitudes).
    """
    S = v.shape[0]
    M, N = data.a.shape
    coef = [discrete_step_floats(a0[s, 0], a1[s, 0], data.dt_s) for s in range(S)]
    if extra is None and kernels.COMPILED:
        return _nonlinear_compiled(data, P, a0, a1, v, th_eq, coef)
    e11, e12, e21, e22 = (np.array([c[0][i] for c in coef])[:, None] for i in range(4))
    b00, b01 = (np.array([c[1][i] for c in coef])[:, None] for i in range(2))
    b10, b11 = (np.array([c[2][i] for c in coef])[:, None] for i in range(2))
    w, a, fx, fz = data.w.T, data.a.T, data.f_x.T, data.f_z.T  # (N, M)
    vT = np.moveaxis(v, 2, 0)  # (N, S, M)
    phi = np.zeros((S, M))
    om = np.zeros((S, M))

    def remainder(i, phi, om):
        em = extra(i, phi, om) if extra is not None else None
        full = _accel_full(th_eq + phi, om, w[i], a[i], fx[i], fz[i], P, em)
        return full - (-a0 * phi - a1 * om + vT[i])

    out = np.zeros((S, M, N))
    r0 = remainder(0, phi, om)
    for i in range(1, N):
        u0 = vT[i - 1] + r0
        base_p = e11 * phi + e12 * om + b00 * u0
        base_o = e21 * phi + e22 * om + b01 * u0
        v1 = vT[i]
        p_phi = base_p + b10 * (v1 + r0)
        p_om = base_o + b11 * (v1 + r0)
        r1 = remainder(i, p_phi, p_om)
        phi = base_p + b10 * (v1 + r1)
        om = base_o + b11 * (v1 + r1)
        # PEC: the remainder at the predicted end state starts the next step (the
        # corrected state differs by O(h^3); saves a third of the evaluations)
        r0 = r1
        out[:, :, i] = phi
    return out


def _nonlinear_compiled(data, P, a0, a1, v, th_eq, coef):
    """:func:`_nonlinear_full` without library terms in one compiled call
    (``kernels.brain_pec_run``: the same steps per impact and parameter set; one predict
    of 8 sets x 30 impacts 6.4x faster than the numpy loop over steps, whose (S, M) arrays
    are too small for numpy to pay: ``bench/bench_identification.py``)."""
    S = v.shape[0]
    M, N = data.a.shape
    par = np.empty((S, 16))
    for s, (ad, b0, b1) in enumerate(coef):
        par[s, 0:4] = ad
        par[s, 4:6] = b0
        par[s, 6:8] = b1
    par[:, 8] = a0[:, 0]
    par[:, 9] = a1[:, 0]
    for col, key in enumerate(("k", "c", "d_x", "d_z", "k3", "c2"), start=10):
        par[:, col] = np.broadcast_to(P[key], (S, 1))[:, 0]
    out = np.empty((S, M, N))
    c = np.ascontiguousarray
    kernels.brain_pec_run(out, c(v, dtype=float), c(data.w, dtype=float), c(data.a, dtype=float),
                          c(data.f_x, dtype=float), c(data.f_z, dtype=float),
                          np.array(np.broadcast_to(th_eq, (S, M)), dtype=float), par, float(P["m"]),
                          float(P["I"]), float(P["alpha"]), float(P["beta"]), bool(P["has_nl"]))
    return out


def _equilibria(data, P, npre):
    """theta_eq (S, M): rest of the nonlinear model under the pre-impact mean load."""
    fx0 = np.array([data.f_x[j, :npre[j]].mean() for j in range(data.a.shape[0])])[None]
    fz0 = np.array([data.f_z[j, :npre[j]].mean() for j in range(data.a.shape[0])])[None]
    th = np.zeros(np.broadcast_shapes(P["k"].shape, fx0.shape))
    for _ in range(8):
        g = _accel_full(th, 0.0, 0.0, 0.0, fx0, fz0, P)
        d = (_accel_full(th + 1e-7, 0.0, 0.0, 0.0, fx0, fz0, P) - g) / 1e-7
        th = th - g / d
    return th


def predict_brain(data: BrainData, prior: BrainParams, param_sets: list[dict],
                  model: str = "nonlinear") -> np.ndarray:
    """Predicted theta_b [rad], shape (S, M, N), for S parameter dicts.

    ``model``: "nonlinear" (the constrained model, the baseline) or "linear" (its
    linearisation about the pre-impact equilibrium, exact FOH lfilter; k3, c2 stepped).

    Each dict holds any of :data:`BASE_PARAMS` (default: the prior's) and of
    :data:`EFFECT_DEFAULTS` (default: effect absent).
    """
    S = len(param_sets)
    M, N = data.a.shape
    dt = data.dt_s
    cols = {}
    for key in ("k", "c", "d_x", "d_z"):
        cols[key] = np.array([float(p.get(key, getattr(prior, key))) for p in param_sets])
    for key, d in EFFECT_DEFAULTS.items():
        cols[key] = np.array([float(p.get(key, d)) for p in param_sets])
    m, I, al, be = prior.m, prior.I, prior.alpha, prior.beta
    dx, dz = cols["d_x"], cols["d_z"]
    Icor = I + m * ((al - dz) ** 2 + (be + dx) ** 2)
    bth = -(I + m * (dx ** 2 + dz ** 2 - al * dz + be * dx)) / Icor
    bfx = -m * (al - dz) / Icor
    bfz = -m * (be + dx) / Icor
    v = (bth[:, None, None] * data.a[None] + bfx[:, None, None] * data.df_x[None]
         + bfz[:, None, None] * data.df_z[None])
    a0 = cols["k"] / Icor
    a1 = cols["c"] / Icor
    theta = np.empty((S, M, N))
    if model == "nonlinear":
        P = {key: cols[key][:, None] for key in ("k", "c", "d_x", "d_z", "k3", "c2")}
        P.update({"m": m, "I": I, "alpha": al, "beta": be, "d2": P["d_x"] ** 2 + P["d_z"] ** 2,
                  "ab2": al * al + be * be,
                  "has_nl": bool(np.any(cols["k3"] != 0.0) or np.any(cols["c2"] != 0.0))})
        npre = [max(1, min(int(round(PRE_IMPACT_S / dt)), int(n) // 5)) for n in data.n]
        th_eq = _equilibria(data, P, npre)
        extra = None
        keys = brain_terms_in(param_sets[0])
        if keys:
            # discovered library terms (:mod:`.terms`); every set carries the same keys
            tcols = {n: np.array([float(p[n]) for p in param_sets])
                     for key in keys for n in ("xi:" + key, "sh:" + key) if n in param_sets[0]}
            extra = BrainMoment(data, keys, tcols, S)
        theta[:] = _nonlinear_full(data, P, a0[:, None], a1[:, None], v, th_eq, extra)
    for s in range(S):
        if model == "nonlinear":
            pass
        elif cols["k3"][s] == 0.0 and cols["c2"][s] == 0.0:
            theta[s] = filter_section(v[s], a0[s], a1[s], dt)
        else:
            theta[s] = _nonlinear(v[s], a0[s], a1[s], dt, cols["k3"][s] / Icor[s],
                                  cols["c2"][s] / Icor[s])
        if cols["g2"][s] != 0.0:
            w2 = 2.0 * math.pi * cols["f2_hz"][s]
            theta[s] += filter_section(cols["g2"][s] * data.a, w2 * w2, 2.0 * cols["zeta2"][s] * w2, dt)
        if cols["tau_s"][s] != 0.0:
            theta[s] = shift(theta[s], cols["tau_s"][s], dt)
        theta[s] += cols["theta0_rad"][s]
    return theta


def shift(y: np.ndarray, tau_s: float, dt: float) -> np.ndarray:
    """``y(t - tau)`` along the last axis by linear interpolation; ``y`` is 0 before the
    first sample (rest) and held after the last. ``tau_s`` may be negative."""
    if tau_s == 0.0:
        return y
    N = y.shape[-1]
    x = np.arange(N) - tau_s / dt
    i0 = np.floor(x).astype(int)
    fr = x - i0
    ext = np.concatenate([np.zeros(y.shape[:-1] + (1,)), y], axis=-1)  # ext[j+1] = y[j], ext[0] = 0
    lo = np.clip(i0 + 1, 0, N)
    hi = np.clip(i0 + 2, 0, N)
    out = ext[..., lo] * (1.0 - fr) + ext[..., hi] * fr
    out[..., x >= N - 1] = y[..., -1:]
    return out


def _nonlinear(v, a0, a1, dt, g3, g2):
    """theta (M, N) of ``theta'' + a1 theta' + a0 theta + g3 theta^3 + g2 |theta'| theta' = v``.

    Exact FOH step of the linear part, the nonlinear term as an FOH input evaluated by
    predictor-corrector (error O(dt^3) per step in the nonlinear term).
    """
    Ad, B0, B1 = discrete_step_floats(a0, a1, dt)
    e11, e12, e21, e22 = Ad
    b00, b01 = B0
    b10, b11 = B1
    M, N = v.shape
    th = np.zeros(M)
    om = np.zeros(M)
    nl = np.zeros(M)
    out = np.zeros((M, N))
    vT = np.ascontiguousarray(v.T)
    for i in range(1, N):
        u0 = vT[i - 1] - nl
        v1 = vT[i]
        base_th = e11 * th + e12 * om + b00 * u0
        base_om = e21 * th + e22 * om + b01 * u0
        p_th = base_th + b10 * (v1 - nl)
        p_om = base_om + b11 * (v1 - nl)
        nl_p = g3 * p_th * p_th * p_th + g2 * np.abs(p_om) * p_om
        th = base_th + b10 * (v1 - nl_p)
        om = base_om + b11 * (v1 - nl_p)
        nl = g3 * th * th * th + g2 * np.abs(om) * om
        out[:, i] = th
    return out


def _equilibrium(p: BrainParams, f_x: float, f_z: float) -> float:
    """Static theta_b [rad] of the nonlinear model under a constant specific force."""
    th = 0.0
    for _ in range(30):
        r = theta_b_ddot(p, th, 0.0, 0.0, 0.0, f_x, f_z)
        h = 1e-6
        d = (theta_b_ddot(p, th + h, 0.0, 0.0, 0.0, f_x, f_z) - r) / h
        step = r / d
        th -= step
        if abs(step) < 1e-14:
            break
    return th
