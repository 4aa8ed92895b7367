"""Skull kinematics estimation from a skull-mounted IMU (pure: no ROS imports).

Per head axis i (x, y, z of the head frame) the rotational state is

    x_i = [omega_i, alpha_i]^T          (rad/s, rad/s^2)

with a constant-angular-acceleration model driven by white angular jerk of
two-sided spectral density ``q`` (rad^2/s^5, i.e. (rad/s^3)^2/Hz):

    F(dt) = [[1, dt],
             [0,  1]]
    Q(dt) = q [[dt^3/3, dt^2/2],
               [dt^2/2, dt    ]]           (filterpy.common.Q_continuous_white_noise)
    z     = omega_i + v,  v ~ N(0, R),  H = [1, 0]

and ``dt`` is each sample's own interval. The update uses the Joseph form

    P+ = (I - K H) P- (I - K H)^T + K R K^T

because it stays symmetric positive semi-definite in floating point with
suboptimal gains; variances are floored. Axes are independent (Q and R are
diagonal over axes), so the filter is three 2-state filters written in scalar
Python floats (filterpy's ``KalmanFilter`` costs about 30-40 us per step, too
slow for 4-20 kHz; ``tests/test_estimation.py`` checks the two agree).

Linear acceleration at the head CG, for a rigid skull, with r the position of
the sensor relative to the CG (head frame, m):

    a_sensor = a_cg + alpha x r + omega x (omega x r)
    =>  a_cg = a_sensor - alpha x r - omega x (omega x r)

The same relation holds for the specific force f = a - g the accelerometer
measures (g is uniform over the head). Gravity and accelerometer bias are the
mean specific force at the CG over a quiet pre-impact baseline window; the
gravity-removed acceleration is f_cg - f_baseline (valid while the head's
orientation to gravity stays close to the baseline one, i.e. during an impact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Optional, Sequence

import numpy as np

from .saturation import ClipTracker
from .kernels import kalman_axis_step as _kalman_axis
from .kernels import kalman_shared_update as _kalman_shared

__all__ = [
    "EstimatorConfig",
    "SkullKinematicsFilter",
    "SkullKinematicsEstimator",
    "SkullState",
    "smooth_offline",
    "specific_force_at_cg",
    "COUNTER_REASONS",
]

#: Reasons counted by :class:`SkullKinematicsEstimator` (``counters`` keys).
COUNTER_REASONS = (
    "saturated_gyro",  # samples with >= 1 gyro channel at its declared full scale (clipped)
    "above_full_scale",  # samples with >= 1 gyro channel beyond the declared full scale (data)
    "implausible_gyro",  # samples with >= 1 gyro channel beyond any gyro's range (missing)
    "saturated_accel",  # samples with >= 1 accelerometer channel at or beyond it
    "nonfinite_gyro",  # samples with >= 1 NaN/inf gyro channel (treated as missing)
    "nonfinite_accel",  # samples with >= 1 NaN/inf accel channel (last valid value held)
    "bad_covariance",  # covariance given, not a ROS "unknown" marker, but <= 0 / non-finite: default used
    "gap_reset",  # filter re-initialised because dt exceeded max_gap_s
    "baseline_restart",  # baseline window discarded because the head was not quiet
)


#: |omega| beyond this (rad/s, 5.7e7 deg/s) comes from no gyro: such a channel is treated as
#: missing, so that garbage such as 1e300 cannot overflow the filter and the metrics (a
#: backstop; the pipeline's input validation may reject such samples first)
GYRO_IMPLAUSIBLE_RAD_S = 1.0e6


def _identity3():
    return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))



def white_jerk_q_unit(q: float) -> tuple:
    """(q00, q01, q11) of the process noise Q(dt = 1 s) of a (rate, acceleration) state
    driven by white jerk of spectral density ``q``: q * (1/3, 1/2, 1), the same numbers as
    ``filterpy.common.Q_continuous_white_noise(dim=2, dt=1.0, spectral_density=q)``
    (tests/test_estimation.py checks it), without importing filterpy (and with it scipy
    and matplotlib: about a second of every command's start-up)."""
    q = float(q)
    return ((1.0 / 3.0) * q, 0.5 * q, q)  # filterpy's order: (dt**3 / 3) * q, rounding included

@dataclass
class EstimatorConfig:
    """Parameters of the skull kinematics estimator (SI units).

    Attributes
    ----------
    gyro_noise_rad_s : float
        Gyro white-noise standard deviation per sample, rad/s, used when the
        message gives no covariance. Default: the pre-impact noise floor of
        the DTS headform gyros decimated to 4 kHz with the added simulated
        sensor noise used in tuning (``scripts/tune_estimator.py``: 0.168 rad/s).
    jerk_psd_rad2_s5 : float
        Process noise of the causal filter: spectral density q of the white
        angular jerk driving each axis, rad^2/s^5. Tuned on measured DTS
        headform impacts (``docs/estimation.md``; same optimum at 1, 2, 4 kHz).
    smoother_jerk_psd_rad2_s5 : float
        The same for :func:`smooth_offline` (the RTS smoother has no lag to
        trade, so its optimum is higher), rad^2/s^5.
    initial_alpha_std_rad_s2 : float
        Prior standard deviation of angular acceleration at (re)start, rad/s^2.
    gyro_full_scale_rad_s : float
        Declared gyro full scale, rad/s; 0 (the default) = not declared: no gyro value is
        treated as clipped. With a full scale, a channel with saturation_fraction * full
        scale <= |value| <= (1 + gyro_full_scale_tolerance) * full scale is at full scale
        (clipped: used as a measurement, and the clipped lobe is reconstructed from its
        flanks for the impact's peaks, ``saturation.py``); a larger |value| cannot come
        from a sensor of that range: counted as ``above_full_scale`` and used as data.
        Why not declared by default: impact gyros of 2000, 4000 and more deg/s are all in
        use, and any default below the real range would treat real readings as clipped
        (docs/estimation.md, "Saturation").
    gyro_full_scale_tolerance : float
        Fraction above the declared full scale still read as "at full scale" (the largest
        code of a sensor converts to its full scale within its sensitivity tolerance).
    accel_full_scale_m_s2 : float
        Accelerometer full scale, m/s^2 (default 200 g).
    saturation_fraction : float
        A channel with |value| >= saturation_fraction * full scale is saturated.
    sensor_to_head_rotation : 3x3 nested sequence
        Rotation matrix R with v_head = R v_sensor (proper, orthonormal).
    lever_arm_m : 3 floats
        Position of the sensor relative to the head CG, head frame, m.
    baseline_duration_s : float
        Length of the pre-impact baseline window, s.
    baseline_quiet_gyro_rad_s : float
        The baseline is accepted only if every |omega| component stays below this, rad/s.
    baseline_quiet_accel_std_m_s2 : float
        ... and the per-axis standard deviation of f_cg is below this, m/s^2.
    gyro_bias_from_baseline : bool
        If true, the mean gyro over the accepted baseline is removed as bias.
    max_gap_s : float
        A dt larger than this re-initialises the filter (caps covariance growth), s.
    variance_floor : float
        Lower bound on the state variances (rad^2/s^2 and rad^2/s^4).
    dt_cache_size : int
        Number of distinct dt (rounded to 1 ns) whose Q(dt) is cached.
    """

    gyro_noise_rad_s: float = 0.17
    jerk_psd_rad2_s5: float = 3.16e7
    smoother_jerk_psd_rad2_s5: float = 1.0e8
    initial_alpha_std_rad_s2: float = 1000.0
    gyro_full_scale_rad_s: float = 0.0
    gyro_full_scale_tolerance: float = 0.01
    accel_full_scale_m_s2: float = 200.0 * 9.80665
    saturation_fraction: float = 0.98
    sensor_to_head_rotation: Sequence[Sequence[float]] = field(default_factory=_identity3)
    lever_arm_m: Sequence[float] = (0.0, 0.0, 0.0)
    baseline_duration_s: float = 0.02
    baseline_quiet_gyro_rad_s: float = 1.0
    baseline_quiet_accel_std_m_s2: float = 2.0
    gyro_bias_from_baseline: bool = False
    max_gap_s: float = 0.1
    variance_floor: float = 1.0e-12
    dt_cache_size: int = 256

    def __post_init__(self):
        positive = (
            "gyro_noise_rad_s",
            "jerk_psd_rad2_s5",
            "smoother_jerk_psd_rad2_s5",
            "initial_alpha_std_rad_s2",
            "accel_full_scale_m_s2",
            "saturation_fraction",
            "baseline_duration_s",
            "baseline_quiet_gyro_rad_s",
            "baseline_quiet_accel_std_m_s2",
            "max_gap_s",
            "variance_floor",
        )
        for name in positive:
            value = float(getattr(self, name))
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"EstimatorConfig.{name} must be positive and finite, got {value}")
        if self.saturation_fraction > 1.0:
            raise ValueError("EstimatorConfig.saturation_fraction must be <= 1")
        for name in ("gyro_full_scale_rad_s", "gyro_full_scale_tolerance"):
            value = float(getattr(self, name))
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"EstimatorConfig.{name} must be >= 0 and finite "
                                 f"(0 = not declared), got {value}")
        if int(self.dt_cache_size) < 1:
            raise ValueError("EstimatorConfig.dt_cache_size must be >= 1")
        rot = np.asarray(self.sensor_to_head_rotation, dtype=float)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise ValueError("EstimatorConfig.sensor_to_head_rotation must be a finite 3x3 matrix")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0.0:
            raise ValueError(
                "EstimatorConfig.sensor_to_head_rotation must be a proper rotation "
                "(orthonormal, det +1)"
            )
        lever = np.asarray(self.lever_arm_m, dtype=float)
        if lever.shape != (3,) or not np.all(np.isfinite(lever)):
            raise ValueError("EstimatorConfig.lever_arm_m must be 3 finite floats")
        self.sensor_to_head_rotation = tuple(tuple(float(v) for v in row) for row in rot)
        self.lever_arm_m = tuple(float(v) for v in lever)


class SkullKinematicsFilter:
    """Three independent [omega, alpha] Kalman filters (one per head axis).

    Parameters
    ----------
    jerk_psd_rad2_s5 : float
        White angular-jerk spectral density q, rad^2/s^5.
    gyro_var_default : float
        Measurement variance R used when ``step`` gets no variance, rad^2/s^2.
    initial_alpha_var : float
        Prior variance of alpha at (re)start, rad^2/s^4.
    max_gap_s : float
        ``step`` with dt > max_gap_s re-initialises from that sample.
    variance_floor : float
        Lower bound on the diagonal of P.
    cache_size : int
        Bound on the number of cached Q(dt).

    Attributes
    ----------
    omega, alpha : list of 3 floats
        Posterior angular velocity (rad/s) and acceleration (rad/s^2), head axes.
    omega_var, alpha_var : list of 3 floats
        Their posterior variances (rad^2/s^2, rad^2/s^4).
    innovation : list of 3 floats
        z - omega_prior of the last step (0 for an axis without update), rad/s.
    initialized : bool
        False until the first step after construction or ``reset``.
    n_gap_resets : int
        Number of re-initialisations caused by dt > max_gap_s.
    """

    _VAR_CEILING = 1.0e12  # keeps predict-only runs from overflowing

    def __init__(
        self,
        jerk_psd_rad2_s5: float,
        gyro_var_default: float,
        initial_alpha_var: float,
        max_gap_s: float = 0.1,
        variance_floor: float = 1.0e-12,
        cache_size: int = 256,
    ):
        self.q = float(jerk_psd_rad2_s5)
        self.r_default = float(gyro_var_default)
        self.p11_init = float(initial_alpha_var)
        self.max_gap_s = float(max_gap_s)
        self.var_floor = float(variance_floor)
        self.cache_size = int(cache_size)
        self._q_cache: dict = {}
        self._q_last_dt = None
        self._q_last = None
        self._q_unit = white_jerk_q_unit(self.q)
        self.n_gap_resets = 0
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next ``step`` initialises from its measurement."""
        self.initialized = False
        c = self._VAR_CEILING
        p11 = self.p11_init
        # state as flat tuples (one attribute load per step): omega x3, alpha x3 and the
        # covariances p00 x3, p01 x3, p11 x3 (axis order x, y, z)
        self._x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._p = (c, c, c, 0.0, 0.0, 0.0, p11, p11, p11)
        self._innov = (0.0, 0.0, 0.0)

    # read-only views of the state (new lists, as the attributes used to be)
    @property
    def omega(self) -> list:
        return list(self._x[0:3])

    @property
    def alpha(self) -> list:
        return list(self._x[3:6])

    @property
    def omega_var(self) -> list:
        return list(self._p[0:3])

    @property
    def alpha_var(self) -> list:
        return list(self._p[6:9])

    @property
    def innovation(self) -> list:
        return list(self._innov)

    def process_noise(self, dt_s: float) -> tuple:
        """(q00, q01, q11) of Q(dt), rad^2/s^2, rad^2/s^3, rad^2/s^4; cached by dt rounded to 1 ns.

        ``filterpy.common.Q_continuous_white_noise(2, 1.0, q)`` gives the
        coefficients once (at construction); Q(dt) scales them by dt^3, dt^2, dt,
        so a new dt (stamp jitter) costs a few float operations, not a numpy call.
        """
        if dt_s == self._q_last_dt:
            return self._q_last  # the same dt as the last call (the cache is unchanged since)
        key = round(dt_s * 1.0e9)
        entry = self._q_cache.get(key)
        if entry is None:
            c00, c01, c11 = self._q_unit
            entry = (c00 * dt_s * dt_s * dt_s, c01 * dt_s * dt_s, c11 * dt_s)
            if len(self._q_cache) >= self.cache_size:
                self._q_cache.pop(next(iter(self._q_cache)))  # oldest first
            self._q_cache[key] = entry
        self._q_last_dt = dt_s
        self._q_last = entry
        return entry

    def step(
        self,
        dt_s: float,
        gyro_head_rad_s: Sequence[float],
        gyro_var: Optional[Sequence[float]] = None,
        missing: Optional[Sequence[bool]] = None,
    ) -> None:
        """Predict over ``dt_s`` and update with one gyro sample.

        Parameters
        ----------
        dt_s : float
            Time since the previous sample, s (> 0). Ignored for the first sample.
        gyro_head_rad_s : 3 floats
            Measured angular velocity, head frame, rad/s.
        gyro_var : 3 floats or None
            Measurement variances, rad^2/s^2; None -> ``gyro_var_default``.
        missing : 3 bools or None
            True for an axis without a usable measurement (saturated,
            non-finite): predict only, the prior is the posterior. A non-finite
            value in ``gyro_head_rad_s`` is treated as missing too.
        """
        if gyro_var is None:
            r0 = r1 = r2 = self.r_default
        else:
            r0, r1, r2 = float(gyro_var[0]), float(gyro_var[1]), float(gyro_var[2])
        self._step3(dt_s, float(gyro_head_rad_s[0]), float(gyro_head_rad_s[1]),
                    float(gyro_head_rad_s[2]), r0, r1, r2, missing)

    def _step3(self, dt_s, z0, z1, z2, r0, r1, r2, missing) -> None:
        """:meth:`step` on plain floats (the hot path; the estimator calls it directly).

        When the three axes have the same covariance and measurement variance and every
        axis has a measurement (the usual case), the covariance recursion, which does not
        depend on the data, is computed once and shared: the same operations on the same
        numbers as per axis, so the result is identical.
        """
        if self.initialized and not dt_s <= self.max_gap_s:
            self.n_gap_resets += 1
            self.reset()
        floor = self.var_floor
        ceil = self._VAR_CEILING
        if not self.initialized:
            zs = (z0, z1, z2)
            rs = (r0, r1, r2)
            w = [0.0, 0.0, 0.0]
            p00 = [0.0, 0.0, 0.0]
            for i in range(3):
                z = zs[i]
                ok = math.isfinite(z) and not (missing is not None and missing[i])
                w[i] = z if ok else 0.0
                p00[i] = max(rs[i], floor) if ok else ceil
            p11 = self.p11_init
            self._x = (w[0], w[1], w[2], 0.0, 0.0, 0.0)
            self._p = (p00[0], p00[1], p00[2], 0.0, 0.0, 0.0, p11, p11, p11)
            self._innov = (0.0, 0.0, 0.0)
            self.initialized = True
            return

        if dt_s == self._q_last_dt:
            q00, q01, q11 = self._q_last  # process_noise's own shortcut, without the call
        else:
            q00, q01, q11 = self.process_noise(dt_s)
        dt = dt_s
        p = self._p
        x = self._x
        p00, p00y, p00z, p01, p01y, p01z, p11, p11y, p11z = p
        if (missing is None and r0 == r1 == r2 and p00 == p00y == p00z and p01 == p01y == p01z
                and p11 == p11y == p11z and math.isfinite(z0 + z1 + z2)):
            # shared covariance: predict, gain, Joseph update, floors (as per axis below)
            self._x, self._p, self._innov = _kalman_shared(
                dt, q00, q01, q11, r0, p00, p01, p11, floor, ceil, x, z0, z1, z2)
            return

        zs = (z0, z1, z2)
        rs = (r0, r1, r2)
        w_, a_ = list(x[0:3]), list(x[3:6])
        p00_, p01_, p11_ = list(p[0:3]), list(p[3:6]), list(p[6:9])
        innovation = [0.0, 0.0, 0.0]
        for i in range(3):
            z = zs[i]
            update = (missing is None or not missing[i]) and math.isfinite(z)
            w_[i], a_[i], p00_[i], p01_[i], p11_[i], innovation[i] = _kalman_axis(
                dt, q00, q01, q11, rs[i], p00_[i], p01_[i], p11_[i], floor, ceil,
                w_[i], a_[i], z if update else 0.0, update)
        self._x = (*w_, *a_)
        self._p = (*p00_, *p01_, *p11_)
        self._innov = tuple(innovation)

    def covariance(self, axis: int) -> np.ndarray:
        """The 2x2 posterior covariance of one axis (for tests and inspection)."""
        p = self._p
        return np.array([[p[axis], p[3 + axis]], [p[3 + axis], p[6 + axis]]])


class SkullState(NamedTuple):
    """Skull kinematics at one sample (plain floats, head frame, SI).

    Attributes
    ----------
    omega_rad_s : 3 floats
        Estimated angular velocity, rad/s.
    alpha_rad_s2 : 3 floats
        Estimated angular acceleration, rad/s^2.
    omega_var : 3 floats
        Variance of omega, rad^2/s^2.
    alpha_var : 3 floats
        Variance of alpha, rad^2/s^4.
    specific_force_cg_m_s2 : 3 floats
        Specific force (what an accelerometer would read) at the head CG, m/s^2.
    linear_acceleration_cg_m_s2 : 3 floats
        Specific force at the CG minus the baseline (gravity and bias), m/s^2.
    gyro_used : 3 bools
        Per head axis: the gyro measurement was used (not saturated/non-finite).
    accel_saturated : bool
        At least one accelerometer channel was saturated or non-finite.
    baseline_ready : bool
        The gravity/bias baseline has been accepted.
    """

    omega_rad_s: tuple
    alpha_rad_s2: tuple
    omega_var: tuple
    alpha_var: tuple
    specific_force_cg_m_s2: tuple
    linear_acceleration_cg_m_s2: tuple
    gyro_used: tuple
    accel_saturated: bool
    baseline_ready: bool


class SkullKinematicsEstimator:
    """Per-sample skull kinematics: sensor frame IMU sample -> :class:`SkullState`.

    Per sample: saturation / non-finite detection per sensor channel (counted),
    rotation to the head frame, the Kalman filter on the gyro, then the
    specific force at the head CG (lever-arm compensation with the estimated
    omega and alpha) and gravity/bias removal from a quiet pre-impact baseline.

    Parameters
    ----------
    config : EstimatorConfig

    Attributes
    ----------
    counters : dict
        reason -> count, keys :data:`COUNTER_REASONS`.
    filter : SkullKinematicsFilter
    """

    def __init__(self, config: Optional[EstimatorConfig] = None):
        self.config = config if config is not None else EstimatorConfig()
        c = self.config
        self.filter = SkullKinematicsFilter(
            jerk_psd_rad2_s5=c.jerk_psd_rad2_s5,
            gyro_var_default=c.gyro_noise_rad_s**2,
            initial_alpha_var=c.initial_alpha_std_rad_s2**2,
            max_gap_s=c.max_gap_s,
            variance_floor=c.variance_floor,
            cache_size=c.dt_cache_size,
        )
        self._rot = c.sensor_to_head_rotation
        self._rot2 = tuple(tuple(v * v for v in row) for row in self._rot)
        # head axis j depends on the sensor channels with a non-zero R[j][i]
        self._deps = tuple(
            tuple(i for i in range(3) if abs(self._rot[j][i]) > 1e-12) for j in range(3)
        )
        self._r = c.lever_arm_m
        self._r_zero = all(v == 0.0 for v in self._r)
        # sensor axes = head axes: the rotations below are skipped (1 x + 0 y + 0 z = x)
        self._rot_identity = self._rot == _identity3()
        fs = float(c.gyro_full_scale_rad_s)
        # 0 = not declared: no finite value is at full scale (NaN still fails the test)
        self._gyro_sat = min(c.saturation_fraction * fs if fs > 0.0 else math.inf,
                             GYRO_IMPLAUSIBLE_RAD_S)
        self._gyro_above = (1.0 + c.gyro_full_scale_tolerance) * fs if fs > 0.0 else math.inf
        self.clips = ClipTracker() if fs > 0.0 else None
        """Clipped spans and their reconstruction (None without a declared full scale)."""
        self._accel_sat = c.saturation_fraction * c.accel_full_scale_m_s2
        self.counters = {k: 0 for k in COUNTER_REASONS}
        self.reset()

    def reset(self, clear_counters: bool = False) -> None:
        """Restart the filter and the baseline (counters kept unless asked)."""
        self.filter.reset()
        self._last_accel = (0.0, 0.0, 0.0)
        self._missing = None
        self.gyro_head = (0.0, 0.0, 0.0)
        self._accel_flag = False
        self._baseline_ready = False
        self._baseline = (0.0, 0.0, 0.0)
        self._gyro_bias = (0.0, 0.0, 0.0)
        self._restart_baseline()
        self._t = 0.0  # time since the reset (s), for the clip tracker
        if self.clips is not None:
            self.clips.finish()   # a clip open at a reset ends here (bounds only)
            self.clips.reset()
        if clear_counters:
            self.counters = {k: 0 for k in COUNTER_REASONS}

    def _restart_baseline(self):
        self._bl_n = 0
        self._bl_t = 0.0
        self._bl_sum = [0.0, 0.0, 0.0]
        self._bl_sq = [0.0, 0.0, 0.0]
        self._bl_gsum = [0.0, 0.0, 0.0]
        self._bl_gmax = 0.0

    @property
    def baseline_m_s2(self) -> tuple:
        """Accepted (or running, if not yet accepted) baseline specific force at the CG, m/s^2."""
        return self._baseline

    @property
    def baseline_ready(self) -> bool:
        return self._baseline_ready

    def step(
        self,
        dt_s: float,
        gyro_sensor: Sequence[float],
        accel_sensor: Sequence[float],
        gyro_cov_diag: Optional[Sequence[float]] = None,
        accel_cov_diag: Optional[Sequence[float]] = None,
    ) -> SkullState:
        """Process one IMU sample.

        Parameters
        ----------
        dt_s : float
            Time since the previous sample, s (> 0, finite; first sample: any).
        gyro_sensor : 3 floats
            Angular velocity in the sensor frame, rad/s.
        accel_sensor : 3 floats
            Specific force in the sensor frame, m/s^2.
        gyro_cov_diag : 3 floats or None
            Diagonal of the message's angular velocity covariance (sensor
            frame), rad^2/s^2. None, all zeros (ROS "unknown") or a first
            entry of -1 (ROS "no estimate") -> ``config.gyro_noise_rad_s``;
            any other entry <= 0 or non-finite -> the same, counted as
            ``bad_covariance``.
        accel_cov_diag : 3 floats or None
            Accepted for interface symmetry; the CG transfer does not weight it.

        Returns
        -------
        SkullState
        """
        (ox, oy, oz, ax, ay, az, _avy, fx, fy, fz, lx, ly, lz, ready) = self.step_values(
            dt_s, gyro_sensor, accel_sensor, gyro_cov_diag)
        p = self.filter._p
        missing = self._missing
        return SkullState(
            (ox, oy, oz),
            (ax, ay, az),
            (p[0], p[1], p[2]),
            (p[6], p[7], p[8]),
            (fx, fy, fz),
            (lx, ly, lz),
            (True, True, True) if missing is None else tuple(not m for m in missing),
            self._accel_flag,
            ready,
        )

    def step_values(self, dt_s, gyro_sensor, accel_sensor, gyro_cov_diag=None) -> tuple:
        """:meth:`step` without building a :class:`SkullState` (the pipeline's hot path).

        Returns the flat tuple ``(omega x, y, z, alpha x, y, z, alpha variance y,
        specific force at the CG x, y, z, linear acceleration at the CG x, y, z,
        baseline_ready)``; the other SkullState fields are those of :meth:`step`.
        """
        rot = self._rot
        counters = self.counters
        gsat = self._gyro_sat
        # float() of a float is the float itself: skip the call for the usual input
        g0 = gyro_sensor[0]
        g1 = gyro_sensor[1]
        g2 = gyro_sensor[2]
        if type(g0) is not float or type(g1) is not float or type(g2) is not float:
            g0, g1, g2 = float(g0), float(g1), float(g2)
        missing = None
        clipped = None
        if not (-gsat < g0 < gsat and -gsat < g1 < gsat and -gsat < g2 < gsat):
            # a non-finite, clipped or beyond-full-scale channel (NaN fails every comparison)
            g = [g0, g1, g2]
            bad = [False, False, False]
            clip = [False, False, False]
            nonfinite = False
            saturated = False
            above = False
            implausible = False
            gab = self._gyro_above
            lim = GYRO_IMPLAUSIBLE_RAD_S
            for i in range(3):
                v = g[i]
                if not math.isfinite(v):
                    nonfinite = True
                    bad[i] = True
                    g[i] = 0.0
                elif -gsat < v < gsat:
                    pass
                elif v >= lim or v <= -lim:
                    implausible = True
                    bad[i] = True
                    g[i] = 0.0
                elif -gab <= v <= gab:
                    # at full scale: the reading is a measurement (the truth is at least
                    # that), never extrapolated; the lobe is reconstructed by the tracker
                    saturated = True
                    clip[i] = True
                else:
                    above = True  # cannot come from a sensor of that range: data
            if implausible:
                counters["implausible_gyro"] += 1
            if nonfinite:
                counters["nonfinite_gyro"] += 1
            if nonfinite or implausible:
                deps = self._deps
                missing = tuple(any(bad[i] for i in deps[j]) for j in range(3))
            if saturated:
                counters["saturated_gyro"] += 1
                clipped = (clip[0], clip[1], clip[2])
            if above:
                counters["above_full_scale"] += 1
            g0, g1, g2 = g
        self._missing = missing
        clips = self.clips
        if clips is not None:
            self._t += dt_s if dt_s > 0.0 else 0.0
            if clipped is not None or clips.active:
                clips.push(self._t, g0, g1, g2, clipped)
            else:
                clips._hist.append((self._t, g0, g1, g2))  # push()'s fast path, inlined

        gb = self._gyro_bias
        identity = self._rot_identity
        if identity:
            w0 = g0 - gb[0]
            w1 = g1 - gb[1]
            w2 = g2 - gb[2]
        else:
            r0, r1, r2 = rot
            w0 = r0[0] * g0 + r0[1] * g1 + r0[2] * g2 - gb[0]
            w1 = r1[0] * g0 + r1[1] * g1 + r1[2] * g2 - gb[1]
            w2 = r2[0] * g0 + r2[1] * g1 + r2[2] * g2 - gb[2]

        self.gyro_head = (w0, w1, w2)  # the measurement in head axes (offline metrics)
        flt = self.filter
        v0 = v1 = v2 = flt.r_default
        if gyro_cov_diag is not None:
            c0 = gyro_cov_diag[0]
            c1 = gyro_cov_diag[1]
            c2 = gyro_cov_diag[2]
            if type(c0) is not float or type(c1) is not float or type(c2) is not float:
                c0, c1, c2 = float(c0), float(c1), float(c2)
            if c0 > 0.0 and c1 > 0.0 and c2 > 0.0 and math.isfinite(c0 + c1 + c2):
                if identity:
                    v0, v1, v2 = c0, c1, c2
                else:
                    r2_ = self._rot2
                    v0 = r2_[0][0] * c0 + r2_[0][1] * c1 + r2_[0][2] * c2
                    v1 = r2_[1][0] * c0 + r2_[1][1] * c1 + r2_[1][2] * c2
                    v2 = r2_[2][0] * c0 + r2_[2][1] * c1 + r2_[2][2] * c2
            elif not (c0 == -1.0 or (c0 == 0.0 and c1 == 0.0 and c2 == 0.0)):
                # all zeros ("unknown") or -1 ("no estimate") are the ROS conventions: silent
                counters["bad_covariance"] += 1

        resets = flt.n_gap_resets
        flt._step3(dt_s, w0, w1, w2, v0, v1, v2, missing)
        if flt.n_gap_resets != resets:
            counters["gap_reset"] += 1
            if not self._baseline_ready:
                self._restart_baseline()

        # accelerometer: hold the last valid value of a non-finite channel
        asat = self._accel_sat
        a0 = accel_sensor[0]
        a1 = accel_sensor[1]
        a2 = accel_sensor[2]
        if type(a0) is not float or type(a1) is not float or type(a2) is not float:
            a0, a1, a2 = float(a0), float(a1), float(a2)
        if -asat < a0 < asat and -asat < a1 < asat and -asat < a2 < asat:
            self._last_accel = (a0, a1, a2)
            self._accel_flag = False
        else:
            last = list(self._last_accel)
            a_sat = False
            a_nonfinite = False
            for i, v in enumerate((a0, a1, a2)):
                if not math.isfinite(v):
                    a_nonfinite = True
                else:
                    if v >= asat or v <= -asat:
                        a_sat = True
                        # a saturated sensor reads its full scale; a larger number is garbage
                        v = asat if v > 0.0 else -asat
                    last[i] = v
            if a_nonfinite:
                counters["nonfinite_accel"] += 1
            if a_sat:
                counters["saturated_accel"] += 1
            a0, a1, a2 = self._last_accel = tuple(last)
            self._accel_flag = a_sat or a_nonfinite
        if identity:
            f0, f1, f2 = a0, a1, a2
        else:
            f0 = r0[0] * a0 + r0[1] * a1 + r0[2] * a2
            f1 = r1[0] * a0 + r1[1] * a1 + r1[2] * a2
            f2 = r2[0] * a0 + r2[1] * a1 + r2[2] * a2

        ox, oy, oz, ax, ay, az = flt._x
        if self._r_zero:
            # sensor at the CG: nothing to transfer (the terms below are all exactly 0)
            fx, fy, fz = f0, f1, f2
        else:
            rx, ry, rz = self._r
            # omega x r, then omega x (omega x r); alpha x r
            cx = oy * rz - oz * ry
            cy = oz * rx - ox * rz
            cz = ox * ry - oy * rx
            fx = f0 - (ay * rz - az * ry) - (oy * cz - oz * cy)
            fy = f1 - (az * rx - ax * rz) - (oz * cx - ox * cz)
            fz = f2 - (ax * ry - ay * rx) - (ox * cy - oy * cx)

        if not self._baseline_ready:
            self._update_baseline(dt_s, fx, fy, fz, w0, w1, w2)
        b = self._baseline
        return (ox, oy, oz, ax, ay, az, flt._p[7], fx, fy, fz,
                fx - b[0], fy - b[1], fz - b[2], self._baseline_ready)

    def _update_baseline(self, dt_s, fx, fy, fz, w0, w1, w2):
        c = self.config
        n = self._bl_n
        if n > 0:
            self._bl_t += dt_s if math.isfinite(dt_s) else 0.0
        self._bl_n = n = n + 1
        s, sq, gs = self._bl_sum, self._bl_sq, self._bl_gsum
        for i, v in enumerate((fx, fy, fz)):
            s[i] += v
            sq[i] += v * v
        gs[0] += w0
        gs[1] += w1
        gs[2] += w2
        gmax = max(abs(w0), abs(w1), abs(w2))
        if gmax > self._bl_gmax:
            self._bl_gmax = gmax
        self._baseline = (s[0] / n, s[1] / n, s[2] / n)
        if self._bl_t < c.baseline_duration_s:
            return
        std_max = max(math.sqrt(max(sq[i] / n - (s[i] / n) ** 2, 0.0)) for i in range(3))
        if std_max <= c.baseline_quiet_accel_std_m_s2 and self._bl_gmax <= c.baseline_quiet_gyro_rad_s:
            self._baseline_ready = True
            if c.gyro_bias_from_baseline:
                self._gyro_bias = (gs[0] / n, gs[1] / n, gs[2] / n)
        else:
            self.counters["baseline_restart"] += 1
            self._restart_baseline()


def smooth_offline(
    t_s,
    gyro_head,
    config: Optional[EstimatorConfig] = None,
    gyro_var=None,
    return_variance: bool = False,
):
    """Offline (non-causal) skull angular state by Kalman filter + RTS smoother.

    Same model as :class:`SkullKinematicsFilter` (per axis [omega, alpha],
    white angular jerk of density ``config.smoother_jerk_psd_rad2_s5``), run forward with
    ``filterpy.kalman.KalmanFilter.batch_filter`` and backward with
    ``filterpy.kalman.rts_smoother``. The smoother has no lag.

    Parameters
    ----------
    t_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyro_head : array_like, shape (N, 3)
        Angular velocity, head frame, rad/s. Non-finite entries are missing.
    config : EstimatorConfig or None
    gyro_var : None, float, shape (3,) or shape (N, 3)
        Measurement variance, rad^2/s^2; None -> ``config.gyro_noise_rad_s**2``.
    return_variance : bool
        Also return the smoothed variances.

    Returns
    -------
    omega : ndarray, shape (N, 3)
        Smoothed angular velocity, rad/s.
    alpha : ndarray, shape (N, 3)
        Smoothed angular acceleration, rad/s^2.
    omega_var, alpha_var : ndarray, shape (N, 3)
        Only if ``return_variance``.

    Notes
    -----
    filterpy's ``batch_filter`` (predict then update) applies ``Fs[k]`` for the
    step *into* sample k, while ``rts_smoother`` applies ``Fs[k]`` for the step
    *out of* sample k, so the smoother gets the lists shifted by one.
    """
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother

    c = config if config is not None else EstimatorConfig()
    t = np.asarray(t_s, dtype=float)
    z = np.asarray(gyro_head, dtype=float)
    n = t.shape[0]
    if z.shape != (n, 3):
        raise ValueError(f"gyro_head must have shape ({n}, 3), got {z.shape}")
    if n < 2 or not np.all(np.diff(t) > 0.0):
        raise ValueError("t_s must hold >= 2 strictly increasing times")
    if gyro_var is None:
        rv = np.full((n, 3), c.gyro_noise_rad_s**2)
    else:
        rv = np.broadcast_to(np.asarray(gyro_var, dtype=float), (n, 3))
    dts = np.diff(t)
    Fs = [np.eye(2)] + [np.array([[1.0, d], [0.0, 1.0]]) for d in dts]
    Qs = [np.zeros((2, 2))] + [
        Q_continuous_white_noise(dim=2, dt=float(d), spectral_density=c.smoother_jerk_psd_rad2_s5)
        for d in dts
    ]
    Fs_rts = Fs[1:] + [np.eye(2)]
    Qs_rts = Qs[1:] + [np.zeros((2, 2))]
    omega = np.empty((n, 3))
    alpha = np.empty((n, 3))
    omega_var = np.empty((n, 3))
    alpha_var = np.empty((n, 3))
    H = np.array([[1.0, 0.0]])
    for ax in range(3):
        zs = [np.array([v]) if math.isfinite(v) else None for v in z[:, ax]]
        first = next((k for k, v in enumerate(zs) if v is not None), None)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = H
        kf.x = np.array([z[first, ax] if first is not None else 0.0, 0.0])
        # vague omega prior: the first measurement sets it
        kf.P = np.diag([1.0e6, c.initial_alpha_std_rad_s2**2])
        Rs = [np.array([[float(r)]]) for r in rv[:, ax]]
        xs, ps, _, _ = kf.batch_filter(zs, Fs=Fs, Qs=Qs, Hs=[H] * n, Rs=Rs)
        xs_s, ps_s, _, _ = rts_smoother(xs, ps, Fs_rts, Qs_rts)
        omega[:, ax] = xs_s[:, 0]
        alpha[:, ax] = xs_s[:, 1]
        omega_var[:, ax] = ps_s[:, 0, 0]
        alpha_var[:, ax] = ps_s[:, 1, 1]
    if return_variance:
        return omega, alpha, omega_var, alpha_var
    return omega, alpha


def specific_force_at_cg(accel_sensor, omega_head, alpha_head, config: Optional[EstimatorConfig] = None):
    """Offline CG transfer of a whole record (the array form of the per-sample step).

        f_cg = R f_sensor - alpha x r - omega x (omega x r)

    Parameters
    ----------
    accel_sensor : array_like, shape (N, 3)
        Specific force in the sensor frame, m/s^2.
    omega_head, alpha_head : array_like, shape (N, 3)
        Angular velocity (rad/s) and acceleration (rad/s^2) in the head frame,
        e.g. from :func:`smooth_offline`.
    config : EstimatorConfig or None
        ``sensor_to_head_rotation`` R and ``lever_arm_m`` r (sensor w.r.t. CG, m).

    Returns
    -------
    ndarray, shape (N, 3)
        Specific force at the head CG, head frame, m/s^2 (gravity and bias not removed).
    """
    c = config if config is not None else EstimatorConfig()
    rot = np.asarray(c.sensor_to_head_rotation, dtype=float)
    r = np.asarray(c.lever_arm_m, dtype=float)
    f = np.asarray(accel_sensor, dtype=float) @ rot.T
    w = np.asarray(omega_head, dtype=float)
    a = np.asarray(alpha_head, dtype=float)
    return f - np.cross(a, r) - np.cross(w, np.cross(w, r))
