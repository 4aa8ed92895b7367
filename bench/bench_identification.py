"""Cost of the offline identification kernels, against reference implementations.

Run: ``.venv/bin/python bench/bench_identification.py`` (from the repository root). Prints the time
of each kernel and of a reference implementation of the same math measured in the same
run, and their ratio:

- RTS smoother on a uniform grid (``identification.kinematics``) vs
  ``estimation.smooth_offline`` (filterpy objects per sample);
- the batched nonlinear brain model (``predict_brain``, S parameter sets x M impacts in
  one call) vs the product's ``NonlinearBrainModel`` stepped impact by impact and set by
  set (what a fit's Jacobian would otherwise cost).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brain_motion_node.core.estimation import EstimatorConfig, smooth_offline  # noqa: E402
from brain_motion_node.identification.brain_layer import BrainData, predict_brain  # noqa: E402
from brain_motion_node.identification.kinematics import rts_smooth_uniform  # noqa: E402
from brain_motion_node.model import NonlinearBrainModel, load_params  # noqa: E402


def best_of(fn, reps=3):
    b = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        b = min(b, time.perf_counter() - t0)
    return b


def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--diagnose", action="store_true",
                    help="also time a brain diagnosis with and without the compiled kernel (~1 min)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n, dt = 400, 1e-3
    t = np.arange(n) * dt
    w = np.sin(2 * np.pi * 8 * t)[:, None] * np.ones(3) + rng.normal(0, 0.1, (n, 3))
    c = EstimatorConfig()
    ref = best_of(lambda: smooth_offline(t, w, c))
    new = best_of(lambda: [rts_smooth_uniform(w[:, a], dt, c.smoother_jerk_psd_rad2_s5, c.gyro_noise_rad_s ** 2)
                           for a in range(3)])
    print(f"RTS smoother, {n} samples x 3 axes: filterpy {ref * 1e3:.1f} ms, uniform-grid {new * 1e3:.2f} ms, "
          f"ratio {ref / new:.0f}x")

    M, S, N = 24, 5, 195
    a = np.zeros((M, N))
    tt = np.arange(N) * dt
    for j in range(M):
        a[j] = 2000 * (1 + j / M) * np.where((tt > 0.05) & (tt < 0.065), np.sin(np.pi * (tt - 0.05) / 0.015) ** 2, 0)
    wv = np.cumsum(a, axis=1) * dt
    z = np.zeros((M, N))
    data = BrainData(dt, [str(j) for j in range(M)], np.full(M, N), wv, a, z, z, z, z + 9.81, z)
    p = load_params("subject1")
    sets = [{"k": 78.6 * (1 + 1e-6 * s)} for s in range(S)]
    new = best_of(lambda: predict_brain(data, p, sets))

    def reference():
        for s in range(S):
            for j in range(M):
                m = NonlinearBrainModel(p)
                m.reset()
                m.prime(0.0, 0.0, 0.0, 9.81)
                for i in range(N):
                    m.step(dt, wv[j, i], a[j, i], 0.0, 9.81)
    ref = best_of(reference, reps=1)
    print(f"nonlinear brain model, {S} sets x {M} impacts x {N} samples: per-sample stepper {ref * 1e3:.0f} ms, "
          f"batched {new * 1e3:.1f} ms, ratio {ref / new:.1f}x")

    from brain_motion_node.core import kernels
    if not kernels.COMPILED:
        print(f"kernels: {kernels.describe()}: no compiled kernel to compare")
        return
    M, S = 30, 8
    big = BrainData(dt, [str(j) for j in range(M)], np.full(M, N), np.tile(wv, (2, 1))[:M],
                    np.tile(a, (2, 1))[:M], np.zeros((M, N)), np.zeros((M, N)), np.zeros((M, N)),
                    np.zeros((M, N)) + 9.81, np.zeros((M, N)))
    sets = [{"k": 78.6 * (1 + 0.1 * s), "k3": 5.0 * (s % 2)} for s in range(S)]
    fast = best_of(lambda: predict_brain(big, p, sets), reps=5)
    kernels.COMPILED = False  # brain_layer reads it per call: its numpy loop
    try:
        slow = best_of(lambda: predict_brain(big, p, sets), reps=5)
    finally:
        kernels.COMPILED = True
    print(f"batched brain model, {S} sets x {M} impacts x {N} samples: numpy loop {slow * 1e3:.1f} ms, "
          f"compiled kernel {fast * 1e3:.1f} ms, ratio {slow / fast:.1f}x")
    if args.diagnose:
        import tempfile
        from brain_motion_node.identification.diagnose import diagnose
        from brain_motion_node.identification.truth_sim import load_skull_kinematics, write_case
        kin = load_skull_kinematics(n_impacts=30)
        if not kin:
            print("diagnose: no measured skull kinematics here; skipped")
            return
        bag = Path(tempfile.mkdtemp(prefix="bench_identification_")) / "brain_outside_piecewise.mcap"
        write_case(bag, "brain", "outside_piecewise", kin)
        times = {}
        for compiled in (True, False):
            kernels.COMPILED = compiled
            t0 = time.perf_counter()
            diagnose(bag, None, figures=False, folds=5, workers=1)
            times[compiled] = time.perf_counter() - t0
        kernels.COMPILED = True
        print(f"brain diagnosis, 30 impacts, 5 folds, 1 worker: numpy loop {times[False]:.1f} s, "
              f"compiled kernel {times[True]:.1f} s, ratio {times[False] / times[True]:.1f}x")


if __name__ == "__main__":
    main()
