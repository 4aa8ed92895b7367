"""Offline skull kinematics of an impact: RTS-smoothed omega and alpha, specific force at the CG.

Same model as :func:`brain_motion_node.core.estimation.smooth_offline` (per axis
``x = [omega, alpha]``, white angular jerk of density ``q`` rad^2/s^5, gyro variance
``R`` rad^2/s^2, prior ``x0 = [z_0, 0]``, ``P0 = diag(1e6, sigma_alpha^2)``), written
for a uniform grid in plain floats: the forward Kalman filter and the
Rauch-Tung-Striebel backward pass::

    forward:  x-_k = F x+_{k-1},  P-_k = F P+_{k-1} F^T + Q
              K = P-_k H^T / (H P-_k H^T + R),  x+_k = x-_k + K (z_k - omega-_k)
    backward: G_k = P+_k F^T (P-_{k+1})^-1,  xs_k = x+_k + G_k (xs_{k+1} - x-_{k+1})

with ``F = [[1, dt], [0, 1]]``, ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``. It agrees
with ``smooth_offline`` to rounding (tests) and is ~50x faster (no filterpy objects per
sample), which matters because ``diagnose`` smooths every impact of every case.
The smoother has no lag, so a causal filter's delay is not mistaken for an effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.estimation import EstimatorConfig

__all__ = ["rts_smooth_uniform", "SkullKinematics", "skull_kinematics"]


def rts_smooth_uniform(z, dt: float, q: float, r: float, alpha0_var: float = 1.0e6):
    """Smoothed ``(omega, alpha)`` of one axis sampled every ``dt`` s.

    Parameters
    ----------
    z : array (N,)
        Gyro samples, rad/s (non-finite = missing: prediction only).
    dt : float
        Sample interval, s.
    q : float
        Jerk spectral density, rad^2/s^5.
    r : float
        Gyro noise variance, rad^2/s^2.
    alpha0_var : float
        Prior variance of alpha, rad^2/s^4.

    Returns
    -------
    omega, alpha : ndarray (N,)
    """
    z = np.asarray(z, dtype=float).tolist()
    n = len(z)
    q11, q12, q22 = q * dt ** 3 / 3.0, q * dt * dt / 2.0, q * dt
    first = next((v for v in z if math.isfinite(v)), 0.0)
    x0, x1 = first, 0.0
    p00, p01, p11 = 1.0e6, 0.0, alpha0_var
    xf0 = [0.0] * n; xf1 = [0.0] * n
    pf = [None] * n
    pp = [None] * n
    xp = [None] * n
    for k in range(n):
        if k > 0:
            x0 = x0 + dt * x1
            n00 = p00 + 2.0 * dt * p01 + dt * dt * p11 + q11
            n01 = p01 + dt * p11 + q12
            n11 = p11 + q22
            p00, p01, p11 = n00, n01, n11
        xp[k] = (x0, x1)
        pp[k] = (p00, p01, p11)
        zk = z[k]
        if math.isfinite(zk):
            s = p00 + r
            k0 = p00 / s
            k1 = p01 / s
            e = zk - x0
            x0 += k0 * e
            x1 += k1 * e
            # (I - K H) P for the optimal gain (symmetric by construction here)
            p00, p01, p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        xf0[k] = x0; xf1[k] = x1
        pf[k] = (p00, p01, p11)
    s0 = xf0[:]; s1 = xf1[:]
    for k in range(n - 2, -1, -1):
        a00, a01, a11 = pf[k]
        b00, b01, b11 = pp[k + 1]
        # C = P+ F^T, G = C (P-)^-1
        c00 = a00 + dt * a01; c01 = a01
        c10 = a01 + dt * a11; c11 = a11
        det = b00 * b11 - b01 * b01
        i00, i01, i11 = b11 / det, -b01 / det, b00 / det
        g00 = c00 * i00 + c01 * i01; g01 = c00 * i01 + c01 * i11
        g10 = c10 * i00 + c11 * i01; g11 = c10 * i01 + c11 * i11
        d0 = s0[k + 1] - xp[k + 1][0]
        d1 = s1[k + 1] - xp[k + 1][1]
        s0[k] = xf0[k] + g00 * d0 + g01 * d1
        s1[k] = xf1[k] + g10 * d0 + g11 * d1
    return np.array(s0), np.array(s1)


@dataclass
class SkullKinematics:
    """Estimated skull kinematics of one impact, head frame, on the impact grid.

    omega (N,3) rad/s, alpha (N,3) rad/s^2, f_cg (N,3) m/s^2: specific force at the head
    CG (gravity and bias NOT removed), ``df_cg`` (N,3) m/s^3: its time derivative
    (central differences).
    """

    omega: np.ndarray
    alpha: np.ndarray
    f_cg: np.ndarray
    df_cg: np.ndarray


def skull_kinematics(impact, config: EstimatorConfig | None = None) -> SkullKinematics:
    """Smoothed skull kinematics of an :class:`~.dataset.Impact` (the sensing baseline).

    ``omega_head = R gyro`` smoothed per axis (:func:`rts_smooth_uniform`, density
    ``config.smoother_jerk_psd_rad2_s5``, variance ``config.gyro_noise_rad_s**2``);
    ``f_cg = R f_s - alpha x r - omega x (omega x r)`` with the declared placement
    ``R = config.sensor_to_head_rotation``, ``r = config.lever_arm_m``; then the impact's
    ``sensing_correction`` if it has one (:func:`.sensing_correction.apply_to_kinematics`).
    """
    c = config if config is not None else EstimatorConfig()
    rot = np.asarray(c.sensor_to_head_rotation, dtype=float)
    r = np.asarray(c.lever_arm_m, dtype=float)
    g = impact.gyro @ rot.T
    omega = np.empty_like(g)
    alpha = np.empty_like(g)
    for ax in range(3):
        omega[:, ax], alpha[:, ax] = rts_smooth_uniform(
            g[:, ax], impact.dt_s, c.smoother_jerk_psd_rad2_s5, c.gyro_noise_rad_s ** 2,
            c.initial_alpha_std_rad_s2 ** 2)
    f = impact.accel @ rot.T
    f = f - np.cross(alpha, r) - np.cross(omega, np.cross(omega, r))
    df = np.gradient(f, impact.dt_s, axis=0)
    sk = SkullKinematics(omega, alpha, f, df)
    corr = getattr(impact, "sensing_correction", None)
    if corr:
        from .sensing_correction import apply_to_kinematics
        sk = apply_to_kinematics(sk, impact.dt_s, corr)
    return sk
