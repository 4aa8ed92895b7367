"""Offline injury metrics of one impact on the filter classes their definitions use.

Lab software computes each metric on the SAE J211 channel frequency class (CFC) its
definition names; the online node cannot (a CFC filter runs forward and backward over
the whole record), so its values are causal (Kalman-filtered) ones. ``evaluate`` records
each impact's samples and computes, at the impact's end, with :mod:`.signal`:

    HIC15   resultant linear acceleration at the CG (gravity removed), CFC 1000
            (SAE J211 / FMVSS 208 practice); the highest class the sample rate allows
            (CFC 600, then CFC 180) when it is below 4.16 kHz, and the class used is named
    BrIC    peak |omega| per axis of the angular velocity filtered at CFC 60 (the NHTSA
            practice BrIC was developed with, Takhounts et al. 2013)
    DAMAGE  angular acceleration as the central difference of the CFC 60 angular velocity
            (the same kinematics as BrIC: DAMAGE was developed on the same kind of crash
            and dummy kinematics; the authors' code, UVA-CAB/DAMAGE damage.py v2.0, takes an
            acceleration input and does not name a class)

Samples whose stamps are not uniform are linearly interpolated onto a uniform grid at the
median interval first (the filters assume a fixed rate). Pure module, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from .risk import OnlineDamage, bric, hic
from .signal import central_difference, cfc_filter

__all__ = ["FILTER_CLASSES", "offline_impact_metrics"]

#: Which class each offline metric uses (the HIC class falls back below 4.16 kHz).
FILTER_CLASSES = {"hic15": "CFC 1000 linear acceleration",
                  "bric": "CFC 60 angular velocity",
                  "damage": "CFC 60 angular velocity, central difference"}


def _filter(x, fs, classes):
    """x filtered at the first class of ``classes`` the sample rate allows -> (y, class)."""
    for c in classes:
        try:
            return cfc_filter(x, fs, c), c
        except ValueError:
            continue
    return np.asarray(x, float), None


def median_1d(x) -> float:
    """``float(np.median(x))`` of a 1-D array, the same value (the middle element, or the
    mean of the two middle ones), without np.median's import of numpy.ma (~8 ms of
    every ``evaluate``'s first impact)."""
    s = np.sort(np.asarray(x, float))
    n = s.size
    if n == 0 or np.isnan(s[-1]):  # NaN sorts last; np.median gives NaN then too
        return float("nan")
    h = n // 2
    return float(s[h]) if n % 2 else float((s[h - 1] + s[h]) / 2.0)


def offline_impact_metrics(t_s, omega_xyz_rad_s, lin_acc_xyz_m_s2) -> dict:
    """Offline BrIC, DAMAGE and HIC15 of one impact's samples (head frame, SI).

    t_s: (N,) stamps [s]; omega_xyz_rad_s: (N, 3) angular velocity (the gyro rotated to the
    head frame, before the Kalman filter); lin_acc_xyz_m_s2: (N, 3) linear acceleration at
    the CG, gravity removed. Returns ``{"offline_bric", "offline_damage", "offline_hic15",
    "offline_filter_classes": {metric: class used}}`` (NaN and class "" for fewer than
    16 samples).
    """
    t = np.asarray(t_s, float)
    w = np.asarray(omega_xyz_rad_s, float)
    a = np.asarray(lin_acc_xyz_m_s2, float)
    nan = float("nan")
    if len(t) < 16 or not np.all(np.isfinite(w)) or not np.all(np.isfinite(a)):
        return {"offline_bric": nan, "offline_damage": nan, "offline_hic15": nan,
                "offline_filter_classes": {k: "" for k in FILTER_CLASSES}}
    dt = median_1d(np.diff(t))
    fs = 1.0 / dt
    if np.max(np.abs(np.diff(t) - dt)) > 1e-3 * dt:
        tu = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt)) + 1)
        w = np.stack([np.interp(tu, t, w[:, i]) for i in range(3)], axis=1)
        a = np.stack([np.interp(tu, t, a[:, i]) for i in range(3)], axis=1)
        t = tu
    wf, cw = _filter(w, fs, (60.0,))
    af, ca = _filter(a, fs, (1000.0, 600.0, 180.0))
    al = central_difference(wf, fs)
    d = OnlineDamage()
    tp = t[0]
    for ti, (x, y, z) in zip(t, al):
        d.step(ti - tp, float(x), float(y), float(z))
        tp = ti
    name = lambda c, what: f"CFC {c:g} {what}" if c else f"unfiltered {what}"  # noqa: E731
    return {
        "offline_bric": bric(np.max(np.abs(wf), axis=0)),
        "offline_damage": d.value,
        "offline_hic15": hic(t, np.linalg.norm(af, axis=1), 0.015),
        "offline_filter_classes": {
            "hic15": name(ca, "linear acceleration"),
            "bric": name(cw, "angular velocity"),
            "damage": name(cw, "angular velocity, central difference"),
        },
    }
