"""Injury metrics from head kinematics and the brain-rotation risk flag.

Pure module (no ROS). All vectors are in the REP-103 head frame (x anterior,
y left, z superior), SI units: rad/s, rad/s^2, m/s^2, s, rad.

Contents
--------
bric, bric_risk
    Brain Injury Criterion (Takhounts et al. 2013) and its AIS risk curves.
OnlineDamage, damage_offline, damage_risk
    DAMAGE (Gabler, Crandall, Panzer 2019): a 3-DOF mass-spring-damper driven
    by head angular acceleration, integrated sample by sample (exact
    discretisation) and, independently, with ``scipy.integrate.solve_ivp``.
OnlineHic15, hic
    HIC15 of the resultant linear acceleration, online (exact over all windows
    ending at each new sample) and offline (brute force).
RiskFlag
    The project's own criterion: ``at_risk`` when the peak |theta_b| of the
    brain-in-skull model over an impact exceeds ``theta_threshold_rad``; one
    event per impact, latched until the impact ends.  See ``docs/risk.md``
    for the criterion and the calibration of the threshold.
ImpactMetrics, ImpactSummary
    All of the above plus peak |omega|, |alpha|, |a| and the flag, per impact.

The per-sample methods (``OnlineDamage.step``, ``OnlineHic15.update``,
``RiskFlag.update``, ``ImpactMetrics.update``) use plain Python floats and coefficients precomputed
per sample interval (cached by dt rounded to 1 ns).
"""

from __future__ import annotations
from .bric_criterion import (  # noqa: F401
    G0_M_S2, BRIC_CRITICAL_RAD_S, BRIC_WEIBULL_SHAPE, BRIC_WEIBULL_SCALE, bric, bric_risk)
from .damage import (  # noqa: F401
    DAMAGE_K_SAE_N_M, DAMAGE_A1_S, DAMAGE_BETA_1_M, DAMAGE_RISK_SHAPE, DAMAGE_RISK_50,
    damage_stiffness_matrix, damage_modes, _damage_state_matrices, foh_discretize,
    sdof_foh_coefficients, OnlineDamage, damage_offline, damage_risk)
from .hic_criterion import OnlineHic15, hic  # noqa: F401
from .flag import THETA_THRESHOLD_RAD, THETA_RISK_SHAPE, RiskFlag  # noqa: F401
from .impact import ImpactSummary, ImpactMetrics  # noqa: F401
