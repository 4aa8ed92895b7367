"""Shared helpers of the benchmarks: the per-step floor and timing (bench_estimator_step,
bench_risk_step) and the JSON result file of the DDS benchmarks."""

import json
import math
import time
from pathlib import Path


class Floor:
    """The cheapest possible step with the same call shape: the loop-and-call floor."""

    def __init__(self):
        self.x = 0.0

    def step(self, dt, a, b, c):
        self.x = a * dt + b * dt + c * dt


def per_sample_us(fn, n, repeat=3):
    """Best of ``repeat`` runs of ``fn(n)``, in microseconds per sample."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def write_result(path, **payload) -> Path:
    """``{"date_utc": now, **payload}`` as indented JSON at ``path`` (folders made); says so."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()), **payload},
                              indent=1))
    print(f"wrote {out}")
    return out
