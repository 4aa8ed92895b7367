"""Impacts from contract bags, on a uniform time grid.

An impact is a burst of ``/head/imu`` samples separated from the next by a stamp gap of
at least ``gap_s`` (0.5 s, the bag contract), or a separate bag. Within an impact every
stream is put on the IMU's own uniform grid ``t_k = t_0 + k dt`` (``dt`` = median IMU
stamp interval): the IMU by linear interpolation (the identity for evenly stamped
data), ``/head/kinematics_reference`` and ``/head/brain_rotation_measured`` by linear
interpolation inside their own span and NaN outside it (NaN = not measured; residuals
skip it).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..io import cdr
from ..io.bags import (BRAIN_MEASURED_TOPIC, IMU_TOPIC, REFERENCE_TOPIC, BagError, INPUT_TOPICS,
                       bag_name, discover_bags, read_messages, ReadReport)

__all__ = ["Impact", "load_impacts", "detect_layer", "split_impacts", "disjoint_parts", "GAP_S", "DatasetError"]

#: Stamp gap that separates two impacts in one bag, s (bag contract).
GAP_S = 0.5
#: Shortest usable impact, samples.
MIN_SAMPLES = 20


class DatasetError(ValueError):
    """Bags that cannot be used for identification; one-line message."""


@dataclass
class Impact:
    """One impact on a uniform grid (head frame for references, SI units).

    Attributes
    ----------
    name : str
        ``<bag>#<index>`` (index of the burst in its bag, from 0).
    t_s : ndarray (N,)
        Grid times relative to ``t0_ns``, s.
    t0_ns : int
        Stamp of the first IMU sample, ns.
    dt_s : float
        Grid interval, s.
    gyro : ndarray (N, 3)
        IMU angular velocity, sensor frame, rad/s.
    accel : ndarray (N, 3)
        IMU specific force, sensor frame, m/s^2.
    ref_gyro, ref_accel : ndarray (N, 3) or None
        Reference angular velocity (rad/s) and specific force (m/s^2) at the head CG,
        head frame; NaN where not measured.
    brain : ndarray (N,) or None
        Measured sagittal brain rotation relative to the skull (``vector.y``), rad; NaN
        where not measured.
    """

    name: str
    t_s: np.ndarray
    t0_ns: int
    dt_s: float
    gyro: np.ndarray
    accel: np.ndarray
    ref_gyro: Optional[np.ndarray] = None
    ref_accel: Optional[np.ndarray] = None
    brain: Optional[np.ndarray] = None

    @property
    def n(self) -> int:
        return int(self.t_s.size)


def _bursts(stamps: np.ndarray, gap_s: float) -> list[tuple[int, int]]:
    cuts = np.nonzero(np.diff(stamps) >= int(round(gap_s * 1e9)))[0]
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts + 1, [stamps.size]])
    return list(zip(starts.tolist(), ends.tolist()))


def _on_grid(t_grid: np.ndarray, t_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (M,) or (M, k) at ``t_grid``; NaN outside."""
    out = np.full((t_grid.size,) + values.shape[1:], np.nan)
    if t_s.size == 0:
        return out
    inside = (t_grid >= t_s[0] - 1e-9) & (t_grid <= t_s[-1] + 1e-9)
    if values.ndim == 1:
        out[inside] = np.interp(t_grid[inside], t_s, values)
    else:
        for j in range(values.shape[1]):
            out[inside, j] = np.interp(t_grid[inside], t_s, values[:, j])
    return out


def _read_bag(path: Path):
    report = ReadReport(str(path))
    imu, ref, brain = [], [], []
    for msg in read_messages(path, dict(INPUT_TOPICS), report):
        try:
            if msg.topic == IMU_TOPIC or msg.topic == REFERENCE_TOPIC:
                s = cdr.decode_imu(msg.data)
                row = (s.stamp_ns, *s.angular_velocity, *s.linear_acceleration)
                (imu if msg.topic == IMU_TOPIC else ref).append(row)
            elif msg.topic == BRAIN_MEASURED_TOPIC:
                stamp, _frame, v = cdr.decode_vector3_stamped(msg.data)
                brain.append((stamp, v[1]))
        except cdr.CdrError:
            continue  # a malformed message is not a measurement

    def arr(rows, k):
        if not rows:
            return np.zeros((0,), np.int64), np.zeros((0, k))
        rows.sort(key=lambda r: r[0])
        st = np.array([r[0] for r in rows], dtype=np.int64)
        keep = np.concatenate([[True], np.diff(st) > 0])  # drop duplicate stamps
        vals = np.array([r[1:] for r in rows], dtype=float)[keep]
        finite = np.all(np.isfinite(vals), axis=1)
        return st[keep][finite], vals[finite]

    return arr(imu, 6), arr(ref, 6), arr(brain, 1), report


def load_impacts(path, gap_s: float = GAP_S) -> list[Impact]:
    """All impacts of the bags under ``path`` (a bag, a rosbag2 dir, or a dir of bags).

    Raises
    ------
    DatasetError
        No bag, or no ``/head/imu`` sample in any bag (one-line reason).
    """
    try:
        bags = discover_bags(path)
    except BagError as exc:
        raise DatasetError(str(exc)) from None
    impacts: list[Impact] = []
    for bag in bags:
        try:
            (st, imu), (rst, ref), (bst, br), _rep = _read_bag(bag)
        except BagError as exc:
            raise DatasetError(str(exc)) from None
        for idx, (a, b) in enumerate(_bursts(st, gap_s)):
            if b - a < MIN_SAMPLES:
                continue
            s = st[a:b]
            t0 = int(s[0])
            ts = (s - t0) * 1e-9
            dt = float(np.median(np.diff(ts)))
            n = int(np.floor(ts[-1] / dt + 1e-6)) + 1
            grid = np.arange(n) * dt
            vals = _on_grid(grid, ts, imu[a:b])
            lo, hi = s[0] - int(gap_s * 5e8), s[-1] + int(gap_s * 5e8)
            ref_g = ref_a = brain = None
            m = (rst >= lo) & (rst <= hi)
            if np.any(m):
                rv = _on_grid(grid, (rst[m] - t0) * 1e-9, ref[m])
                ref_g, ref_a = rv[:, :3], rv[:, 3:]
            m = (bst >= lo) & (bst <= hi)
            if np.any(m):
                brain = _on_grid(grid, (bst[m] - t0) * 1e-9, br[m][:, 0])
            impacts.append(Impact(f"{bag_name(Path(bag))}#{idx}", grid, t0, dt, vals[:, :3],
                                  vals[:, 3:], ref_g, ref_a, brain))
    if not impacts:
        raise DatasetError(f"{path}: no impact with at least {MIN_SAMPLES} samples on {IMU_TOPIC}")
    return impacts


def detect_layer(impacts: list[Impact], layer: str | None = None) -> str:
    """``"brain"`` if any impact has a measured brain rotation, else ``"sensing"`` if any
    has a reference; ``layer`` forces one (checked). Raises DatasetError."""
    has_brain = [i for i in impacts if i.brain is not None and np.isfinite(i.brain).sum() >= MIN_SAMPLES]
    has_ref = [i for i in impacts if i.ref_gyro is not None and np.isfinite(i.ref_gyro).all(axis=1).sum() >= MIN_SAMPLES]
    if layer is None:
        if has_brain:
            return "brain"
        if has_ref:
            return "sensing"
        raise DatasetError(f"no {BRAIN_MEASURED_TOPIC} and no {REFERENCE_TOPIC} in the bags: "
                           "nothing to compare the model against")
    if layer == "brain" and not has_brain:
        raise DatasetError(f"layer brain needs {BRAIN_MEASURED_TOPIC}; none in the bags")
    if layer == "sensing" and not has_ref:
        raise DatasetError(f"layer sensing needs {REFERENCE_TOPIC}; none in the bags")
    if layer not in ("brain", "sensing"):
        raise DatasetError(f"layer must be brain or sensing, got {layer!r}")
    return layer


def usable(impacts: list[Impact], layer: str) -> list[Impact]:
    """The impacts that carry the comparison signal of ``layer``."""
    if layer == "brain":
        return [i for i in impacts if i.brain is not None and np.isfinite(i.brain).sum() >= MIN_SAMPLES]
    return [i for i in impacts if i.ref_gyro is not None
            and np.isfinite(i.ref_gyro).all(axis=1).sum() >= MIN_SAMPLES]


def split_impacts(impacts: list[Impact], test_fraction: float = 1.0 / 3.0):
    """Deterministic split by impact: ``(train, test)``.

    Each impact gets the key ``crc32(name)`` (a fixed hash of its name, not of its
    position or content); the ``round(test_fraction * n)`` impacts with the smallest
    keys are the test set (at least one in each set). Never splits an impact's samples.
    """
    n = len(impacts)
    if n < 2:
        raise DatasetError(f"need at least 2 impacts to split into train and test, got {n}")
    keys = sorted(range(n), key=lambda i: (zlib.crc32(impacts[i].name.encode()), impacts[i].name))
    m = min(max(int(round(test_fraction * n)), 1), n - 1)
    test_idx = set(keys[:m])
    train = [imp for i, imp in enumerate(impacts) if i not in test_idx]
    test = [imp for i, imp in enumerate(impacts) if i in test_idx]
    return train, test


def disjoint_parts(impacts: list[Impact], parts: int = 2) -> list[list[Impact]]:
    """Disjoint parts of the impacts for a "same answer on every part" check: ranked by
    ``crc32(name)`` (as :func:`split_impacts` and the folds rank them) and dealt
    round-robin, so part p holds every ``parts``-th impact of that order. Interleaved by
    name hash, not by position or id: a block of consecutive ids (e.g. a session with its
    own static offsets) is spread over all parts instead of landing in one."""
    if parts < 2 or len(impacts) < 2 * parts:
        raise DatasetError(f"need at least {2 * parts} impacts for {parts} disjoint parts, got {len(impacts)}")
    keys = sorted(range(len(impacts)), key=lambda i: (zlib.crc32(impacts[i].name.encode()), impacts[i].name))
    return [[impacts[i] for i in keys[p::parts]] for p in range(parts)]
