"""``/diagnostics`` offline: evaluate writes the node's statuses at the node's period in bag
time; the CDR is rclpy's byte for byte; other readers decode it (issue 12)."""

import json
from pathlib import Path
import subprocess

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from brain_motion_node.io import bags
from brain_motion_node.core import diagnostics
from brain_motion_node.evaluation.evaluate import evaluate_bag
from brain_motion_node.core.pipeline import PipelineConfig

from rosenv import BIN, REPO

DEMO = REPO / "bags" / "demo.mcap"


def _statuses():
    return [diagnostics.Status(1, "brain_motion: input", "3 sample(s) rejected", "imu",
                               [("rate_hz", "2000.0"), ("samples_in", "12000"), ("é", "ü")]),
            diagnostics.Status(0, "brain_motion: impacts", "1 impact(s), 0 at risk", "", []),
            diagnostics.Status(2, "x", "", "h", [("k", "")])]


def test_encoding_equals_rosbags_and_rclpy_reads_it():
    """Byte for byte rosbags' serialize_cdr; rclpy's serialize_message leaves the padding
    bytes after a string or the 1-byte level uninitialised (seen: 01 00, 05 a0 06), so
    against rclpy the check is both ways through deserialization."""
    pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    for stamp, frame in ((1_700_000_000_123_456_789, ""), (5, "head")):
        sec, nsec = divmod(stamp, 1_000_000_000)
        ours = diagnostics.encode_diagnostic_array(stamp, _statuses(), frame)
        theirs = T["diagnostic_msgs/msg/DiagnosticArray"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=sec, nanosec=nsec), frame_id=frame),
            status=[T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
                values=[T["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in s.values])
                for s in _statuses()])
        assert ours == bytes(ts.serialize_cdr(theirs, "diagnostic_msgs/msg/DiagnosticArray"))
        msg = DiagnosticArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        msg.header.frame_id = frame
        msg.status = [DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message,
                                       hardware_id=s.hardware_id,
                                       values=[KeyValue(key=k, value=v) for k, v in s.values])
                      for s in _statuses()]
        assert deserialize_message(ours, DiagnosticArray) == msg
        t, st = diagnostics.decode_diagnostic_array(serialize_message(msg))
        assert t == stamp and st == _statuses()
        assert diagnostics.decode_diagnostic_array(ours) == (stamp, _statuses())


def test_transport_gaps_counts_missing_samples():
    g = diagnostics.TransportGaps(gap_ns=500_000_000)
    stamps = [i * 1_000_000 for i in range(100)]
    del stamps[50:53]            # 3 lost at 1 kHz
    stamps += [stamps[-1] + 600_000_000]  # an impact gap: not a loss
    for s in stamps:
        g.add(s)
    assert g.lost == 3 and g.period == pytest.approx(1e6, rel=1e-3)


def _diag_records(path):
    return [(m.log_time_ns, *diagnostics.decode_diagnostic_array(m.data))
            for m in bags.read_messages(path, {bags.DIAGNOSTICS_TOPIC: bags.DIAGNOSTICS_TYPE})]


def _values(status):
    return dict(status.values)


@pytest.mark.parametrize("period_s", [1.0, 0.25])
def test_evaluate_writes_diagnostics_at_the_period_in_bag_time(tmp_path, period_s):
    res = evaluate_bag(DEMO, tmp_path, PipelineConfig(), diagnostics_period_s=period_s)
    recs = _diag_records(res["output"])
    imu_log = np.array([m.log_time_ns for m in bags.read_messages(
        DEMO, {bags.IMU_TOPIC: bags.IMU_TYPE})])
    t0, t1 = int(imu_log.min()), int(imu_log.max())
    period = int(period_s * 1e9)
    # one status per period boundary the samples cross, plus one at the end
    boundaries = [t0 + k * period for k in range(1, (t1 - t0) // period + 1)]
    want_times = [int(imu_log[np.searchsorted(imu_log, b)]) for b in boundaries]
    want_times = sorted(set(want_times)) + [t1]
    assert [t for t, _s, _st in recs] == want_times
    assert all(stamp == t for t, stamp, _st in recs)  # header stamp = bag time
    for _t, _s, st in recs:
        assert [s.name for s in st] == [diagnostics.INPUT_STATUS, diagnostics.IMPACTS_STATUS]
    # the counters grow; the last status is the summary's accounting
    n_in = [int(_values(st[0])["samples_in"]) for _t, _s, st in recs]
    assert n_in == sorted(n_in) and n_in[-1] == res["samples_in"]
    last_in, last_imp = (recs[-1][2][0], recs[-1][2][1])
    v = _values(last_in)
    assert int(v["processed"]) == res["processed"]
    for k, n in res["samples_rejected"].items():
        assert int(v[f"rejected.{k}"]) == n
    assert int(_values(last_imp)["impacts"]) == len(res["impacts"]) == 3
    assert int(_values(last_imp)["at_risk"]) == sum(1 for i in res["impacts"] if i["at_risk"])
    assert _values(last_imp)["model"] == res["model"]
    # the rate is samples per second of bag time: the demo is 2 kHz while samples flow
    rates = [float(_values(st[0])["rate_hz"]) for _t, _s, st in recs[:-1]]
    assert max(rates) == pytest.approx(2000.0, rel=0.01)
    # keys of the live process only are not made up offline
    assert "load" not in v and "gc_max_pause_ms" not in v and "kernels" not in v
    assert "lost_in_transport_estimated" in v


def test_other_readers_decode_the_offline_diagnostics(tmp_path):
    res = evaluate_bag(DEMO, tmp_path, PipelineConfig())
    out = res["output"]
    ours = _diag_records(out)
    theirs = [m.ros_msg for m in read_ros2_messages(out, topics=[bags.DIAGNOSTICS_TOPIC])]
    assert len(theirs) == len(ours) >= 3
    assert [[(s.name, s.level, [(kv.key, kv.value) for kv in s.values]) for s in m.status]
            for m in theirs] == \
        [[(s.name, s.level, s.values) for s in st] for _t, _s, st in ours]
    with AnyReader([Path(out)]) as r:
        conns = [c for c in r.connections if c.topic == bags.DIAGNOSTICS_TOPIC]
        msgs = [r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages(connections=conns)]
    assert [m.status[1].message for m in msgs] == [st[1].message for _t, _s, st in ours]


def test_params_file_period_reaches_evaluate(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text("brain_motion:\n  ros__parameters:\n    diagnostics_period_s: 0.5\n")
    r = subprocess.run([str(BIN / "brain-motion"), "evaluate", str(DEMO), "-o", str(tmp_path / "o"),
                        "--params", str(params), "--no-report"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["diagnostics_period_s"] == 0.5
    n05 = len(_diag_records(tmp_path / "o" / "demo.mcap"))
    n10 = len(_diag_records(evaluate_bag(DEMO, tmp_path / "d", PipelineConfig())["output"]))
    assert n05 > 1.8 * (n10 - 1)
