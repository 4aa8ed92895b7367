"""The node's per-burst Python work without DDS, warm and after a sleep (issue 14, round 8).

Run (from the repository root)::

    .venv/bin/python bench/bench_node_burst.py                 # warm, then with 0.8 ms sleeps

One ``BrainMotionNode`` (batch topic only, on a fresh ROS domain, localhost: it has no peer)
takes prepared bursts of ``--burst`` Imu messages of the benchmark's stream
(``rt_roles._cycle``: 4 kHz, an impact every 2 s) through ``SensorChannel.take_burst`` with
its subscription's take replaced by a queue of those bytes; the publish is real (nobody
listens). Reported per mode: the main thread's CPU per burst (``thread_time``), median and
mean, over the bursts after a warm-up. With ``--sleep S`` the thread sleeps S seconds before
each burst, as the node does between a sensor's FIFO reads: the same work, a cold cache.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_realtime as rt  # noqa: E402
import rt_roles  # noqa: E402


def measure(node, msgs, burst: int, sleep_s: float, warmup: int) -> dict:
    import numpy as np
    c = node.channels[0]
    q = collections.deque()
    c._take = lambda _t, _raw: q.popleft() if q else None
    if c._burst_ctx is not None:  # kernels.node_burst takes through its context
        c._burst_ctx = (c._take,) + c._burst_ctx[1:]
    tt = time.thread_time_ns
    cpu = []
    for k in range(len(msgs) // burst):
        for j in range(k * burst, (k + 1) * burst):
            q.append((msgs[j], {"publication_sequence_number": j + 1}))
        if sleep_s:
            time.sleep(sleep_s)
        # back-to-back bursts read as saturation to the load guard (and take the slow path);
        # the node at 4 kHz runs at about a fifth of a core
        c._busy = 0.0
        t = tt()
        c.take_burst()
        cpu.append(tt() - t)
    a = np.array(cpu[warmup:]) * 1e-3
    return {"sleep_s": sleep_s, "bursts": int(a.size), "median_us": float(np.median(a)),
            "mean_us": float(a.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--burst", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0, help="stream seconds per mode (4 kHz)")
    ap.add_argument("--sleep", type=float, default=0.0008, help="the sleep of the cold mode, s")
    ap.add_argument("--json", default="out/bench_node_burst.json")
    a = ap.parse_args(argv)
    os.environ.update(rt.ros_env(rt.fresh_domain()))
    import rclpy
    from rclpy.parameter import Parameter
    from brain_motion_node.ros.node import BrainMotionNode
    cyc = rt_roles._cycle(4000.0, 2.0)
    results = []
    rclpy.init()
    try:
        for sleep_s in (0.0, a.sleep):
            n = int(a.seconds * 4000)
            t0 = time.time_ns() - n * 250_000  # stamps of the past, in order
            msgs = []
            for i in range(n):
                b = bytearray(cyc[i % len(cyc)])
                st = t0 + i * 250_000
                struct.pack_into("<iI", b, 4, st // 1_000_000_000, st % 1_000_000_000)
                msgs.append(bytes(b))
            node = BrainMotionNode(parameter_overrides=[Parameter("publish_state", value=False),
                                                        Parameter("state_batch", value=True)])
            node.receive_in_loop = True
            try:
                r = measure(node, msgs, a.burst, sleep_s, warmup=1000)
            finally:
                node.destroy_node()
            results.append(r)
            print(f"sleep {sleep_s * 1e3:.1f} ms before each burst of {a.burst}: main thread CPU per "
                  f"burst median {r['median_us']:.1f} us, mean {r['mean_us']:.1f} us ({r['bursts']} bursts)")
    finally:
        rclpy.try_shutdown()
    print(f"cold / warm (median): {results[1]['median_us'] / results[0]['median_us']:.2f}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                                        "load": os.getloadavg(), "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
