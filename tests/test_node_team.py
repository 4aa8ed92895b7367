"""One node, several sensors, over real DDS: outputs kept apart, per-sensor numbering and
diagnostics, the batch topic equal to the per-sample one, losses counted exactly."""

import json
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from brain_motion_msgs.msg import BrainState, BrainStateBatch, InjuryRisk  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_node.io import cdr  # noqa: E402
from brain_motion_node.io.bags import RawMessage  # noqa: E402
from brain_motion_node.evaluation.evaluate import run_pipeline  # noqa: E402
from brain_motion_node.core.pipeline import PipelineConfig  # noqa: E402
from brain_motion_node.ros.sensors import (SequenceLossCounter, load_team, plan_sensors,
                                           sensor_topics)
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics  # noqa: E402

from rosenv import fresh_domain, interrupt_and_drain, reap, ros_env, spin_for, spin_until, start, wait_until  # noqa: E402

RELIABLE = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=5000)
BEST_EFFORT = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                         depth=1000)


def test_topic_names():
    assert sensor_topics("/head/imu").state == "/brain/state"
    t = sensor_topics("/a7/head/imu")
    assert (t.ns, t.state, t.risk, t.state_batch) == (
        "/a7", "/a7/brain/state", "/a7/brain/injury_risk", "/a7/brain/state_batch")
    assert sensor_topics("/team/b/imu").state == "/team/b/brain/state"
    for bad in ("head/imu", "/a/", "/a b/imu", ""):
        with pytest.raises(ValueError):
            sensor_topics(bad)
    with pytest.raises(ValueError, match="same"):
        plan_sensors(["/a/head/imu", "/a/imu"])
    with pytest.raises(ValueError, match="empty"):
        plan_sensors([])


def test_team_file(tmp_path):
    f = tmp_path / "team.yaml"
    f.write_text("athletes:\n  - name: a07\n  - {name: b, imu_topic: /x/b/head/imu}\n  - c\n")
    assert load_team(f) == [{"name": "a07", "imu_topic": "/a07/head/imu"},
                            {"name": "b", "imu_topic": "/x/b/head/imu"},
                            {"name": "c", "imu_topic": "/c/head/imu"}]
    f.write_text("athletes:\n  - {name: a, topic: /a/head/imu}\n")
    with pytest.raises(ValueError, match="unknown key"):
        load_team(f)
    f.write_text("athletes:\n  - name: a\n  - name: a\n")
    with pytest.raises(ValueError, match="same"):
        load_team(f)


def test_imu_topics_validated_and_imu_topic_still_read():
    """param_check (node and evaluate): imu_topics is a list of topic names (a plain string
    is one sensor), state_batch a bool; imu_topic, the old name in users' params files and
    launch files, means imu_topics: [value]; both at once is one clear error."""
    from brain_motion_node.ros import param_check as pc
    assert pc.validate({"imu_topic": "/mg/imu"})[1]["imu_topics"] == ["/mg/imu"]
    assert pc.validate({})[1]["imu_topics"] == ["/head/imu"]
    assert pc.validate({"imu_topics": "/a/head/imu"})[1]["imu_topics"] == ["/a/head/imu"]
    assert pc.validate({"state_batch": True})[1]["state_batch"] is True
    for raw, why in (({"imu_topic": "/a/imu", "imu_topics": ["/b/imu"]}, "give only imu_topics"),
                     ({"imu_topics": []}, "empty"), ({"imu_topics": [3]}, "list of strings"),
                     ({"imu_topics": ["/a/head/imu", "/a/imu"]}, "same"),
                     ({"imu_topics": ["rel/imu"]}, "absolute"), ({"state_batch": 1}, "true or false")):
        with pytest.raises(pc.ParamError, match=why) as e:
            pc.validate(raw)
        assert "\n" not in str(e.value)


def test_sequence_loss_counter():
    """Exact counting from publication sequence numbers, with samples whose number is not
    known (the executor's own take) in between, and a restarted writer."""
    c = SequenceLossCounter()
    for s in (None, 1, 2, None, 4, 5):   # 3 came without its number: nothing lost
        c.seen(s)
    assert c.lost == 0
    for s in (None, 9, 10):              # 6, 7, 8: one came (None), two lost
        c.seen(s)
    assert c.lost == 2
    for s in (1, 2, 5):                  # a new writer: 3 and 4 lost
        c.seen(s)
    assert (c.lost, c.restarts) == (4, 1)


@settings(max_examples=300, deadline=None)
@given(before=st.lists(st.one_of(st.none(), st.integers(0, 40)), max_size=6),
       burst=st.lists(st.one_of(st.none(), st.integers(0, 40)), min_size=1, max_size=8),
       run=st.integers(1, 8), base=st.sampled_from([0, 2**63 - 5, 2**64]),
       build=st.sampled_from(["compiled", "python"]))
def test_sequence_loss_counter_seen_all_is_seen_of_each(before, burst, run, base, build):
    """seen_all (the node's bursts) counts as seen of each number in order, in its
    one-step case (a run that follows on from the last number) and otherwise, with either
    build of kernels.sequence_run, also for numbers at and beyond int64."""
    from brain_motion_node.core import kernels
    from brain_motion_node.ros import sensors
    before = [None if s is None else base + s for s in before]
    burst = [None if s is None else base + s for s in burst]
    kept = sensors.sequence_run
    sensors.sequence_run = kernels.sequence_run if build == "compiled" else kernels.PURE["sequence_run"]
    try:
        _seen_all_is_seen_of_each(before, burst, run)
    finally:
        sensors.sequence_run = kept


def _seen_all_is_seen_of_each(before, burst, run):
    for seqs in (burst, None):
        a, b = SequenceLossCounter(), SequenceLossCounter()
        for s in before:
            a.seen(s)
            b.seen(s)
        if seqs is None:  # the one-step case: the numbers after the last one
            start = (a.last if a.last is not None else 0) + 1
            seqs = list(range(start, start + run))
        for s in seqs:
            a.seen(s)
        b.seen_all(list(seqs))
        assert [getattr(a, k) for k in a.__slots__] == [getattr(b, k) for k in b.__slots__]


def test_batch_hold_keeps_every_state_once_in_order():
    """BatchHold (state_batch_period_s): states wait at most hold_s after the first of
    them, batches never exceed max_states (a batch that would is sent first), and every
    state comes out exactly once, in order, with flush() giving what is left."""
    from brain_motion_node.ros.sensors import BatchHold
    h = BatchHold(0.004, 8)
    assert h.due_in(0.0) == float("inf") and h.flush() is None
    assert h.add([1, 2, 3], 0.000) == []  # held
    assert h.due_in(0.001) == pytest.approx(0.003)
    assert h.add([4], 0.002) == []
    assert h.add([5, 6], 0.004) == [[1, 2, 3, 4, 5, 6]]  # due: out with this burst
    assert h.add([7, 8, 9], 0.005) == [] and h.due_in(0.009) == pytest.approx(0.0)
    assert h.add([10, 11, 12, 13, 14, 15], 0.006) == [[7, 8, 9]]  # 9 > 8: the held batch first
    assert h.add(list(range(16, 36)), 0.007) == [list(range(10, 16)), list(range(16, 24)),
                                                 list(range(24, 32))]
    assert h.held == [32, 33, 34, 35] and h.since == 0.007
    assert h.flush() == [32, 33, 34, 35] and h.held == [] and h.due_in(1.0) == float("inf")
    # any sequence of bursts: every state once, in order, each batch within the bound
    rng = np.random.default_rng(1)
    h, out, k, t = BatchHold(0.01, 16), [], 0, 0.0
    for _ in range(500):
        n = int(rng.integers(0, 40))
        t += float(rng.uniform(0, 0.004))
        for b in h.add(list(range(k, k + n)), t):
            assert 0 < len(b) <= 16
            out.extend(b)
        assert not h.held or t - h.since < 0.01  # nothing held past its period
        k += n
    out.extend(h.flush() or [])
    assert out == list(range(k))


def _impact_stream(t0_ns, amp, n_impacts, rate=1000.0):
    dur = 0.7 * n_impacts
    spec = StreamSpec(rate_hz=rate, duration_s=dur,
                      impacts=[ImpactSpec(0.1 + 0.7 * k, amp, 0.01, 40.0) for k in range(n_impacts)])
    t, omega, _a, f = kinematics(spec)
    return [cdr.encode_imu(t0_ns + int(round(ti * 1e9)), "mouthguard", omega[i], f[i])
            for i, ti in enumerate(t)]


def _offline(topic, data):
    """The pipeline run offline (evaluate's per-sample code) on one sensor's samples:
    its states and risk records."""
    raw = [RawMessage(topic, "sensor_msgs/msg/Imu", i, i, i, m) for i, m in enumerate(data)]
    states, risks = [], []
    run_pipeline(raw, PipelineConfig(), on_state=lambda _t, s: states.append(s),
                 on_risk=lambda _t, r: risks.append(r))
    return states, risks


def _stamp(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def test_two_sensors_outputs_kept_apart(tmp_path):
    """Two sensors into one node: each sensor's states, batches, risks and diagnostics
    come out on its own topics, equal to the pipeline run offline on that sensor alone,
    with its own impact numbering (1 impact vs 2) and state file."""
    d = fresh_domain()
    env = ros_env(d)
    topics = ["/a/head/imu", "/b/head/imu"]
    node = start(["brain_motion_node", "--ros-args", "-p", f"imu_topics:=[{','.join(topics)}]",
                  "-p", "state_batch:=true", "-p", "qos_depth:=20000",
                  "-p", "overload_max_lag_s:=60.0", "-p", "diagnostics_period_s:=0.2"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    streams = {"/a": _impact_stream(3_000_000_000_000, 4000.0, 1),
               "/b": _impact_stream(5_000_000_000_000, 6000.0, 2)}
    got = {ns: {"state": [], "batch": [], "risk": []} for ns in streams}
    diags = {}
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("test_team_peer")
        pubs = {}
        for ns in streams:
            n.create_subscription(BrainState, f"{ns}/brain/state", got[ns]["state"].append, RELIABLE)
            n.create_subscription(BrainStateBatch, f"{ns}/brain/state_batch", got[ns]["batch"].append,
                                  RELIABLE)
            n.create_subscription(InjuryRisk, f"{ns}/brain/injury_risk", got[ns]["risk"].append, RELIABLE)
            pubs[ns] = n.create_publisher(Imu, f"{ns}/head/imu", BEST_EFFORT)

        def on_diag(msg):
            for s in msg.status:
                diags[s.name] = {k.key: k.value for k in s.values}
        n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
        ex.add_node(n)
        assert spin_until(ex, lambda: all(
            p.get_subscription_count() > 0 for p in pubs.values())
            and n.count_publishers("/b/brain/state_batch") > 0, 20), "node not discovered"
        spin_for(ex, 0.5)
        # interleaved, in bursts of 5 per sensor (a FIFO read-out), about 1 kHz each
        a, b = streams["/a"], streams["/b"]
        due = time.perf_counter()
        for k in range(0, max(len(a), len(b)), 5):
            for data in a[k:k + 5]:
                pubs["/a"].publish(data)
            for data in b[k:k + 5]:
                pubs["/b"].publish(data)
            due += 0.005
            while time.perf_counter() < due:
                ex.spin_once(timeout_sec=0.001)
        spin_until(ex, lambda: all(
            len(got[ns]["state"]) >= len(streams[ns]) for ns in streams), 20)
        spin_until(ex, lambda: diags.get("brain_motion /b: input", {}).get("processed")
                            == str(len(b)), 5)
        interrupt_and_drain(node, ex, 15, 20)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        out = reap(node)
    assert node.returncode == 0, out[-2000:]
    assert "Traceback" not in out
    for ns, data in streams.items():
        offline, off_risk = _offline(f"{ns}/head/imu", data)
        g = got[ns]
        assert len(g["state"]) == len(offline) == len(data), (ns, len(g["state"]), out[-1500:])
        assert [_stamp(s) for s in g["state"]] == [s.stamp_ns for s in offline]
        assert np.array_equal([s.theta for s in g["state"]], [s.theta for s in offline])
        # the batch topic carries the same states, in the same order, in fewer messages
        flat = [s for bm in g["batch"] for s in bm.states]
        assert flat == g["state"]
        assert len(g["batch"]) < len(flat)
        assert all(_stamp(bm) == _stamp(bm.states[-1]) for bm in g["batch"])
        # per-sensor impact numbering: each sensor's own 1..n
        final = [r for r in g["risk"] if r.impact_complete]
        off_final = [r for r in off_risk if r.impact_complete]
        assert [r.impact_id for r in final] == [r.impact_id for r in off_final] == \
            list(range(1, len(off_final) + 1))
        assert [r.peak_theta for r in final] == [r.peak_theta for r in off_final]
        dg = diags[f"brain_motion {ns}: input"]
        assert dg["imu_topic"] == f"{ns}/head/imu"
        assert dg["samples_in"] == dg["processed"] == str(len(data))
        assert dg["lost_in_transport"] == "0"
        acc = re.search(rf"accounting {ns}/head/imu: (\{{.*\}})", out)
        assert acc, out[-1500:]
        acc = json.loads(acc.group(1))
        assert acc["processed"] == len(data) and acc["lost_in_transport"] == 0
        # bursts were taken together by the node's receive loop (burst_loop.py), every
        # sample with its DDS sequence number
        assert acc["bursts"] < len(data) and acc["sequence_numbers_known"] == len(data)
    assert len([r for r in got["/a"]["risk"] if r.impact_complete]) == 1
    assert len([r for r in got["/b"]["risk"] if r.impact_complete]) == 2
    assert not any(k.startswith("brain_motion: ") for k in diags)  # no default sensor here
    home = env["ROS_HOME"]
    import pathlib
    files = sorted(p.name for p in (pathlib.Path(home) / "brain_motion").glob("*.state.json"))
    assert files == ["brain_motion.a.state.json", "brain_motion.b.state.json"]


def test_losses_before_the_node_are_counted_exactly():
    """A node stopped (SIGSTOP) while a sensor streams loses samples in DDS; the node's
    lost_in_transport (publication sequence numbers) equals sent - samples_in. The stream
    goes on for 3.3 s after the stop: a stop can catch the node holding the shared-memory
    port's lock, and the sender then needs a while to reach it again (docs/realtime.md);
    losses are counted when later samples arrive."""
    d = fresh_domain()
    env = ros_env(d)
    # a small input queue, so that a short stop overflows it for sure
    node = start(["brain_motion_node", "--ros-args", "-p", "qos_depth:=200",
                  "-p", "overload_max_lag_s:=60.0"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    data = [cdr.encode_imu(7_000_000_000_000 + i * 500_000, "mouthguard", (0.0, 0.1, 0.0),
                           (0.0, 0.0, 9.81)) for i in range(9000)]
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("test_loss_peer")
        pub = n.create_publisher(Imu, "/head/imu", BEST_EFFORT)
        assert wait_until(lambda: pub.get_subscription_count() > 0, 20)
        time.sleep(1.0)
        due = time.perf_counter()
        for k in range(0, len(data), 4):  # 2 kHz in bursts of 4
            if k == 1000:
                node.send_signal(signal.SIGSTOP)
            if k == 2400:
                node.send_signal(signal.SIGCONT)
            for m in data[k:k + 4]:
                pub.publish(m)
            due += 0.002
            time.sleep(max(0.0, due - time.perf_counter()))
        time.sleep(1.5)
        node.send_signal(signal.SIGINT)
        node.wait(15)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        out = reap(node)
    acc = json.loads(re.search(r"accounting: (\{.*\})", out).group(1))
    lost = len(data) - acc["samples_in"]
    assert lost > 0, "the stop lost nothing: the test did not test"
    assert acc["lost_in_transport"] == lost, acc


def _bursts_through_node(params):
    """A 4 kHz impact stream into a batch-only node with ``params``: 300 samples at once
    (more than a batch holds), then bursts of 5 every 5 ms. Returns (data, batches, risks,
    accounting, publisher bursts); asserts every state arrived before the node stopped and
    that the batches equal the pipeline offline, in order, at most MAX_DRAIN each."""
    from brain_motion_node.ros.node import SensorChannel
    d = fresh_domain()
    env = ros_env(d)
    node = start(["brain_motion_node", "--ros-args", "-p", "state_batch:=true", "-p", "publish_state:=false",
                  *params, "-p", "overload_max_lag_s:=60.0"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    data = _impact_stream(3_000_000_000_000, 4000.0, 1)
    batches, risks = [], []
    sent_bursts = 1
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("test_hold_peer")
        n.create_subscription(BrainStateBatch, "/brain/state_batch", batches.append, RELIABLE)
        n.create_subscription(InjuryRisk, "/brain/injury_risk", risks.append, RELIABLE)
        pub = n.create_publisher(Imu, "/head/imu", BEST_EFFORT)
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
        ex.add_node(n)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0
                                   and n.count_publishers("/brain/state_batch") > 0, 20)
        spin_for(ex, 0.5)
        for m in data[:300]:
            pub.publish(m)
        due = time.perf_counter()
        for k in range(300, len(data), 5):
            for m in data[k:k + 5]:
                pub.publish(m)
            sent_bursts += 1
            due += 0.005
            while time.perf_counter() < due:
                ex.spin_once(timeout_sec=0.001)
        # served by the loop: all of it arrives with the node still running
        assert spin_until(ex, lambda: sum(len(b.states) for b in batches) >= len(data), 10), \
            f"{sum(len(b.states) for b in batches)} of {len(data)} states before shutdown"
        assert node.poll() is None
        interrupt_and_drain(node, ex, 15, 10)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        out = reap(node)
    assert node.returncode == 0, out[-2000:]
    offline, _risks = _offline("/head/imu", data)
    flat = [s for b in batches for s in b.states]
    assert [_stamp(s) for s in flat] == [s.stamp_ns for s in offline]
    assert np.array_equal([s.theta for s in flat], [s.theta for s in offline])
    assert max(len(b.states) for b in batches) <= SensorChannel.MAX_DRAIN
    assert all(_stamp(b) == _stamp(b.states[-1]) for b in batches)
    assert [r.impact_id for r in risks if r.impact_complete] == [1]
    acc = json.loads(re.search(r"accounting: (\{.*\})", out).group(1))
    assert acc["processed"] == len(data), acc
    return data, batches, risks, acc, sent_bursts


def test_held_batches_carry_every_state_once_in_order(tmp_path):
    """state_batch_period_s: the node holds a sensor's batch states for up to the period
    and publishes them together. Every state is published once, in order, in batches of at
    most MAX_DRAIN states, fewer batches than bursts, equal to the pipeline offline; a
    stream that stops is flushed by the receive loop when the period is due, not at
    shutdown (the states arrive while the node is still running)."""
    _data, batches, _risks, acc, _sent = _bursts_through_node(["-p", "state_batch_period_s:=0.02"])
    # held across bursts: fewer batches than bursts (20 ms of 5-ms bursts: ~4 per batch)
    assert len(batches) < acc["bursts"] / 2, (len(batches), acc["bursts"])


def test_receive_period_takes_several_bursts_per_wakeup(tmp_path):
    """receive_period_s: the receive loop wakes at most once per period while samples flow
    and takes what arrived meanwhile as one burst: fewer wake-ups than the sensor's
    bursts, one batch per wake-up, every state once and in order, equal to the pipeline
    offline, and the end of the stream still served while the node runs (a batch is split
    only where a risk message goes out between its states)."""
    _data, batches, risks, acc, sent = _bursts_through_node(["-p", "receive_period_s:=0.02"])
    # 20 ms per wake-up against a burst every 5 ms: about 4 of the sensor's bursts each
    assert acc["bursts"] < sent / 2, (acc["bursts"], sent)
    # one batch per wake-up, split only where a risk message goes out between its states
    assert len(batches) <= acc["bursts"] + len(risks), (len(batches), acc["bursts"], len(risks))
