"""Skull kinematics estimator: analytic signals, filterpy cross-check, bad inputs, CG transfer."""

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from brain_motion_node.core.estimation import (COUNTER_REASONS, EstimatorConfig,
                                               SkullKinematicsEstimator, SkullKinematicsFilter,
                                               smooth_offline, specific_force_at_cg)

A_PEAK = 2000.0  # rad/s^2
T_PULSE = 0.010  # s
T0 = 0.020  # s


def haversine(t):
    """Angular acceleration A sin^2(pi (t - t0) / T) on [t0, t0 + T] and its integral."""
    u = np.clip(t - T0, 0.0, T_PULSE)
    inside = (t >= T0) & (t <= T0 + T_PULSE)
    alpha = np.where(inside, A_PEAK * np.sin(np.pi * u / T_PULSE) ** 2, 0.0)
    omega = A_PEAK * (u / 2.0 - T_PULSE / (4.0 * np.pi) * np.sin(2.0 * np.pi * u / T_PULSE))
    return omega, alpha


def _pulse_input(fs=4000.0, sigma=0.02, seed=1):
    t = np.arange(0.0, 0.06, 1.0 / fs)
    omega, alpha = haversine(t)
    rng = np.random.default_rng(seed)
    gyro = np.outer(omega, [0.0, 1.0, 0.0]) + rng.standard_normal((t.size, 3)) * sigma
    return t, omega, alpha, gyro


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def test_haversine_pulse_recovered_by_causal_filter():
    """4 kHz, gyro noise 0.02 rad/s: peak within 5 %, RMSE below 6 % of the peak, peak time within 1 ms."""
    fs, sigma = 4000.0, 0.02
    t, _, alpha, gyro = _pulse_input(fs, sigma)
    est = SkullKinematicsEstimator(EstimatorConfig(gyro_noise_rad_s=sigma))
    a = np.array([est.step(1.0 / fs, g, (0.0, 0.0, 0.0)).alpha_rad_s2 for g in gyro])
    win = (t > 0.015) & (t < 0.040)
    assert a[:, 1].max() == pytest.approx(A_PEAK, rel=0.05)
    assert np.sqrt(np.mean((a[win, 1] - alpha[win]) ** 2)) < 0.06 * A_PEAK
    t_peak = t[np.argmax(a[:, 1])]
    assert abs(t_peak - (T0 + T_PULSE / 2)) <= 1.0e-3
    # the other axes see only noise
    assert np.abs(a[win][:, [0, 2]]).max() < 0.1 * A_PEAK


def test_haversine_pulse_recovered_by_smoother_without_lag():
    """RTS smoother, same input: peak within 3 %, RMSE below 3 % of the peak, peak time within 0.75 ms."""
    fs, sigma = 4000.0, 0.02
    t, omega, alpha, gyro = _pulse_input(fs, sigma)
    w, a = smooth_offline(t, gyro, EstimatorConfig(gyro_noise_rad_s=sigma))
    win = (t > 0.015) & (t < 0.040)
    assert a[:, 1].max() == pytest.approx(A_PEAK, rel=0.03)
    assert np.sqrt(np.mean((a[win, 1] - alpha[win]) ** 2)) < 0.03 * A_PEAK
    assert abs(t[np.argmax(a[:, 1])] - (T0 + T_PULSE / 2)) <= 0.75e-3
    assert np.sqrt(np.mean((w[:, 1] - omega) ** 2)) < sigma


def test_smoother_missing_samples_and_variance():
    t, _, alpha, gyro = _pulse_input(2000.0, 0.02)
    gyro[40:43, 1] = np.nan
    w, a, wv, av = smooth_offline(t, gyro, EstimatorConfig(gyro_noise_rad_s=0.02), return_variance=True)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(w))
    assert wv[41, 1] > wv[30, 1]  # less information where samples are missing
    assert np.all(av > 0)


def test_constant_rate_with_dt_jumps_is_stable():
    omega0 = np.array([1.0, -2.0, 0.5])
    dts = [1e-3] * 100 + [2.5e-4] * 400 + [0.05] + [1e-3] * 100
    rng = np.random.default_rng(7)
    est = SkullKinematicsEstimator(EstimatorConfig(gyro_noise_rad_s=0.01))
    out = []
    for dt in dts:
        s = est.step(dt, omega0 + rng.standard_normal(3) * 0.01, (0.0, 0.0, 9.81))
        out.append(s)
        assert all(math.isfinite(v) for v in s.alpha_rad_s2 + s.omega_rad_s + s.alpha_var + s.omega_var)
    # settled before the gap, at 4 kHz, and again after it
    for k in (499, len(dts) - 1):
        assert np.allclose(out[k].omega_rad_s, omega0, atol=0.02)
        # alpha ~ 0: inside 4 sigma of its own variance, and unbiased over a window
        assert np.all(np.abs(out[k].alpha_rad_s2) < 4.0 * np.sqrt(out[k].alpha_var))
        mean_alpha = np.mean([o.alpha_rad_s2 for o in out[k - 99 : k + 1]], axis=0)
        assert np.abs(mean_alpha).max() < 15.0
    # right after the 50 ms gap the prediction is uncertain, then it shrinks again
    assert out[500].alpha_var[0] > out[499].alpha_var[0]
    assert out[-1].alpha_var[0] < out[501].alpha_var[0]
    assert est.counters["gap_reset"] == 0


def test_long_gap_resets_the_filter():
    est = SkullKinematicsEstimator(EstimatorConfig(max_gap_s=0.1))
    for _ in range(10):
        est.step(1e-3, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0))
    s = est.step(0.5, (0.0, 3.0, 0.0), (0.0, 0.0, 0.0))
    assert est.counters["gap_reset"] == 1
    assert s.omega_rad_s[1] == 3.0  # re-initialised from the measurement
    assert s.alpha_rad_s2 == (0.0, 0.0, 0.0)


def test_lean_filter_equals_filterpy():
    rng = np.random.default_rng(42)
    q, r0, p11 = 3.0e7, 0.01, 1.0e6
    n = 300
    dts = rng.uniform(5e-5, 2e-3, n)
    zs = np.cumsum(rng.standard_normal((n, 3)) * 0.2, axis=0)
    rs = rng.uniform(0.001, 0.05, (n, 3))
    missing = rng.random((n, 3)) < 0.1
    missing[0] = False
    lean = SkullKinematicsFilter(q, r0, p11, max_gap_s=1.0, variance_floor=1e-300)
    kfs = []
    for ax in range(3):
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = np.array([[1.0, 0.0]])
        kfs.append(kf)
    for k in range(n):
        lean.step(float(dts[k]), zs[k].tolist(), rs[k].tolist(), missing[k].tolist())
        for ax, kf in enumerate(kfs):
            if k == 0:
                kf.x = np.array([zs[0, ax], 0.0])
                kf.P = np.diag([rs[0, ax], p11])
                continue
            dt = dts[k]
            kf.predict(F=np.array([[1.0, dt], [0.0, 1.0]]), Q=Q_continuous_white_noise(2, dt, q))
            kf.update(None if missing[k, ax] else np.array([zs[k, ax]]), R=np.array([[rs[k, ax]]]))
            assert lean.omega[ax] == pytest.approx(kf.x[0], rel=1e-9, abs=1e-9)
            assert lean.alpha[ax] == pytest.approx(kf.x[1], rel=1e-9, abs=1e-9)
            np.testing.assert_allclose(lean.covariance(ax), kf.P, rtol=1e-9, atol=1e-12)


def test_message_covariance_sets_the_gain():
    est = SkullKinematicsEstimator(EstimatorConfig(gyro_noise_rad_s=0.1))
    est.step(1e-3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.04, 0.04, 0.04))
    f = est.filter
    assert f.omega_var[0] == pytest.approx(0.04)  # initial posterior = the message variance
    p = [f.covariance(ax) for ax in range(3)]
    q00, q01, _ = f.process_noise(1e-3)
    cov = (1e-4, 0.04, 4.0)
    s = est.step(1e-3, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), cov)
    for ax in range(3):
        prior00 = p[ax][0, 0] + 2e-3 * p[ax][0, 1] + 1e-6 * p[ax][1, 1] + q00
        k0 = prior00 / (prior00 + cov[ax])
        assert s.omega_rad_s[ax] == pytest.approx(k0 * 1.0, rel=1e-9)
    # a larger R -> a smaller gain -> a smaller step
    assert s.omega_rad_s[0] > s.omega_rad_s[1] > s.omega_rad_s[2]
    # ROS "unknown" (all 0) / "no estimate" (-1): the configured default, silently
    for cov, bad in (((0.0, 0.0, 0.0), 0), ((-1.0, 0.0, 0.0), 0), ((0.01, -2.0, float("nan")), 1)):
        est2 = SkullKinematicsEstimator(EstimatorConfig(gyro_noise_rad_s=0.1))
        est2.step(1e-3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), cov)
        assert est2.filter.omega_var[0] == pytest.approx(0.01)
        assert est2.counters["bad_covariance"] == bad


def test_larger_measurement_variance_gives_smoother_alpha():
    rng = np.random.default_rng(3)
    noise = rng.standard_normal((2000, 3)) * 0.05
    stds = []
    for var in (0.05**2, 0.5**2):
        est = SkullKinematicsEstimator()
        a = np.array([est.step(2.5e-4, noise[k], (0, 0, 0), (var,) * 3).alpha_rad_s2 for k in range(2000)])
        stds.append(a[500:].std())
    assert stds[1] < 0.5 * stds[0]


def test_clipped_gyro_channel_is_a_bounded_measurement():
    # at full scale the reading is a measurement (the truth is at least that), never the
    # old constant-alpha extrapolation; counted as saturated_gyro (issue 13)
    cfg = EstimatorConfig(gyro_full_scale_rad_s=10.0, saturation_fraction=0.98)
    est = SkullKinematicsEstimator(cfg)
    dt = 1e-3
    for k in range(50):  # ramp: alpha = 100 rad/s^2 on x and y
        est.step(dt, (0.1 * k, 0.1 * k, 0.0), (0.0, 0.0, 0.0))
    f = est.filter
    prior_x = f.omega[0] + dt * f.alpha[0]
    s = est.step(dt, (9.9, 6.0, 0.0), (0.0, 0.0, 0.0))  # x at 99 % of full scale
    assert est.counters["saturated_gyro"] == 1 and est.counters["above_full_scale"] == 0
    assert s.gyro_used == (True, True, True)
    assert f.innovation[0] == pytest.approx(9.9 - prior_x)
    for _ in range(20):  # held at full scale: the estimate stays at the reading
        s = est.step(dt, (10.0, 6.0, 0.0), (0.0, 0.0, 0.0))
    assert s.omega_rad_s[0] == pytest.approx(10.0, abs=0.05)
    assert est.counters["saturated_gyro"] == 21
    # negative full scale saturates too
    est.step(dt, (-10.0, 5.0, 0.0), (0.0, 0.0, 0.0))
    assert est.counters["saturated_gyro"] == 22


def test_beyond_full_scale_is_data_and_counted():
    cfg = EstimatorConfig(gyro_full_scale_rad_s=10.0)
    est = SkullKinematicsEstimator(cfg)
    ref = SkullKinematicsEstimator(EstimatorConfig())  # full scale not declared
    for k in range(30):
        g = (0.0, 0.6 * k, 0.0)   # reaches 17.4 rad/s: cannot come from a 10 rad/s sensor
        s = est.step(1e-3, g, (0.0, 0.0, 0.0))
        r = ref.step(1e-3, g, (0.0, 0.0, 0.0))
    assert est.counters["above_full_scale"] == sum(1 for k in range(30) if 0.6 * k > 10.1)
    assert s.omega_rad_s == r.omega_rad_s  # used as data, exactly as without a full scale
    assert ref.counters["above_full_scale"] == 0 and ref.counters["saturated_gyro"] == 0


def test_full_scale_not_declared_by_default():
    cfg = EstimatorConfig()
    assert cfg.gyro_full_scale_rad_s == 0.0
    est = SkullKinematicsEstimator(cfg)
    assert est.clips is None
    s = est.step(1e-3, (500.0, -500.0, 40.0), (0.0, 0.0, 0.0))
    assert s.gyro_used == (True, True, True) and est.counters["saturated_gyro"] == 0
    # beyond any gyro's range (a backstop for garbage such as 1e300): missing, counted
    s = est.step(1e-3, (1e300, -500.0, 40.0), (0.0, 0.0, 0.0))
    assert s.gyro_used == (False, True, True) and est.counters["implausible_gyro"] == 1
    with pytest.raises(ValueError):
        EstimatorConfig(gyro_full_scale_rad_s=-1.0)


def test_nonfinite_inputs_are_missing_and_counted():
    est = SkullKinematicsEstimator()
    for _ in range(10):
        est.step(1e-3, (0.5, 0.5, 0.5), (1.0, 2.0, 3.0))
    s = est.step(1e-3, (float("nan"), 0.5, float("inf")), (float("nan"), 2.0, float("-inf")))
    assert est.counters["nonfinite_gyro"] == 1
    assert est.counters["nonfinite_accel"] == 1
    assert s.gyro_used == (False, True, False)
    assert s.accel_saturated
    values = s.omega_rad_s + s.alpha_rad_s2 + s.specific_force_cg_m_s2 + s.linear_acceleration_cg_m_s2
    assert all(math.isfinite(v) for v in values)
    assert s.specific_force_cg_m_s2[0] == pytest.approx(1.0)  # last valid value held
    assert s.specific_force_cg_m_s2[2] == pytest.approx(3.0)
    assert set(est.counters) == set(COUNTER_REASONS)


def test_saturated_accel_counted():
    cfg = EstimatorConfig(accel_full_scale_m_s2=100.0)
    est = SkullKinematicsEstimator(cfg)
    s = est.step(1e-3, (0.0, 0.0, 0.0), (0.0, 99.0, 0.0))
    assert s.accel_saturated and est.counters["saturated_accel"] == 1
    s = est.step(1e-3, (0.0, 0.0, 0.0), (0.0, 97.0, 0.0))
    assert not s.accel_saturated and est.counters["saturated_accel"] == 1


def test_rigid_rotation_about_cg_gives_zero_cg_acceleration():
    """Sensor at r on a head spinning about its CG: the CG does not accelerate."""
    rot = _rotation([1.0, 2.0, -0.5], 0.7)  # sensor -> head
    r = np.array([0.06, -0.02, 0.05])  # sensor position from the CG, head frame, m
    alpha = np.array([150.0, -300.0, 80.0])  # constant, rad/s^2
    omega0 = np.array([2.0, 1.0, -3.0])
    fs = 4000.0
    cfg = EstimatorConfig(sensor_to_head_rotation=rot, lever_arm_m=r, gyro_noise_rad_s=1e-3)
    est = SkullKinematicsEstimator(cfg)
    for k in range(400):
        w = omega0 + alpha * (k / fs)
        a_sensor_head = np.cross(alpha, r) + np.cross(w, np.cross(w, r))
        s = est.step(1.0 / fs, rot.T @ w, rot.T @ a_sensor_head)
    np.testing.assert_allclose(s.omega_rad_s, w, atol=1e-6)
    np.testing.assert_allclose(s.alpha_rad_s2, alpha, atol=1e-3)
    np.testing.assert_allclose(s.specific_force_cg_m_s2, 0.0, atol=1e-4)
    # and the sensor reading itself was far from zero (the test can fail)
    assert np.linalg.norm(a_sensor_head) > 1.0
    # the offline array form agrees with the analytic case
    ks = np.arange(400)[:, None] / fs
    w_all = omega0 + alpha * ks
    a_all = np.cross(alpha, r) + np.cross(w_all, np.cross(w_all, r))
    f_cg = specific_force_at_cg(a_all @ rot, w_all, np.tile(alpha, (400, 1)), cfg)
    np.testing.assert_allclose(f_cg, 0.0, atol=1e-9)
    # a wrong lever arm leaves the tangential and centripetal terms in
    bad = specific_force_at_cg(a_all @ rot, w_all, np.tile(alpha, (400, 1)), EstimatorConfig(sensor_to_head_rotation=rot))
    assert np.abs(bad).max() > 1.0


def test_baseline_removes_gravity_and_bias():
    g_head = np.array([0.0, 0.0, 9.80665])  # upright head: specific force +z
    bias = np.array([0.3, -0.2, 0.1])
    rng = np.random.default_rng(11)
    est = SkullKinematicsEstimator(EstimatorConfig(baseline_duration_s=0.02))
    dt = 2.5e-4
    for _ in range(120):  # 30 ms quiet
        s = est.step(dt, rng.standard_normal(3) * 0.01, g_head + bias + rng.standard_normal(3) * 0.05)
    assert s.baseline_ready
    np.testing.assert_allclose(est.baseline_m_s2, g_head + bias, atol=0.03)
    pulse = np.array([300.0, 0.0, -100.0])
    s = est.step(dt, (0.0, 0.0, 0.0), g_head + bias + pulse)
    np.testing.assert_allclose(s.linear_acceleration_cg_m_s2, pulse, atol=0.1)
    np.testing.assert_allclose(s.specific_force_cg_m_s2, g_head + bias + pulse, atol=0.1)


def test_baseline_waits_for_quiet():
    est = SkullKinematicsEstimator(EstimatorConfig(baseline_duration_s=0.01, baseline_quiet_accel_std_m_s2=1.0))
    dt = 1e-3
    for k in range(12):  # shaking: accel alternates +-20 m/s^2
        s = est.step(dt, (0.0, 0.0, 0.0), (20.0 * (-1) ** k, 0.0, 9.8))
    assert not s.baseline_ready
    assert est.counters["baseline_restart"] >= 1
    for _ in range(30):
        s = est.step(dt, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    assert s.baseline_ready
    assert est.baseline_m_s2[0] == pytest.approx(0.0, abs=1e-9)


def test_q_cache_is_bounded_and_matches_filterpy():
    f = SkullKinematicsFilter(1e8, 0.01, 1e6, cache_size=8)
    for k in range(50):
        f.step(1e-4 + k * 1e-6, (0.0, 0.0, 0.0))
    assert len(f._q_cache) <= 8
    q = Q_continuous_white_noise(2, 3e-4, 1e8)
    assert f.process_noise(3e-4) == pytest.approx((q[0, 0], q[0, 1], q[1, 1]), rel=1e-12)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(sensor_to_head_rotation=np.diag([1.0, 1.0, -1.0])),  # reflection
        dict(sensor_to_head_rotation=np.eye(3) * 2.0),
        dict(lever_arm_m=(0.0, 0.0)),
        dict(jerk_psd_rad2_s5=0.0),
        dict(saturation_fraction=1.5),
        dict(gyro_noise_rad_s=float("nan")),
    ],
)
def test_config_validation(kwargs):
    with pytest.raises(ValueError):
        EstimatorConfig(**kwargs)


def test_white_jerk_q_unit_is_filterpys():
    """The closed form used at filter construction equals filterpy's Q_continuous_white_noise."""
    from filterpy.common import Q_continuous_white_noise
    from brain_motion_node.core.estimation import white_jerk_q_unit
    for q in (1.0, 3.7e7, 1e-3):
        ref = Q_continuous_white_noise(dim=2, dt=1.0, spectral_density=q)
        assert white_jerk_q_unit(q) == (float(ref[0, 0]), float(ref[0, 1]), float(ref[1, 1]))
