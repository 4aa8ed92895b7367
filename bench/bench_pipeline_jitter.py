"""Per-sample cost of decode + Pipeline.process + encode with exact and with jittered stamps.

Run: ``.venv/bin/python bench/bench_pipeline_jitter.py [--jitter-ns 1000] [--seconds 1]``

A sensor stamped by a host clock (or a driver that converts a device counter with rounding)
gives sample intervals that differ by a few ns to us from sample to sample. This measures
what that costs the node's per-sample code, in the same run as the exact-interval stream:
same data (seeded simulated impact at 4 kHz), same process. No DDS.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brain_motion_node.io import cdr  # noqa: E402
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig  # noqa: E402
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics  # noqa: E402


def run(jitter_ns: int, seconds: float, rate: float = 4000.0) -> tuple[float, float]:
    spec = StreamSpec(rate_hz=rate, duration_s=seconds, impacts=[ImpactSpec(0.3 * seconds, 4000.0, 0.01, 40.0)])
    t, om, _a, f = kinematics(spec)
    rng = np.random.default_rng(1)
    base = 1_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    if jitter_ns:
        base = base + rng.integers(-jitter_ns, jitter_ns + 1, len(base))
    raw = [cdr.encode_imu(int(s), "mouthguard", om[i], f[i]) for i, s in enumerate(base)]
    p = Pipeline(PipelineConfig())
    worst = 0.0
    t0 = time.perf_counter()
    for d in raw:
        a = time.perf_counter()
        s = cdr.decode_imu(d)
        states, _r = p.process(s.stamp_ns, s.frame_id, s.angular_velocity, s.linear_acceleration,
                               s.angular_velocity_covariance, s.linear_acceleration_covariance)
        for x in states:
            cdr.encode_brain_state(x.stamp_ns, "head", *x[1:9], p.model_name, *x[9:])
        worst = max(worst, time.perf_counter() - a)
    return (time.perf_counter() - t0) / len(raw) * 1e6, worst * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jitter-ns", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=1.0, help="stream length at 4 kHz")
    a = ap.parse_args(argv)
    exact, w0 = run(0, a.seconds)
    jit, w1 = run(a.jitter_ns, a.seconds)
    print(f"exact stamps:           {exact:9.1f} us/sample (worst {w0:.2f} ms)")
    print(f"stamps +-{a.jitter_ns} ns jitter: {jit:9.1f} us/sample (worst {w1:.2f} ms)")
    print(f"ratio jittered / exact: {jit / exact:9.1f}; at 4 kHz the budget is 250 us/sample")
    return 0


if __name__ == "__main__":
    sys.exit(main())
