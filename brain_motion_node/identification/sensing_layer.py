"""Sensing layer: the estimator's skull kinematics vs a reference sensor at the head CG.

Baseline (a rigid sensor at its declared placement): the RTS-smoothed angular velocity
``omega`` [rad/s] and the specific force at the CG ``f`` [m/s^2] of
:func:`.kinematics.skull_kinematics` ARE the reference's six channels
``(omega_x, omega_y, omega_z, f_x, f_y, f_z)``. Candidate effects correct them, applied
in this order (each absent unless its parameters are given):

- ``input_delay`` [tau_s, s]: the reference lags the IMU stamps by tau:
  ``pred(t) = est(t - tau)``.
- ``sensor_mount_dynamics`` [fm_hz, zeta_m]: the sensor sits on a spring-damper of
  natural frequency ``wm = 2 pi fm`` and damping ratio ``zeta_m`` on the skull (shared by
  the six channels), so it reads ``y = (2 zeta wm s + wm^2) / (s^2 + 2 zeta wm s + wm^2) x``
  of the skull motion ``x``; inverted::

      x = y + s^2 / (2 zeta wm s + wm^2) y = y + 1 / (2 zeta wm) * HP(dy/dt),
      HP = s / (s + wm / (2 zeta))       (bilinear-discretised, stable)

  with ``dy/dt`` = the smoothed alpha (rotation) and the central-difference derivative of
  ``f`` (translation).
- ``sensor_lever_arm`` [rx_m, ry_m, rz_m]: an undeclared extra offset r of the sensor from
  the CG: ``f <- f - alpha x r - omega x (omega x r)``.
- ``sensor_misalignment`` [phix_rad, phiy_rad, phiz_rad]: an undeclared rotation
  ``R(phi) = exp([phi]x)`` of the sensor axes: ``omega <- R omega``, ``f <- R f``.
- ``sensor_gain`` [gain_w, gain_f, -]: sensitivity errors: ``omega <- (1 + gain_w) omega``,
  ``f <- (1 + gain_f) f``.
- ``gravity_preload`` [bwx, bwy, bwz rad/s; bfx, bfy, bfz m/s^2]: static offsets the two
  sensors do not share and that differ from impact to impact (gravity in the IMU's frame
  at that impact's head posture, bias): each impact's IMU channels are zeroed on their
  mean over the first ``ZERO_WINDOW_S`` of the impact (as the estimator's pre-impact
  baseline does) and the reference's common static level ``b`` is added:
  ``pred = est - mean_pre(est) + b``.

Two per-channel forms, not in the candidate list (``scripts/per_channel_probe.py`` measured
them on the mouthguard pairs: the held-out data do not support them, docs/results.md "What
remains"): ``gain_<channel>`` [-], one gain error per channel, applied after the shared
gain; ``fc0_<channel>_hz`` [Hz], one zero-phase corner per channel (the band limit of
``sensor_bandwidth_zero_phase`` with six corners), applied after the shared band limits.
And one more, measured by ``scripts/force_delay_probe.py`` (docs/results.md, "What
remains"): ``tauf_s`` [s], the accelerometer's channels (f and its rate) shifted against
the gyro's (a timing offset between the IMU's two sensors, e.g. different internal
low-pass group delays), applied with ``tau_s``'s shift before every other effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from .brain_layer import shift
from .kinematics import skull_kinematics
from .terms import butter2, sensing_term_signal, sensing_terms_in, zero_phase_lowpass2

__all__ = ["SensingData", "prepare_sensing", "predict_sensing", "CHANNELS", "CHANNEL_UNITS"]

#: Pre-impact window over which ``gravity_preload`` zeroes the IMU channels, s
#: (the estimator's ``baseline_duration_s``).
ZERO_WINDOW_S = 0.02

CHANNELS = ("omega_x", "omega_y", "omega_z", "f_x", "f_y", "f_z")
CHANNEL_UNITS = ("rad/s",) * 3 + ("m/s^2",) * 3
#: Parameters of the per-channel forms: a zero-phase corner [Hz] and a gain error [-] per channel.
BAND_KEYS = tuple(f"fc0_{ch}_hz" for ch in CHANNELS)
GAIN_KEYS = tuple(f"gain_{ch}" for ch in CHANNELS)


@dataclass
class SensingData:
    """Impacts of one grid interval padded to N: est (M, N, 12) = omega, alpha, f, df;
    ref (M, N, 6), NaN where not measured or padded."""

    dt_s: float
    names: list
    n: np.ndarray
    est: np.ndarray
    ref: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return np.isfinite(self.ref)


def prepare_sensing(impacts, config=None) -> list[SensingData]:
    groups: dict[int, list] = {}
    for imp in impacts:
        groups.setdefault(int(round(imp.dt_s * 1e9)), []).append(imp)
    out = []
    for _k, imps in sorted(groups.items()):
        N = max(i.n for i in imps)
        M = len(imps)
        est = np.zeros((M, N, 12))
        ref = np.full((M, N, 6), np.nan)
        for j, imp in enumerate(imps):
            sk = skull_kinematics(imp, config)
            est[j, :imp.n] = np.concatenate([sk.omega, sk.alpha, sk.f_cg, sk.df_cg], axis=1)
            ref[j, :imp.n, :3] = imp.ref_gyro
            ref[j, :imp.n, 3:] = imp.ref_accel
        out.append(SensingData(imps[0].dt_s, [i.name for i in imps], np.array([i.n for i in imps]),
                               est, ref))
    return out


def _rodrigues(phi: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * (K @ K)


def _highpass(x: np.ndarray, p: float, h: float) -> np.ndarray:
    c = (2.0 / h) / (2.0 / h + p)
    b = np.array([c, -c])
    a = np.array([1.0, (p - 2.0 / h) / (2.0 / h + p)])
    return signal.lfilter(b, a, x, axis=1)


def _band_limit(x: np.ndarray, fc_hz: float, dt: float, zero_phase: bool) -> np.ndarray:
    """2nd-order Butterworth low-pass along the time axis (1) of (M, N, 3): causal
    (``lfilter``, from rest) or zero-phase (``filtfilt``: 4th-order magnitude, no lag, the
    way crash-test channels are filtered under SAE J211)."""
    b, a = butter2(float(fc_hz), float(dt))
    if zero_phase:
        if x.shape[1] > 9:
            return zero_phase_lowpass2(x, fc_hz, dt)
        return signal.filtfilt(b, a, x, axis=1, padtype=None)
    return signal.lfilter(b, a, x, axis=1)


def predict_one(data: SensingData, p: dict) -> np.ndarray:
    """Predicted reference channels (M, N, 6) for one parameter dict."""
    e = data.est
    dt = data.dt_s
    w, al, f, df = e[..., 0:3], e[..., 3:6], e[..., 6:9], e[..., 9:12]
    tau = float(p.get("tau_s", 0.0))
    if tau != 0.0:
        sh = shift(np.moveaxis(e, 2, 1), tau, dt)
        sh = np.moveaxis(sh, 1, 2)
        w, al, f, df = sh[..., 0:3], sh[..., 3:6], sh[..., 6:9], sh[..., 9:12]
    tau_f = float(p.get("tauf_s", 0.0))
    if tau_f != 0.0:  # the accelerometer against the gyro (not a candidate; see the docstring)
        sh = np.moveaxis(shift(np.moveaxis(np.concatenate([f, df], axis=-1), 2, 1), tau_f, dt), 1, 2)
        f, df = sh[..., 0:3], sh[..., 3:6]
    if "fm_hz" in p:
        wm = 2.0 * math.pi * float(p["fm_hz"])
        z = float(p["zeta_m"])
        pole = wm / (2.0 * z)
        g = 1.0 / (2.0 * z * wm)
        w = w + g * _highpass(al, pole, dt)
        f = f + g * _highpass(df, pole, dt)
    if "rx_m" in p:
        r = np.array([p["rx_m"], p["ry_m"], p["rz_m"]], dtype=float)
        f = f - np.cross(al, r) - np.cross(w, np.cross(w, r))
    if "phix_rad" in p:
        R = _rodrigues(np.array([p["phix_rad"], p["phiy_rad"], p["phiz_rad"]], dtype=float))
        w = w @ R.T
        f = f @ R.T
    if "gain_w" in p:
        w = w * (1.0 + float(p["gain_w"]))
        f = f * (1.0 + float(p["gain_f"]))
    out = np.concatenate([w, f], axis=-1)
    if GAIN_KEYS[0] in p:
        out = out * (1.0 + np.array([float(p[k]) for k in GAIN_KEYS]))
    for kw, kf, zero_phase in (("fcw_hz", "fcf_hz", False), ("fcw0_hz", "fcf0_hz", True)):
        if kw in p:
            # the reference is band-limited relative to the IMU: its filter applied to the prediction
            out = np.concatenate([_band_limit(out[..., :3], float(p[kw]), dt, zero_phase),
                                  _band_limit(out[..., 3:], float(p[kf]), dt, zero_phase)], axis=-1)
    if BAND_KEYS[0] in p:
        # one zero-phase corner per channel
        out = np.stack([_band_limit(out[..., c:c + 1], float(p[k]), dt, True)[..., 0]
                        for c, k in enumerate(BAND_KEYS)], axis=-1)
    terms = sensing_terms_in(p)
    if terms:
        # discovered library terms (:mod:`.terms`), additive per channel, on the raw estimate
        out = out.copy()
        for c, term, name in terms:
            out[..., c] += float(p[name]) * sensing_term_signal(e, term, dt)
    if "bwx" in p:
        npre = max(1, int(round(ZERO_WINDOW_S / dt)))
        out = out - out[:, :npre].mean(axis=1, keepdims=True)
        out = out + np.array([p[k] for k in ("bwx", "bwy", "bwz", "bfx", "bfy", "bfz")], dtype=float)
    return out


def predict_sensing(data: SensingData, param_sets: list[dict]) -> np.ndarray:
    """Predicted reference channels, shape (S, M, N, 6), for S parameter dicts."""
    return np.stack([predict_one(data, p) for p in param_sets])
