"""The causal Kalman filter of the skull's angular velocity and acceleration (three 2-state
filters, Joseph form).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence
import numpy as np
from ..kernels import kalman_axis_step as _kalman_axis
from ..kernels import kalman_shared_update as _kalman_shared
from .config import white_jerk_q_unit


class SkullKinematicsFilter:
    """Three independent [omega, alpha] Kalman filters (one per head axis).

    Parameters
    ----------
    jerk_psd_rad2_s5 : float
        White angular-jerk spectral density q, rad^2/s^5.
    gyro_var_default : float
        Measurement variance R used when ``step`` gets no variance, rad^2/s^2.
    initial_alpha_var : float
        Prior variance of alpha at (re)start, rad^2/s^4.
    max_gap_s : float
        ``step`` with dt > max_gap_s re-initialises from that sample.
    variance_floor : float
        Lower bound on the diagonal of P.
    cache_size : int
        Bound on the number of cached Q(dt).

    Attributes
    ----------
    omega, alpha : list of 3 floats
        Posterior angular velocity (rad/s) and acceleration (rad/s^2), head axes.
    omega_var, alpha_var : list of 3 floats
        Their posterior variances (rad^2/s^2, rad^2/s^4).
    innovation : list of 3 floats
        z - omega_prior of the last step (0 for an axis without update), rad/s.
    initialized : bool
        False until the first step after construction or ``reset``.
    n_gap_resets : int
        Number of re-initialisations caused by dt > max_gap_s.
    """

    _VAR_CEILING = 1.0e12  # keeps predict-only runs from overflowing

    def __init__(
        self,
        jerk_psd_rad2_s5: float,
        gyro_var_default: float,
        initial_alpha_var: float,
        max_gap_s: float = 0.1,
        variance_floor: float = 1.0e-12,
        cache_size: int = 256,
    ):
        self.q = float(jerk_psd_rad2_s5)
        self.r_default = float(gyro_var_default)
        self.p11_init = float(initial_alpha_var)
        self.max_gap_s = float(max_gap_s)
        self.var_floor = float(variance_floor)
        self.cache_size = int(cache_size)
        self._q_cache: dict = {}
        self._q_last_dt = None
        self._q_last = None
        self._q_unit = white_jerk_q_unit(self.q)
        self.n_gap_resets = 0
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next ``step`` initialises from its measurement."""
        self.initialized = False
        c = self._VAR_CEILING
        p11 = self.p11_init
        # state as flat tuples (one attribute load per step): omega x3, alpha x3 and the
        # covariances p00 x3, p01 x3, p11 x3 (axis order x, y, z)
        self._x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._p = (c, c, c, 0.0, 0.0, 0.0, p11, p11, p11)
        self._innov = (0.0, 0.0, 0.0)

    # read-only views of the state (new lists, as the attributes used to be)
    @property
    def omega(self) -> list:
        return list(self._x[0:3])

    @property
    def alpha(self) -> list:
        return list(self._x[3:6])

    @property
    def omega_var(self) -> list:
        return list(self._p[0:3])

    @property
    def alpha_var(self) -> list:
        return list(self._p[6:9])

    @property
    def innovation(self) -> list:
        return list(self._innov)

    def process_noise(self, dt_s: float) -> tuple:
        """(q00, q01, q11) of Q(dt), rad^2/s^2, rad^2/s^3, rad^2/s^4; cached by dt rounded to 1 ns.

        ``filterpy.common.Q_continuous_white_noise(2, 1.0, q)`` gives the
        coefficients once (at construction); Q(dt) scales them by dt^3, dt^2, dt,
        so a new dt (stamp jitter) costs a few float operations, not a numpy call.
        """
        if dt_s == self._q_last_dt:
            return self._q_last  # the same dt as the last call (the cache is unchanged since)
        key = round(dt_s * 1.0e9)
        entry = self._q_cache.get(key)
        if entry is None:
            entry = self.process_noise_at(dt_s)
            if len(self._q_cache) >= self.cache_size:
                self._q_cache.pop(next(iter(self._q_cache)))  # oldest first
            self._q_cache[key] = entry
        self._q_last_dt = dt_s
        self._q_last = entry
        return entry

    def process_noise_at(self, dt_s: float) -> tuple:
        """(q00, q01, q11) of Q(dt_s) for exactly this dt, without the cache (for other
        users of the filter's model, e.g. the theta variance at a bin centre: an entry they
        left in the cache would be returned for the filter's own dt of the same
        nanosecond, and the numbers would depend on what ran before)."""
        c00, c01, c11 = self._q_unit
        return (c00 * dt_s * dt_s * dt_s, c01 * dt_s * dt_s, c11 * dt_s)

    def step(
        self,
        dt_s: float,
        gyro_head_rad_s: Sequence[float],
        gyro_var: Optional[Sequence[float]] = None,
        missing: Optional[Sequence[bool]] = None,
    ) -> None:
        """Predict over ``dt_s`` and update with one gyro sample.

        Parameters
        ----------
        dt_s : float
            Time since the previous sample, s (> 0). Ignored for the first sample.
        gyro_head_rad_s : 3 floats
            Measured angular velocity, head frame, rad/s.
        gyro_var : 3 floats or None
            Measurement variances, rad^2/s^2; None -> ``gyro_var_default``.
        missing : 3 bools or None
            True for an axis without a usable measurement (saturated,
            non-finite): predict only, the prior is the posterior. A non-finite
            value in ``gyro_head_rad_s`` is treated as missing too.
        """
        if gyro_var is None:
            r0 = r1 = r2 = self.r_default
        else:
            r0, r1, r2 = float(gyro_var[0]), float(gyro_var[1]), float(gyro_var[2])
        self._step3(dt_s, float(gyro_head_rad_s[0]), float(gyro_head_rad_s[1]),
                    float(gyro_head_rad_s[2]), r0, r1, r2, missing)

    def _step3(self, dt_s, z0, z1, z2, r0, r1, r2, missing) -> None:
        """:meth:`step` on plain floats (the hot path; the estimator calls it directly).

        When the three axes have the same covariance and measurement variance and every
        axis has a measurement (the usual case), the covariance recursion, which does not
        depend on the data, is computed once and shared: the same operations on the same
        numbers as per axis, so the result is identical.
        """
        if self.initialized and not dt_s <= self.max_gap_s:
            self.n_gap_resets += 1
            self.reset()
        floor = self.var_floor
        ceil = self._VAR_CEILING
        if not self.initialized:
            zs = (z0, z1, z2)
            rs = (r0, r1, r2)
            w = [0.0, 0.0, 0.0]
            p00 = [0.0, 0.0, 0.0]
            for i in range(3):
                z = zs[i]
                ok = math.isfinite(z) and not (missing is not None and missing[i])
                w[i] = z if ok else 0.0
                p00[i] = max(rs[i], floor) if ok else ceil
            p11 = self.p11_init
            self._x = (w[0], w[1], w[2], 0.0, 0.0, 0.0)
            self._p = (p00[0], p00[1], p00[2], 0.0, 0.0, 0.0, p11, p11, p11)
            self._innov = (0.0, 0.0, 0.0)
            self.initialized = True
            return

        if dt_s == self._q_last_dt:
            q00, q01, q11 = self._q_last  # process_noise's own shortcut, without the call
        else:
            q00, q01, q11 = self.process_noise(dt_s)
        dt = dt_s
        p = self._p
        x = self._x
        p00, p00y, p00z, p01, p01y, p01z, p11, p11y, p11z = p
        if (missing is None and r0 == r1 == r2 and p00 == p00y == p00z and p01 == p01y == p01z
                and p11 == p11y == p11z and math.isfinite(z0 + z1 + z2)):
            # shared covariance: predict, gain, Joseph update, floors (as per axis below)
            self._x, self._p, self._innov = _kalman_shared(
                dt, q00, q01, q11, r0, p00, p01, p11, floor, ceil, x, z0, z1, z2)
            return

        zs = (z0, z1, z2)
        rs = (r0, r1, r2)
        w_, a_ = list(x[0:3]), list(x[3:6])
        p00_, p01_, p11_ = list(p[0:3]), list(p[3:6]), list(p[6:9])
        innovation = [0.0, 0.0, 0.0]
        for i in range(3):
            z = zs[i]
            update = (missing is None or not missing[i]) and math.isfinite(z)
            w_[i], a_[i], p00_[i], p01_[i], p11_[i], innovation[i] = _kalman_axis(
                dt, q00, q01, q11, rs[i], p00_[i], p01_[i], p11_[i], floor, ceil,
                w_[i], a_[i], z if update else 0.0, update)
        self._x = (*w_, *a_)
        self._p = (*p00_, *p01_, *p11_)
        self._innov = tuple(innovation)

    def covariance(self, axis: int) -> np.ndarray:
        """The 2x2 posterior covariance of one axis (for tests and inspection)."""
        p = self._p
        return np.array([[p[axis], p[3 + axis]], [p[3 + axis], p[6 + axis]]])
