"""Per-impact metrics: the running peaks and metrics of one impact and its summary record."""

from __future__ import annotations

import math
from typing import NamedTuple
from .bric_criterion import bric, bric_risk
from .damage import OnlineDamage, damage_risk
from .flag import RiskFlag
from .hic_criterion import OnlineHic15


class ImpactSummary(NamedTuple):
    """Metrics of one impact (REP-103 head frame, SI units).

    peak_omega_xyz_rad_s : (3,) peak |omega| per axis, rad/s
    peak_omega_rad_s : peak |omega| (resultant), rad/s
    peak_alpha_rad_s2 : peak |alpha| (resultant), rad/s^2
    peak_lin_acc_m_s2 : peak |a| (resultant, as fed), m/s^2
    bric, bric_risk : BrIC and its AIS2+ risk
    damage, damage_risk : DAMAGE and its AIS2+ risk
    hic15 : g^2.5 s
    peak_theta_rad : peak |theta_b| of the brain model, rad
    theta_risk : RiskFlag.risk(peak_theta_rad)
    at_risk : whether the flag was raised during the impact
    """
    impact_id: int
    start_t_s: float
    end_t_s: float
    n_samples: int
    peak_omega_xyz_rad_s: tuple
    peak_omega_rad_s: float
    peak_alpha_rad_s2: float
    peak_lin_acc_m_s2: float
    bric: float
    bric_risk: float
    damage: float
    damage_risk: float
    hic15: float
    peak_theta_rad: float
    theta_risk: float
    at_risk: bool


class ImpactMetrics:
    """Running metrics and the flag over one impact, sample by sample.

    ``begin(impact_id)``, then ``update(...)`` for each sample of the impact
    (pre-trigger samples first), then ``end()`` -> :class:`ImpactSummary`.
    Live values (``damage``, ``hic15``, ``bric``, ``flag.at_risk``, ...) can be
    read at any time, e.g. for each published risk message.

    Parameters
    ----------
    flag : RiskFlag, optional (default: RiskFlag() with the calibrated threshold)
    hic_window_s : float, HIC window (0.015)
    """

    def __init__(self, flag: "RiskFlag | None" = None, hic_window_s: float = 0.015):
        self.flag = RiskFlag() if flag is None else flag
        self._damage = OnlineDamage()
        self._hic = OnlineHic15(hic_window_s)
        self.impact_id = 0
        self._reset_peaks()

    def _reset_peaks(self):
        self._wx = self._wy = self._wz = 0.0
        self._w2 = self._al2 = self._a = 0.0
        self._t0 = self._t_last = None
        self.n_samples = 0

    def begin(self, impact_id: int) -> None:
        """Start an impact: clear every metric and the flag latch."""
        self.impact_id = int(impact_id)
        self._damage.reset()
        self._hic.reset()
        self._reset_peaks()
        self.flag.begin_impact(impact_id)

    def update(self, t_s: float, omega_x: float, omega_y: float, omega_z: float,
               alpha_x: float, alpha_y: float, alpha_z: float,
               lin_acc_norm_m_s2: float, theta_b_rad: float) -> bool:
        """One sample: time (s), omega (rad/s), alpha (rad/s^2), |a| (m/s^2), theta_b (rad).

        |a| feeds HIC and the peak; give it without gravity if you can (the lab
        convention: accelerometers zeroed at rest).  Returns True when the flag
        raises its (single) event at this sample.
        """
        if self._t_last is None:
            self._t0 = t_s
            dt = 0.0
        else:
            dt = t_s - self._t_last
        self._t_last = t_s
        self.n_samples += 1
        self._damage.step(dt, alpha_x, alpha_y, alpha_z)
        self._hic.update(t_s, lin_acc_norm_m_s2)
        ax = omega_x if omega_x >= 0.0 else -omega_x
        ay = omega_y if omega_y >= 0.0 else -omega_y
        az = omega_z if omega_z >= 0.0 else -omega_z
        if ax > self._wx:
            self._wx = ax
        if ay > self._wy:
            self._wy = ay
        if az > self._wz:
            self._wz = az
        w2 = omega_x * omega_x + omega_y * omega_y + omega_z * omega_z
        if w2 > self._w2:
            self._w2 = w2
        al2 = alpha_x * alpha_x + alpha_y * alpha_y + alpha_z * alpha_z
        if al2 > self._al2:
            self._al2 = al2
        if lin_acc_norm_m_s2 > self._a:
            self._a = lin_acc_norm_m_s2
        return self.flag.update(theta_b_rad)

    @property
    def damage(self) -> float:
        return self._damage.value

    @property
    def hic15(self) -> float:
        return self._hic.value

    @property
    def bric(self) -> float:
        return bric((self._wx, self._wy, self._wz))

    def summary(self) -> ImpactSummary:
        """The metrics so far, as an :class:`ImpactSummary`."""
        b = self.bric
        d = self.damage
        return ImpactSummary(
            self.impact_id, self._t0 if self._t0 is not None else float("nan"),
            self._t_last if self._t_last is not None else float("nan"), self.n_samples,
            (self._wx, self._wy, self._wz), math.sqrt(self._w2), math.sqrt(self._al2), self._a,
            b, bric_risk(b), d, damage_risk(d), self.hic15,
            self.flag.peak_theta_rad, self.flag.risk_value, self.flag.at_risk)

    def end(self) -> ImpactSummary:
        """Close the impact: return its summary and release the flag."""
        s = self.summary()
        self.flag.end_impact()
        self.impact_id = 0
        return s
