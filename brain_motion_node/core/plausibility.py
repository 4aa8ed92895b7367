"""Where a finite value stops being a measurement: limits far beyond any sensor's range.

A value past these is a corrupted word (a bit flip in an exponent, a unit error by 1e6,
uninitialised memory), not a saturated reading: saturation sits at the sensor's full
scale and is processed (the estimator skips the filter update of that axis). The limits
are at least ten times the widest full scale of impact sensors in use, so no real reading
comes near them:

- angular velocity: 5000 rad/s (286 000 deg/s): 16x the 18 000 deg/s of the widest-range
  impact gyros (DTS ARS PRO-18K), 140x a mouthguard's 2000 deg/s;
- specific force: 2e5 m/s^2 (20 400 g): 10x the 2000 g of the widest-range impact
  accelerometers, 100x a mouthguard's 200 g;
- angular acceleration (``simulate`` input): 1e6 rad/s^2: 10x the ~1e5 rad/s^2 that the
  widest angular-rate sensors resolve, 50x the largest measured head impacts (~2e4);
- skull angle (``simulate`` input): 100 rad (16 turns).

The pipeline uses the larger of these and ten times the configured full scale, so a
sensor configured with a wider range is never cut by them.
"""

from __future__ import annotations

GYRO_RAD_S = 5000.0
ACCEL_M_S2 = 2.0e5
ANGULAR_ACCEL_RAD_S2 = 1.0e6
ANGLE_RAD = 100.0

#: simulate's kinematics CSV columns and their limits (|value| above is refused)
KINEMATICS_LIMITS = {"theta_s": ANGLE_RAD, "theta_s_dot": GYRO_RAD_S,
                     "theta_s_ddot": ANGULAR_ACCEL_RAD_S2, "x_s_ddot": ACCEL_M_S2,
                     "z_s_ddot": ACCEL_M_S2}


def limits(gyro_full_scale_rad_s: float, accel_full_scale_m_s2: float) -> tuple[float, float]:
    """(gyro rad/s, accel m/s^2) per-axis magnitudes beyond which a value is implausible."""
    return (max(GYRO_RAD_S, 10.0 * gyro_full_scale_rad_s),
            max(ACCEL_M_S2, 10.0 * accel_full_scale_m_s2))
