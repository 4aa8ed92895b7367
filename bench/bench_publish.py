"""The CPU of one rclpy publish of a BrainStateBatch, towards a subscriber in another process.

Run (from the repository root)::

    .venv/bin/python bench/bench_publish.py                      # reliable / best effort x 1, 4, 16 states
    .venv/bin/python bench/bench_publish.py --states 4 --rate 1000 --count 5000

Per configuration, on a fresh ROS domain (localhost only): one receiver process
(``bench/rt_roles.py sink --type batch``, reliable or best effort as the writer) and this
process's child, which publishes ``--count`` prebuilt batch messages (``cdr.encode_brain_state_batch``)
at ``--rate`` per second with brain_motion_node's Fast DDS profile and output QoS
(KEEP_LAST ``--depth``), and reports the CPU of its own process per publish (utime+stime
of every thread, from ``/proc/self/task``), split into the publishing (Python) thread and
the DDS threads, and the wall time of the ``publish`` call itself (median, p99);
``--rate 0`` publishes back to back (a warm loop: what a publish costs when the process
does not sleep between them, against its cost after a sleep at 1 kHz). A
baseline row ``none`` runs the same loop without publishing (the loop's own cost). This is
the node's publish in isolation: how much of the node's CPU per burst the output costs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import write_result  # noqa: E402
import bench_realtime as rt  # noqa: E402


def child(a) -> int:
    if a.profile == "node":
        from brain_motion_node.ros import node as bmnode
        bmnode._use_fastdds_profile()
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from brain_motion_msgs.msg import BrainStateBatch
    from brain_motion_node.io import cdr
    from brain_motion_node.core.pipeline import StateRecord
    rclpy.init()
    node = rclpy.create_node("bench_publish")
    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE if a.reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=a.depth)
    pub = node.create_publisher(BrainStateBatch, "/bench/state_batch", qos)
    t_end = time.monotonic() + 30
    while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(1.0)
    msgs = []
    for i in range(256):
        sts = [StateRecord(1_000_000_000 + (i * a.states + k) * 250_000, 0.01, 0.1, 1e-6, 1.0, 10.0,
                           0.5, 9.8, 0) for k in range(a.states)]
        msgs.append(cdr.encode_brain_state_batch(sts[-1].stamp_ns, "brain", sts, "laksari2015"))
    print(f"ready {len(msgs[0])} bytes", flush=True)
    own = rt.proc_threads_cpu_s(os.getpid())
    main_name = Path("/proc/self/comm").read_text().strip()
    period = 1.0 / a.rate if a.rate > 0 else 0.0  # --rate 0: back to back (a warm loop)
    walls = []
    do = a.reliability != "none"
    publish = pub.publish
    t0 = time.perf_counter()
    c0 = rt.proc_threads_cpu_s(os.getpid())
    for i in range(a.count):
        m = msgs[i & 255]
        if do:
            w0 = time.perf_counter_ns()
            publish(m)
            walls.append(time.perf_counter_ns() - w0)
        if period:
            nxt = t0 + (i + 1) * period
            dt = nxt - time.perf_counter()
            if dt > 0:
                time.sleep(dt)
    time.sleep(1.0)  # acknowledgements and the like, inside the measurement
    c1 = rt.proc_threads_cpu_s(os.getpid())
    th = {k: (v - c0.get(k, 0.0)) * 1e6 / a.count for k, v in c1.items() if v - c0.get(k, 0.0) > 0}
    import numpy as np
    w = np.array(walls or [0]) * 1e-3
    res = {"reliability": a.reliability, "states": a.states, "bytes": len(msgs[0]), "count": a.count,
           "cpu_us_per_publish": sum(th.values()), "threads_us_per_publish": th, "main_thread": main_name,
           "call_p50_us": float(np.percentile(w, 50)), "call_p99_us": float(np.percentile(w, 99))}
    del own
    Path(a.out).write_text(json.dumps(res))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run(reliability: str, states: int, a, work: Path) -> dict:
    env = rt.ros_env(rt.fresh_domain())
    env.update(kv.split("=", 1) for kv in a.env)
    tag = f"{reliability}_{states}"
    py = sys.executable
    sink_args = [py, rt.ROLES, "sink", "--topic", "/bench/state_batch", "--type", "batch", "--idle", "2",
                 "--out", str(work / f"{tag}_recv.json")]
    if reliability != "best_effort":
        sink_args.append("--reliable")
    recv, f1 = rt._start(sink_args, env, work / f"{tag}_recv.log")
    me, f2 = rt._start([py, __file__, "--child", "--reliability", reliability, "--states", str(states),
                        "--rate", str(a.rate), "--count", str(a.count), "--depth", str(a.depth),
                        "--profile", a.profile, "--out", str(work / f"{tag}.json")], env, work / f"{tag}.log")
    try:
        me.wait(a.count / max(a.rate, 1000.0) + 90)
        if reliability == "none":
            rt._stop(recv)
        else:
            recv.wait(60)
    finally:
        for p in (me, recv):
            if p.poll() is None:
                p.kill()
        f1.close()
        f2.close()
    res = json.loads((work / f"{tag}.json").read_text())
    if reliability != "none":
        res["received"] = json.loads((work / f"{tag}_recv.json").read_text())["count"] // states
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--reliability", default="reliable")
    ap.add_argument("--states", default="1,4,16")
    ap.add_argument("--kinds", default="none,reliable,best_effort")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--count", type=int, default=5000)
    ap.add_argument("--depth", type=int, default=1000)
    ap.add_argument("--profile", choices=("node", "default"), default="node",
                    help="the publisher's Fast DDS profile: brain_motion_node's (default) or none")
    ap.add_argument("--env", action="append", default=[], help="KEY=VALUE for both processes")
    ap.add_argument("--out", default="")
    ap.add_argument("--json", default=str(rt.REPO / "out" / "bench_publish.json"))
    a = ap.parse_args(argv)
    if a.child:
        a.states = int(a.states)
        return child(a)
    work = Path(tempfile.mkdtemp(prefix="bm_bench_pub_"))
    print(f"work dir {work}; load average {Path('/proc/loadavg').read_text().strip()}", flush=True)
    rows = []
    for states in (int(x) for x in a.states.split(",")):
        for kind in a.kinds.split(","):
            load0 = rt.loadavg()
            r = run(kind, states, a, work)
            r["load"] = (load0, rt.loadavg())
            rows.append(r)
            th = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r["threads_us_per_publish"].items(),
                                                           key=lambda kv: -kv[1]) if v >= 0.5)
            print(f"  {kind:11s} {states:3d} states ({r['bytes']} B): CPU {r['cpu_us_per_publish']:.1f} us per "
                  f"publish ({th}); call p50 {r['call_p50_us']:.1f} p99 {r['call_p99_us']:.1f} us; "
                  f"received {r.get('received', '-')} of {r['count']}; load {load0:.1f}", flush=True)
    write_result(a.json, rows=rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
