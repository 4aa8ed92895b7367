"""Common part of the importers: an imported IMU series and how it becomes a contract bag.

Every importer reads its format into one or more :class:`ImuSeries` (SI units, REP-103
head frame axes, time in s from the source) and writes each with :func:`write_series_bag`:

* ``/head/imu`` (``sensor_msgs/msg/Imu``): ``angular_velocity`` (rad/s) and
  ``linear_acceleration`` (m/s^2, specific force exactly as the source gives it: gravity
  is never added or removed here), ``frame_id`` of the series, orientation unknown
  (covariance[0] = -1), angular-velocity and acceleration covariances all zero (unknown)
  unless the series carries a noise standard deviation.
* ``/head/kinematics_reference`` (same type, frame ``head``) when the series has a
  reference (paired lab sensor at the head CG).
* one MCAP metadata record ``brain_motion.import`` (str -> str) saying where the data
  came from, which axis and unit conversions were applied, the time offset, and what is
  known about gravity in the acceleration.

Stamps: sample i gets ``header.stamp = log_time = round((t_i + time_offset_s) * 1e9)`` ns,
``t_i`` the source's time (s). The default ``time_offset_s`` is :data:`DEFAULT_TIME_OFFSET_S`
= 1 s, so a source time of 0 (the trigger of a lab impact) lands at stamp 1 s exactly and
DTS files starting at t = -0.04 s start at stamp 0.96 s. A stamp < 0 is refused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import cdr
from ..io.bags import IMU_TOPIC, IMU_TYPE, REFERENCE_TOPIC, BagWriter

__all__ = ["ImporterError", "ImuSeries", "DEFAULT_TIME_OFFSET_S", "G0_M_S2",
           "J211_TO_HEAD", "stamps_ns", "write_series_bag", "METADATA_NAME",
           "pre_impact_mean_accel_norm"]

#: Stamp of source time 0, s (see the module docstring).
DEFAULT_TIME_OFFSET_S = 1.0
#: Standard gravity (ISO 80000-3), m/s^2 per g.
G0_M_S2 = 9.80665
#: Per-axis signs taking SAE J211 (x anterior, y right, z inferior) to REP-103 (x anterior,
#: y left, z superior): a 180 degree rotation about x, proper, so it applies to angular
#: velocity and acceleration alike.
J211_TO_HEAD = (1.0, -1.0, -1.0)
#: Name of the MCAP metadata record every imported bag carries.
METADATA_NAME = "brain_motion.import"


class ImporterError(ValueError):
    """An input file that cannot be imported. ``path`` is the file, ``reason`` one line."""

    def __init__(self, path, reason: str):
        self.path = os.fspath(path)
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{self.path}: {self.reason}")


@dataclass
class ImuSeries:
    """One imported impact (or stream) in SI units and head-frame (REP-103) axes.

    Attributes
    ----------
    name : str
        Bag name (file stem) for this series.
    t_s : ndarray, shape (N,)
        Sample times from the source, s, strictly increasing.
    gyro_rad_s : ndarray, shape (N, 3)
        Angular velocity, rad/s.
    accel_m_s2 : ndarray, shape (N, 3)
        Linear acceleration (specific force as given by the source), m/s^2.
    frame_id : str
        ``frame_id`` of ``/head/imu`` (``head`` for a sensor at the head CG).
    reference_gyro_rad_s, reference_accel_m_s2 : ndarray, shape (N, 3), optional
        Reference sensor at the head CG (``/head/kinematics_reference``, frame ``head``),
        sampled at the same times.
    gyro_noise_rad_s, accel_noise_m_s2 : float, optional
        Noise standard deviations stated by the source; written as diagonal covariances.
    metadata : dict of str -> str
        Provenance written into the bag's ``brain_motion.import`` metadata record.
    """

    name: str
    t_s: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray
    frame_id: str = "head"
    reference_gyro_rad_s: np.ndarray | None = None
    reference_accel_m_s2: np.ndarray | None = None
    gyro_noise_rad_s: float | None = None
    accel_noise_m_s2: float | None = None
    metadata: dict = field(default_factory=dict)

    def check(self, path) -> None:
        """Raise ImporterError (naming ``path``) unless shapes, finiteness and times are sane."""
        t = np.asarray(self.t_s, float)
        n = t.shape[0] if t.ndim == 1 else -1
        if n < 2:
            raise ImporterError(path, "fewer than 2 samples")
        arrays = [("angular velocity", self.gyro_rad_s), ("acceleration", self.accel_m_s2)]
        if self.reference_gyro_rad_s is not None or self.reference_accel_m_s2 is not None:
            arrays += [("reference angular velocity", self.reference_gyro_rad_s),
                       ("reference acceleration", self.reference_accel_m_s2)]
        for what, a in arrays:
            if a is None or np.shape(a) != (n, 3):
                raise ImporterError(path, f"{what} has shape {np.shape(a)}, expected ({n}, 3)")
            if not np.all(np.isfinite(a)):
                raise ImporterError(path, f"non-finite value in the {what}")
        if not np.all(np.isfinite(t)):
            raise ImporterError(path, "non-finite time value")
        if np.any(np.diff(t) <= 0.0):
            k = int(np.argmax(np.diff(t) <= 0.0))
            raise ImporterError(path, f"time not strictly increasing at sample {k + 1}")


def stamps_ns(t_s, time_offset_s: float = DEFAULT_TIME_OFFSET_S) -> list[int]:
    """Stamps in ns: ``round((t_s + time_offset_s) * 1e9)`` per sample (Python ints).

    The sum is formed in float64 before rounding, so times given with up to 9 decimals
    and |t + offset| < ~1e6 s map to the exact ns they spell.
    """
    t = np.asarray(t_s, dtype=float) + float(time_offset_s)
    return [int(x) for x in np.rint(t * 1e9).astype(np.int64)]


def pre_impact_mean_accel_norm(t_s, accel_m_s2, window_s: float = 0.01) -> float:
    """|mean acceleration| over the first ``window_s`` of the series, m/s^2 (for the record)."""
    t = np.asarray(t_s, float)
    k = max(2, int(np.searchsorted(t, t[0] + window_s)))
    return float(np.linalg.norm(np.asarray(accel_m_s2)[:k].mean(axis=0)))


def _cov(sigma):
    if sigma is None:
        return (0.0,) * 9
    v = float(sigma) ** 2
    return (v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v)


def _add_metadata(w: BagWriter, name: str, data: dict) -> None:
    add = getattr(w, "add_metadata", None)
    if add is not None:
        add(name, data)
    else:  # BagWriter has no public hook (yet): use its mcap writer
        w._w.add_metadata(name=name, data=data)


def write_series_bags(outdir, series, time_offset_s: float = DEFAULT_TIME_OFFSET_S,
                      source_path=None) -> list[Path]:
    """One bag per series, ``outdir/<series.name>.mcap`` (see :func:`write_series_bag`);
    returns the paths in the order of ``series``. ``outdir`` must be a directory."""
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise ImporterError(outdir, "output must be a directory")
    return [write_series_bag(outdir / f"{s.name}.mcap", s, time_offset_s, source_path=source_path)
            for s in series]


def write_series_bag(path, series: ImuSeries, time_offset_s: float = DEFAULT_TIME_OFFSET_S,
                     source_path=None) -> Path:
    """Write ``series`` as a contract bag at ``path`` (atomic); returns the path.

    Messages are written in stamp order, ``/head/imu`` before ``/head/kinematics_reference``
    at equal stamps; ``log_time`` = ``header.stamp``. Raises ImporterError (naming
    ``source_path`` or ``path``) if the series is not sane or a stamp would be negative.
    """
    src = source_path if source_path is not None else path
    series.check(src)
    stamps = stamps_ns(series.t_s, time_offset_s)
    if stamps[0] < 0:
        raise ImporterError(src, f"first sample time {float(series.t_s[0]):g} s + offset "
                                 f"{time_offset_s:g} s gives a negative stamp")
    gcov = _cov(series.gyro_noise_rad_s)
    acov = _cov(series.accel_noise_m_s2)
    gyro = np.asarray(series.gyro_rad_s, float).tolist()
    acc = np.asarray(series.accel_m_s2, float).tolist()
    has_ref = series.reference_gyro_rad_s is not None
    if has_ref:
        rgyro = np.asarray(series.reference_gyro_rad_s, float).tolist()
        racc = np.asarray(series.reference_accel_m_s2, float).tolist()
    meta = {str(k): str(v) for k, v in series.metadata.items()}
    meta.setdefault("frame_id", series.frame_id)
    meta["time_offset_s"] = repr(float(time_offset_s))
    meta["stamp_rule"] = "header.stamp = log_time = round((t_source + time_offset_s) * 1e9) ns"
    meta["samples"] = str(len(stamps))
    meta["pre_impact_mean_accel_norm_m_s2"] = "%.4g" % pre_impact_mean_accel_norm(
        series.t_s, series.accel_m_s2)
    enc = cdr.encode_imu
    zero = (0.0,) * 9
    with BagWriter(path) as w:
        _add_metadata(w, METADATA_NAME, meta)
        for i, s in enumerate(stamps):
            w.write(IMU_TOPIC, IMU_TYPE, s, enc(s, series.frame_id, gyro[i], acc[i], gcov, acov))
            if has_ref:
                w.write(REFERENCE_TOPIC, IMU_TYPE, s, enc(s, "head", rgyro[i], racc[i], zero, zero))
    return Path(path)
