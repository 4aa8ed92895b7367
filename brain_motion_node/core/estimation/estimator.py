"""The per-sample skull kinematics estimator: filter, saturation, CG transfer of the specific
force, gravity baseline.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence
import numpy as np
from ..saturation import ClipTracker
from .config import COUNTER_REASONS, EstimatorConfig, GYRO_IMPLAUSIBLE_RAD_S, _identity3
from .kalman import SkullKinematicsFilter


class SkullState(NamedTuple):
    """Skull kinematics at one sample (plain floats, head frame, SI).

    Attributes
    ----------
    omega_rad_s : 3 floats
        Estimated angular velocity, rad/s.
    alpha_rad_s2 : 3 floats
        Estimated angular acceleration, rad/s^2.
    omega_var : 3 floats
        Variance of omega, rad^2/s^2.
    alpha_var : 3 floats
        Variance of alpha, rad^2/s^4.
    specific_force_cg_m_s2 : 3 floats
        Specific force (what an accelerometer would read) at the head CG, m/s^2.
    linear_acceleration_cg_m_s2 : 3 floats
        Specific force at the CG minus the baseline (gravity and bias), m/s^2.
    gyro_used : 3 bools
        Per head axis: the gyro measurement was used (not saturated/non-finite).
    accel_saturated : bool
        At least one accelerometer channel was saturated or non-finite.
    baseline_ready : bool
        The gravity/bias baseline has been accepted.
    """

    omega_rad_s: tuple
    alpha_rad_s2: tuple
    omega_var: tuple
    alpha_var: tuple
    specific_force_cg_m_s2: tuple
    linear_acceleration_cg_m_s2: tuple
    gyro_used: tuple
    accel_saturated: bool
    baseline_ready: bool


class SkullKinematicsEstimator:
    """Per-sample skull kinematics: sensor frame IMU sample -> :class:`SkullState`.

    Per sample: saturation / non-finite detection per sensor channel (counted),
    rotation to the head frame, the Kalman filter on the gyro, then the
    specific force at the head CG (lever-arm compensation with the estimated
    omega and alpha) and gravity/bias removal from a quiet pre-impact baseline.

    Parameters
    ----------
    config : EstimatorConfig

    Attributes
    ----------
    counters : dict
        reason -> count, keys :data:`COUNTER_REASONS`.
    filter : SkullKinematicsFilter
    """

    def __init__(self, config: Optional[EstimatorConfig] = None):
        self.config = config if config is not None else EstimatorConfig()
        c = self.config
        self.filter = SkullKinematicsFilter(
            jerk_psd_rad2_s5=c.jerk_psd_rad2_s5,
            gyro_var_default=c.gyro_noise_rad_s**2,
            initial_alpha_var=c.initial_alpha_std_rad_s2**2,
            max_gap_s=c.max_gap_s,
            variance_floor=c.variance_floor,
            cache_size=c.dt_cache_size,
        )
        self._rot = c.sensor_to_head_rotation
        self._rot2 = tuple(tuple(v * v for v in row) for row in self._rot)
        # head axis j depends on the sensor channels with a non-zero R[j][i]
        self._deps = tuple(
            tuple(i for i in range(3) if abs(self._rot[j][i]) > 1e-12) for j in range(3)
        )
        self._r = c.lever_arm_m
        self._r_zero = all(v == 0.0 for v in self._r)
        # sensor axes = head axes: the rotations below are skipped (1 x + 0 y + 0 z = x)
        self._rot_identity = self._rot == _identity3()
        fs = float(c.gyro_full_scale_rad_s)
        # 0 = not declared: no finite value is at full scale (NaN still fails the test)
        self._gyro_sat = min(c.saturation_fraction * fs if fs > 0.0 else math.inf,
                             GYRO_IMPLAUSIBLE_RAD_S)
        self._gyro_above = (1.0 + c.gyro_full_scale_tolerance) * fs if fs > 0.0 else math.inf
        self.clips = ClipTracker() if fs > 0.0 else None
        """Clipped spans and their reconstruction (None without a declared full scale)."""
        self._accel_sat = c.saturation_fraction * c.accel_full_scale_m_s2
        self.counters = {k: 0 for k in COUNTER_REASONS}
        self.reset()

    def reset(self, clear_counters: bool = False) -> None:
        """Restart the filter and the baseline (counters kept unless asked)."""
        self.filter.reset()
        self._last_accel = (0.0, 0.0, 0.0)
        self._missing = None
        self.gyro_head = (0.0, 0.0, 0.0)
        self._accel_flag = False
        self._baseline_ready = False
        self._baseline = (0.0, 0.0, 0.0)
        self._gyro_bias = (0.0, 0.0, 0.0)
        self._restart_baseline()
        self._t = 0.0  # time since the reset (s), for the clip tracker
        if self.clips is not None:
            self.clips.finish()   # a clip open at a reset ends here (bounds only)
            self.clips.reset()
        if clear_counters:
            self.counters = {k: 0 for k in COUNTER_REASONS}

    def _restart_baseline(self):
        self._bl_n = 0
        self._bl_t = 0.0
        self._bl_sum = [0.0, 0.0, 0.0]
        self._bl_sq = [0.0, 0.0, 0.0]
        self._bl_gsum = [0.0, 0.0, 0.0]
        self._bl_gmax = 0.0

    @property
    def baseline_m_s2(self) -> tuple:
        """Accepted (or running, if not yet accepted) baseline specific force at the CG, m/s^2."""
        return self._baseline

    @property
    def baseline_ready(self) -> bool:
        return self._baseline_ready

    def step(
        self,
        dt_s: float,
        gyro_sensor: Sequence[float],
        accel_sensor: Sequence[float],
        gyro_cov_diag: Optional[Sequence[float]] = None,
        accel_cov_diag: Optional[Sequence[float]] = None,
    ) -> SkullState:
        """Process one IMU sample.

        Parameters
        ----------
        dt_s : float
            Time since the previous sample, s (> 0, finite; first sample: any).
        gyro_sensor : 3 floats
            Angular velocity in the sensor frame, rad/s.
        accel_sensor : 3 floats
            Specific force in the sensor frame, m/s^2.
        gyro_cov_diag : 3 floats or None
            Diagonal of the message's angular velocity covariance (sensor
            frame), rad^2/s^2. None, all zeros (ROS "unknown") or a first
            entry of -1 (ROS "no estimate") -> ``config.gyro_noise_rad_s``;
            any other entry <= 0 or non-finite -> the same, counted as
            ``bad_covariance``.
        accel_cov_diag : 3 floats or None
            Accepted for interface symmetry; the CG transfer does not weight it.

        Returns
        -------
        SkullState
        """
        (ox, oy, oz, ax, ay, az, _avy, fx, fy, fz, lx, ly, lz, ready) = self.step_values(
            dt_s, gyro_sensor, accel_sensor, gyro_cov_diag)
        p = self.filter._p
        missing = self._missing
        return SkullState(
            (ox, oy, oz),
            (ax, ay, az),
            (p[0], p[1], p[2]),
            (p[6], p[7], p[8]),
            (fx, fy, fz),
            (lx, ly, lz),
            (True, True, True) if missing is None else tuple(not m for m in missing),
            self._accel_flag,
            ready,
        )

    def step_values(self, dt_s, gyro_sensor, accel_sensor, gyro_cov_diag=None) -> tuple:
        """:meth:`step` without building a :class:`SkullState` (the pipeline's hot path).

        Returns the flat tuple ``(omega x, y, z, alpha x, y, z, alpha variance y,
        specific force at the CG x, y, z, linear acceleration at the CG x, y, z,
        baseline_ready)``; the other SkullState fields are those of :meth:`step`.
        """
        rot = self._rot
        counters = self.counters
        gsat = self._gyro_sat
        # float() of a float is the float itself: skip the call for the usual input
        g0 = gyro_sensor[0]
        g1 = gyro_sensor[1]
        g2 = gyro_sensor[2]
        if type(g0) is not float or type(g1) is not float or type(g2) is not float:
            g0, g1, g2 = float(g0), float(g1), float(g2)
        missing = None
        clipped = None
        if not (-gsat < g0 < gsat and -gsat < g1 < gsat and -gsat < g2 < gsat):
            # a non-finite, clipped or beyond-full-scale channel (NaN fails every comparison)
            g = [g0, g1, g2]
            bad = [False, False, False]
            clip = [False, False, False]
            nonfinite = False
            saturated = False
            above = False
            implausible = False
            gab = self._gyro_above
            lim = GYRO_IMPLAUSIBLE_RAD_S
            for i in range(3):
                v = g[i]
                if not math.isfinite(v):
                    nonfinite = True
                    bad[i] = True
                    g[i] = 0.0
                elif -gsat < v < gsat:
                    pass
                elif v >= lim or v <= -lim:
                    implausible = True
                    bad[i] = True
                    g[i] = 0.0
                elif -gab <= v <= gab:
                    # at full scale: the reading is a measurement (the truth is at least
                    # that), never extrapolated; the lobe is reconstructed by the tracker
                    saturated = True
                    clip[i] = True
                else:
                    above = True  # cannot come from a sensor of that range: data
            if implausible:
                counters["implausible_gyro"] += 1
            if nonfinite:
                counters["nonfinite_gyro"] += 1
            if nonfinite or implausible:
                deps = self._deps
                missing = tuple(any(bad[i] for i in deps[j]) for j in range(3))
            if saturated:
                counters["saturated_gyro"] += 1
                clipped = (clip[0], clip[1], clip[2])
            if above:
                counters["above_full_scale"] += 1
            g0, g1, g2 = g
        self._missing = missing
        clips = self.clips
        if clips is not None:
            self._t += dt_s if dt_s > 0.0 else 0.0
            if clipped is not None or clips.active:
                clips.push(self._t, g0, g1, g2, clipped)
            else:
                clips._hist.append((self._t, g0, g1, g2))  # push()'s fast path, inlined

        gb = self._gyro_bias
        identity = self._rot_identity
        if identity:
            w0 = g0 - gb[0]
            w1 = g1 - gb[1]
            w2 = g2 - gb[2]
        else:
            r0, r1, r2 = rot
            w0 = r0[0] * g0 + r0[1] * g1 + r0[2] * g2 - gb[0]
            w1 = r1[0] * g0 + r1[1] * g1 + r1[2] * g2 - gb[1]
            w2 = r2[0] * g0 + r2[1] * g1 + r2[2] * g2 - gb[2]

        self.gyro_head = (w0, w1, w2)  # the measurement in head axes (offline metrics)
        flt = self.filter
        v0 = v1 = v2 = flt.r_default
        if gyro_cov_diag is not None:
            c0 = gyro_cov_diag[0]
            c1 = gyro_cov_diag[1]
            c2 = gyro_cov_diag[2]
            if type(c0) is not float or type(c1) is not float or type(c2) is not float:
                c0, c1, c2 = float(c0), float(c1), float(c2)
            if c0 > 0.0 and c1 > 0.0 and c2 > 0.0 and math.isfinite(c0 + c1 + c2):
                if identity:
                    v0, v1, v2 = c0, c1, c2
                else:
                    r2_ = self._rot2
                    v0 = r2_[0][0] * c0 + r2_[0][1] * c1 + r2_[0][2] * c2
                    v1 = r2_[1][0] * c0 + r2_[1][1] * c1 + r2_[1][2] * c2
                    v2 = r2_[2][0] * c0 + r2_[2][1] * c1 + r2_[2][2] * c2
            elif not (c0 == -1.0 or (c0 == 0.0 and c1 == 0.0 and c2 == 0.0)):
                # all zeros ("unknown") or -1 ("no estimate") are the ROS conventions: silent
                counters["bad_covariance"] += 1

        resets = flt.n_gap_resets
        flt._step3(dt_s, w0, w1, w2, v0, v1, v2, missing)
        if flt.n_gap_resets != resets:
            counters["gap_reset"] += 1
            if not self._baseline_ready:
                self._restart_baseline()

        # accelerometer: hold the last valid value of a non-finite channel
        asat = self._accel_sat
        a0 = accel_sensor[0]
        a1 = accel_sensor[1]
        a2 = accel_sensor[2]
        if type(a0) is not float or type(a1) is not float or type(a2) is not float:
            a0, a1, a2 = float(a0), float(a1), float(a2)
        if -asat < a0 < asat and -asat < a1 < asat and -asat < a2 < asat:
            self._last_accel = (a0, a1, a2)
            self._accel_flag = False
        else:
            last = list(self._last_accel)
            a_sat = False
            a_nonfinite = False
            for i, v in enumerate((a0, a1, a2)):
                if not math.isfinite(v):
                    a_nonfinite = True
                else:
                    if v >= asat or v <= -asat:
                        a_sat = True
                        # a saturated sensor reads its full scale; a larger number is garbage
                        v = asat if v > 0.0 else -asat
                    last[i] = v
            if a_nonfinite:
                counters["nonfinite_accel"] += 1
            if a_sat:
                counters["saturated_accel"] += 1
            a0, a1, a2 = self._last_accel = tuple(last)
            self._accel_flag = a_sat or a_nonfinite
        if identity:
            f0, f1, f2 = a0, a1, a2
        else:
            f0 = r0[0] * a0 + r0[1] * a1 + r0[2] * a2
            f1 = r1[0] * a0 + r1[1] * a1 + r1[2] * a2
            f2 = r2[0] * a0 + r2[1] * a1 + r2[2] * a2

        ox, oy, oz, ax, ay, az = flt._x
        if self._r_zero:
            # sensor at the CG: nothing to transfer (the terms below are all exactly 0)
            fx, fy, fz = f0, f1, f2
        else:
            rx, ry, rz = self._r
            # omega x r, then omega x (omega x r); alpha x r
            cx = oy * rz - oz * ry
            cy = oz * rx - ox * rz
            cz = ox * ry - oy * rx
            fx = f0 - (ay * rz - az * ry) - (oy * cz - oz * cy)
            fy = f1 - (az * rx - ax * rz) - (oz * cx - ox * cz)
            fz = f2 - (ax * ry - ay * rx) - (ox * cy - oy * cx)

        if not self._baseline_ready:
            self._update_baseline(dt_s, fx, fy, fz, w0, w1, w2)
        b = self._baseline
        return (ox, oy, oz, ax, ay, az, flt._p[7], fx, fy, fz,
                fx - b[0], fy - b[1], fz - b[2], self._baseline_ready)

    def _update_baseline(self, dt_s, fx, fy, fz, w0, w1, w2):
        c = self.config
        n = self._bl_n
        if n > 0:
            self._bl_t += dt_s if math.isfinite(dt_s) else 0.0
        self._bl_n = n = n + 1
        s, sq, gs = self._bl_sum, self._bl_sq, self._bl_gsum
        for i, v in enumerate((fx, fy, fz)):
            s[i] += v
            sq[i] += v * v
        gs[0] += w0
        gs[1] += w1
        gs[2] += w2
        gmax = max(abs(w0), abs(w1), abs(w2))
        if gmax > self._bl_gmax:
            self._bl_gmax = gmax
        self._baseline = (s[0] / n, s[1] / n, s[2] / n)
        if self._bl_t < c.baseline_duration_s:
            return
        std_max = max(math.sqrt(max(sq[i] / n - (s[i] / n) ** 2, 0.0)) for i in range(3))
        if std_max <= c.baseline_quiet_accel_std_m_s2 and self._bl_gmax <= c.baseline_quiet_gyro_rad_s:
            self._baseline_ready = True
            if c.gyro_bias_from_baseline:
                self._gyro_bias = (gs[0] / n, gs[1] / n, gs[2] / n)
        else:
            self.counters["baseline_restart"] += 1
            self._restart_baseline()


def specific_force_at_cg(accel_sensor, omega_head, alpha_head, config: Optional[EstimatorConfig] = None):
    """Offline CG transfer of a whole record (the array form of the per-sample step).

        f_cg = R f_sensor - alpha x r - omega x (omega x r)

    Parameters
    ----------
    accel_sensor : array_like, shape (N, 3)
        Specific force in the sensor frame, m/s^2.
    omega_head, alpha_head : array_like, shape (N, 3)
        Angular velocity (rad/s) and acceleration (rad/s^2) in the head frame,
        e.g. from :func:`smooth_offline`.
    config : EstimatorConfig or None
        ``sensor_to_head_rotation`` R and ``lever_arm_m`` r (sensor w.r.t. CG, m).

    Returns
    -------
    ndarray, shape (N, 3)
        Specific force at the head CG, head frame, m/s^2 (gravity and bias not removed).
    """
    c = config if config is not None else EstimatorConfig()
    rot = np.asarray(c.sensor_to_head_rotation, dtype=float)
    r = np.asarray(c.lever_arm_m, dtype=float)
    f = np.asarray(accel_sensor, dtype=float) @ rot.T
    w = np.asarray(omega_head, dtype=float)
    a = np.asarray(alpha_head, dtype=float)
    return f - np.cross(a, r) - np.cross(w, np.cross(w, r))
