"""Cost of one online brain-model step, against a plain numpy reference.

Run: ``.venv/bin/python bench/bench_model_step.py`` (from the repository root). Prints
microseconds per step of the pure-float steppers and of straightforward numpy
implementations of the same math measured in the same run, and their ratio.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brain_motion_node.model import LinearBrainModel, NonlinearBrainModel, load_params  # noqa: E402


def _time(fn, n: int) -> float:
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> int:
    p = load_params("default")
    n = 20000
    dt = 1e-4  # 10 kHz: one RK4 substep
    u = (0.3, 150.0, 2.0, 9.8)

    nl = NonlinearBrainModel(p)
    li = LinearBrainModel(p)

    def run_nl(k, dt=dt):
        step = nl.step
        for _ in range(k):
            step(dt, *u)

    def run_nl_1k(k):
        run_nl(k, 1e-3)

    def run_li(k):
        step = li.step
        for _ in range(k):
            step(dt, *u)

    # numpy references of the same math
    Ad, B0, B1 = li.discrete_matrices(dt)
    uv = np.array(u)  # [theta_s_dot, theta_s_ddot, f_x, f_z]

    def run_li_np(k):
        x = np.zeros(2)
        for _ in range(k):
            x = Ad @ x + B0 @ uv + B1 @ uv

    P = np.array([p.m, p.I, p.d_x, p.d_z, p.k, p.c, p.alpha, p.beta])

    def f_np(y, w, a, fx, fz):
        m, I, dx, dz, k, c, al, be = P
        th, om = y
        s, co = np.sin(th), np.cos(th)
        J = np.array([al + dx * s - dz * co, be + dx * co + dz * s])
        Jp = np.array([dx * co + dz * s, dz * co - dx * s])
        r = np.array([al * th - dx * co - dz * s, be * th + dx * s - dz * co])
        M = I + m * np.dot(J, J)
        rhs = -k * th - c * om - I * a - m * (np.dot(J, Jp) * om * om + a * (J[0] * r[1] - J[1] * r[0])
                                            - w * w * np.dot(J, r) + J[0] * fx + J[1] * fz)
        return np.array([om, rhs / M])

    def run_nl_np(k):
        y = np.zeros(2)
        h = dt
        for _ in range(k):
            k1 = f_np(y, *u)
            k2 = f_np(y + 0.5 * h * k1, *u)
            k3 = f_np(y + 0.5 * h * k2, *u)
            k4 = f_np(y + h * k3, *u)
            y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    t_nl = _time(run_nl, n)
    t_nl1k = _time(run_nl_1k, n)
    t_nl_np = _time(run_nl_np, n // 4)
    t_li = _time(run_li, n)
    t_li_np = _time(run_li_np, n)
    print(f"parameter set: {p.name}, dt = {dt * 1e6:.0f} us (nonlinear: 1 RK4 substep)")
    print(f"{'step':44s} {'us/step':>9s} {'numpy ref':>10s} {'speed-up':>9s}")
    print(f"{'NonlinearBrainModel.step (RK4, FOH)':44s} {t_nl:9.2f} {t_nl_np:10.2f} {t_nl_np / t_nl:8.1f}x")
    print(f"{'NonlinearBrainModel.step, dt = 1 ms (2 sub)':44s} {t_nl1k:9.2f} {'':>10s} {'':>9s}")
    print(f"{'LinearBrainModel.step (exact FOH, cached)':44s} {t_li:9.2f} {t_li_np:10.2f} {t_li_np / t_li:8.1f}x")
    # a new dt on every call (worst-case stamp jitter): closed-form matrices
    li2 = LinearBrainModel(p)

    def run_li_jitter(k):
        step = li2.step
        for i in range(k):
            step(dt + (i % 1000) * 1e-9, *u)

    print(f"{'LinearBrainModel.step, new dt every call':44s} {_time(run_li_jitter, 1000):9.2f}")

    # the three planes (model/planes.py): one fused kernel call against three separate
    # NonlinearBrainModel.step calls, measured in the same run
    from brain_motion_node.model.planes import PlaneModels, plane_params
    pm = PlaneModels(p)
    pp = plane_params(p)
    three = [NonlinearBrainModel(pp[k]) for k in ("sagittal", "coronal", "axial")]
    v = (0.3, 0.2, 0.1, 150.0, 100.0, 50.0, 2.0, 1.0, 9.8)

    def run_planes(k):
        step = pm.step
        for _ in range(k):
            step(dt, *v)

    def run_three(k):
        a, b, c = (m.step for m in three)
        for _ in range(k):
            a(dt, v[1], v[4], v[6], v[8])
            b(dt, v[0], v[3], v[8], v[7])
            c(dt, v[2], v[5], v[7], v[6])

    t_pl = _time(run_planes, n)
    t_3 = _time(run_three, n)
    print(f"{'PlaneModels.step (3 planes, one kernel call)':44s} {t_pl:9.2f} "
          f"{'':>10s} {t_nl / t_pl:8.2f}x of one plane")
    print(f"{'3 x NonlinearBrainModel.step':44s} {t_3:9.2f} {'':>10s} {t_3 / t_pl:8.2f}x the fused")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
