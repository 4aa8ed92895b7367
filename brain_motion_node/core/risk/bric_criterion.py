"""BrIC, the brain rotational injury criterion (Takhounts et al. 2013), and its AIS risk
curves.
"""

from __future__ import annotations

import math


G0_M_S2 = 9.80665


"""Standard gravity (m/s^2), used to express HIC accelerations in g."""


BRIC_CRITICAL_RAD_S = (66.25, 56.45, 42.87)


"""BrIC critical angular velocities (x, y, z) in rad/s: the average of the
CSDM- and MPS-based values of Takhounts et al. 2013, Stapp Car Crash J 57:243.
Per-axis magnitudes, so the SAE-J211 to REP-103 sign flips do not matter."""


# Weibull scale s in P = 1 - exp(-(BrIC / s)^2.84), MPS-based curves of
# Takhounts et al. 2013 (as listed in the Elemance BrIC knowledge base, which
# cites that paper).  AIS4+ scale 1.204 gives 50% at BrIC 1.06 (matches the
# project reference digest).
BRIC_WEIBULL_SHAPE = 2.84


BRIC_WEIBULL_SCALE = {"AIS1+": 0.120, "AIS2+": 0.602, "AIS4+": 1.204}


def bric(peak_abs_omega_xyz_rad_s, critical_rad_s=BRIC_CRITICAL_RAD_S) -> float:
    """Brain Injury Criterion.

    BrIC = sqrt( sum_i (omega_i,max / omega_i,c)^2 ),  i = x, y, z

    Parameters
    ----------
    peak_abs_omega_xyz_rad_s : sequence of 3 floats
        Peak |angular velocity| per head axis over the impact (rad/s).
    critical_rad_s : sequence of 3 floats
        Critical angular velocities (rad/s), default Takhounts 2013
        (66.25, 56.45, 42.87).

    Returns
    -------
    float, dimensionless.
    """
    s = 0.0
    for w, wc in zip(peak_abs_omega_xyz_rad_s, critical_rad_s):
        s += (abs(float(w)) / wc) ** 2
    return math.sqrt(s)


def bric_risk(bric_value: float, level: str = "AIS2+") -> float:
    """Probability of brain injury at AIS ``level`` from BrIC.

    P = 1 - exp( -(BrIC / s)^2.84 ),  s = 0.120 (AIS1+), 0.602 (AIS2+),
    1.204 (AIS4+)  (MPS-based curves, Takhounts et al. 2013).
    50% risk at BrIC = s * ln(2)^(1/2.84): 0.105, 0.529, 1.058.
    """
    try:
        s = BRIC_WEIBULL_SCALE[level]
    except KeyError:
        raise ValueError(f"level must be one of {sorted(BRIC_WEIBULL_SCALE)}, got {level!r}") from None
    b = max(float(bric_value), 0.0)
    return 1.0 - math.exp(-((b / s) ** BRIC_WEIBULL_SHAPE))
