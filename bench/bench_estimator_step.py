#!/usr/bin/env python3
"""Per-sample cost of the skull kinematics estimator, as ratios to baselines.

Baselines measured in the same run:
  * ``call``     - a Python method call doing 3 float multiplications (floor of
                   any per-sample Python hook),
  * ``filterpy`` - the same 3 x [omega, alpha] model with three
                   ``filterpy.kalman.KalmanFilter`` objects (predict + update
                   per axis per sample), which the lean filter replaces.

Usage: .venv/bin/python bench/bench_estimator_step.py [--n 20000]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from filterpy.common import Q_continuous_white_noise  # noqa: E402
from filterpy.kalman import KalmanFilter  # noqa: E402

from brain_motion_node.core.estimation import (EstimatorConfig, SkullKinematicsEstimator,
                                               SkullKinematicsFilter)


from _timing import Floor, per_sample_us  # noqa: E402  (bench/ on sys.path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    gyro = [tuple(float(v) for v in row) for row in rng.standard_normal((n, 3))]
    accel = [tuple(float(v) for v in row) for row in 50.0 * rng.standard_normal((n, 3))]
    # 4 kHz with +-1 us stamp jitter: the Q(dt) cache sees many keys
    dts = [float(v) for v in 2.5e-4 + rng.integers(-1000, 1001, n) * 1e-9]
    cfg = EstimatorConfig(lever_arm_m=(0.02, 0.0, -0.05))

    def floor(n):
        f = Floor()
        for g in gyro:
            f.step(2.5e-4, g[0], g[1], g[2])

    def lean_filter(n):
        f = SkullKinematicsFilter(cfg.jerk_psd_rad2_s5, cfg.gyro_noise_rad_s**2, 1e6)
        for k in range(n):
            f.step(dts[k], gyro[k])

    def estimator(n):
        e = SkullKinematicsEstimator(cfg)
        for k in range(n):
            e.step(dts[k], gyro[k], accel[k])

    def estimator_cov(n):
        e = SkullKinematicsEstimator(cfg)
        cov = (0.01, 0.01, 0.01)
        for k in range(n):
            e.step(dts[k], gyro[k], accel[k], cov, cov)

    def filterpy_kf(n):
        kfs = []
        for _ in range(3):
            kf = KalmanFilter(dim_x=2, dim_z=1)
            kf.H = np.array([[1.0, 0.0]])
            kf.R *= cfg.gyro_noise_rad_s**2
            kfs.append(kf)
        for k in range(n):
            dt = dts[k]
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = Q_continuous_white_noise(2, dt, cfg.jerk_psd_rad2_s5)
            for ax in range(3):
                kfs[ax].predict(F=F, Q=Q)
                kfs[ax].update(gyro[k][ax])

    base_call = per_sample_us(floor, n)
    base_fp = per_sample_us(filterpy_kf, max(n // 10, 100))
    rows = [
        ("SkullKinematicsFilter.step", per_sample_us(lean_filter, n)),
        ("SkullKinematicsEstimator.step", per_sample_us(estimator, n)),
        ("SkullKinematicsEstimator.step (+cov)", per_sample_us(estimator_cov, n)),
    ]
    print(f"baseline call:     {base_call:8.2f} us/sample")
    print(f"baseline filterpy: {base_fp:8.2f} us/sample (3 x KalmanFilter predict+update)")
    for name, us in rows:
        print(f"{name:38s} {us:8.2f} us/sample  x{us / base_call:6.1f} call  "
              f"x{us / base_fp:5.3f} filterpy  -> max {1e6 / us / 1000:6.1f} kHz")


if __name__ == "__main__":
    main()
