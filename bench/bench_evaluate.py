"""Offline evaluation speed against the decode-only rate of the rosbags reader (issue 5).

Run: ``.venv/bin/python bench/bench_evaluate.py [--reps 3] [--long-s 60] [--long-hz 4000]``
(from the repository root). In one process, on one core (``evaluate(..., jobs=1)``), for
``bags/demo.mcap`` and a longer simulated bag written to a temporary folder with
``brain_motion_node.evaluation.synth``, interleaving the repetitions so that both see the same load:

1. baseline: rosbags ``AnyReader`` reads and deserializes every ``/head/imu`` message
   (``reader.deserialize``), nothing else: the decode-only rate;
2. ``brain_motion_node.evaluation.evaluate.evaluate`` on the same bag (``jobs=1``, no resume, no
   report figures): read, the node's per-sample pipeline, the output bag, summary.json.

Prints samples/s of both (best repetition, wall clock and process CPU time), the ratio
evaluate / decode-only (the target is >= 1) and the absolute rate (target >= 50k/s per
core), then where the time of one evaluate goes (read+decode, pipeline, write), measured
separately in the same run. Numbers depend on the machine and its load (printed): compare
the ratio, not the absolute rates, between machines.
"""

from __future__ import annotations

import os

# one core: no BLAS thread pool spinning beside the Python thread (scipy is used once per
# bag for the stationary theta variance); set before numpy is imported
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.evaluation import evaluate as ev  # noqa: E402
from brain_motion_node.io import fastread, fastwrite
from brain_motion_node.core import kernels  # noqa: E402
from brain_motion_node.io.bags import IMU_TOPIC, ReadReport  # noqa: E402
from brain_motion_node.core.pipeline import PipelineConfig  # noqa: E402
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag  # noqa: E402


def rosbags_decode(bag: Path) -> int:
    """Read and deserialize every /head/imu message of a bag, or of every bag of a folder."""
    from rosbags.highlevel import AnyReader

    n = 0
    for one in (sorted(bag.glob("*.mcap")) if bag.is_dir() else [bag]):
        with AnyReader([one]) as reader:
            conns = [c for c in reader.connections if c.topic == IMU_TOPIC]
            for conn, _t, raw in reader.messages(connections=conns):
                reader.deserialize(raw, conn.msgtype)
                n += 1
    return n


def ours(bag: Path, out: Path) -> int:
    s = ev.evaluate(str(bag), str(out), PipelineConfig(), jobs=1, resume=False, report=False)
    return sum(b["samples_in"] for b in s["bags"])


def timed(fn, *args):
    w0, c0 = time.perf_counter(), time.process_time()
    n = fn(*args)
    return n, time.perf_counter() - w0, time.process_time() - c0


def long_bag(folder: Path, seconds: float, rate: float) -> Path:
    impacts = [ImpactSpec(t0_s=2.0 + 5.0 * i, peak_alpha_rad_s2=1500.0 + 700.0 * (i % 5),
                          duration_s=0.010, peak_lin_g=20.0 + 10.0 * (i % 4))
               for i in range(int((seconds - 2.0) // 5.0))]
    spec = StreamSpec(rate_hz=rate, duration_s=seconds, impacts=impacts, seed=5)
    path = folder / f"sim_{int(seconds)}s_{int(rate)}hz.mcap"
    write_stream_bag(path, spec)
    return path


def jittered_bag(folder: Path, n: int, rate: float, jitter_ns: int) -> Path:
    """A quiet stream whose stamps jitter by +-jitter_ns (a real sensor clock)."""
    import random

    from brain_motion_node.io import cdr
    from brain_motion_node.io.bags import IMU_TYPE, BagWriter

    rnd = random.Random(7)
    path = folder / f"jitter_{jitter_ns}ns.mcap"
    t = 1_700_000_000_000_000_000
    step = int(round(1e9 / rate))
    cov = (0.0025, 0, 0, 0, 0.0025, 0, 0, 0, 0.0025)
    with BagWriter(path) as w:
        for i in range(n):
            t += step + (rnd.randint(-jitter_ns, jitter_ns) if jitter_ns else 0)
            w.write(IMU_TOPIC, IMU_TYPE, t, cdr.encode_imu(
                t, "mouthguard", (0.01 * rnd.random(), 0.02, 0.0), (0.0, 0.0, 9.81), cov, cov))
    return path


def breakdown(bag: Path, out: Path) -> dict:
    """Seconds of read+decode, per-sample pipeline, output write (one evaluate_bag's parts,
    with the cyclic garbage collector off as evaluate_bag has it)."""
    import gc

    gc.disable()
    try:
        if not bag.is_dir():
            return _breakdown(bag, out)
        total: dict = {}
        for one in sorted(bag.glob("*.mcap")):
            for k, v in _breakdown(one, out).items():
                total[k] = (total.get(k, True) and v) if k == "fast_reader" else total.get(k, 0) + v
        return total
    finally:
        gc.enable()


def _breakdown(bag: Path, out: Path) -> dict:
    t0 = time.process_time()
    cols = fastread.read_imu(bag, ReadReport(str(bag)))
    t1 = time.process_time()
    p, states, state_log, risks = ev.run_columns(cols, PipelineConfig())
    t2 = time.process_time()
    fastwrite.write_evaluation(out / "parts.mcap", "head", p.model_name, states, state_log, risks)
    t3 = time.process_time()
    del p, states, state_log, risks
    # the baseline of the pipeline's line: every sample through Pipeline.process (what
    # the pipeline cost before its common case had the compiled kernel), same numbers
    t4 = time.process_time()
    p, states, _log, _risks = ev.run_columns(cols, PipelineConfig(), fast=False)
    t5 = time.process_time()
    return {"n": len(cols), "read+decode": t1 - t0, "pipeline": t2 - t1, "write": t3 - t2,
            "pipeline per-sample (process only)": t5 - t4, "fast_reader": cols.fast}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--long-s", type=float, default=60.0)
    ap.add_argument("--long-hz", type=float, default=4000.0)
    ap.add_argument("--bags", nargs="*", help="bags to use instead of demo + the simulated one; "
                    "a folder counts as one run over all its *.mcap (many small impact bags)")
    ap.add_argument("--jitter-n", type=int, default=20000,
                    help="samples of the stamp-jitter probe (0: skip it)")
    a = ap.parse_args()
    print(f"date {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f} "
          f"(start); per-sample kernels {kernels.describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if a.bags:
            bags = [Path(b) for b in a.bags]
        else:
            t0 = time.perf_counter()
            bags = [REPO / "bags" / "demo.mcap", long_bag(tmp, a.long_s, a.long_hz)]
            print(f"wrote {bags[1].name} in {time.perf_counter() - t0:.1f} s")
        ours(bags[0], tmp / "warmup")  # imports, first-use caches
        for bag in bags:
            best = {"rosbags": [0, 1e9, 1e9], "evaluate": [0, 1e9, 1e9]}
            paired = []  # CPU-time ratio of each repetition's back-to-back pair
            for r in range(a.reps):
                cpus = {}
                for name, fn, args in (("rosbags", rosbags_decode, (bag,)),
                                       ("evaluate", ours, (bag, tmp / f"out{r}"))):
                    n, wall, cpu = timed(fn, *args)
                    b = best[name]
                    b[0], b[1], b[2] = n, min(b[1], wall), min(b[2], cpu)
                    cpus[name] = cpu
                paired.append(cpus["rosbags"] / cpus["evaluate"])
            nr, wr, cr = best["rosbags"]
            ne, we, ce = best["evaluate"]
            assert nr == ne, (nr, ne)
            print(f"\n{bag.name}: {ne} samples, best of {a.reps}")
            print(f"  rosbags read+deserialize : {nr / wr:9.0f} samples/s wall, {nr / cr:9.0f} /s CPU")
            print(f"  evaluate (jobs 1)        : {ne / we:9.0f} samples/s wall, {ne / ce:9.0f} /s CPU")
            print(f"  ratio evaluate / decode-only: {wr / we:.2f} (wall), {cr / ce:.2f} (CPU)"
                  f"   [targets: ratio >= 1, >= 50000 samples/s]")
            paired.sort()
            print(f"  paired CPU ratios per repetition: min {paired[0]:.2f}, "
                  f"median {paired[len(paired) // 2]:.2f}, max {paired[-1]:.2f}")
            parts = breakdown(bag, tmp)
            n = parts.pop("n")
            fast = parts.pop("fast_reader")
            print("  one evaluate_bag, CPU us/sample: " + ", ".join(
                f"{k} {v / n * 1e6:.2f}" for k, v in parts.items())
                + ("" if fast else "  (fast reader fell back to bags.read_messages)"))
        if a.jitter_n:
            # exact sample intervals (the simulated bags) against a jittering sensor clock
            print(f"\nstamp-jitter probe, {a.jitter_n} samples at 4 kHz, evaluate samples/s CPU:")
            for jit in (0, 2000):
                bag = jittered_bag(tmp, a.jitter_n, 4000.0, jit)
                n, _wall, cpu = timed(ours, bag, tmp / f"jit{jit}")
                print(f"  stamps +-{jit / 1000:.0f} us: {n / cpu:9.0f} samples/s")
    print(f"\nload average {os.getloadavg()[0]:.2f} (end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
