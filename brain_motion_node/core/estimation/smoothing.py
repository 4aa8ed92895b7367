"""Offline RTS smoothing of the skull kinematics (the identification tools' input)."""

from __future__ import annotations

import math
from typing import Optional
import numpy as np
from .config import EstimatorConfig


def smooth_offline(
    t_s,
    gyro_head,
    config: Optional[EstimatorConfig] = None,
    gyro_var=None,
    return_variance: bool = False,
):
    """Offline (non-causal) skull angular state by Kalman filter + RTS smoother.

    Same model as :class:`SkullKinematicsFilter` (per axis [omega, alpha],
    white angular jerk of density ``config.smoother_jerk_psd_rad2_s5``), run forward with
    ``filterpy.kalman.KalmanFilter.batch_filter`` and backward with
    ``filterpy.kalman.rts_smoother``. The smoother has no lag.

    Parameters
    ----------
    t_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyro_head : array_like, shape (N, 3)
        Angular velocity, head frame, rad/s. Non-finite entries are missing.
    config : EstimatorConfig or None
    gyro_var : None, float, shape (3,) or shape (N, 3)
        Measurement variance, rad^2/s^2; None -> ``config.gyro_noise_rad_s**2``.
    return_variance : bool
        Also return the smoothed variances.

    Returns
    -------
    omega : ndarray, shape (N, 3)
        Smoothed angular velocity, rad/s.
    alpha : ndarray, shape (N, 3)
        Smoothed angular acceleration, rad/s^2.
    omega_var, alpha_var : ndarray, shape (N, 3)
        Only if ``return_variance``.

    Notes
    -----
    filterpy's ``batch_filter`` (predict then update) applies ``Fs[k]`` for the
    step *into* sample k, while ``rts_smoother`` applies ``Fs[k]`` for the step
    *out of* sample k, so the smoother gets the lists shifted by one.
    """
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother

    c = config if config is not None else EstimatorConfig()
    t = np.asarray(t_s, dtype=float)
    z = np.asarray(gyro_head, dtype=float)
    n = t.shape[0]
    if z.shape != (n, 3):
        raise ValueError(f"gyro_head must have shape ({n}, 3), got {z.shape}")
    if n < 2 or not np.all(np.diff(t) > 0.0):
        raise ValueError("t_s must hold >= 2 strictly increasing times")
    if gyro_var is None:
        rv = np.full((n, 3), c.gyro_noise_rad_s**2)
    else:
        rv = np.broadcast_to(np.asarray(gyro_var, dtype=float), (n, 3))
    dts = np.diff(t)
    Fs = [np.eye(2)] + [np.array([[1.0, d], [0.0, 1.0]]) for d in dts]
    Qs = [np.zeros((2, 2))] + [
        Q_continuous_white_noise(dim=2, dt=float(d), spectral_density=c.smoother_jerk_psd_rad2_s5)
        for d in dts
    ]
    Fs_rts = Fs[1:] + [np.eye(2)]
    Qs_rts = Qs[1:] + [np.zeros((2, 2))]
    omega = np.empty((n, 3))
    alpha = np.empty((n, 3))
    omega_var = np.empty((n, 3))
    alpha_var = np.empty((n, 3))
    H = np.array([[1.0, 0.0]])
    for ax in range(3):
        zs = [np.array([v]) if math.isfinite(v) else None for v in z[:, ax]]
        first = next((k for k, v in enumerate(zs) if v is not None), None)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = H
        kf.x = np.array([z[first, ax] if first is not None else 0.0, 0.0])
        # vague omega prior: the first measurement sets it
        kf.P = np.diag([1.0e6, c.initial_alpha_std_rad_s2**2])
        Rs = [np.array([[float(r)]]) for r in rv[:, ax]]
        xs, ps, _, _ = kf.batch_filter(zs, Fs=Fs, Qs=Qs, Hs=[H] * n, Rs=Rs)
        xs_s, ps_s, _, _ = rts_smoother(xs, ps, Fs_rts, Qs_rts)
        omega[:, ax] = xs_s[:, 0]
        alpha[:, ax] = xs_s[:, 1]
        omega_var[:, ax] = ps_s[:, 0, 0]
        alpha_var[:, ax] = ps_s[:, 1, 1]
    if return_variance:
        return omega, alpha, omega_var, alpha_var
    return omega, alpha
