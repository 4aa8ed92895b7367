"""``brain-motion play`` and ``brain-motion record``: bags to DDS and DDS to bags.

Both move serialized CDR bytes (``raw=True`` subscriptions, publishing bytes), so a
recorded bag holds exactly the bytes that travelled, and nothing is re-encoded.
The player keeps the bag's timing (``log_time``), scaled by ``rate``.
"""

from __future__ import annotations

import importlib
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..io.bags import (INPUT_TOPICS, OUTPUT_TOPICS, BagError, BagWriter, ReadReport,
                       holds_input_topics, read_messages)

DEFAULT_RECORD_TOPICS = tuple(OUTPUT_TOPICS)


def _msg_class(type_name: str):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _sensor_qos(depth: int) -> QoSProfile:
    return QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                      depth=depth, durability=DurabilityPolicy.VOLATILE)


def play(bag: str, rate: float = 1.0, wait_for_subscribers_s: float = 10.0,
         topics: dict | None = None, log=print) -> int:
    """Publish the contract input topics of ``bag`` with their timing. Returns an exit code."""
    if not (rate > 0):
        log("brain-motion play: error: --rate must be > 0")
        return 2
    report = ReadReport(bag)
    wanted = topics or INPUT_TOPICS
    # streaming: a first pass finds the topics and checks that the bag is in log-time
    # order (memory: nothing per message); the second publishes as it reads. A bag out of
    # order is read whole and sorted, as before.
    try:
        kinds: dict = {}
        in_order = True
        last = None
        t0_bag = None
        for m in read_messages(bag, wanted, report):
            kinds.setdefault(m.topic, m.schema_name)
            if last is not None and m.log_time_ns < last:
                in_order = False
            last = m.log_time_ns if last is None else max(last, m.log_time_ns)
            t0_bag = m.log_time_ns if t0_bag is None else min(t0_bag, m.log_time_ns)
    except BagError as exc:
        log(f"brain-motion play: error: {exc}")
        return 2
    for note in report.notes():
        log(f"brain-motion play: note: {note}")
    if not kinds:
        log(f"brain-motion play: error: {bag}: no message on the contract input topics "
            f"({', '.join(INPUT_TOPICS)})")
        return 2
    if in_order:
        def messages():
            return read_messages(bag, wanted, ReadReport(bag))
    else:
        log("brain-motion play: note: messages are not in log-time order in the file: "
            "reading the whole bag to sort them")
        msgs = sorted(read_messages(bag, wanted, ReadReport(bag)), key=lambda m: m.log_time_ns)

        def messages():
            return iter(msgs)
    rclpy.init()
    node = Node("brain_motion_player")
    try:
        pubs = {t: node.create_publisher(_msg_class(k), t, _sensor_qos(1000))
                for t, k in kinds.items()}
        # wait until every publisher has a subscriber, and a little more for discovery
        # of the reverse direction to settle, so the first samples are not lost
        deadline = time.monotonic() + wait_for_subscribers_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in pubs.values()):
                break
            rclpy.spin_once(node, timeout_sec=0.05)
        else:
            missing = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
            log(f"brain-motion play: note: no subscriber on {', '.join(missing)} after "
                f"{wait_for_subscribers_s:.0f} s; playing anyway")
        time.sleep(0.5)
        t0 = time.perf_counter()
        sent = 0
        for m in messages():
            due = t0 + (m.log_time_ns - t0_bag) * 1e-9 / rate
            while True:
                ahead = due - time.perf_counter()
                if ahead <= 0:
                    break
                time.sleep(ahead if ahead < 0.002 else ahead - 0.001)
            pubs[m.topic].publish(m.data)
            sent += 1
        # let the best-effort queue drain to the subscriber
        time.sleep(0.5)
        log(f"brain-motion play: published {sent} message(s) from {bag} "
            f"in {time.perf_counter() - t0:.2f} s")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class _Recorder(Node):
    def __init__(self, writer: BagWriter, topics: dict[str, str], depth: int):
        super().__init__("brain_motion_recorder")
        self.writer = writer
        self.count = 0
        self.last_rx = None
        qos_rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                             depth=depth)
        for topic, type_name in topics.items():
            qos = _sensor_qos(depth) if topic in INPUT_TOPICS else qos_rel
            self.create_subscription(_msg_class(type_name), topic,
                                     self._cb(topic, type_name), qos, raw=True)

    def _cb(self, topic, type_name):
        w = self.writer

        def cb(data: bytes):
            t = time.time_ns()
            w.write(topic, type_name, t, data)
            self.count += 1
            self.last_rx = time.monotonic()
        return cb


def record(out: str, topics: list[str] | None = None, duration_s: float | None = None,
           idle_timeout_s: float | None = None, depth: int = 10000, log=print,
           overwrite: bool = False) -> int:
    """Record ``topics`` to the MCAP ``out`` until SIGINT/SIGTERM, ``duration_s`` or
    ``idle_timeout_s`` without a message (after the first one). Returns an exit code.

    An existing ``out`` is never replaced unless ``overwrite`` (and never if it is an input
    bag or a directory). SIGINT and SIGTERM are the normal way to end a recording: the bag
    is finalised (written as ``out.partial``, renamed when complete) and the exit status is 0.
    """
    known = {**INPUT_TOPICS, **OUTPUT_TOPICS}
    wanted = {}
    for t in topics or DEFAULT_RECORD_TOPICS:
        if t not in known:
            log(f"brain-motion record: error: {t}: not a contract topic "
                f"(known: {', '.join(known)})")
            return 2
        wanted[t] = known[t]
    out_path = Path(out)
    if out_path.suffix != ".mcap":
        log(f"brain-motion record: error: {out}: the output must be a .mcap file")
        return 2
    if out_path.exists() and (out_path.is_dir() or holds_input_topics(out_path)):
        log(f"brain-motion record: error: {out}: exists and is an input bag or a directory; "
            "recording will not overwrite it (choose another name)")
        return 2
    if out_path.exists() and not overwrite:
        log(f"brain-motion record: error: {out}: exists; recording will not overwrite it "
            "(choose another name, or --overwrite to replace it)")
        return 2
    stop = {"flag": False}

    def _stop(signum, frame):
        stop["flag"] = True
        stop["signum"] = signum

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        writer = BagWriter(out_path)
    except OSError as exc:
        where = exc.filename or out
        log(f"brain-motion record: error: {where}: cannot write ({exc.strerror or exc})")
        return 2
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = _Recorder(writer, wanted, depth)
    from rclpy.experimental import EventsExecutor
    ex = EventsExecutor()
    ex.add_node(node)
    t_start = time.monotonic()
    ready = False
    try:
        while not stop["flag"] and rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if not ready and all(node.count_publishers(t) > 0 for t in wanted):
                # a supervisor (brain-motion live, tests) waits for this line
                ready = True
                print("recording: all topics have a publisher", flush=True)
            if duration_s is not None and now - t_start >= duration_s:
                break
            if idle_timeout_s is not None and node.last_rx is not None and \
                    now - node.last_rx >= idle_timeout_s:
                break
    finally:
        if rclpy.ok():
            _drain(ex, node)
        n = node.count
        node.destroy_node()
        rclpy.try_shutdown()
        try:
            writer.close()
        except OSError as exc:
            writer.abort()
            log(f"brain-motion record: error: {out_path}: cannot finish the bag "
                f"({exc.strerror or exc}); nothing half-written was left")
            return 2
    how = {signal.SIGINT: " (stopped by SIGINT)", signal.SIGTERM: " (stopped by SIGTERM)"}.get(
        stop.get("signum"), "")
    log(f"brain-motion record: wrote {n} message(s) to {out_path}{how}")
    return 0


def _drain(ex, node, quiet_s: float = 0.05, max_s: float = 2.0) -> None:
    """Write what the readers hold already before the bag is closed: spin until ``quiet_s``
    pass without a new message (at most ``max_s``). A node stopped just before (``live``)
    has had its last messages acknowledged by this recorder's readers, so they are here."""
    t_end = time.monotonic() + max_s
    last = -1
    while node.count != last and time.monotonic() < t_end:
        last = node.count
        q_end = time.monotonic() + quiet_s
        while time.monotonic() < q_end:
            ex.spin_once(timeout_sec=0.01)


def main_play(argv=None) -> int:  # pragma: no cover - thin wrappers for python -m
    import argparse
    ap = argparse.ArgumentParser(prog="brain-motion play")
    ap.add_argument("bag")
    ap.add_argument("--rate", type=float, default=1.0)
    a = ap.parse_args(argv)
    return play(a.bag, a.rate)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main_play())
