"""The processes of the real-time benchmark and the overload test (one role per process).

Run as ``.venv/bin/python bench/rt_roles.py ROLE ...``:

``publish``  a mouthguard-like IMU source: ``sensor_msgs/Imu`` on ``/head/imu`` (best
             effort, depth 1000), preserialized CDR bytes (``brain_motion_node.io.cdr``) with
             only the stamp patched, sent in FIFO bursts: every ``--tick`` (1 ms) all the
             samples that are due. ``header.stamp`` is the sample's wall-clock time
             (start + i / rate), so ``receive time - stamp`` is the age of the sample.
             ``--schedule 20000:2,1000:2`` runs phases back to back, stamps continuing.
             Writes a JSON summary (sent per phase, first/last stamps, lateness) and, with
             ``--npz``, each sample's stamp and the wall time right after its publish.
``sink``     a do-nothing subscriber (raw bytes, rclpy EventsExecutor with spin_once, or
             with ``--waitset`` one rcl wait per burst and takes until empty): it
             only counts and keeps ``time.time_ns() - stamp`` of every message (the stamp is
             at byte 4 of every message with a std_msgs/Header first). With ``--relay-to``
             it republishes every message's bytes, unchanged, on that topic (the "relay
             node": the cheapest possible node with the same QoS as brain_motion_node).
             Ends after ``--idle`` s without a message (after the first), or on SIGINT.
             Writes a JSON summary (with how far the wall clock moved against
             CLOCK_MONOTONIC meanwhile) and, with ``--npz``, the stamps, the wall-clock
             latencies and the receive times on CLOCK_MONOTONIC.
             ``--type batch``: brain_motion_msgs/BrainStateBatch, counted and timed per
             state inside.

``parts``    a receiver that keeps, per sample (per state of a ``--type batch``), its stamp,
             the DDS message info's ``source_timestamp`` (the writer's clock when it was
             published) and ``received_timestamp`` (when the reader got it), and the time it
             was taken (``time.time_ns()``): one rcl wait per burst, takes until empty
             (``bench_latency_parts.py``: where the stamp-to-subscriber latency goes). Writes
             ``--npz``; ends like ``sink``.

Data: the publisher cycles through a seeded simulated stream (``brain_motion_node.evaluation.synth``)
with one impact every ``--cycle`` seconds, so the node does its real per-sample work,
impacts, risk messages and all.
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import time
from array import array
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

_STAMP = struct.Struct("<iI")


#: the steady-state latency leaves out the samples of the stream's first seconds [s]
STEADY_AFTER_S = 3.0


def _qos(reliable: bool, depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      history=HistoryPolicy.KEEP_LAST, depth=depth,
                      durability=DurabilityPolicy.VOLATILE)


def _cycle(rate_hz: float, cycle_s: float) -> list[bytes]:
    """One cycle of samples at ``rate_hz``: quiet, an impact at 30 % of it, quiet."""
    from brain_motion_node.io import cdr
    from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics
    import numpy as np
    spec = StreamSpec(rate_hz=rate_hz, duration_s=cycle_s,
                      impacts=[ImpactSpec(0.3 * cycle_s, 4000.0, 0.01, 40.0)])
    _t, omega, _a, f = kinematics(spec)
    rng = np.random.default_rng(7)
    omega = omega + rng.normal(0, spec.gyro_noise_rad_s, omega.shape)
    f = f + rng.normal(0, spec.accel_noise_m_s2, f.shape)
    return [cdr.encode_imu(0, spec.frame_id, omega[i], f[i]) for i in range(len(omega))]


def _clock_pair() -> tuple[float, int]:
    """``(time.perf_counter(), time.time_ns())`` read together: the pair is read again
    while the two reads were more than 20 us apart (the thread was interrupted)."""
    for _ in range(100):
        a = time.perf_counter()
        wall = time.time_ns()
        b = time.perf_counter()
        if b - a < 20e-6:
            break
    return 0.5 * (a + b), wall


def _wall_minus_mono_ns() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC [ns], from one :func:`_clock_pair` (CPython's
    ``perf_counter`` is CLOCK_MONOTONIC on Linux)."""
    mono_s, wall = _clock_pair()
    return wall - int(round(mono_s * 1e9))


def _parse_schedule(text: str) -> list[tuple[float, float]]:
    out = []
    for part in text.split(","):
        r, d = part.split(":")
        out.append((float(r), float(d)))
    return out


def publish(a) -> int:
    import rclpy
    from sensor_msgs.msg import Imu
    schedule = _parse_schedule(a.schedule)
    cycles = {r: _cycle(r, a.cycle) for r, _d in schedule}
    rclpy.init()
    node = rclpy.create_node("rt_publisher")
    pubs = [node.create_publisher(Imu, t, _qos(False, 1000)) for t in a.topic.split(",")]
    t_wait = time.monotonic() + a.wait
    while min(p.get_subscription_count() for p in pubs) < a.subscribers:
        if time.monotonic() > t_wait:
            print(f"publish: no subscriber after {a.wait} s", file=sys.stderr, flush=True)
            rclpy.shutdown()
            return 3
        time.sleep(0.05)
    time.sleep(a.settle)  # discovery of the other direction, as brain-motion play does
    print("start", flush=True)
    phases = []
    sent_total = 0
    jit = None
    if a.jitter_ns:
        import numpy as np
        jit = np.random.default_rng(3).integers(-a.jitter_ns, a.jitter_ns + 1, 1 << 16).tolist()
    w_app = s_app = None
    if a.npz:  # each sample's stamp and the wall time right after its publish
        stamps_out, written = array("q"), array("q")
        s_app, w_app = stamps_out.append, written.append
    cpu0 = time.process_time()
    # one origin for the schedule and the stamps, both clocks read together. Until round 11
    # the wall clock was read before the set-up above and the schedule's clock after it;
    # just after the settle's sleep that set-up took 0.02-1.3 ms (time.process_time alone
    # up to 0.9 ms), so every stamp of a run was that much older than its send time: a
    # constant per run, in every latency measured (docs/realtime.md, round 11)
    t_start, wall_start = _clock_pair()
    wall = wall_start
    for rate, dur in schedule:
        cyc = cycles[rate]
        ncyc = len(cyc)
        n = int(round(rate * dur))
        period_ns = 1e9 / rate
        t0 = t_start + (wall - wall_start) * 1e-9  # this phase's first stamp, on the schedule
        wall0 = wall
        i = 0
        max_late = 0.0
        first = None
        last = None
        while i < n:
            now = time.perf_counter()
            due = min(n, int((now - t0) * rate) + 1)
            if due > i:
                late = now - t0 - (due - 1) / rate
                if late > max_late:
                    max_late = late
            while i < due:
                b = bytearray(cyc[(sent_total + i) % ncyc])
                stamp = wall0 + int(i * period_ns)
                if jit is not None:
                    stamp += jit[i & 0xFFFF]
                _STAMP.pack_into(b, 4, *divmod(stamp, 1_000_000_000))
                b = bytes(b)
                for pub in pubs:  # one sensor per topic (a team: the same data on each)
                    pub.publish(b)
                if w_app is not None:
                    s_app(stamp)
                    w_app(time.time_ns())
                if first is None:
                    first = stamp
                last = stamp
                i += 1
            nxt = t0 + (int((time.perf_counter() - t0) / a.tick) + 1) * a.tick
            dt = nxt - time.perf_counter()
            if dt > 0 and i < n:
                time.sleep(dt)
        elapsed = time.perf_counter() - t0
        phases.append({"rate_hz": rate, "duration_s": dur, "sent": n * len(pubs), "topics": len(pubs),
                       "first_stamp_ns": first,
                       "last_stamp_ns": last, "elapsed_s": elapsed, "max_late_s": max_late,
                       "end_wall_ns": time.time_ns()})
        sent_total += n * len(pubs)
        wall = wall0 + int(n * period_ns)
    cpu = time.process_time() - cpu0
    time.sleep(a.linger)  # let the best-effort queue drain before the writer goes away
    # the stamps' origin on both clocks: a stamp's due time on CLOCK_MONOTONIC is
    # mono_ns + (stamp - wall_ns), whatever the wall clock did during the run (round 14)
    out = {"sent": sent_total, "phases": phases, "cpu_s": cpu, "tick_s": a.tick,
           "clock_origin": {"mono_ns": int(round(t_start * 1e9)), "wall_ns": wall_start}}
    if a.npz:
        import numpy as np
        np.savez(a.npz, stamp_ns=np.frombuffer(stamps_out, dtype=np.int64),
                 written_ns=np.frombuffer(written, dtype=np.int64))
    Path(a.out).write_text(json.dumps(out))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def sink(a) -> int:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Imu
    from brain_motion_msgs.msg import BrainState, BrainStateBatch
    from diagnostic_msgs.msg import DiagnosticArray
    types = {"imu": Imu, "state": BrainState, "batch": BrainStateBatch}
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("flag", True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("rt_sink")
    stamps = array("q")
    lats = array("q")
    monos = array("q")  # the receive time on CLOCK_MONOTONIC, beside the wall clock's
    st = {"last": None, "first_wall": None}
    unpack = _STAMP.unpack_from
    now_ns = time.time_ns
    mono_ns = time.monotonic_ns
    offset0 = _wall_minus_mono_ns()
    if a.relay_to:
        out = node.create_publisher(types[a.type], a.relay_to, _qos(True, a.depth))
        publish_ = out.publish

        def cb(data):
            publish_(data)
            st["last"] = 1
    elif a.type == "batch":
        from brain_motion_node.io.cdr import decode_brain_state_batch
        s_app, l_app, m_app = stamps.append, lats.append, monos.append

        def cb(data):  # one latency per state: the state's stamp, received with its batch
            t = now_ns()
            m = mono_ns()
            for d in decode_brain_state_batch(data)[2]:
                s = d["stamp_ns"]
                s_app(s)
                l_app(t - s)
                m_app(m)
            st["last"] = t
    else:
        s_app, l_app, m_app = stamps.append, lats.append, monos.append

        def cb(data):
            t = now_ns()
            m_app(mono_ns())
            sec, nsec = unpack(data, 4)
            s = sec * 1_000_000_000 + nsec
            s_app(s)
            l_app(t - s)
            st["last"] = t
    if a.batch_to:
        # the floor of brain_motion_node: its receive loop (--waitset) and one BrainStateBatch
        # per burst (the node's batch QoS and compiled encoder), each sample's stamp in a
        # state of zeros - every cost of the node but the pipeline's
        from brain_motion_node.core import kernels
        bout = node.create_publisher(BrainStateBatch, a.batch_to, _qos(True, a.batch_depth))
        bpub = bout.publish
        burst = []
        zeros = (0.0,) * 7 + (0,) + (0.0,) * 6

        def cb(data):
            sec, nsec = unpack(data, 4)
            burst.append((sec * 1_000_000_000 + nsec,) + zeros)
            st["last"] = 1

        def end_of_burst():
            if burst:
                bpub(kernels.brain_state_batch_cdr(burst[-1][0], "head", burst, "floor"))
                count["n"] += len(burst)
                burst.clear()
    else:
        def end_of_burst():
            pass
    count = {"n": 0}
    if a.relay_to:
        def counted(data):
            count["n"] += 1
            cb(data)
        node.create_subscription(types[a.type], a.topic, counted, _qos(a.reliable, a.depth), raw=True)
    else:
        subs = [node.create_subscription(types[a.type], t, cb, _qos(a.reliable, a.depth), raw=True)
                for t in a.topic.split(",")]
    diags = []
    if a.diagnostics:
        def on_diag(msg):
            for s in msg.status:
                if s.name == "brain_motion: input":
                    kv = {k.key: k.value for k in s.values}
                    diags.append({"wall_ns": now_ns(), "samples_in": int(kv.get("samples_in", 0)),
                                  "processed": int(kv.get("processed", 0)),
                                  "overload": int(kv.get("rejected.overload", 0)),
                                  "rate_hz": float(kv.get("rate_hz", 0)),
                                  "gc_max_pause_ms": float(kv.get("gc_max_pause_ms", "nan")),
                                  "samples_per_burst": float(kv.get("samples_per_burst", "nan"))})
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    ws = None
    if a.waitset and not a.relay_to:
        # one rcl wait per burst, then take until empty: the receive loop of brain_motion_node
        # (brain_motion_node/ros/burst_loop.py) doing nothing with the samples
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
        handles = [(sb.handle, sb.handle.take_message) for sb in subs]
        mtype = types[a.type]

        def spin_once(timeout_sec):
            ws.clear_entities()
            for h, _t in handles:
                ws.add_subscription(h)
            ws.wait(int(timeout_sec * 1e9))
            for _h, take in handles:
                got = take(mtype, True)
                while got is not None:
                    cb(got[0])
                    got = take(mtype, True)
            end_of_burst()
    else:
        ex = EventsExecutor()
        ex.add_node(node)
        spin_once = ex.spin_once
    ready = False
    last_seen_n = 0
    last_change = time.monotonic()
    cpu_first = cpu_last = None
    while not stop["flag"] and rclpy.ok():
        spin_once(timeout_sec=0.05)
        if not ready and all(node.count_publishers(t) > 0 for t in a.topic.split(",")):
            ready = True
            print("ready", flush=True)
        n = count["n"] if a.relay_to or a.batch_to else len(lats)
        now = time.monotonic()
        if n != last_seen_n:
            if last_seen_n == 0:
                cpu_first = time.process_time()
            last_seen_n = n
            last_change = now
            cpu_last = time.process_time()
        elif n and a.idle and now - last_change > a.idle:
            break
    n = count["n"] if a.relay_to or a.batch_to else len(lats)
    # how far the wall clock moved against CLOCK_MONOTONIC while this ran: a slewed or
    # stepped wall clock is in every wall-clock latency (docs/realtime.md, round 14)
    res = {"count": n, "wall_clock_drift_ms": (_wall_minus_mono_ns() - offset0) * 1e-6}
    if lats:
        import numpy as np
        lat = np.frombuffer(lats, dtype=np.int64) * 1e-6
        res.update(lat_p50_ms=float(np.percentile(lat, 50)), lat_p99_ms=float(np.percentile(lat, 99)),
                   lat_max_ms=float(lat.max()), lat_min_ms=float(lat.min()))
        # the longest wait between two deliveries: a reliable reader that lost a sample
        # delivers nothing after it until the repair (a stall, not a slow node)
        if len(stamps) == len(lats) > 1:  # (the do-nothing sink keeps latencies only)
            recv_ns = np.sort(np.frombuffer(stamps, dtype=np.int64) + np.frombuffer(lats, dtype=np.int64))
            res["max_receive_gap_ms"] = float(np.diff(recv_ns).max() * 1e-6)
            # the steady state: the samples stamped STEADY_AFTER_S or more after the first,
            # past the start-up stalls of peer discovery (docs/realtime.md, rounds 7-8)
            st_ns = np.frombuffer(stamps, dtype=np.int64)
            late = lat[st_ns >= st_ns.min() + int(STEADY_AFTER_S * 1e9)]
            if late.size:
                res["lat_p99_steady_ms"] = float(np.percentile(late, 99))
        if a.npz:
            np.savez(a.npz, stamp_ns=np.frombuffer(stamps, dtype=np.int64),
                     latency_ns=np.frombuffer(lats, dtype=np.int64),
                     recv_mono_ns=np.frombuffer(monos, dtype=np.int64))
    if cpu_first is not None:
        res["self_cpu_s"] = cpu_last - cpu_first
    res["diagnostics"] = diags
    if a.out:
        Path(a.out).write_text(json.dumps(res))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def parts(a) -> int:
    import numpy as np
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Imu
    from brain_motion_msgs.msg import BrainStateBatch
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("flag", True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("rt_parts")
    batch = a.type == "batch"
    mtype = BrainStateBatch if batch else Imu
    if batch:
        from brain_motion_node.io.cdr import decode_brain_state_batch
    sub = node.create_subscription(mtype, a.topic, lambda _m: None, _qos(a.reliable, a.depth), raw=True)
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
    take = sub.handle.take_message
    cols = {k: array("q") for k in ("stamp_ns", "source_ns", "received_ns", "taken_ns")}
    st_app, src_app, rcv_app, tk_app = (cols[k].append for k in cols)
    unpack = _STAMP.unpack_from
    now_ns = time.time_ns
    ready = False
    last = None
    while not stop["flag"] and rclpy.ok():
        ws.clear_entities()
        ws.add_subscription(sub.handle)
        ws.wait(50_000_000)
        got = take(mtype, True)
        while got is not None:
            t = now_ns()
            data, info = got
            if batch:
                stamps = [d["stamp_ns"] for d in decode_brain_state_batch(data)[2]]
            else:
                sec, nsec = unpack(data, 4)
                stamps = (sec * 1_000_000_000 + nsec,)
            src, rcv = info["source_timestamp"], info["received_timestamp"]
            for s in stamps:
                st_app(s)
                src_app(src)
                rcv_app(rcv)
                tk_app(t)
            last = time.monotonic()
            got = take(mtype, True)
        if not ready and node.count_publishers(a.topic) > 0:
            ready = True
            print("ready", flush=True)
        if last is not None and time.monotonic() - last > a.idle:
            break
    np.savez(a.npz, **{k: np.frombuffer(v, dtype=np.int64) for k, v in cols.items()})
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="role", required=True)
    p = sub.add_parser("publish")
    p.add_argument("--topic", default="/head/imu", help="topic, or several separated by commas")
    p.add_argument("--schedule", default="4000:10", help="RATE:SECONDS[,RATE:SECONDS...]")
    p.add_argument("--tick", type=float, default=0.001, help="FIFO read period, s")
    p.add_argument("--cycle", type=float, default=2.0, help="one impact every CYCLE s")
    p.add_argument("--subscribers", type=int, default=1)
    p.add_argument("--wait", type=float, default=30.0)
    p.add_argument("--settle", type=float, default=1.0)
    p.add_argument("--linger", type=float, default=0.5)
    p.add_argument("--jitter-ns", type=int, default=0,
                   help="add a seeded uniform +-J ns to every stamp (a host-clock stamped sensor)")
    p.add_argument("--out", required=True)
    p.add_argument("--npz", default="",
                   help="keep each sample's stamp and the wall time just after its publish")
    s = sub.add_parser("sink")
    s.add_argument("--topic", default="/head/imu", help="topic, or several separated by commas")
    s.add_argument("--type", choices=("imu", "state", "batch"), default="imu")
    s.add_argument("--reliable", action="store_true")
    s.add_argument("--depth", type=int, default=1000)
    s.add_argument("--relay-to", default="")
    s.add_argument("--idle", type=float, default=0.0)
    s.add_argument("--diagnostics", action="store_true")
    s.add_argument("--npz", default="")
    s.add_argument("--waitset", action="store_true",
                   help="receive with one rcl wait set per burst (take until empty) instead of "
                        "the EventsExecutor's one spin_once per message")
    s.add_argument("--batch-to", default="",
                   help="with --waitset: publish one BrainStateBatch per burst on this topic, a "
                        "state of zeros per sample with its stamp (brain_motion_node without its "
                        "pipeline: bench_realtime.py's kind floor)")
    s.add_argument("--batch-depth", type=int, default=100, help="its KEEP_LAST depth")
    s.add_argument("--out", default="")
    q = sub.add_parser("parts")
    q.add_argument("--topic", default="/head/imu")
    q.add_argument("--type", choices=("imu", "batch"), default="imu")
    q.add_argument("--reliable", action="store_true")
    q.add_argument("--depth", type=int, default=1000)
    q.add_argument("--idle", type=float, default=2.0)
    q.add_argument("--npz", required=True)
    a = ap.parse_args(argv)
    return {"publish": publish, "sink": sink, "parts": parts}[a.role](a)


if __name__ == "__main__":
    sys.exit(main())
