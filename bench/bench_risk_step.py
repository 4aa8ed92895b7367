#!/usr/bin/env python3
"""Per-sample cost of the hot risk/segmentation methods, as ratios to baselines.

Baselines measured in the same run:
  * ``call``   - a Python method call doing 3 float multiplications (floor of
                 any per-sample Python hook),
  * ``numpy``  - one 6x6 numpy mat-vec + 6x3 mat-vec per sample (what a
                 naive numpy DAMAGE step costs).

Usage: .venv/bin/python bench/bench_risk_step.py [--n 20000]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from brain_motion_node.core.impacts import ImpactSegmenter  # noqa: E402
from brain_motion_node.core.risk import OnlineDamage, OnlineHic15, RiskFlag  # noqa: E402


from _timing import Floor, per_sample_us  # noqa: E402  (bench/ on sys.path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    alpha = [tuple(float(v) for v in row) for row in 3000.0 * rng.standard_normal((n, 3))]
    acc = [float(v) for v in np.abs(200.0 * rng.standard_normal(n))]

    def floor(n):
        f = Floor()
        for a in alpha:
            f.step(1e-3, a[0], a[1], a[2])

    Phi = rng.standard_normal((6, 6)) * 0.1
    Gm = rng.standard_normal((6, 3))

    def naive(n):
        x = np.zeros(6)
        for a in alpha:
            x = Phi @ x + Gm @ np.array(a)

    def damage(n):
        d = OnlineDamage()
        for a in alpha:
            d.step(1e-3, a[0], a[1], a[2])

    jitter = [float(v) for v in 1e-3 * (1.0 + 1e-3 * rng.standard_normal(n))]

    def damage_jitter(n):
        d = OnlineDamage()
        for a, dt in zip(alpha, jitter):
            d.step(dt, a[0], a[1], a[2])

    def hic_at(fs):
        dt = 1.0 / fs

        def run(n):
            h = OnlineHic15()
            t = 0.0
            for a in acc:
                t += dt
                h.update(t, a)
        return run

    def seg(n):
        s = ImpactSegmenter()
        t = 0.0
        for a in acc:
            t += 1e-3
            s.update(t, a, a * 10.0)

    def flag(n):
        f = RiskFlag(theta_threshold_rad=0.02)
        f.begin_impact(1)
        for a in acc:
            f.update(a * 1e-4)

    base_call = per_sample_us(floor, n)
    base_np = per_sample_us(naive, n)
    print(f"baseline call  : {base_call:7.3f} us/sample")
    print(f"baseline numpy : {base_np:7.3f} us/sample")
    rows = [("OnlineDamage.step", damage), ("OnlineDamage.step, jittered dt", damage_jitter), ("OnlineHic15.update @1 kHz", hic_at(1000.0)),
            ("OnlineHic15.update @3.2 kHz", hic_at(3200.0)),
            ("OnlineHic15.update @20 kHz", hic_at(20000.0)),
            ("ImpactSegmenter.update", seg), ("RiskFlag.update", flag)]
    for name, fn in rows:
        us = per_sample_us(fn, n)
        print(f"{name:30s}: {us:7.3f} us/sample  = {us / base_call:6.2f} x call, "
              f"{us / base_np:5.2f} x numpy")


if __name__ == "__main__":
    main()
