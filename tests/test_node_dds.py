"""The real node over real DDS: a test publisher and subscriber in this process, the node in
another; and the main job (player -> node -> recorder) against the offline evaluation."""

import os
import subprocess
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from brain_motion_msgs.msg import BrainState, InjuryRisk  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_node.io.bags import RISK_TOPIC, STATE_TOPIC  # noqa: E402
from brain_motion_node.evaluation.evaluate import run_pipeline  # noqa: E402
from brain_motion_node.core.pipeline import PipelineConfig  # noqa: E402
from brain_motion_node.evaluation.report import load_outputs  # noqa: E402
from brain_motion_node.evaluation.evaluate import evaluate  # noqa: E402
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics  # noqa: E402

from rosenv import BIN, REPO, fresh_domain, interrupt_and_drain, reap, ros_env, spin_for, spin_until, start  # noqa: E402

THRESHOLD_PARAMS = None


def _imu_msg(stamp_ns, gyro, acc):
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.header.frame_id = "mouthguard"
    m.orientation_covariance[0] = -1.0
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in gyro)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in acc)
    return m


@pytest.fixture
def domain():
    d = fresh_domain()
    env = ros_env(d)
    old = {k: os.environ.get(k) for k in env if k.startswith("ROS_")}
    os.environ.update({k: v for k, v in env.items() if k.startswith("ROS_")})
    yield d, env
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def test_node_over_dds_custom_messages(domain):
    """Publish an impact as sensor_msgs/Imu; receive BrainState / InjuryRisk from the node;
    every sample comes back, with the numbers the pipeline gives offline."""
    d, env = domain
    # CI machines are shared: a deep queue and no load shedding, so this checks the exchange
    # and the numbers, not the machine's spare CPU (bench/bench_realtime.py measures that)
    node = start(["brain_motion_node", "--ros-args", "-p", "qos_depth:=20000",
                  "-p", "overload_max_lag_s:=60.0"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("test_peer")
        states, risks = [], []
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=5000)
        n.create_subscription(BrainState, STATE_TOPIC, states.append, qos)
        n.create_subscription(InjuryRisk, RISK_TOPIC, risks.append, qos)
        pub = n.create_publisher(Imu, "/head/imu", QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1000))
        assert spin_until(n, lambda: pub.get_subscription_count() > 0
                                   and n.count_publishers(STATE_TOPIC) > 0, 20), "node not discovered"
        time.sleep(0.5)
        spec = StreamSpec(rate_hz=1000.0, duration_s=0.6, impacts=[ImpactSpec(0.1, 4000.0, 0.01, 40.0)])
        t, omega, _a, f = kinematics(spec)
        t0 = 1_000_000_000_000
        msgs = [_imu_msg(t0 + int(round(ti * 1e9)), omega[i], f[i]) for i, ti in enumerate(t)]
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
        ex.add_node(n)
        due = time.perf_counter()
        for m in msgs:
            pub.publish(m)
            due += 0.001
            while time.perf_counter() < due:
                ex.spin_once(timeout_sec=0.0005)
        spin_until(ex, lambda: len(states) >= len(msgs), 10)
        # the node closes the impact at shutdown at the latest
        interrupt_and_drain(node, ex, 10, 20)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        out = reap(node)
    assert node.returncode == 0, out
    assert "Traceback" not in out
    assert len(states) == len(msgs), f"{len(states)} of {len(msgs)} states came back; first {states[0].header.stamp if states else None}; node said: {out[-600:]}"
    assert [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in states] == \
        [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
    assert all(s.header.frame_id == "head" and s.model.startswith("laksari2015") for s in states)

    # the same samples through the pipeline offline give the same numbers
    from brain_motion_node.io.bags import RawMessage
    from rclpy.serialization import serialize_message
    raw = [RawMessage("/head/imu", "sensor_msgs/msg/Imu", i, i, i, serialize_message(m))
           for i, m in enumerate(msgs)]
    offline = []
    run_pipeline(raw, PipelineConfig(), on_state=lambda _t, s: offline.append(s))
    assert np.array_equal([s.theta for s in states], [s.theta for s in offline])
    assert max(abs(s.theta) for s in states) > 1e-3  # the impact moved the brain
    assert any(r.impact_id == 1 and r.impact_complete for r in risks)
    assert risks[-1].peak_theta == pytest.approx(max(abs(s.theta) for s in offline))


def test_live_node_and_evaluate_agree_on_demo_bag(tmp_path, domain):
    """The README main job (player -> node -> recorder over DDS) vs offline evaluation."""
    d, env = domain
    # the shipped parameters, with a deep queue and no load shedding on a shared CI machine
    import yaml
    params = yaml.safe_load((REPO / "config" / "brain_motion.yaml").read_text())
    params["brain_motion"]["ros__parameters"].update(qos_depth=20000, overload_max_lag_s=60.0)
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(params))
    live = subprocess.run([str(BIN / "brain-motion"), "live", str(REPO / "bags" / "demo.mcap"),
                           "-o", str(tmp_path / "live"), "--params", str(pfile)],
                          env=env, capture_output=True, text=True, timeout=180)
    assert live.returncode == 0, live.stderr + live.stdout
    assert "Traceback" not in live.stderr
    assert "impacts" in live.stdout
    node_log = (tmp_path / "live" / "demo_node.log").read_text()
    accounting = [l for l in node_log.splitlines() if "accounting:" in l]
    rec = load_outputs(tmp_path / "live" / "demo_live.mcap")
    assert len(rec["t"]) == 12000, (len(rec["t"]), accounting)
    evaluate(str(REPO / "bags" / "demo.mcap"), str(tmp_path / "eval"),
             __import__("brain_motion_node.cli", fromlist=["x"])._config_from(str(REPO / "config" / "brain_motion.yaml")),
             report=False)
    off = load_outputs(tmp_path / "eval" / "demo.mcap")
    assert len(rec["t"]) == len(off["t"]) == 12000, (len(rec["t"]), len(off["t"]))
    assert np.array_equal(rec["stamp_ns"], off["stamp_ns"])
    assert np.array_equal(rec["theta"], off["theta"])
    assert np.array_equal(rec["theta_variance"], off["theta_variance"])
    assert np.array_equal(rec["skull_angular_acceleration"], off["skull_angular_acceleration"])
    live_final = {r["impact_id"]: r for r in rec["risks"] if r["impact_complete"]}
    off_final = {r["impact_id"]: r for r in off["risks"] if r["impact_complete"]}
    assert live_final.keys() == off_final.keys() and len(live_final) == 3
    for k in live_final:
        for f in ("peak_theta", "at_risk", "bric", "damage", "hic15"):
            assert live_final[k][f] == off_final[k][f], (k, f)
    # /diagnostics: the node's statuses and evaluate's (diagnostics.build_statuses for both)
    # agree on everything but the rate and the live process's own keys
    from brain_motion_node.io import bags
    from brain_motion_node.core import diagnostics

    def statuses(path):
        return [diagnostics.decode_diagnostic_array(m.data)[1] for m in bags.read_messages(
            path, {bags.DIAGNOSTICS_TOPIC: bags.DIAGNOSTICS_TYPE})]
    live_d = statuses(tmp_path / "live" / "demo_live.mcap")
    off_d = statuses(tmp_path / "eval" / "demo.mcap")
    assert len(off_d) >= 6 and live_d  # 6 s of bag at 1 s, plus the end
    final = [st for st in live_d if dict(st[0].values)["samples_in"] == "12000"]
    assert final, [dict(st[0].values)["samples_in"] for st in live_d]
    lv, ov = final[-1], off_d[-1]
    assert [(s.name, s.level, s.message, s.hardware_id) for s in lv] == \
        [(s.name, s.level, s.message, s.hardware_id) for s in ov]
    # the live process's own keys (the exact DDS loss count and the burst size: issue 14)
    skip = {"rate_hz", "load", "gc_max_pause_ms", "gc_full_collections", "kernels", "publishers",
            "imu_topic", "lost_in_transport", "sequence_numbers_known", "samples_per_burst"}
    assert [kv for kv in lv[0].values if kv[0] not in skip] == \
        [kv for kv in ov[0].values if kv[0] not in skip]
    assert lv[1].values == ov[1].values
    report = (tmp_path / "live" / "demo_live_report.md").read_text()
    for png in ("demo_live_overview.png", "demo_live_impact1.png"):
        assert png in report and (tmp_path / "live" / "figures" / png).stat().st_size > 10_000


def _cli(args, env=None):
    return subprocess.run([str(BIN / "brain-motion"), *args], capture_output=True, text=True,
                          timeout=60, env=env)


@pytest.mark.parametrize("cmd", ["evaluate", "live", "play"])
def test_clear_errors_never_tracebacks(tmp_path, cmd, domain):
    d, env = domain
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("just text\n")
    from brain_motion_node.io import bags, cdr
    no_imu = tmp_path / "noimu.mcap"
    with bags.BagWriter(no_imu) as w:
        w.write("/other", bags.VECTOR3_STAMPED_TYPE, 1, cdr.encode_vector3_stamped(1, "x", (0, 0, 0)))
    for path, why in ((tmp_path / "missing.mcap", "no such file"), (not_mcap, "not an MCAP file"),
                      (no_imu, "/head/imu")):
        args = [cmd, str(path)] + (["-o", str(tmp_path / "o")] if cmd != "play" else [])
        r = _cli(args, env)
        assert r.returncode == 2, (cmd, path, r.stderr)
        assert "Traceback" not in r.stderr
        errors = [l for l in r.stderr.splitlines() if ": error:" in l]
        assert len(errors) == 1 and why in errors[0], r.stderr
    if cmd == "evaluate":
        r = _cli([cmd, str(no_imu), "-o", str(tmp_path / "o")], env)
        assert "ignored 1 message(s) on topic /other" in r.stderr


def test_state_decimation(domain):
    """state_decimation:=3 publishes every third state; the model still sees every sample."""
    d, env = domain
    node = start(["brain_motion_node", "--ros-args", "-p", "state_decimation:=3",
                  "-p", "qos_depth:=20000", "-p", "overload_max_lag_s:=60.0"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("test_decimation")
        states = []
        n.create_subscription(BrainState, STATE_TOPIC, states.append, QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=5000))
        pub = n.create_publisher(Imu, "/head/imu", QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1000))
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
        ex.add_node(n)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0
                                   and n.count_publishers(STATE_TOPIC) > 0, 20)
        spin_for(ex, 0.5)
        t0 = 2_000_000_000_000
        for i in range(300):
            pub.publish(_imu_msg(t0 + i * 1_000_000, (0.0, 0.1, 0.0), (0.0, 0.0, 9.81)))
            ex.spin_once(timeout_sec=0.001)
        spin_until(ex, lambda: len(states) >= 100, 10)
        interrupt_and_drain(node, ex, 10, 0)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        out = reap(node)
    assert '"processed": 300' in out, out[-800:]
    assert len(states) == 100
    got = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in states]
    assert got == [t0 + i * 1_000_000 for i in range(0, 300, 3)]


def test_imu_inputs_hidden_from_the_executor_only_in_the_nodes_own_loop(domain):
    """run_node waits on the IMU subscriptions itself (burst_loop.BurstLoop): the executor
    must not see them then (it would take every sample a second time); any other
    executor spinning the node gets them as ordinary subscriptions."""
    from brain_motion_node.ros.node import BrainMotionNode
    d, _env = domain
    rclpy.init(domain_id=d)
    try:
        node = BrainMotionNode(parameter_overrides=[
            rclpy.parameter.Parameter("imu_topics", value=["/a/head/imu", "/b/head/imu"])])
        imu = {s.topic_name for s in node.subscriptions if s.msg_type is Imu}
        assert imu == {"/a/head/imu", "/b/head/imu"}
        n_all = len(list(node.subscriptions))
        node.receive_in_loop = True
        seen = list(node.subscriptions)
        assert not any(s.msg_type is Imu for s in seen)
        assert len(seen) == n_all - 2  # everything else still served (parameter events ...)
        assert {c.sub.topic_name for c in node.channels} == imu  # still the node's
        node.destroy_node()
    finally:
        rclpy.shutdown()
