"""Where samples are lost before the node: a stalled node over Fast DDS shared memory.

Run (from the repository root)::

    .venv/bin/python bench/bench_dds_loss.py            # 8 configurations, ~2 min
    .venv/bin/python bench/bench_dds_loss.py --repeat 3 --stops 0.3

Per configuration, one process publishes ``sensor_msgs/Imu`` at 2 kHz for 4 s (bursts of
4, best effort, like a sensor driver on the same computer) to ``brain_motion_node``; 1 s
in, the node is stopped (SIGSTOP) for ``stop`` s and continued (SIGCONT): a node
descheduled on a busy host, made exact. Reported: sent, what the node took
(``samples_in``, its accounting), the loss, the node's own exact count
(``lost_in_transport``, from DDS publication sequence numbers) and its stamp-gap estimate,
and whether the sender's ``publish()`` blocked during the stop (samples it managed to send
while the node was stopped, against stop x rate).

Configurations: the node's Fast DDS profile ``old`` (config/fastdds_brain_motion.xml
without the SHM port_queue_capacity / segment_size lines: Fast DDS's defaults, 512
descriptors) or ``shipped``; the sender's profile ``default`` (no file: Fast DDS's 512 KiB
segment) or ``seg16M`` (SHM segment_size 16 MiB). Load average printed beside.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "bench"))
from _timing import write_result  # noqa: E402
SHIPPED = REPO / "config" / "fastdds_brain_motion.xml"


def profiles(work: Path) -> dict:
    text = SHIPPED.read_text()
    old = re.sub(r"\s*<port_queue_capacity>\d+</port_queue_capacity>", "", text)
    old = re.sub(r"\s*<segment_size>\d+</segment_size>", "", old)
    assert old != text, "the shipped profile has no SHM settings to remove"
    (work / "node_old.xml").write_text(old)
    seg = ('<?xml version="1.0" encoding="UTF-8"?>\n'
           '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">\n'
           ' <transport_descriptors><transport_descriptor><transport_id>shm16</transport_id>'
           '<type>SHM</type><segment_size>16777216</segment_size></transport_descriptor>'
           '<transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type>'
           '</transport_descriptor></transport_descriptors>\n'
           ' <participant profile_name="p" is_default_profile="true"><rtps><userTransports>'
           '<transport_id>shm16</transport_id><transport_id>udp</transport_id></userTransports>'
           '<useBuiltinTransports>false</useBuiltinTransports></rtps></participant>\n</profiles>\n')
    (work / "sender_seg16M.xml").write_text(seg)
    return {"node": {"old": str(work / "node_old.xml"), "shipped": str(SHIPPED)},
            "sender": {"default": "", "seg16M": str(work / "sender_seg16M.xml")}}


def one(a) -> int:
    """The sender process of one configuration (its profile is set before rclpy starts)."""
    from rosenv import BIN, ros_env
    env = ros_env(a.domain)
    os.environ.update({k: v for k, v in env.items() if k.startswith("ROS_")})
    nenv = dict(env)
    nenv["FASTRTPS_DEFAULT_PROFILES_FILE"] = a.node_profile
    if a.sender_profile:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = a.sender_profile
    else:
        os.environ.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu
    sys.path.insert(0, str(REPO))
    from brain_motion_node.io import cdr
    node = subprocess.Popen([str(BIN / "brain_motion_node"), "--ros-args", "-p", "overload_max_lag_s:=60.0"],
                            env=nenv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rate, dur = a.rate, a.duration
    n = int(rate * dur)
    data = [cdr.encode_imu(7_000_000_000_000 + int(i * 1e9 / rate), "mouthguard", (0.0, 0.1, 0.0),
                           (0.0, 0.0, 9.81)) for i in range(n)]
    rclpy.init()
    try:
        pn = rclpy.create_node("dds_loss_sender")
        pub = pn.create_publisher(Imu, "/head/imu", QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1000))
        t_end = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(1.0)
        t0 = time.perf_counter()
        stopped = resumed = None
        for k in range(0, n, 4):
            now = time.perf_counter() - t0
            if stopped is None and now > 1.0:
                node.send_signal(signal.SIGSTOP)
                stopped = k
            if stopped is not None and resumed is None and now > 1.0 + a.stop:
                node.send_signal(signal.SIGCONT)
                resumed = k
            for m in data[k:k + 4]:
                pub.publish(m)
            time.sleep(max(0.0, t0 + (k + 4) / rate - time.perf_counter()))
        if resumed is None:
            node.send_signal(signal.SIGCONT)
            resumed = n
        time.sleep(1.5)
        node.send_signal(signal.SIGINT)
        out = node.communicate(timeout=30)[0]
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGCONT)
            node.kill()
        rclpy.try_shutdown()
    m = re.search(r"accounting: (\{.*\})", out)
    acc = json.loads(m.group(1)) if m else {}
    print(json.dumps({"sent": n, "sent_during_stop": resumed - stopped, "expected_during_stop": int(a.stop * rate),
                      "samples_in": acc.get("samples_in"), "lost_in_transport": acc.get("lost_in_transport"),
                      "lost_in_transport_estimated": acc.get("lost_in_transport_estimated")}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stops", default="0.3,1.5", help="stop lengths, s")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--json", default=str(REPO / "out" / "bench_dds_loss.json"))
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--domain", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--node-profile", default="", help=argparse.SUPPRESS)
    ap.add_argument("--sender-profile", default="", help=argparse.SUPPRESS)
    ap.add_argument("--stop", type=float, default=0.3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        return one(a)
    work = Path(tempfile.mkdtemp(prefix="bm_dds_loss_"))
    prof = profiles(work)
    print(f"load average {Path('/proc/loadavg').read_text().strip()}", flush=True)
    rows = []
    k = 0
    for stop in (float(x) for x in a.stops.split(",")):
        for node_p in ("old", "shipped"):
            for sender_p in ("default", "seg16M"):
                for _ in range(a.repeat):
                    k += 1
                    domain = 1 + (os.getpid() * 13 + k) % 100
                    load0 = float(Path("/proc/loadavg").read_text().split()[0])
                    r = subprocess.run([sys.executable, __file__, "--one", "--domain", str(domain),
                                        "--node-profile", prof["node"][node_p],
                                        "--sender-profile", prof["sender"][sender_p], "--stop", str(stop),
                                        "--rate", str(a.rate), "--duration", str(a.duration)],
                                       capture_output=True, text=True, timeout=120)
                    try:
                        res = json.loads(r.stdout.strip().splitlines()[-1])
                    except (IndexError, json.JSONDecodeError):
                        print(f"  failed: {r.stderr[-500:]}", flush=True)
                        continue
                    res.update(stop_s=stop, node=node_p, sender=sender_p, load=load0)
                    rows.append(res)
                    lost = res["sent"] - (res["samples_in"] or 0)
                    print(f"  stop {stop:.1f} s, node {node_p:7s}, sender {sender_p:7s}: sent {res['sent']}, "
                          f"node took {res['samples_in']}, lost {lost} (node's count {res['lost_in_transport']}, "
                          f"estimate {res['lost_in_transport_estimated']}); sender sent {res['sent_during_stop']} "
                          f"of {res['expected_during_stop']} during the stop; load {load0:.1f}", flush=True)
    print("\n| stop s | node profile | sender profile | sent | taken by the node | lost | node's exact count | "
          "stamp-gap estimate | sent during the stop (of) | load |\n|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['stop_s']:.1f} | {r['node']} | {r['sender']} | {r['sent']} | {r['samples_in']} | "
              f"{r['sent'] - (r['samples_in'] or 0)} | {r['lost_in_transport']} | {r['lost_in_transport_estimated']} | "
              f"{r['sent_during_stop']} ({r['expected_during_stop']}) | {r['load']:.1f} |")
    write_result(a.json, rows=rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
