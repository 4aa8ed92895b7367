"""The per-sample pipeline: one IMU sample in, brain state and injury risk out.

This is the one piece of code that both the live node (``brain_motion_node.ros.node``) and
the offline evaluation (``brain-motion evaluate``) run, sample by sample, so a bag
evaluated offline gives the same numbers as the node that saw it live.

Per sample::

    validate (finite, stamp order)  -> rejected with a reason, or
    SkullKinematicsEstimator.step   -> skull omega, alpha (Kalman), specific force at CG
    ImpactSegmenter.update          -> impact id, start / end events
    brain model step                -> theta_b, theta_b_dot (constrained 1-DOF, Laksari 2015)
                                       in the sagittal, coronal and axial planes
                                       (model/planes.py; theta stays the sagittal value)
    theta variance                  -> propagated through the linearized model, per plane
    impact metrics                  -> peak theta per plane, BrIC, DAMAGE, HIC15, peaks;
                                       RiskFlag on the combined rotation of the planes

Accounting: every sample handed to :meth:`Pipeline.process` is counted in
``samples_in`` and ends up either in ``processed`` or in ``rejected[reason]``, except the
one sample that may be held while a stamp jump waits for confirmation (``pending``):
``samples_in == processed + sum(rejected.values()) + pending`` always holds, and
``pending`` is 0 after :meth:`Pipeline.finish`.

Rejection reasons (docs/reliability.md has the full rules):

- ``non_finite``: a NaN or infinite angular velocity or linear acceleration value, or a
  non-finite stamp. A sample with a bad value is not a measurement; the models bridge
  the gap to the next valid sample (the next dt covers it).
- ``duplicate_stamp``: the stamp equals the last processed one.
- ``out_of_order``: the stamp is older than the last processed one (and not a confirmed
  clock reset).
- ``stamp_jump``: the stamp jumped forward by ``gap_s`` or more and the next sample went
  back before it (a glitch, not a new timeline).
- ``implausible``: a finite value far beyond any sensor's range: ``|angular velocity|``
  above :data:`IMPLAUSIBLE_GYRO_RAD_S` or ten times the configured gyro full scale
  (whichever is larger), ``|specific force|`` above :data:`IMPLAUSIBLE_ACCEL_M_S2` or ten
  times the accelerometer full scale. Such a value is a corrupted word, not a saturated
  reading (saturation is at full scale, and is processed with the filter update skipped).
- ``wrong_frame``: ``frame_id`` differs from the configured ``sensor_frame_id``.
- ``second_source``: the sample comes from another sensor than the one this pipeline
  locked onto: another ``frame_id`` than the first valid sample's (when no
  ``sensor_frame_id`` is configured), or a second clock interleaved with the locked one
  (rejected samples whose stamps form a steady timeline of their own,
  :data:`SECOND_CLOCK_CONFIRM` in a row; the ones counted before the confirmation as
  ``out_of_order`` / ``stamp_jump`` are moved to ``second_source``). Two sensors are
  never merged into one brain: a second sensor belongs on its own topic.
- ``malformed``: the message bytes could not be decoded (counted by the caller through
  :meth:`Pipeline.reject`).
- ``overload``: the live node shed the sample because it was saturated and falling behind
  (node parameter ``overload_max_lag_s``; never in offline evaluation).

Not rejections, but counted: saturated channels (the Kalman filter skips the update of
that axis), stamp gaps longer than ``gap_s`` (the impact ends, filters restart), forward
jumps, filter resets.
"""

from __future__ import annotations

import math
import os
from collections import deque
from copy import deepcopy
from dataclasses import asdict, dataclass, field, fields
from typing import NamedTuple

import numpy as np

from . import plausibility
from .estimation import EstimatorConfig, SkullKinematicsEstimator
from . import kernels
from .impacts import _EPS_S as _SEG_EPS_S, ImpactEnded, ImpactSegmenter, ImpactStarted
from ..model import LinearBrainModel, load_params
from ..model.planes import PlaneModels, plane_params, plane_weights
from .uncertainty import _INV_LOG_BIN, PlanesThetaVariance
from .risk import OnlineDamage, OnlineHic15, RiskFlag, THETA_THRESHOLD_RAD, bric, damage_risk, DAMAGE_BETA_1_M

REJECT_REASONS = ("non_finite", "implausible", "duplicate_stamp", "out_of_order", "stamp_jump",
                  "wrong_frame", "second_source", "malformed", "overload")
IMPLAUSIBLE_GYRO_RAD_S = plausibility.GYRO_RAD_S  # rad/s; docs in plausibility.py
IMPLAUSIBLE_ACCEL_M_S2 = plausibility.ACCEL_M_S2  # m/s^2
#: rejected samples on one steady timeline of their own that make a second clock
SECOND_CLOCK_CONFIRM = 8
#: the second sample of a timeline is held for confirmation if it is further ahead than
#: this (no interval known yet; 20 ms is a 50 Hz period, slower than any impact sensor)
FIRST_STEP_HOLD_NS = 20_000_000


def implausible_limits(estimator_config) -> tuple[float, float]:
    """(gyro rad/s, accel m/s^2) magnitudes per axis beyond which a value is implausible."""
    return plausibility.limits(estimator_config.gyro_full_scale_rad_s,
                               estimator_config.accel_full_scale_m_s2)
G0 = 9.80665


@dataclass
class SegmenterConfig:
    """Impact segmentation (see ImpactSegmenter): thresholds on the gravity-removed
    linear acceleration norm at the CG (m/s^2) and the angular acceleration norm (rad/s^2)."""

    lin_threshold_m_s2: float = 10.0 * G0
    ang_threshold_rad_s2: float = 1000.0
    pre_trigger_s: float = 0.02
    quiet_time_s: float = 0.1
    gap_s: float = 0.5
    max_duration_s: float = 2.0


@dataclass
class PipelineConfig:
    """Everything that fixes the per-sample processing (SI units).

    model_params: a bundled parameter set name ('default', 'subject1', ...) or a YAML path.
    model: 'nonlinear' (the constrained 1-DOF model, the product's baseline) or 'linear'.
    sensor_frame_id: if not empty, samples with another frame_id are rejected.
    output_frame_id: frame_id of the published states (the head frame).
    risk_period_s: an InjuryRisk record is emitted at this period during an impact (and at
        impact start, when the flag rises and at impact end).
    theta_threshold_rad: the flag threshold on the combined rotation of the three planes
        (sagittal equivalent, risk.RiskFlag; docs/risk.md).
    clock_reset_s: a stamp at least this far behind the last one, confirmed by the next
        sample, is a sensor clock reset (new timeline) rather than an out-of-order sample.
    """

    model_params: str = "default"
    model: str = "nonlinear"
    sensor_frame_id: str = ""
    output_frame_id: str = "head"
    risk_period_s: float = 0.01
    theta_threshold_rad: float = THETA_THRESHOLD_RAD
    clock_reset_s: float = 1.0
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)

    def flat(self) -> dict:
        """Flat ``{name: value}`` view (ROS parameter names, groups joined by '.')."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("estimator", "segmenter"):
                for k, x in asdict(v).items():
                    out[f"{f.name}.{k}"] = _to_param(x)
            else:
                out[f.name] = v
        return out

    @classmethod
    def from_flat(cls, values: dict) -> "PipelineConfig":
        """Build from a flat mapping (unknown keys raise ValueError naming them)."""
        base = cls().flat()
        unknown = sorted(set(values) - set(base))
        if unknown:
            raise ValueError("unknown parameter(s): " + ", ".join(unknown))
        merged = {**base, **values}
        est, seg, top = {}, {}, {}
        for k, v in merged.items():
            if k.startswith("estimator."):
                est[k.split(".", 1)[1]] = v
            elif k.startswith("segmenter."):
                seg[k.split(".", 1)[1]] = v
            else:
                top[k] = v
        if "sensor_to_head_rotation" in est:
            r = [float(x) for x in est["sensor_to_head_rotation"]]
            if len(r) != 9:
                raise ValueError("estimator.sensor_to_head_rotation needs 9 numbers (row-major 3x3)")
            est["sensor_to_head_rotation"] = (tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9]))
        if "lever_arm_m" in est:
            est["lever_arm_m"] = tuple(float(x) for x in est["lever_arm_m"])
        cfg = cls(**top, estimator=EstimatorConfig(**est), segmenter=SegmenterConfig(**seg))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.model not in ("nonlinear", "linear"):
            raise ValueError(f"model must be 'nonlinear' or 'linear', got {self.model!r}")
        if not (self.risk_period_s > 0 and math.isfinite(self.risk_period_s)):
            raise ValueError("risk_period_s must be positive")
        if not (self.theta_threshold_rad > 0 and math.isfinite(self.theta_threshold_rad)):
            raise ValueError("theta_threshold_rad must be positive and finite")
        if not (self.clock_reset_s > 0 and math.isfinite(self.clock_reset_s)):
            raise ValueError("clock_reset_s must be positive and finite")


def _to_param(x):
    if isinstance(x, (tuple, list)):
        flat = []
        for e in x:
            flat.extend(e if isinstance(e, (tuple, list)) else [e])
        return [float(e) for e in flat]
    return x


_new_tuple = tuple.__new__


class StateRecord(NamedTuple):
    """One ``/brain/state`` sample (SI; sagittal = about head +y, coronal = about +x,
    axial = about +z). The fields after ``impact_id`` are appended at the end of
    BrainState.msg, after its ``model`` string."""

    stamp_ns: int
    theta: float
    theta_rate: float
    theta_variance: float
    skull_angular_velocity: float
    skull_angular_acceleration: float
    skull_specific_force_x: float
    skull_specific_force_z: float
    impact_id: int
    theta_coronal: float = 0.0
    theta_axial: float = 0.0
    theta_rate_coronal: float = 0.0
    theta_rate_axial: float = 0.0
    theta_variance_coronal: float = 0.0
    theta_variance_axial: float = 0.0


class RiskRecord(NamedTuple):
    """One ``/brain/injury_risk`` message."""

    stamp_ns: int
    at_risk: bool
    risk: float
    peak_theta: float
    bric: float
    damage: float
    hic15: float
    peak_angular_velocity: float
    peak_angular_acceleration: float
    peak_linear_acceleration: float
    impact_id: int
    impact_complete: bool
    impact_incomplete: bool
    peak_theta_coronal: float = 0.0
    peak_theta_axial: float = 0.0
    peak_theta_combined: float = 0.0
    dominant_plane: str = ""


@dataclass
class ImpactSummary:
    """Per-impact result, as written to summary.json."""

    impact_id: int
    start_time_s: float
    trigger_time_s: float
    end_time_s: float = float("nan")
    end_reason: str = ""
    complete: bool = False
    samples: int = 0
    peak_theta_rad: float = 0.0
    peak_theta_coronal_rad: float = 0.0
    peak_theta_axial_rad: float = 0.0
    peak_theta_combined_rad: float = 0.0
    dominant_plane: str = ""
    at_risk: bool = False
    risk: float = 0.0
    bric: float = 0.0
    damage: float = 0.0
    damage_risk_ais2: float = 0.0
    hic15: float = 0.0
    peak_angular_velocity_rad_s: float = 0.0
    peak_angular_acceleration_rad_s2: float = 0.0
    peak_linear_acceleration_m_s2: float = 0.0
    # gyro at full scale (estimation.py, saturation.py): the clipped lobes reconstructed from
    # their flanks; per head axis the reconstructed peak |omega| and its standard deviation
    # (0 where nothing clipped). BrIC uses max(peak, reconstructed peak) per axis.
    gyro_clipped_samples: int = 0
    reconstructed_peak_omega_xyz_rad_s: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    reconstructed_peak_sigma_xyz_rad_s: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    clipped_spans: list = field(default_factory=list)
    # offline metrics on the filter classes of their definitions (offline_metrics.py),
    # computed by evaluate at the impact's end (None in the live node)
    offline_bric: float | None = None
    offline_damage: float | None = None
    offline_hic15: float | None = None
    offline_filter_classes: dict = field(default_factory=dict)


_SUMMARY_FIELDS = tuple(f.name for f in fields(ImpactSummary))


class _Impact:
    """Running metrics of the impact in progress (plain floats, hot path)."""

    __slots__ = ("summary", "wx", "wy", "wz", "w", "a", "lin", "d2", "hic", "last_risk_ns")

    def __init__(self, summary: ImpactSummary):
        self.summary = summary
        self.wx = self.wy = self.wz = self.w = self.a = self.lin = self.d2 = 0.0
        self.hic = OnlineHic15()
        self.last_risk_ns = -(1 << 62)

    def add(self, t, theta_abs, ox, oy, oz, a_norm, lin_norm, d2, theta_c=0.0, theta_a=0.0):
        if ox < 0.0: ox = -ox
        if oy < 0.0: oy = -oy
        if oz < 0.0: oz = -oz
        if ox > self.wx: self.wx = ox
        if oy > self.wy: self.wy = oy
        if oz > self.wz: self.wz = oz
        w = math.sqrt(ox * ox + oy * oy + oz * oz)
        if w > self.w: self.w = w
        if a_norm > self.a: self.a = a_norm
        if lin_norm > self.lin: self.lin = lin_norm
        if d2 > self.d2: self.d2 = d2
        self.hic.update(t, lin_norm)
        s = self.summary
        s.samples += 1
        if theta_abs > s.peak_theta_rad:
            s.peak_theta_rad = theta_abs


def _extend_tail(dq: deque, rows: np.ndarray, t_min: float, make) -> None:
    """``dq`` (entries ``(t, ...)``) after appending ``make(row)`` for each row of ``rows``
    (column 0: t, non-decreasing) and dropping its first entries while ``t < t_min``
    after each append, as the per-sample code does: only the rows that can be left are
    made. (``t_min`` only grows, so dropping with the last one is the same.)"""
    while dq and dq[0][0] < t_min:
        dq.popleft()
    j = int(np.searchsorted(rows[:, 0], t_min, side="left")) if not dq else 0
    dq.extend(make(r) for r in rows[j:].tolist())
    while dq[0][0] < t_min:
        dq.popleft()


class Pipeline:
    """Per-sample processing of one IMU stream. See the module docstring.

    Use::

        p = Pipeline(PipelineConfig())
        for msg in stream:
            state, risks = p.process(stamp_ns, frame_id, gyro, accel, gyro_cov, accel_cov)
        risks = p.finish()            # ends an open impact (marked incomplete)
        p.counters(), p.impacts       # accounting, per-impact summaries
    """

    #: samples per call of the compiled kernel (bounds its scratch rows)
    _FAST_CHUNK = 4096
    #: runs of at most this many samples append to the segmenter's buffer as they go
    _FAST_DIRECT = 32

    def __init__(self, config: PipelineConfig | None = None, record_series: bool = False,
                 fast: bool | None = None):
        """record_series: keep each impact's samples and compute the offline metrics on the
        filter classes of their definitions at its end (``evaluate``; the node does not).
        fast: offer :meth:`process_run` (the common case in ``kernels.quiet_run``); default:
        where the kernels are compiled, unless ``BRAIN_MOTION_FAST_PATH=0`` (the Python
        build of that kernel is for the tests, slower than :meth:`process`). Either way
        the numbers are the same."""
        self.config = config or PipelineConfig()
        self.config.validate()
        c = self.config
        self.params = load_params(c.model_params)
        self.model_name = f"laksari2015-1dof-{c.model}/{self.params.name}"
        self.estimator = SkullKinematicsEstimator(c.estimator)
        s = c.segmenter
        self.segmenter = ImpactSegmenter(
            lin_threshold_m_s2=s.lin_threshold_m_s2, ang_threshold_rad_s2=s.ang_threshold_rad_s2,
            pre_trigger_s=s.pre_trigger_s, quiet_time_s=s.quiet_time_s, gap_s=s.gap_s,
            max_duration_s=s.max_duration_s)
        # sagittal (the seed's model, unchanged), coronal and axial planes (model/planes.py),
        # stepped together (one kernel call for the nonlinear models)
        self.plane_params = plane_params(self.params)
        self.planes = PlaneModels(self.params, c.model)
        flt = self.estimator.filter
        self._clips = self.estimator.clips  # None without a declared gyro full scale
        self._rot_abs = tuple(tuple(abs(v) for v in row) for row in c.estimator.sensor_to_head_rotation)
        self._theta_var = PlanesThetaVariance(
            flt, [LinearBrainModel(self.plane_params[pl]) for pl in ("sagittal", "coronal", "axial")])
        self._var_memo = None
        self._gyro_var_default = c.estimator.gyro_noise_rad_s ** 2
        rot = c.estimator.sensor_to_head_rotation
        self._rot2 = tuple(tuple(v * v for v in row) for row in rot)
        self._rot2_y = self._rot2[1]
        self.damage = OnlineDamage()
        self.plane_weights = plane_weights(self.params, c.model)
        self.flag = RiskFlag(theta_threshold_rad=c.theta_threshold_rad,
                             plane_weights=self.plane_weights)
        self._risk_period_ns = int(c.risk_period_s * 1e9)
        self._frame = c.sensor_frame_id
        self._gyro_limit, self._accel_limit = implausible_limits(c.estimator)
        # second sources: the frame_id locked onto (first valid sample), frames seen besides
        self._locked_frame = None
        self.other_frames: dict[str, int] = {}
        # a candidate second clock: the last rejected stamp of a steady chain, its members
        # (reason each was counted as), and whether it is confirmed
        self._alien_last = None
        self._alien_members: list[str] = []
        self._alien_at = 0
        self.second_clock_samples = 0
        #: samples rejected for their stamp, frame or source (off the locked timeline)
        self.timeline_rejects = 0
        self.samples_in = 0
        self.processed = 0
        self.rejected = {r: 0 for r in REJECT_REASONS}
        self.events = {"stamp_gap": 0, "clock_reset": 0, "segments": 0, "no_baseline": 0,
                       "model_reset": 0}
        self._pending = None
        self._gap_ns = int(round(c.segmenter.gap_s * 1e9))
        self._clock_reset_ns = int(round(c.clock_reset_s * 1e9))
        # 4 x the locked stream's last sample interval (before the first interval: 20 ms,
        # a 50 Hz period; a second sample further ahead is held until the third confirms it)
        self._hold_ns = FIRST_STEP_HOLD_NS
        self.impacts: list[ImpactSummary] = []
        self._impact: _Impact | None = None
        # (t, omega head x, y, z, linear acceleration x, y, z) of the open impact and the
        # pre-trigger window before it (offline metrics)
        self._series = deque() if record_series else None
        self._series_keep_s = c.segmenter.pre_trigger_s + 0.01
        self._last_ns = None
        self._reset_dynamics()
        if fast is None:
            fast = kernels.COMPILED and os.environ.get("BRAIN_MOTION_FAST_PATH", "") != "0"
        self.fast = bool(fast)
        self._fast_const = self._fast_constants() if self.fast else None
        self._fast_pay = None
        self._use_kernel(kernels.quiet_run, kernels.QuietState)
        self._fast_calls = (self._theta_var.ratios, _new_tuple, StateRecord)
        # process_common: offers to decline after a kernel call that took nothing
        self._fast_skip = 0
        self._fast_backoff = 1

    def _use_kernel(self, kernel, state_class) -> None:
        """The common case runs in ``kernel`` (``kernels.quiet_run`` of one build) on a
        ``state_class`` (``kernels.QuietState`` of the same build)."""
        self._sync()
        self._fast_kernel = kernel
        self._fast_state = state_class()
        self._burst_args = None  # the short runs' arguments (_run_ready)
        self._fast_load = kernels.quiet_load if state_class is kernels.QuietState \
            else kernels.PURE["quiet_load"]
        self._fast_store = kernels.quiet_store if state_class is kernels.QuietState \
            else kernels.PURE["quiet_store"]
        #: 0: the per-sample classes hold the state and the kernel's copy is stale; 1: both
        #: hold the same; 2: the kernel's copy is newer (after runs of the common case)
        self._fast_live = 0

    def _sync(self) -> None:
        """Bring the per-sample classes up to date with the kernel's state (after runs of the
        node's bursts, which leave it in ``kernels.QuietState``): every method that reads
        them calls this first."""
        if getattr(self, "_fast_live", 0) != 2:
            return
        self._fast_live = 1
        est = self.estimator
        flt = est.filter
        planes = self.planes
        dmg = self.damage
        seg = self.segmenter
        (self._last_ns, self._hold_ns, seg._last_t, flt._x, flt._p, flt._innov, planes._s,
         planes._prev, dmg._q, dmg._u0, dmg.displacement_norm2, dmg._peak2, dmg._last_dt,
         dmg._last_c, self._var_memo, p00s, est.gyro_head, est._last_accel, est_t,
         flt._q_last_dt, flt._q_last) = self._fast_store(self._fast_state)
        self._p00, self._p00_c, self._p00_a = p00s
        est._missing = None
        est._accel_flag = False
        seg.impact_id = 0
        if self._clips is not None:
            est._t = est_t

    def sync_state(self) -> None:
        """Make the per-sample classes (``estimator``, ``planes``, ``damage``,
        ``segmenter``) hold the pipeline's current state, for a caller that reads them
        directly; the pipeline's own methods do it themselves."""
        self._sync()

    def _touch(self) -> None:
        """:meth:`_sync`, before the per-sample classes change (the kernel's copy goes stale)."""
        if self._fast_live == 2:
            self._sync()
        self._fast_live = 0

    def _fast_constants(self):
        """The constants of ``kernels.quiet_run`` (None: no fast path for this config)."""
        if self.config.model != "nonlinear":
            return None
        est = self.estimator
        flt = est.filter
        seg = self.segmenter
        dmg = self.damage
        rot = tuple(float(v) for row in est._rot for v in row)
        rot2 = tuple(float(v) for row in est._rot2 for v in row)
        if rot2 != tuple(float(v) for row in self._rot2 for v in row):
            return None
        return (float(self._gyro_limit), float(self._accel_limit), self._gap_ns,
                float(est._gyro_sat), float(est._accel_sat), bool(est._rot_identity), rot, rot2,
                bool(est._r_zero), tuple(float(v) for v in est._r), flt.r_default,
                flt.max_gap_s, flt.var_floor, flt._VAR_CEILING, self._gyro_var_default,
                self.planes._hmax, *self.planes._c, dmg._Vflat,
                tuple(v for mode in dmg._modes for v in mode), seg.gap_s - _SEG_EPS_S,
                seg.lin_threshold_m_s2, seg.ang_threshold_rad_s2, flt._q_unit,
                _INV_LOG_BIN)

    # -- state -----------------------------------------------------------------
    def _reset_dynamics(self) -> None:
        clips = getattr(self, "_clips", None)
        if clips is not None and self._last_ns is not None:
            clips.finish()  # a clip open at a restart of the filters ends here
            if clips.done:
                self._take_clips(self._last_ns * 1e-9)
        self.estimator.reset()
        self.planes.reset()
        self.damage.reset()
        self._p00 = 0.0
        self._p00_c = 0.0
        self._p00_a = 0.0
        self._have_prev = False
        self.events["segments"] += 1

    def counters(self) -> dict:
        """Accounting: samples_in, processed, rejected by reason, and event counts."""
        self._sync()
        out = {"samples_in": self.samples_in, "processed": self.processed,
               "rejected": dict(self.rejected), "pending": 0 if self._pending is None else 1,
               "events": dict(self.events)}
        out["estimator"] = dict(self.estimator.counters)
        out["sources"] = self.sources()
        return out

    def sources(self) -> dict:
        """The source this pipeline locked onto and the second sources it rejected."""
        others = [{"kind": "frame_id", "frame_id": f, "samples": n}
                  for f, n in self.other_frames.items()]
        if self.second_clock_samples:
            others.append({"kind": "clock", "frame_id": self._locked_frame,
                           "samples": self.second_clock_samples})
        return {"locked_frame_id": self._locked_frame, "second_sources": others}

    def second_source_note(self) -> str:
        """One line about second sources ('' if none)."""
        s = self.sources()
        if not s["second_sources"]:
            return ""
        parts = [f"{o['samples']} sample(s) of frame_id {o['frame_id']!r}" if o["kind"] == "frame_id"
                 else f"{o['samples']} sample(s) on a second clock interleaved with it"
                 for o in s["second_sources"]]
        return (f"second source on the IMU topic: locked onto frame_id {s['locked_frame_id']!r}; "
                f"rejected as second_source: {', '.join(parts)} (never merged into one brain; "
                "give each sensor its own topic)")

    def reject(self, reason: str) -> None:
        """Count a sample the caller could not even decode (e.g. ``malformed``)."""
        self.samples_in += 1
        self.rejected[reason] += 1

    # -- the hot path ---------------------------------------------------------
    def process(self, stamp_ns, frame_id, gyro, accel, gyro_cov=None, accel_cov=None):
        """Process one IMU sample.

        stamp_ns: header stamp (int ns). gyro: angular velocity (3, rad/s, sensor frame).
        accel: specific force (3, m/s^2, sensor frame). gyro_cov, accel_cov: the 3x3
        row-major covariances of the message (or None); all zero or -1 first means unknown.

        Returns ``(states, risks)``: tuples of StateRecords (usually one; none if the sample
        was rejected or is held, two when a held sample is released with this one) and of
        RiskRecords (usually empty).

        Stamp rules: a sample that jumps forward by ``segmenter.gap_s`` or more, or back by
        ``clock_reset_s`` or more, starts a new timeline only if the next sample confirms it
        (comes after it, and before the old timeline's last stamp for a jump back); until
        then it is held (``pending`` in the accounting). An unconfirmed forward jump is
        rejected as ``stamp_jump``, an unconfirmed jump back as ``out_of_order``.
        """
        if self._fast_live:
            self._touch()
        self.samples_in += 1
        gx, gy, gz = gyro
        fx, fy, fz = accel
        lg = self._gyro_limit
        la = self._accel_limit
        # one chained comparison per value: NaN and inf fail it as well as huge values
        if not (-lg <= gx <= lg and -lg <= gy <= lg and -lg <= gz <= lg and -la <= fx <= la
                and -la <= fy <= la and -la <= fz <= la) or type(stamp_ns) is not int:
            isfinite = math.isfinite
            if type(stamp_ns) is not int or not (
                    isfinite(gx) and isfinite(gy) and isfinite(gz) and isfinite(fx)
                    and isfinite(fy) and isfinite(fz)):
                self.rejected["non_finite"] += 1
            else:
                self.rejected["implausible"] += 1
            return (), ()
        if self._frame:
            if frame_id != self._frame:
                self.rejected["wrong_frame"] += 1
                self.timeline_rejects += 1
                return (), ()
        elif frame_id != self._locked_frame:
            if self._locked_frame is None:
                self._locked_frame = frame_id
            else:
                self.rejected["second_source"] += 1
                self.timeline_rejects += 1
                self.other_frames[frame_id] = self.other_frames.get(frame_id, 0) + 1
                return (), ()
        last = self._last_ns
        pend = self._pending
        a = self._alien_last
        if a is not None and last is not None and 0 < stamp_ns - a < self._gap_ns:
            # closer to the candidate second clock than to this timeline (or behind it):
            # a second source's sample neither joins this timeline nor confirms a held one
            ref = pend[0] if pend is not None and pend[0] > last else last
            if (stamp_ns <= ref or stamp_ns - a < stamp_ns - ref) and (
                    len(self._alien_members) >= SECOND_CLOCK_CONFIRM
                    or self.processed - self._alien_at <= 16):
                self._off_timeline(stamp_ns, "duplicate_stamp" if stamp_ns == last else
                                   "out_of_order" if stamp_ns < last else "stamp_jump")
                return (), ()
        if pend is not None:
            self._pending = None
            p_stamp = pend[0]
            if stamp_ns > p_stamp and (p_stamp > last or stamp_ns < last):
                # confirmed: the held sample starts a new timeline and this one follows it
                if p_stamp < last:
                    self.events["clock_reset"] += 1
                    r0 = self._end_impact(last, "clock_reset")
                    self.segmenter.restart()
                    self._reset_dynamics()
                    self._last_ns = None
                else:
                    r0 = ()
                s1, r1 = self._process_valid(*pend)
                s2, r2 = self._process_valid(stamp_ns, gyro, accel, gyro_cov, accel_cov)
                return (s1, s2), r0 + r1 + r2
            self._off_timeline(p_stamp, "stamp_jump" if p_stamp > last else "out_of_order")
        if last is not None:
            if stamp_ns <= last:
                if stamp_ns == last:
                    self.rejected["duplicate_stamp"] += 1
                    self.timeline_rejects += 1
                elif last - stamp_ns >= self._clock_reset_ns:
                    self._pending = (stamp_ns, gyro, accel, gyro_cov, accel_cov)
                else:
                    self._off_timeline(stamp_ns, "out_of_order")
                return (), ()
            d = stamp_ns - last
            if d >= self._gap_ns or d > self._hold_ns:
                # a jump forward (by gap_s, or by more than 4 of the last intervals: a second
                # clock ahead of this one would take the stream over) waits for the next
                # sample to confirm it
                self._pending = (stamp_ns, gyro, accel, gyro_cov, accel_cov)
                return (), ()
        s, r = self._process_valid(stamp_ns, gyro, accel, gyro_cov, accel_cov)
        return (s,), r

    def _continues_alien(self, stamp_ns) -> bool:
        """``stamp_ns`` goes on the candidate second clock: after its last stamp by less than
        gap_s and, until confirmed, with few (<= 16) accepted samples since its last member
        (a second sensor interleaves steadily; a stray late sample comes alone)."""
        a = self._alien_last
        if a is None or not 0 < stamp_ns - a < self._gap_ns:
            return False
        return len(self._alien_members) >= SECOND_CLOCK_CONFIRM or \
            self.processed - self._alien_at <= 16

    def _off_timeline(self, stamp_ns, reason) -> None:
        """Count a sample off the locked timeline (not processed); a steady chain of them,
        each following the last by less than gap_s, is a second clock: a second sensor."""
        self.timeline_rejects += 1
        if self._continues_alien(stamp_ns):
            self._alien_last = stamp_ns
            self._alien_at = self.processed
            if len(self._alien_members) >= SECOND_CLOCK_CONFIRM:  # confirmed: a second source
                self.rejected["second_source"] += 1
                self.second_clock_samples += 1
                return
            self._alien_members.append(reason)
            if len(self._alien_members) >= SECOND_CLOCK_CONFIRM:
                # they were a second sensor all along: move them to second_source
                for r in self._alien_members[:-1]:
                    self.rejected[r] -= 1
                self.rejected["second_source"] += len(self._alien_members)
                self.second_clock_samples += len(self._alien_members)
                return
        elif len(self._alien_members) < SECOND_CLOCK_CONFIRM:
            self._alien_members = [reason]  # a new candidate chain starts here
            self._alien_last = stamp_ns
            self._alien_at = self.processed
        self.rejected[reason] += 1

    def _process_valid(self, stamp_ns, gyro, accel, gyro_cov, accel_cov):
        """One accepted sample (stamp after the last processed one): the actual pipeline."""
        last = self._last_ns
        risks = ()
        if last is not None:
            dt = (stamp_ns - last) * 1e-9
            if stamp_ns - last >= self._gap_ns:
                # the segmenter ends the impact (reason "gap"); the filters restart
                self.events["stamp_gap"] += 1
                self._reset_dynamics()
        # the next forward step beyond 4 of this interval is held for confirmation
        self._hold_ns = (stamp_ns - last) * 4 if last is not None else FIRST_STEP_HOLD_NS
        self._last_ns = stamp_ns
        self.processed += 1
        t = stamp_ns * 1e-9

        # sensor_msgs/Imu: an all-zero covariance means "unknown", -1 in [0] "not given";
        # both fall back to the configured noise (only the diagonal is used; the
        # accelerometer covariance is not used by the estimator)
        gcov = None
        if gyro_cov is not None:
            c0 = gyro_cov[0]
            c4 = gyro_cov[4]
            c8 = gyro_cov[8]
            if (c0 != 0.0 or c4 != 0.0 or c8 != 0.0) and c0 != -1.0:
                gcov = (c0, c4, c8)

        have_prev = self._have_prev
        if not have_prev:
            dt = 0.0
        (ox, oy, oz, ax, ay, az, alpha_var_y, sfx, sfy, sfz, lx, ly, lz,
         baseline_ready) = self.estimator.step_values(dt, gyro, accel, gcov)
        clips = self._clips
        if clips is not None and clips.done:
            self._take_clips(t)
        series = self._series
        if series is not None:
            gh = self.estimator.gyro_head
            if baseline_ready:
                series.append((t, gh[0], gh[1], gh[2], lx, ly, lz))
            else:
                # no gravity estimate yet: the online |f| - g0 along f (as lin_norm below)
                fn = math.sqrt(sfx * sfx + sfy * sfy + sfz * sfz)
                k = max(fn - G0, 0.0) / fn if fn > 0.0 else 0.0
                series.append((t, gh[0], gh[1], gh[2], k * sfx, k * sfy, k * sfz))
            if self._impact is None:
                keep = t - self._series_keep_s
                while series[0][0] < keep:
                    series.popleft()
        sqrt = math.sqrt
        if baseline_ready:
            lin_norm = sqrt(lx * lx + ly * ly + lz * lz)
        else:
            # no quiet pre-impact window yet (a record that starts inside the impact): the
            # gravity direction is unknown, so take |f| - g0, a lower bound of |a| within 1 g
            lin_norm = sqrt(sfx * sfx + sfy * sfy + sfz * sfz) - G0
            if lin_norm < 0.0:
                lin_norm = 0.0
            self.events["no_baseline"] += 1
        a_norm = sqrt(ax * ax + ay * ay + az * az)

        # brain model and DAMAGE: the first sample of a segment only primes the inputs
        # each plane's model in its own axes (model/planes.py): coronal (x_m, z_m) = (z, y),
        # axial (x_m, z_m) = (y, x)
        planes = self.planes
        if have_prev:
            theta, theta_rate, theta_c, rate_c, theta_a, rate_a = planes.step(
                dt, ox, oy, oz, ax, ay, az, sfx, sfy, sfz)
            self.damage.step(dt, ax, ay, az)
            self._propagate_variance(dt, alpha_var_y, gcov)
        else:
            planes.prime(ox, oy, oz, ax, ay, az, sfx, sfy, sfz)
            self.damage.step(1.0, ax, ay, az)  # first call only stores the input
            theta, theta_rate, theta_c, rate_c, theta_a, rate_a = planes.state
            self._have_prev = True
        isfinite = math.isfinite
        if not isfinite(theta + theta_rate + self._p00 + theta_c + rate_c + theta_a + rate_a
                        + self._p00_c + self._p00_a) and not (
                isfinite(theta) and isfinite(theta_rate) and isfinite(self._p00)
                and isfinite(theta_c) and isfinite(rate_c) and isfinite(theta_a)
                and isfinite(rate_a) and isfinite(self._p00_c) and isfinite(self._p00_a)):
            # never publish a non-finite state: restart the models from rest, counted
            self.events["model_reset"] += 1
            planes.reset()
            self._p00 = self._p00_c = self._p00_a = 0.0
            self._have_prev = False
            theta = theta_rate = theta_c = rate_c = theta_a = rate_a = 0.0
        d2 = self.damage.displacement_norm2  # |delta|^2 (DAMAGE is beta max |delta|)
        theta_abs = theta if theta >= 0.0 else -theta
        abs_c = theta_c if theta_c >= 0.0 else -theta_c
        abs_a = theta_a if theta_a >= 0.0 else -theta_a

        payload = (t, theta_abs, ox, oy, oz, a_norm, lin_norm, d2, abs_c, abs_a)
        seg = self.segmenter
        events = seg.update(t, lin_norm, a_norm, payload)
        imp = self._impact
        if events:
            for ev in events:
                if isinstance(ev, ImpactEnded):
                    risks = risks + self._end_impact(stamp_ns, ev.reason, end_t=ev.end_t_s,
                                                     this_sample=payload if ev.end_t_s == t else None)
                elif isinstance(ev, ImpactStarted):
                    imp = self._start_impact(ev)
            imp = self._impact
            if imp is not None and seg.impact_id == imp.summary.impact_id:
                imp.add(*payload)
                self.flag.update(theta, theta_c, theta_a)
                risks = risks + (self._risk(stamp_ns, imp, False, False),)
                imp.last_risk_ns = stamp_ns
        elif imp is not None:
            imp.add(*payload)
            raised = self.flag.update(theta, theta_c, theta_a)
            if raised or stamp_ns - imp.last_risk_ns >= self._risk_period_ns:
                risks = risks + (self._risk(stamp_ns, imp, False, False),)
                imp.last_risk_ns = stamp_ns

        # StateRecord(...) without the NamedTuple constructor's argument handling
        state = _new_tuple(StateRecord, (stamp_ns, theta, theta_rate, self._p00, oy, ay, sfx, sfz,
                                         seg.impact_id, theta_c, theta_a, rate_c, rate_a,
                                         self._p00_c, self._p00_a))
        return state, risks

    # -- the common case over a run of samples (compiled) -------------------------------
    def fast_ready(self) -> bool:
        """True when :meth:`process_run` can take the next sample: the filters and models
        run, the gravity baseline is ready, no impact is open, nothing is held or waiting
        (cheap: callers ask before every run)."""
        if self._fast_const is None or self._pending is not None or self._impact is not None \
                or not self._have_prev or self._last_ns is None:
            return False
        est = self.estimator
        clips = self._clips
        return (est._baseline_ready and est.filter.initialized and self.damage._started
                and not self.segmenter.in_impact and self.planes._prev is not None
                and (clips is None or not (clips.active or clips.done)))

    def process_common(self, stamps, frames, gyros, accels, gcovs, start, stop, out,
                       log_times=None, next_log_ns=None, eligible: bool = True,
                       flat: bool = False) -> int:
        """:meth:`process_run` for a caller that offers it every sample it is about to hand
        to :meth:`process` (``evaluate``'s loop, the node's bursts; ``eligible``: the caller's
        own condition): after a call that took nothing although the pipeline was ready, the
        next 1, 2, 4, ... 64 offers are declined at once (the kernel's set-up would cost
        more than those samples save). Returns as :meth:`process_run` does (``start``: the
        caller processes the sample itself; ``flat``: as :meth:`process_run`)."""
        if self._fast_skip:
            self._fast_skip -= 1
            return start
        # after a run of the kernel nothing has changed what fast_ready found before it
        if not eligible or (self._fast_live != 2 and not self.fast_ready()):
            return start
        j = self._run_ready(stamps, frames, gyros, accels, gcovs, start, stop, out, log_times,
                            next_log_ns, flat) if start < stop else start
        if j > start:
            self._fast_backoff = 1
        else:
            self._fast_skip = self._fast_backoff
            self._fast_backoff = min(2 * self._fast_backoff, 64)
        return j

    def process_run(self, stamps, frames, gyros, accels, gcovs, start, stop, out,
                    log_times=None, next_log_ns=None, flat: bool = False) -> int:
        """:meth:`process` of the samples ``start``, ``start + 1``, ... of columns (lists,
        one entry per sample, as ``process`` takes them) while they are the common case,
        in the compiled kernel ``kernels.quiet_run``; ``(state,)`` per sample is appended to
        ``out`` (``flat``: the state itself, for a caller that wants the states only).
        Returns the index of the first sample not processed (``stop`` if all were): the
        caller hands that one to :meth:`process` (an impact starting, a reject,
        a stamp gap, a saturated channel, ...), then asks again (:meth:`fast_ready`).

        The common case: a valid sample after the last one by at most 4 of its intervals,
        on the locked frame and timeline, gyro and accelerometer within full scale, its
        covariance absent or usable, no impact open and none starting, and every state
        finite. Such a sample gets exactly (bit for bit) the numbers, counters and state
        that :meth:`process` gives it (``tests/test_fast_path.py``). With ``log_times``
        (ns) the run stops before the first sample whose log time reaches
        ``next_log_ns`` (a ``/diagnostics`` status is due before it).
        """
        if start >= stop or not self.fast_ready():
            return start
        return self._run_ready(stamps, frames, gyros, accels, gcovs, start, stop, out,
                               log_times, next_log_ns, flat)

    def _run_ready(self, stamps, frames, gyros, accels, gcovs, start, stop, out, log_times,
                   next_log_ns, flat=False) -> int:
        """:meth:`process_run` once ``start < stop`` and :meth:`fast_ready` are known."""
        est = self.estimator
        flt = est.filter
        planes = self.planes
        dmg = self.damage
        seg = self.segmenter
        clips = self._clips
        n = stop - start
        if n > self._FAST_CHUNK:
            n = self._FAST_CHUNK
        pay = self._fast_pay
        if pay is None or pay.shape[0] < n:
            pay = self._fast_pay = np.empty((max(n, 256), 20))
            self._fast_rows = kernels.rows_view(pay)
            self._burst_args = None
        qs = self._fast_state
        if not self._fast_live:  # the per-sample classes changed since the last run
            self._fast_load(qs, (self._last_ns, self._hold_ns, seg._last_t, est._gyro_bias,
                                 est._baseline, flt._x, flt._p, planes._s, planes._prev,
                                 dmg._q, dmg._u0, dmg._peak2, dmg._last_dt, dmg._last_c,
                                 flt._q_last_dt, flt._q_last, self._var_memo,
                                 None if clips is None else est._t))
            self._fast_live = 1
            self._burst_args = None
        # a short run (the node's bursts) appends to the buffers as it goes and leaves the
        # state in `qs` (synchronised when the per-sample classes are next needed); a long
        # one leaves its rows in `pay` and only the last entries are made below
        direct = None
        if n <= self._FAST_DIRECT:
            args = self._burst_args
            if args is None:
                # what the short runs share until the per-sample classes next change
                # (kernels.node_burst takes them from here too)
                args = self._burst_args = (
                    self._fast_kernel, self._fast_const, qs, self._frame or self._locked_frame,
                    self._alien_last, self._fast_rows, self._fast_calls,
                    (seg._buf, self._series, None if clips is None else clips._hist,
                     seg.pre_trigger_s, self._series_keep_s))
            direct = args[7]
        k = self._fast_kernel(stamps, frames, gyros, accels, gcovs, start, start + n, out,
                              self._fast_const, qs, self._frame or self._locked_frame,
                              self._alien_last, self._fast_rows, self._fast_calls, log_times,
                              0 if next_log_ns is None else next_log_ns, direct, flat)
        if k == 0:
            return start
        self._fast_live = 2
        self.samples_in += k
        self.processed += k
        if direct is not None:
            return start + k
        self._sync()
        t_last = seg._last_t
        # the pre-trigger buffer, the offline series and the clip tracker's history: only
        # their last entries can outlive the run, so only those are made
        rows = pay[:k]
        t_min = t_last - seg.pre_trigger_s - _SEG_EPS_S
        _extend_tail(seg._buf, rows, t_min, lambda r: (r[0], tuple(r[:10])))
        series = self._series
        if series is not None:
            _extend_tail(series, rows, t_last - self._series_keep_s,
                         lambda r: (r[0], r[10], r[11], r[12], r[13], r[14], r[15]))
        if clips is not None:
            hist = clips._hist
            m = hist.maxlen if hist.maxlen is not None else k
            hist.extend(tuple(r) for r in rows[max(k - m, 0):, 16:20].tolist())
        return start + k

    def _propagate_variance(self, dt, alpha_var_y, gyro_cov_diag):
        """theta variance per plane from the filter's alpha variance of the plane's axis
        (see uncertainty.py)."""
        p = self.estimator.filter._p   # (p00 x3, p01 x3, p11 x3): alpha variances p[6:9]
        r0 = r1 = r2 = self._gyro_var_default
        if gyro_cov_diag is not None:
            c0, c1, c2 = gyro_cov_diag
            if c0 > 0.0 and c1 > 0.0 and c2 > 0.0 and math.isfinite(c0 + c1 + c2):
                wx, wy, wz = self._rot2
                r0 = wx[0] * c0 + wx[1] * c1 + wx[2] * c2
                r1 = wy[0] * c0 + wy[1] * c1 + wy[2] * c2
                r2 = wz[0] * c0 + wz[1] * c1 + wz[2] * c2
        memo = self._var_memo
        if memo is not None and memo[0] == dt and memo[1] == r0 and memo[2] == r1 and memo[3] == r2:
            ratio, ratio_c, ratio_a = memo[4]  # the last call's (dt, r): what the caches give
        else:
            rr = self._theta_var.ratios(dt, r0, r1, r2)
            ratio, ratio_c, ratio_a = rr
            self._var_memo = (dt, r0, r1, r2, rr)
        self._p00 = ratio * alpha_var_y
        self._p00_c = ratio_c * p[6]
        self._p00_a = ratio_a * p[8]

    def _take_clips(self, t):
        """Reconstructed clipped lobes (saturation.py) into the open impact's peaks."""
        est = self.estimator
        offset = t - est._t  # the tracker's clock runs from the estimator's last reset
        done, est.clips.done = est.clips.done, []
        imp = self._impact
        if imp is None:
            self.events["clip_outside_impact"] = self.events.get("clip_outside_impact", 0) + len(done)
            return
        s = imp.summary
        for rc in done:
            s.gyro_clipped_samples += rc.samples
            s.clipped_spans.append({
                "channel": "xyz"[rc.channel], "t_start_s": rc.t_start_s + offset,
                "t_end_s": rc.t_end_s + offset, "samples": rc.samples,
                "level_rad_s": rc.level_rad_s, "reconstructed_peak_rad_s": rc.peak_rad_s,
                "sigma_rad_s": rc.sigma_rad_s, "lower_rad_s": rc.lower_rad_s,
                "upper_rad_s": rc.upper_rad_s, "method": rc.method})
            for j in range(3):
                w = self._rot_abs[j][rc.channel]
                if w > 1e-12 and w * rc.peak_rad_s > s.reconstructed_peak_omega_xyz_rad_s[j]:
                    # the clipped channel's component on head axis j (exact for mounts
                    # aligned with the head axes)
                    s.reconstructed_peak_omega_xyz_rad_s[j] = w * rc.peak_rad_s
                    s.reconstructed_peak_sigma_xyz_rad_s[j] = w * rc.sigma_rad_s

    # -- impacts ---------------------------------------------------------------
    def _start_impact(self, ev: ImpactStarted) -> _Impact:
        s = ImpactSummary(impact_id=ev.impact_id, start_time_s=ev.start_t_s,
                          trigger_time_s=ev.trigger_t_s)
        imp = _Impact(s)
        self.flag.begin_impact(ev.impact_id)
        for _t, payload in ev.pre_trigger:
            imp.add(*payload)
            self.flag.update(payload[1], payload[8], payload[9])
        self.impacts.append(s)
        self._impact = imp
        return imp

    def _fill_summary(self, imp: _Impact) -> None:
        s = imp.summary
        rx, ry, rz = s.reconstructed_peak_omega_xyz_rad_s
        s.bric = bric((imp.wx if imp.wx > rx else rx, imp.wy if imp.wy > ry else ry,
                       imp.wz if imp.wz > rz else rz))
        s.damage = DAMAGE_BETA_1_M * math.sqrt(imp.d2)
        s.damage_risk_ais2 = damage_risk(s.damage)
        s.hic15 = imp.hic.value
        s.peak_angular_velocity_rad_s = imp.w
        s.peak_angular_acceleration_rad_s2 = imp.a
        s.peak_linear_acceleration_m_s2 = imp.lin
        fl = self.flag
        s.peak_theta_coronal_rad = fl.peak_theta_coronal_rad
        s.peak_theta_axial_rad = fl.peak_theta_axial_rad
        s.peak_theta_combined_rad = fl.peak_theta_combined_rad
        s.dominant_plane = fl.dominant_plane
        s.at_risk = s.at_risk or fl.at_risk
        s.risk = fl.risk(s.peak_theta_combined_rad)

    def _risk(self, stamp_ns, imp: _Impact, complete: bool, incomplete: bool) -> RiskRecord:
        self._fill_summary(imp)
        s = imp.summary
        return RiskRecord(stamp_ns, s.at_risk, s.risk, s.peak_theta_rad, s.bric, s.damage,
                          s.hic15, s.peak_angular_velocity_rad_s,
                          s.peak_angular_acceleration_rad_s2, s.peak_linear_acceleration_m_s2,
                          s.impact_id, complete, incomplete, s.peak_theta_coronal_rad,
                          s.peak_theta_axial_rad, s.peak_theta_combined_rad, s.dominant_plane)

    def _end_impact(self, stamp_ns, reason, end_t=None, this_sample=None):
        imp = self._impact
        if imp is None:
            return ()
        if this_sample is not None:
            imp.add(*this_sample)
            self.flag.update(this_sample[1], this_sample[8], this_sample[9])
        s = imp.summary
        s.end_time_s = stamp_ns * 1e-9 if end_t is None else end_t
        s.end_reason = reason
        s.complete = reason == "quiet"
        if self._series is not None:
            self._offline_metrics(s)
        rec = self._risk(stamp_ns, imp, True, not s.complete)
        self.flag.end_impact()
        self._impact = None
        return (rec,)

    def _offline_metrics(self, s: ImpactSummary) -> None:
        from .offline_metrics import offline_impact_metrics

        rows = [r for r in self._series if s.start_time_s - 1e-9 <= r[0] <= s.end_time_s + 1e-9]
        if rows:
            arr = np.asarray(rows, float)
            m = offline_impact_metrics(arr[:, 0], arr[:, 1:4], arr[:, 4:7])
            s.offline_bric = m["offline_bric"]
            s.offline_damage = m["offline_damage"]
            s.offline_hic15 = m["offline_hic15"]
            s.offline_filter_classes = m["offline_filter_classes"]

    # -- restart -----------------------------------------------------------------
    def snapshot(self) -> dict:
        """What a restarted node needs: the last impact id and the open impact (if any)."""
        self._sync()
        imp = self._impact
        open_impact = None
        if imp is not None:
            self._fill_summary(imp)
            # asdict's recursive copy cost 40 us per risk update; only the lists need a copy
            s = imp.summary
            open_impact = {n: (deepcopy(v) if type(v) in (list, dict) else v)
                           for n in _SUMMARY_FIELDS for v in (getattr(s, n),)}
            open_impact["last_stamp_ns"] = self._last_ns
        return {"last_impact_id": self.segmenter._last_id, "open_impact": open_impact}

    def resume(self, snapshot: dict) -> tuple:
        """Continue after a restart: impact ids go on after the snapshot's, and an impact
        that was open when the previous process died is closed as incomplete (reason
        ``restart``). Returns the RiskRecords to publish (the closed impact, if any)."""
        self._touch()
        last_id = int(snapshot.get("last_impact_id") or 0)
        self.segmenter.restart(last_id)
        o = snapshot.get("open_impact")
        if not o:
            return ()
        names = {f.name for f in fields(ImpactSummary)}
        s = ImpactSummary(**{k: v for k, v in o.items() if k in names})
        s.end_reason, s.complete = "restart", False
        self.impacts.append(s)
        stamp = int(o.get("last_stamp_ns") or 0)
        return (RiskRecord(stamp, s.at_risk, s.risk, s.peak_theta_rad, s.bric, s.damage, s.hic15,
                           s.peak_angular_velocity_rad_s, s.peak_angular_acceleration_rad_s2,
                           s.peak_linear_acceleration_m_s2, s.impact_id, True, True,
                           s.peak_theta_coronal_rad, s.peak_theta_axial_rad,
                           s.peak_theta_combined_rad, s.dominant_plane),)

    def finish(self, reason: str = "end_of_stream"):
        """End of stream: release a held sample (nothing contradicts it), close an open
        impact (marked incomplete). Returns ``(states, risks)`` like :meth:`process`."""
        self._touch()
        states, risks = (), ()
        if self._pending is not None:
            pend, self._pending = self._pending, None
            if self._last_ns is not None and pend[0] < self._last_ns:
                self.events["clock_reset"] += 1
                risks = self._end_impact(self._last_ns, "clock_reset")
                self.segmenter.restart()
                self._reset_dynamics()
                self._last_ns = None
            s, r = self._process_valid(*pend)
            states, risks = (s,), risks + r
        clips = self._clips
        if clips is not None and self._last_ns is not None:
            clips.finish()  # the stream ends: clips still waiting for their falling flank
            if clips.done:
                self._take_clips(self._last_ns * 1e-9)
        if self._impact is None or self._last_ns is None:
            return states, risks
        for _ev in self.segmenter.finish():
            pass
        return states, risks + self._end_impact(self._last_ns, reason)
