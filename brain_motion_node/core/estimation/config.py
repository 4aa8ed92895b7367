"""Configuration of the skull kinematics estimator (noise, full scales, placement, baseline)
and its counters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence
import numpy as np


#: Reasons counted by :class:`SkullKinematicsEstimator` (``counters`` keys).
COUNTER_REASONS = (
    "saturated_gyro",  # samples with >= 1 gyro channel at its declared full scale (clipped)
    "above_full_scale",  # samples with >= 1 gyro channel beyond the declared full scale (data)
    "implausible_gyro",  # samples with >= 1 gyro channel beyond any gyro's range (missing)
    "saturated_accel",  # samples with >= 1 accelerometer channel at or beyond it
    "nonfinite_gyro",  # samples with >= 1 NaN/inf gyro channel (treated as missing)
    "nonfinite_accel",  # samples with >= 1 NaN/inf accel channel (last valid value held)
    "bad_covariance",  # covariance given, not a ROS "unknown" marker, but <= 0 / non-finite: default used
    "gap_reset",  # filter re-initialised because dt exceeded max_gap_s
    "baseline_restart",  # baseline window discarded because the head was not quiet
)


#: |omega| beyond this (rad/s, 5.7e7 deg/s) comes from no gyro: such a channel is treated as
#: missing, so that garbage such as 1e300 cannot overflow the filter and the metrics (a
#: backstop; the pipeline's input validation may reject such samples first)
GYRO_IMPLAUSIBLE_RAD_S = 1.0e6


def _identity3():
    return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def white_jerk_q_unit(q: float) -> tuple:
    """(q00, q01, q11) of the process noise Q(dt = 1 s) of a (rate, acceleration) state
    driven by white jerk of spectral density ``q``: q * (1/3, 1/2, 1), the same numbers as
    ``filterpy.common.Q_continuous_white_noise(dim=2, dt=1.0, spectral_density=q)``
    (tests/test_estimation.py checks it), without importing filterpy (and with it scipy
    and matplotlib: about a second of every command's start-up)."""
    q = float(q)
    return ((1.0 / 3.0) * q, 0.5 * q, q)  # filterpy's order: (dt**3 / 3) * q, rounding included


@dataclass
class EstimatorConfig:
    """Parameters of the skull kinematics estimator (SI units).

    Attributes
    ----------
    gyro_noise_rad_s : float
        Gyro white-noise standard deviation per sample, rad/s, used when the
        message gives no covariance. Default: the pre-impact noise floor of
        the DTS headform gyros decimated to 4 kHz with the added simulated
        sensor noise used in tuning (``scripts/tune_estimator.py``: 0.168 rad/s).
    jerk_psd_rad2_s5 : float
        Process noise of the causal filter: spectral density q of the white
        angular jerk driving each axis, rad^2/s^5. Tuned on measured DTS
        headform impacts (``docs/estimation.md``; same optimum at 1, 2, 4 kHz).
    smoother_jerk_psd_rad2_s5 : float
        The same for :func:`smooth_offline` (the RTS smoother has no lag to
        trade, so its optimum is higher), rad^2/s^5.
    initial_alpha_std_rad_s2 : float
        Prior standard deviation of angular acceleration at (re)start, rad/s^2.
    gyro_full_scale_rad_s : float
        Declared gyro full scale, rad/s; 0 (the default) = not declared: no gyro value is
        treated as clipped. With a full scale, a channel with saturation_fraction * full
        scale <= |value| <= (1 + gyro_full_scale_tolerance) * full scale is at full scale
        (clipped: used as a measurement, and the clipped lobe is reconstructed from its
        flanks for the impact's peaks, ``saturation.py``); a larger |value| cannot come
        from a sensor of that range: counted as ``above_full_scale`` and used as data.
        Why not declared by default: impact gyros of 2000, 4000 and more deg/s are all in
        use, and any default below the real range would treat real readings as clipped
        (docs/estimation.md, "Saturation").
    gyro_full_scale_tolerance : float
        Fraction above the declared full scale still read as "at full scale" (the largest
        code of a sensor converts to its full scale within its sensitivity tolerance).
    accel_full_scale_m_s2 : float
        Accelerometer full scale, m/s^2 (default 200 g).
    saturation_fraction : float
        A channel with |value| >= saturation_fraction * full scale is saturated.
    sensor_to_head_rotation : 3x3 nested sequence
        Rotation matrix R with v_head = R v_sensor (proper, orthonormal).
    lever_arm_m : 3 floats
        Position of the sensor relative to the head CG, head frame, m.
    baseline_duration_s : float
        Length of the pre-impact baseline window, s.
    baseline_quiet_gyro_rad_s : float
        The baseline is accepted only if every |omega| component stays below this, rad/s.
    baseline_quiet_accel_std_m_s2 : float
        ... and the per-axis standard deviation of f_cg is below this, m/s^2.
    gyro_bias_from_baseline : bool
        If true, the mean gyro over the accepted baseline is removed as bias.
    max_gap_s : float
        A dt larger than this re-initialises the filter (caps covariance growth), s.
    variance_floor : float
        Lower bound on the state variances (rad^2/s^2 and rad^2/s^4).
    dt_cache_size : int
        Number of distinct dt (rounded to 1 ns) whose Q(dt) is cached.
    """

    gyro_noise_rad_s: float = 0.17
    jerk_psd_rad2_s5: float = 3.16e7
    smoother_jerk_psd_rad2_s5: float = 1.0e8
    initial_alpha_std_rad_s2: float = 1000.0
    gyro_full_scale_rad_s: float = 0.0
    gyro_full_scale_tolerance: float = 0.01
    accel_full_scale_m_s2: float = 200.0 * 9.80665
    saturation_fraction: float = 0.98
    sensor_to_head_rotation: Sequence[Sequence[float]] = field(default_factory=_identity3)
    lever_arm_m: Sequence[float] = (0.0, 0.0, 0.0)
    baseline_duration_s: float = 0.02
    baseline_quiet_gyro_rad_s: float = 1.0
    baseline_quiet_accel_std_m_s2: float = 2.0
    gyro_bias_from_baseline: bool = False
    max_gap_s: float = 0.1
    variance_floor: float = 1.0e-12
    dt_cache_size: int = 256

    def __post_init__(self):
        positive = (
            "gyro_noise_rad_s",
            "jerk_psd_rad2_s5",
            "smoother_jerk_psd_rad2_s5",
            "initial_alpha_std_rad_s2",
            "accel_full_scale_m_s2",
            "saturation_fraction",
            "baseline_duration_s",
            "baseline_quiet_gyro_rad_s",
            "baseline_quiet_accel_std_m_s2",
            "max_gap_s",
            "variance_floor",
        )
        for name in positive:
            value = float(getattr(self, name))
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"EstimatorConfig.{name} must be positive and finite, got {value}")
        if self.saturation_fraction > 1.0:
            raise ValueError("EstimatorConfig.saturation_fraction must be <= 1")
        for name in ("gyro_full_scale_rad_s", "gyro_full_scale_tolerance"):
            value = float(getattr(self, name))
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"EstimatorConfig.{name} must be >= 0 and finite "
                                 f"(0 = not declared), got {value}")
        if int(self.dt_cache_size) < 1:
            raise ValueError("EstimatorConfig.dt_cache_size must be >= 1")
        rot = np.asarray(self.sensor_to_head_rotation, dtype=float)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise ValueError("EstimatorConfig.sensor_to_head_rotation must be a finite 3x3 matrix")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0.0:
            raise ValueError(
                "EstimatorConfig.sensor_to_head_rotation must be a proper rotation "
                "(orthonormal, det +1)"
            )
        lever = np.asarray(self.lever_arm_m, dtype=float)
        if lever.shape != (3,) or not np.all(np.isfinite(lever)):
            raise ValueError("EstimatorConfig.lever_arm_m must be 3 finite floats")
        self.sensor_to_head_rotation = tuple(tuple(float(v) for v in row) for row in rot)
        self.lever_arm_m = tuple(float(v) for v in lever)
