"""The theta flag: peak combined relative brain rotation against the calibrated threshold, with
its risk curve.
"""

from __future__ import annotations

import math


THETA_THRESHOLD_RAD = 0.3336


"""Flag threshold on the impact's combined rotation of the three planes (rad, sagittal
equivalent; :class:`RiskFlag`), 334 mrad: the best-balanced-accuracy threshold against
"BrIC AIS2+ risk >= 50%" on the 126 measured impacts, for the ``default`` brain parameter
set (output of ``scripts/calibrate_risk.py``, docs/risk.md section 4; held out in
cross-validation it scores sensitivity 0.98 and specificity 0.95 there). Re-run the script
when the model or its parameters change."""


THETA_RISK_SHAPE = 2.511


"""Shape kappa of the theta risk curve (:meth:`RiskFlag.risk`): 2.84 p from
the fit BrIC = c theta^p (p = 0.884) of the same calibration run."""


class RiskFlag:
    """At-risk flag on the brain model output in the three planes, one event per impact.

    Combined rotation: each plane's running peak |theta| (sagittal about y, coronal about
    x, axial about z) times its weight ``w_i`` (``plane_weights``: the sagittal
    equivalent of that plane's rotation, :func:`brain_motion_node.model.planes.plane_weights`),
    combined as BrIC combines per-axis peak velocities::

        theta_combined = sqrt( sum_i (w_i max_t |theta_i(t)|)^2 )      [rad, sagittal equivalent]

    With only a sagittal input (or weights (1, 0, 0)) this is the peak |theta_b| of the
    seed's sagittal model, the criterion before the three planes.

    Criterion: ``at_risk`` becomes True at the first sample of an impact where
    theta_combined > ``theta_threshold_rad`` (it only grows during an impact), raises
    exactly one event, and stays True (latched) until :meth:`end_impact`.  Outside an
    impact (no segmenter, ``begin_impact`` never called) the flag uses hysteresis on the
    instantaneous combined rotation instead: it rises above the threshold and releases
    only when it falls below ``release_ratio * theta_threshold_rad``.

    Risk value: P = 1 - exp( -ln2 * (theta_combined / theta_threshold)^kappa ), a Weibull
    that equals 0.5 at the threshold (the threshold is calibrated to the 50% AIS2+ BrIC
    risk, docs/risk.md) with shape kappa = 2.84 p, p the exponent of the fit
    BrIC = c theta_combined^p, so that P follows the BrIC risk curve along that fit.

    Parameters
    ----------
    theta_threshold_rad : float, > 0
    release_ratio : float in (0, 1], hysteresis outside impacts
    risk_shape : float, kappa
    plane_weights : 3 floats >= 0 (sagittal, coronal, axial)
    """

    def __init__(self, theta_threshold_rad: float = THETA_THRESHOLD_RAD,
                 release_ratio: float = 0.8, risk_shape: float = THETA_RISK_SHAPE,
                 plane_weights=(1.0, 1.0, 1.0)):
        if not theta_threshold_rad > 0.0:
            raise ValueError(f"theta_threshold_rad must be > 0 (got {theta_threshold_rad!r}); "
                             "see docs/risk.md")
        if not 0.0 < release_ratio <= 1.0:
            raise ValueError("release_ratio must be in (0, 1]")
        if not risk_shape > 0.0:
            raise ValueError("risk_shape must be > 0")
        w = tuple(float(x) for x in plane_weights)
        if len(w) != 3 or not all(x >= 0.0 and math.isfinite(x) for x in w):
            raise ValueError("plane_weights must be 3 finite numbers >= 0")
        self.theta_threshold_rad = float(theta_threshold_rad)
        self.release_ratio = float(release_ratio)
        self.risk_shape = float(risk_shape)
        self.plane_weights = w
        self._release = self.release_ratio * self.theta_threshold_rad
        self.impact_id = 0
        self.at_risk = False
        self.events = 0
        """Number of at-risk events raised so far."""
        self._clear_peaks()

    def _clear_peaks(self):
        self.peak_theta_rad = 0.0
        """Running peak |theta| of the sagittal plane (rad)."""
        self.peak_theta_coronal_rad = 0.0
        self.peak_theta_axial_rad = 0.0
        self.peak_theta_combined_rad = 0.0
        """Running combined rotation (rad, sagittal equivalent)."""
        self.dominant_plane = ""
        """Plane with the largest weighted peak ("sagittal", "coronal", "axial"; "" none)."""

    def begin_impact(self, impact_id: int) -> None:
        """Start a new impact: clear the latch and the running peaks."""
        self.impact_id = int(impact_id)
        self.at_risk = False
        self._clear_peaks()

    def end_impact(self) -> None:
        """End the impact: release the latch (the peaks stay readable)."""
        self.impact_id = 0
        self.at_risk = False

    def update(self, theta_b_rad: float, theta_coronal_rad: float = 0.0,
               theta_axial_rad: float = 0.0) -> bool:
        """Feed one model sample per plane (rad); True when an event is raised now."""
        a = theta_b_rad if theta_b_rad >= 0.0 else -theta_b_rad
        b = theta_coronal_rad if theta_coronal_rad >= 0.0 else -theta_coronal_rad
        c = theta_axial_rad if theta_axial_rad >= 0.0 else -theta_axial_rad
        grew = False
        if a > self.peak_theta_rad:
            self.peak_theta_rad = a
            grew = True
        if b > self.peak_theta_coronal_rad:
            self.peak_theta_coronal_rad = b
            grew = True
        if c > self.peak_theta_axial_rad:
            self.peak_theta_axial_rad = c
            grew = True
        w0, w1, w2 = self.plane_weights
        if grew:
            x = w0 * self.peak_theta_rad
            y = w1 * self.peak_theta_coronal_rad
            z = w2 * self.peak_theta_axial_rad
            self.peak_theta_combined_rad = math.sqrt(x * x + y * y + z * z)
            self.dominant_plane = ("sagittal" if x >= y and x >= z else
                                   "coronal" if y >= z else "axial")
        if self.impact_id == 0:
            # no impact open: hysteresis on the instantaneous combined rotation
            a *= w0
            b *= w1
            c *= w2
            now = math.sqrt(a * a + b * b + c * c)
            if self.at_risk:
                if now < self._release:
                    self.at_risk = False
                return False
            if now > self.theta_threshold_rad:
                self.at_risk = True
                self.events += 1
                return True
            return False
        if self.at_risk:
            return False
        if self.peak_theta_combined_rad > self.theta_threshold_rad:
            self.at_risk = True
            self.events += 1
            return True
        return False

    @property
    def risk_value(self) -> float:
        """:meth:`risk` of the running combined rotation."""
        return self.risk(self.peak_theta_combined_rad)

    def risk(self, peak_theta_rad: float) -> float:
        """P = 1 - exp(-ln2 (|theta| / theta_threshold)^kappa), in [0, 1]."""
        x = abs(float(peak_theta_rad)) / self.theta_threshold_rad
        return 1.0 - math.exp(-math.log(2.0) * x ** self.risk_shape)
