"""Paired instrumented-mouthguard / reference-sensor set (NPZ) -> one contract bag per impact.

Input: an ``.npz`` (read with ``allow_pickle=False``: loading never executes code) with

* ``X_lin_x, X_lin_y, X_lin_z`` (g), ``X_vel_x, X_vel_y, X_vel_z`` (rad/s): the mouthguard;
* ``Y_lin_*``, ``Y_vel_*``: the reference sensor in the dummy's head (head CG);
* ``impact_id`` (impacts,): the impact's index in the source,

each kinematic array of shape (impacts, samples), sampled at ``rate_hz`` (1 kHz for
the Zhan et al. mg_denoising set), in SAE J211 axes (x anterior, y right, z inferior).
Both sensors' linear accelerations are given at the head CG (the source transformed
them).

Output: ``<prefix>_<impact_id:04d>.mcap`` (default prefix ``impact``) with ``/head/imu`` =
the mouthguard (frame ``mouthguard``) and ``/head/kinematics_reference`` = the reference
(frame ``head``): y and z negated (J211 -> REP-103), g -> m/s^2 (x 9.80665). There is no
time column: sample k is at t = k / rate_hz, stamp = (t + time_offset_s) s. Gravity is
not stated by the source (the bag's metadata says so); nothing is added or removed.

``reference_as_imu=True`` writes the reference as ``/head/imu`` (frame ``head``) instead,
without a reference topic: the same impacts seen by the trusted sensor, for comparing
the estimator's output driven by each sensor.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .to_bag import (DEFAULT_TIME_OFFSET_S, G0_M_S2, J211_TO_HEAD, ImporterError, ImuSeries,
                     write_series_bags)

__all__ = ["MOUTHGUARD_RATE_HZ", "read_mouthguard_pairs", "import_mouthguard_pairs"]

#: Sample rate of the mouthguard pairs set (source README), Hz.
MOUTHGUARD_RATE_HZ = 1000.0
_AXES = ("x", "y", "z")
# what np.load / NpzFile access raise on damaged archives (seen when fuzzing them)
_LOAD_ERRORS = (OSError, ValueError, EOFError, KeyError, MemoryError, zipfile.BadZipFile,
                zlib.error, NotImplementedError)


def _keys(prefix):
    return [f"{prefix}_lin_{a}" for a in _AXES] + [f"{prefix}_vel_{a}" for a in _AXES]


def read_mouthguard_pairs(path, rate_hz: float = MOUTHGUARD_RATE_HZ,
                          reference_as_imu: bool = False, prefix: str = "impact") -> list[ImuSeries]:
    """Read the NPZ into one ImuSeries per impact (head-frame axes, SI units).

    Raises ImporterError naming ``path`` for a missing/unreadable file, a missing key,
    arrays of unequal or wrong shape, non-numeric or non-finite values, duplicate ids.
    """
    path = os.fspath(path)
    if not (rate_hz > 0.0 and np.isfinite(rate_hz)):
        raise ImporterError(path, f"bad sample rate {rate_hz!r} Hz")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except FileNotFoundError:
        raise ImporterError(path, "no such file") from None
    except OSError as exc:
        raise ImporterError(path, f"cannot read file ({exc.strerror})") from None
    if not magic:
        raise ImporterError(path, "empty file")
    if magic == b"\x93NUMPY":
        raise ImporterError(path, "a single .npy array, expected an .npz archive of named arrays")
    if magic[:4] != b"PK\x03\x04":
        raise ImporterError(path, "not an .npz archive (no zip signature)")
    try:
        npz = np.load(path, allow_pickle=False)
    except _LOAD_ERRORS as exc:
        raise ImporterError(path, f"not a readable .npz file ({type(exc).__name__}: {exc})") from None
    with npz:
        need = _keys("X") + _keys("Y") + ["impact_id"]
        missing = [k for k in need if k not in npz.files]
        if missing:
            raise ImporterError(path, f"missing array(s) {', '.join(missing)}")
        try:
            arrays = {k: npz[k] for k in need}
        except _LOAD_ERRORS as exc:
            raise ImporterError(path, f"cannot load arrays ({type(exc).__name__}: {exc})") from None
    ids = arrays.pop("impact_id")
    if ids.ndim != 1 or ids.dtype.kind not in "iu":
        raise ImporterError(path, f"impact_id must be 1-D integers, got shape {ids.shape} dtype {ids.dtype}")
    shape = arrays["X_lin_x"].shape
    for k, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise ImporterError(path, f"{k} is not numeric (dtype {a.dtype})")
        if a.ndim != 2 or a.shape != shape:
            raise ImporterError(path, f"{k} has shape {a.shape}, expected {shape} (impacts, samples)")
        if not np.all(np.isfinite(a)):
            raise ImporterError(path, f"non-finite value in {k}")
    if shape[0] != ids.shape[0]:
        raise ImporterError(path, f"{shape[0]} impacts in the arrays but {ids.shape[0]} impact_id values")
    if len(set(ids.tolist())) != ids.shape[0]:
        raise ImporterError(path, "duplicate impact_id values")
    if shape[1] < 2:
        raise ImporterError(path, "fewer than 2 samples per impact")
    sign = np.asarray(J211_TO_HEAD)

    def stack(prefix, kind, factor):
        return np.stack([arrays[f"{prefix}_{kind}_{a}"] for a in _AXES], axis=-1) * (sign * factor)

    mg_w, mg_a = stack("X", "vel", 1.0), stack("X", "lin", G0_M_S2)
    ref_w, ref_a = stack("Y", "vel", 1.0), stack("Y", "lin", G0_M_S2)
    t = np.arange(shape[1]) / float(rate_hz)
    base = {
        "format": "mouthguard pairs NPZ (X_* mouthguard, Y_* reference)",
        "source_file": os.path.basename(path),
        "sample_rate_hz": repr(float(rate_hz)),
        "axes": "source SAE J211 (x anterior, y right, z inferior) -> head REP-103: y, z negated",
        "units": "lin g -> m/s^2 (x 9.80665), vel rad/s",
        "gravity": "not stated by the source; acceleration written as given",
        "time": "no time column: sample k at t = k / sample_rate_hz",
    }
    out = []
    for i, iid in enumerate(ids.tolist()):
        meta = dict(base, impact_id=str(iid))
        name = f"{prefix}_{iid:04d}"
        if reference_as_imu:
            meta["imu_source"] = "reference sensor (Y_*) at the head CG"
            out.append(ImuSeries(name, t, ref_w[i], ref_a[i], "head", metadata=meta))
        else:
            meta["imu_source"] = "mouthguard (X_*), acceleration given at the head CG"
            out.append(ImuSeries(name, t, mg_w[i], mg_a[i], "mouthguard",
                                 reference_gyro_rad_s=ref_w[i], reference_accel_m_s2=ref_a[i],
                                 metadata=meta))
    return out


def import_mouthguard_pairs(path, outdir, rate_hz: float = MOUTHGUARD_RATE_HZ,
                            time_offset_s: float = DEFAULT_TIME_OFFSET_S,
                            reference_as_imu: bool = False, prefix: str = "impact") -> list[Path]:
    """Write one bag per impact into ``outdir``; returns the bag paths in impact order."""
    series = read_mouthguard_pairs(path, rate_hz, reference_as_imu, prefix)
    return write_series_bags(outdir, series, time_offset_s, source_path=path)
