"""theta_variance on /brain/state: checked against a Monte Carlo in which the skull's
motion really is what the Kalman filter assumes (white angular jerk of the tuned spectral
density, white gyro noise), so the filter's alpha variance is the true error variance and
the propagated theta variance must equal the empirical one."""

import numpy as np
import pytest

from brain_motion_node.model import LinearBrainModel
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig

T0 = 10**18


def _truth(rng, n, dt, q):
    # exact discretization of white jerk (PSD q) on [omega, alpha]
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    L = np.linalg.cholesky(Q)
    F = np.array([[1.0, dt], [0.0, 1.0]])
    x = np.zeros(2)
    out = np.empty((n, 2))
    for k in range(n):
        x = F @ x + L @ rng.normal(size=2)
        out[k] = x
    return out


@pytest.mark.parametrize("rate_hz,noise", [(2000.0, 0.05), (1000.0, 0.2)])
def test_theta_variance_matches_monte_carlo(rate_hz, noise):
    cfg = PipelineConfig(model="linear")
    cfg.estimator.gyro_noise_rad_s = noise
    cfg.estimator.gyro_full_scale_rad_s = 1e9  # the random-walk truth must not saturate
    q = cfg.estimator.jerk_psd_rad2_s5
    dt = 1.0 / rate_hz
    n, burn = 3000, 1000
    rng = np.random.default_rng(7)
    errs, reported = [], []
    for _run in range(12):
        truth = _truth(rng, n, dt, q)
        p = Pipeline(cfg)
        true_model = LinearBrainModel(p.params)
        g = (0.0, 0.0, 9.80665)
        th_est, th_true, var = [], [], []
        for k in range(n):
            gyro = (0.0, truth[k, 0] + rng.normal(0, noise), 0.0)
            (s,), _ = p.process(T0 + int(round(k * dt * 1e9)), "imu", gyro, g)
            if k == 0:
                true_model.prime(truth[k, 0], truth[k, 1], 0.0, 9.80665)
                tt = 0.0
            else:
                tt, _ = true_model.step(dt, truth[k, 0], truth[k, 1], 0.0, 9.80665)
            th_est.append(s.theta)
            th_true.append(tt)
            var.append(s.theta_variance)
        errs.append(np.array(th_est[burn:]) - np.array(th_true[burn:]))
        reported.append(np.array(var[burn:]))
    empirical = np.std(np.concatenate(errs))
    predicted = np.sqrt(np.mean(np.concatenate(reported)))
    print(f"predicted {predicted:.4g} rad, empirical {empirical:.4g} rad")
    assert 0.7 < predicted / empirical < 1.4, (predicted, empirical)


@pytest.mark.parametrize("plane", ["coronal", "axial"])
def test_theta_variance_of_the_other_planes_matches_monte_carlo(plane):
    # the same check for the coronal (about x) and axial (about z) models: the gyro moves on
    # that axis, the plane's model on the true kinematics is the truth (issue 13)
    cfg = PipelineConfig(model="linear")
    noise, rate_hz = 0.05, 2000.0
    cfg.estimator.gyro_noise_rad_s = noise
    # the random-walk truth reaches rates no sensor reads: declare a range that holds it
    # (else its samples are rejected as implausible)
    cfg.estimator.gyro_full_scale_rad_s = 1e9
    q = cfg.estimator.jerk_psd_rad2_s5
    dt = 1.0 / rate_hz
    n, burn = 3000, 1000
    rng = np.random.default_rng(11)
    axis = {"coronal": 0, "axial": 2}[plane]
    # the plane's in-plane specific force (x_m, z_m): coronal (f_z, f_y), axial (f_y, f_x)
    fxm, fzm = (9.80665, 0.0) if plane == "coronal" else (0.0, 0.0)
    errs, reported = [], []
    for _run in range(12):
        truth = _truth(rng, n, dt, q)
        p = Pipeline(cfg)
        true_model = LinearBrainModel(p.plane_params[plane])
        g = (0.0, 0.0, 9.80665)
        th_est, th_true, var = [], [], []
        for k in range(n):
            gyro = [0.0, 0.0, 0.0]
            gyro[axis] = truth[k, 0] + rng.normal(0, noise)
            (s,), _ = p.process(T0 + int(round(k * dt * 1e9)), "imu", tuple(gyro), g)
            if k == 0:
                true_model.prime(truth[k, 0], truth[k, 1], fxm, fzm)
                tt = 0.0
            else:
                tt, _ = true_model.step(dt, truth[k, 0], truth[k, 1], fxm, fzm)
            th_est.append(s.theta_coronal if plane == "coronal" else s.theta_axial)
            th_true.append(tt)
            var.append(s.theta_variance_coronal if plane == "coronal" else s.theta_variance_axial)
        errs.append(np.array(th_est[burn:]) - np.array(th_true[burn:]))
        reported.append(np.array(var[burn:]))
    empirical = np.std(np.concatenate(errs))
    predicted = np.sqrt(np.mean(np.concatenate(reported)))
    print(f"{plane}: predicted {predicted:.4g} rad, empirical {empirical:.4g} rad")
    assert 0.7 < predicted / empirical < 1.4, (predicted, empirical)


@pytest.mark.parametrize("dt", [1e-4, 2.5e-4, 1e-3, 1e-2])
@pytest.mark.parametrize("q", [1e2, 1e6, 1e8])
@pytest.mark.parametrize("r", [1e-12, 1e-6, 2.5e-3, 1.0])
def test_the_numpy_riccati_and_lyapunov_solvers_equal_scipys(dt, q, r):
    # uncertainty.py solves the filter's Riccati and the joint Lyapunov equation without
    # scipy (start-up); scipy.linalg's solvers are the reference
    from scipy import linalg as sl

    from brain_motion_node.core import uncertainty as u

    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[r]])
    want = sl.solve_discrete_are(F.T, H.T, Q, R)
    got = u.solve_discrete_are(F.T, H.T, Q, R)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=0)
    # residual of the equation itself
    K = got @ H.T @ np.linalg.inv(R + H @ got @ H.T)
    res = F @ (got - K @ H @ got) @ F.T + Q - got
    assert np.max(np.abs(res)) <= 1e-12 * np.max(np.abs(got))
    rng = np.random.default_rng(int(q) % 1000 + int(1 / dt))
    A = rng.standard_normal((4, 4))
    A /= 1.05 * np.max(np.abs(np.linalg.eigvals(A)))
    G = rng.standard_normal((4, 4))
    np.testing.assert_allclose(u.solve_discrete_lyapunov(A, G @ G.T),
                               sl.solve_discrete_lyapunov(A, G @ G.T), rtol=1e-10, atol=1e-12)
