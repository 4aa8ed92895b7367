"""Skull kinematics estimation from a skull-mounted IMU (pure: no ROS imports).

Per head axis i (x, y, z of the head frame) the rotational state is

    x_i = [omega_i, alpha_i]^T          (rad/s, rad/s^2)

with a constant-angular-acceleration model driven by white angular jerk of
two-sided spectral density ``q`` (rad^2/s^5, i.e. (rad/s^3)^2/Hz):

    F(dt) = [[1, dt],
             [0,  1]]
    Q(dt) = q [[dt^3/3, dt^2/2],
               [dt^2/2, dt    ]]           (filterpy.common.Q_continuous_white_noise)
    z     = omega_i + v,  v ~ N(0, R),  H = [1, 0]

and ``dt`` is each sample's own interval. The update uses the Joseph form

    P+ = (I - K H) P- (I - K H)^T + K R K^T

because it stays symmetric positive semi-definite in floating point with
suboptimal gains; variances are floored. Axes are independent (Q and R are
diagonal over axes), so the filter is three 2-state filters written in scalar
Python floats (filterpy's ``KalmanFilter`` costs about 30-40 us per step, too
slow for 4-20 kHz; ``tests/test_estimation.py`` checks the two agree).

Linear acceleration at the head CG, for a rigid skull, with r the position of
the sensor relative to the CG (head frame, m):

    a_sensor = a_cg + alpha x r + omega x (omega x r)
    =>  a_cg = a_sensor - alpha x r - omega x (omega x r)

The same relation holds for the specific force f = a - g the accelerometer
measures (g is uniform over the head). Gravity and accelerometer bias are the
mean specific force at the CG over a quiet pre-impact baseline window; the
gravity-removed acceleration is f_cg - f_baseline (valid while the head's
orientation to gravity stays close to the baseline one, i.e. during an impact).
"""

from __future__ import annotations
__all__ = [
    "EstimatorConfig",
    "SkullKinematicsFilter",
    "SkullKinematicsEstimator",
    "SkullState",
    "smooth_offline",
    "specific_force_at_cg",
    "COUNTER_REASONS",
]

from .config import (  # noqa: F401
    COUNTER_REASONS, GYRO_IMPLAUSIBLE_RAD_S, _identity3, white_jerk_q_unit, EstimatorConfig)
from .kalman import SkullKinematicsFilter  # noqa: F401
from .estimator import SkullState, SkullKinematicsEstimator, specific_force_at_cg  # noqa: F401
from .smoothing import smooth_offline  # noqa: F401
