"""MATLAB head-kinematics structs (``impact`` 1xN, fields ``t``, ``ang_vel``, ``ang_acc``,
``lin_acc_CG``) -> one contract bag per impact.

This is the input layout of the Zhan et al. deep-learning head model
(github.com/xzhan96-stf/Deep-learning-head-model-for-real-time-estimation-of-entire-brain-deformation-in-concussion,
``X/Example_kinematics.mat``, Apache-2.0): per impact ``t`` (T x 1, s), ``ang_vel``
(T x 3, rad/s), ``ang_acc`` (T x 3, rad/s^2), ``lin_acc_CG`` (T x 3, g, at the head CG).
Only ``t``, ``ang_vel`` and ``lin_acc_CG`` are required; ``ang_acc`` is not an Imu field
and is only checked for shape when present.

Axes: the source does not state them. The default ``axes="sae_j211"`` assumes the SAE
J211 head frame (x anterior, y right, z inferior) used by the same author's
mouthguard data set (mg_denoising README) and by the Stanford instrumented-mouthguard
pipeline, so y and z are negated into REP-103; ``axes="rep103"`` keeps them. This is an
assumption and is written as such into each bag's metadata.

Output: ``<prefix>_impact<k>.mcap`` (k = 1-based index in the struct; prefix defaults to
the file stem) with ``/head/imu`` = ang_vel and lin_acc_CG * 9.80665 (frame ``head``,
the data are at the CG) and, with ``reference=True`` (default), the identical
``/head/kinematics_reference`` (the CG kinematics are the reference). Stamps:
``t + time_offset_s``. Gravity: the accelerations start at about 0 g (first 10 ms mean
|a| 0.31 and 0.36 m/s^2 for the two example impacts, against 9.81 for 1 g), i.e. gravity
is removed in the source; it is not added back.

Loading uses ``scipy.io.loadmat`` (MATLAB 5/7 files: data only, nothing is executed);
v7.3 (HDF5) files are refused with a one-line error.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

from .to_bag import (DEFAULT_TIME_OFFSET_S, G0_M_S2, J211_TO_HEAD, ImporterError, ImuSeries,
                     write_series_bags)

__all__ = ["read_kinematics_mat", "import_kinematics_mat", "AXES_CHOICES"]

AXES_CHOICES = ("sae_j211", "rep103")
# what scipy.io.loadmat raises on damaged or non-MAT bytes (seen when fuzzing it)
_LOAD_ERRORS = (ValueError, TypeError, IndexError, KeyError, OSError, EOFError, MemoryError,
                zlib.error, struct.error)


def _field(path, rec, k, name, required=True):
    names = rec.dtype.names or ()
    if name not in names:
        if required:
            raise ImporterError(path, f"impact({k}) has no field '{name}' (fields: {', '.join(names)})")
        return None
    a = rec[name]
    if isinstance(a, np.ndarray) and a.dtype == object and a.size == 1:
        a = a.item()
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise ImporterError(path, f"impact({k}).{name} is not numeric (dtype {a.dtype})")
    return a.astype(float)


def _n_by_3(path, k, name, a, n):
    if a.shape == (3, n) and n != 3:
        a = a.T
    if a.shape != (n, 3):
        raise ImporterError(path, f"impact({k}).{name} has shape {a.shape}, expected ({n}, 3)")
    return a


def read_kinematics_mat(path, axes: str = "sae_j211", prefix: str | None = None,
                        reference: bool = True) -> list[ImuSeries]:
    """Read every impact of the struct ``impact`` into an ImuSeries (SI, head-frame axes).

    Raises ImporterError naming ``path``: file missing or not a MATLAB 5/7 file, no
    ``impact`` struct, a missing field, wrong shapes, non-finite values, time not
    strictly increasing.
    """
    import scipy.io as sio

    path = os.fspath(path)
    if axes not in AXES_CHOICES:
        raise ImporterError(path, f"unknown axes '{axes}' (choose {', '.join(AXES_CHOICES)})")
    if not os.path.isfile(path):
        raise ImporterError(path, "no such file")
    try:
        m = sio.loadmat(path, squeeze_me=False, struct_as_record=True)
    except NotImplementedError:
        raise ImporterError(path, "MATLAB v7.3 (HDF5) file: save it with -v7 to import") from None
    except (sio.matlab.MatReadError,) + _LOAD_ERRORS as exc:
        raise ImporterError(path, f"not a MATLAB .mat file ({type(exc).__name__}: "
                                  f"{' '.join(str(exc).split())[:120]})") from None
    if "impact" not in m:
        found = [k for k in m if not k.startswith("__")]
        raise ImporterError(path, f"no struct 'impact' (variables: {', '.join(found) or 'none'})")
    imp = m["impact"]
    if not isinstance(imp, np.ndarray) or imp.dtype.names is None:
        raise ImporterError(path, "'impact' is not a struct array")
    recs = imp.ravel()
    if recs.size == 0:
        raise ImporterError(path, "'impact' is empty")
    sign = np.asarray(J211_TO_HEAD) if axes == "sae_j211" else np.ones(3)
    prefix = prefix or os.path.splitext(os.path.basename(path))[0]
    out = []
    for k0, rec in enumerate(recs):
        k = k0 + 1
        t = _field(path, rec, k, "t").ravel()
        n = t.shape[0]
        w = _n_by_3(path, k, "ang_vel", _field(path, rec, k, "ang_vel"), n)
        a = _n_by_3(path, k, "lin_acc_CG", _field(path, rec, k, "lin_acc_CG"), n)
        alpha = _field(path, rec, k, "ang_acc", required=False)
        if alpha is not None:
            _n_by_3(path, k, "ang_acc", alpha, n)
        w = w * sign
        a = a * (sign * G0_M_S2)
        meta = {
            "format": "MATLAB kinematics struct (impact: t, ang_vel, ang_acc, lin_acc_CG)",
            "source_file": os.path.basename(path),
            "impact_index": str(k),
            "axes": ("assumed SAE J211 (x anterior, y right, z inferior; not stated by the "
                     "source) -> head REP-103: y, z negated") if axes == "sae_j211"
                    else "taken as REP-103 head frame (no change)",
            "units": "ang_vel rad/s; lin_acc_CG g -> m/s^2 (x 9.80665)",
            "gravity": "removed in the source (accelerations start at ~0 g); not added back",
            "location": "head CG",
        }
        s = ImuSeries(f"{prefix}_impact{k}", t, w, a, "head", metadata=meta)
        if reference:
            s.reference_gyro_rad_s = w
            s.reference_accel_m_s2 = a
        s.check(path)
        out.append(s)
    return out


def import_kinematics_mat(path, outdir, axes: str = "sae_j211", prefix: str | None = None,
                          reference: bool = True,
                          time_offset_s: float = DEFAULT_TIME_OFFSET_S) -> list[Path]:
    """Write one bag per impact into ``outdir``; returns the bag paths."""
    series = read_kinematics_mat(path, axes, prefix, reference)
    return write_series_bags(outdir, series, time_offset_s, source_path=path)
