"""The sensing layer's correction, applied to the skull kinematics of brain-layer impacts.

``brain-motion diagnose`` on pairs of the IMU and a reference sensor (sensing layer)
reports the sensor's errors as effects with fitted parameters (``diagnosis.json``
``selected``): its forward model :func:`.sensing_layer.predict_one` maps the IMU's
smoothed kinematics onto the reference's. Applied to the IMU of *other* impacts (the
brain layer's, where no reference exists) that model gives the kinematics the reference
would have read: the brain model is then driven by the corrected input.

Which part goes where (what a user can do with the shipped commands):

- ``sensor_misalignment`` [phi] and ``sensor_lever_arm`` [r]: the sensor placement. The
  node applies it itself: ``estimator.sensor_to_head_rotation <- R(phi) R0`` and
  ``estimator.lever_arm_m <- R(phi) (r0 + r)`` (:func:`placement`, what ``brain-motion fit``
  writes into ``sensor_params.yaml`` for the sensing layer), so a params file carries it
  into the node, ``evaluate`` and ``fit --params``.
- ``sensor_gain`` [gain_w, gain_f], ``sensor_bandwidth`` [fcw_hz, fcf_hz] (causal) and
  ``sensor_bandwidth_zero_phase`` [fcw0_hz, fcf0_hz]: the node has no parameter for them
  (a zero-phase filter cannot run online at all). They are applied offline to the
  smoothed kinematics, as the sensing model applies them to its estimate:
  ``omega, alpha <- (1 + gain_w) omega, alpha`` and ``f <- (1 + gain_f) f``, then the
  2nd-order Butterworth (``filtfilt`` for zero phase) at ``fcw`` on omega and alpha and
  ``fcf`` on f, ``df`` again its central difference (:func:`apply_to_kinematics`; an
  impact's ``sensing_correction`` holds them, :func:`.kinematics.skull_kinematics`
  applies them). ``brain-motion fit BAGS --sensing-correction DIAGNOSIS.json`` does both.
- ``input_delay``, ``sensor_mount_dynamics``, ``gravity_preload`` and discovered terms are
  not applied (an error names them): the delay and the mount's inverse are not part of
  the kinematics the brain layer reads, and the preload is per impact.

The same operations in the same order as :func:`.sensing_layer.predict_one` (lever arm,
rotation, gain, band limit): ``omega`` and ``f`` agree with it to rounding (tests), and
``alpha`` goes through the same linear operations as ``omega`` (a constant rotation, gain
and LTI filter commute with d/dt).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["APPLICABLE", "NODE_PLACEMENT", "correction_from_diagnosis", "placement", "split_correction",
           "apply_to_kinematics", "correct_impacts"]

#: Effect (public name) -> its parameters, for every effect this module applies.
APPLICABLE = {
    "sensor_lever_arm": ("rx_m", "ry_m", "rz_m"),
    "sensor_misalignment": ("phix_rad", "phiy_rad", "phiz_rad"),
    "sensor_gain": ("gain_w", "gain_f"),
    "sensor_bandwidth": ("fcw_hz", "fcf_hz"),
    "sensor_bandwidth_zero_phase": ("fcw0_hz", "fcf0_hz"),
}
#: The effects the node's own parameters carry (sensor_to_head_rotation, lever_arm_m).
NODE_PLACEMENT = ("sensor_lever_arm", "sensor_misalignment")


def correction_from_diagnosis(path) -> dict:
    """The selected sensing effects of a ``diagnosis.json`` (or its dict): ``{"effects":
    [...], "params": {name: value}, "source": str}``. Raises ValueError (one line) if it is
    not a sensing diagnosis or selects something this module cannot apply."""
    if isinstance(path, dict):
        d, src = path, "diagnosis dict"
    else:
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable diagnosis.json ({type(exc).__name__})") from None
        src = str(path)
    if not isinstance(d, dict) or d.get("layer") != "sensing" or "selected" not in d:
        raise ValueError(f"{src}: not a sensing-layer diagnosis (run brain-motion diagnose on IMU/reference pairs)")
    sel = d["selected"]
    effects = list(sel.get("effects") or [])
    bad = [e for e in effects if e not in APPLICABLE] + list(sel.get("discovered_terms") or [])
    if bad:
        raise ValueError(f"{src}: cannot apply {', '.join(bad)} to brain-layer kinematics "
                         f"(applicable: {', '.join(APPLICABLE)})")
    params = {}
    for e in effects:
        for n in APPLICABLE[e]:
            params[n] = float(sel["params"][n]["value"])
    return {"effects": effects, "params": params, "source": src}


def _has(p, effect):
    return all(n in p for n in APPLICABLE[effect])


def placement(params: dict, config=None):
    """``(sensor_to_head_rotation R(phi) R0, lever_arm_m R(phi) (r0 + r))`` for the node's
    params file: the declared placement ``R0, r0`` of ``config`` composed with the
    misalignment ``phi`` and extra lever arm ``r`` of ``params`` (absent: none)."""
    from ..core.estimation import EstimatorConfig
    from .sensing_layer import _rodrigues
    c = config if config is not None else EstimatorConfig()
    R0 = np.asarray(c.sensor_to_head_rotation, dtype=float)
    r0 = np.asarray(c.lever_arm_m, dtype=float)
    R = _rodrigues(np.array([params[n] for n in APPLICABLE["sensor_misalignment"]], dtype=float)) \
        if _has(params, "sensor_misalignment") else np.eye(3)
    r = np.array([params[n] for n in APPLICABLE["sensor_lever_arm"]], dtype=float) \
        if _has(params, "sensor_lever_arm") else np.zeros(3)
    return R @ R0, R @ (r0 + r)


def split_correction(params: dict, config=None):
    """``(config, rest)``: ``config`` with the placement of ``params`` composed into its
    ``sensor_to_head_rotation`` and ``lever_arm_m`` (what the node can apply), ``rest``
    the parameters only the offline kinematics can apply (gain, band limits; {} if none)."""
    import dataclasses

    from ..core.estimation import EstimatorConfig
    c = config if config is not None else EstimatorConfig()
    R, r = placement(params, c)
    c = dataclasses.replace(c, sensor_to_head_rotation=R.tolist(), lever_arm_m=r.tolist())
    place = {n for e in NODE_PLACEMENT for n in APPLICABLE[e]}
    return c, {k: v for k, v in params.items() if k not in place}


def apply_to_kinematics(sk, dt_s: float, params: dict):
    """The sensing model's lever arm, rotation, gain and band limits of ``params`` applied to
    one impact's :class:`.kinematics.SkullKinematics` (returns a new one)."""
    from .kinematics import SkullKinematics
    from .sensing_layer import _band_limit, _rodrigues
    w, al, f = sk.omega, sk.alpha, sk.f_cg
    if _has(params, "sensor_lever_arm"):
        r = np.array([params[n] for n in APPLICABLE["sensor_lever_arm"]], dtype=float)
        f = f - np.cross(al, r) - np.cross(w, np.cross(w, r))
    if _has(params, "sensor_misalignment"):
        R = _rodrigues(np.array([params[n] for n in APPLICABLE["sensor_misalignment"]], dtype=float))
        w, al, f = w @ R.T, al @ R.T, f @ R.T
    if _has(params, "sensor_gain"):
        gw, gf = 1.0 + float(params["gain_w"]), 1.0 + float(params["gain_f"])
        w, al, f = gw * w, gw * al, gf * f
    for kw, kf, zero_phase in (("fcw_hz", "fcf_hz", False), ("fcw0_hz", "fcf0_hz", True)):
        if kw in params:
            # (1, N, 3) as the sensing layer's batch; omega and alpha share the rotation filter
            lp = (lambda x, fc: _band_limit(x[None], float(fc), dt_s, zero_phase)[0])
            w, al, f = lp(w, params[kw]), lp(al, params[kw]), lp(f, params[kf])
    if w is sk.omega and f is sk.f_cg:
        return sk
    return SkullKinematics(np.ascontiguousarray(w), np.ascontiguousarray(al), np.ascontiguousarray(f),
                           np.gradient(f, dt_s, axis=0))


def correct_impacts(impacts, params: dict, config=None):
    """``(impacts, config)`` corrected as ``brain-motion fit --sensing-correction`` does: the
    placement into the config, the rest as each impact's ``sensing_correction``."""
    import dataclasses
    c, rest = split_correction(params, config)
    for k, v in rest.items():
        if not math.isfinite(float(v)):
            raise ValueError(f"sensing correction parameter {k} is not finite")
    out = [dataclasses.replace(i, sensing_correction=dict(rest) or None) for i in impacts]
    return out, c
