"""The managed node over real DDS: a client node in this process drives the lifecycle
services of ``brain_motion_lifecycle_node`` (another process) through configure, activate,
deactivate, cleanup and shutdown, and checks that samples are processed only while active
(issue 12). ros2cli (`ros2 lifecycle`) is not among the wheels here, so the test calls the
services ``ros2 lifecycle`` calls: ``<node>/change_state`` and ``<node>/get_state``."""

import json
import os
import subprocess
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_msgs.msg import BrainState, InjuryRisk  # noqa: E402
from brain_motion_node.io.bags import DIAGNOSTICS_TOPIC, RISK_TOPIC, STATE_TOPIC  # noqa: E402
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics  # noqa: E402

from rosenv import fresh_domain, ros_env, spin_for, spin_until, start  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

SPEC = StreamSpec(rate_hz=1000.0, duration_s=3.0, impacts=[ImpactSpec(2.2, 4000.0, 0.01, 40.0)])


def _imu(stamp_ns, gyro, acc):
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.header.frame_id = "mouthguard"
    m.orientation_covariance[0] = -1.0
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in gyro)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in acc)
    return m


# Other test runs on this host may share the ROS domain (it is picked from the pid): the
# node and its topics get names of this run only, so no other node answers or listens.
NAME = f"brain_motion_lc{os.getpid()}"
TOPICS = {"/head/imu": f"/{NAME}/imu", STATE_TOPIC: f"/{NAME}/state",
          RISK_TOPIC: f"/{NAME}/injury_risk", DIAGNOSTICS_TOPIC: f"/{NAME}/diagnostics"}
REMAP = ["-r", f"__node:={NAME}"] + [a for k, v in TOPICS.items() for a in ("-r", f"{k}:={v}")]


class Peer:
    """The test's side: lifecycle client, IMU publisher, output subscribers."""

    def __init__(self):
        self.n = rclpy.create_node("lifecycle_test_peer")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.n)
        self.change = self.n.create_client(ChangeState, f"/{NAME}/change_state")
        self.get = self.n.create_client(GetState, f"/{NAME}/get_state")
        self.states, self.risks, self.diags = [], [], []
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=5000)
        self.state_sub = self.n.create_subscription(BrainState, TOPICS[STATE_TOPIC],
                                                    self.states.append, qos)
        self.n.create_subscription(InjuryRisk, TOPICS[RISK_TOPIC], self.risks.append, qos)
        self.n.create_subscription(DiagnosticArray, TOPICS[DIAGNOSTICS_TOPIC], self.diags.append, 10)
        self.pub = self.n.create_publisher(Imu, TOPICS["/head/imu"], QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1000))
        t, omega, _a, f = kinematics(SPEC)
        t0 = 1_000_000_000_000
        self.msgs = [_imu(t0 + int(round(ti * 1e9)), omega[i], f[i]) for i, ti in enumerate(t)]
        self.sent = 0

    def spin(self, s=0.05):
        self.ex.spin_once(timeout_sec=s)

    def call(self, client, req, timeout=10.0):
        fut = client.call_async(req)
        assert spin_until(self.ex, lambda: fut.done(), timeout), "no service reply"
        return fut.result()

    def state(self) -> int:
        return self.call(self.get, GetState.Request()).current_state.id

    def transition(self, tid) -> bool:
        return self.call(self.change, ChangeState.Request(transition=Transition(id=tid))).success

    def outputs_matched(self, timeout=10.0) -> bool:
        """The node's IMU subscription matched our publisher and its state publisher our
        reader (a writer made again by configure after cleanup is matched anew: states sent
        before that are not delivered to this volatile reader)."""
        return spin_until(self.ex, lambda: self.pub.get_subscription_count() > 0
                                   and self.state_sub.get_publisher_count() > 0, timeout)

    def send(self, k):
        """Publish the next k samples at 1 kHz; returns their count."""
        due = time.perf_counter()
        for m in self.msgs[self.sent:self.sent + k]:
            self.pub.publish(m)
            due += 0.001
            while time.perf_counter() < due:
                self.spin(0.0005)
        self.sent += k
        return k

    def settle(self, want=None, timeout=5.0):
        """Spin until ``want`` states arrived (or, for None, a quiet second)."""
        if want is None:
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                self.spin(0.05)
            return True
        return spin_until(self.ex, lambda: len(self.states) >= want, timeout)


@pytest.fixture
def node_and_peer(tmp_path):
    d = fresh_domain()
    env = ros_env(d)
    old = {k: os.environ.get(k) for k in env if k.startswith("ROS_")}
    os.environ.update({k: v for k, v in env.items() if k.startswith("ROS_")})
    node = start(["brain_motion_lifecycle_node", "--ros-args", *REMAP, "-p", "qos_depth:=20000",
                  "-p", "overload_max_lag_s:=60.0", "-p", "diagnostics_period_s:=0.2",
                  "-p", f"state_file:={tmp_path / 'state.json'}"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(domain_id=d)
    peer = Peer()
    try:
        yield node, peer
    finally:
        peer.n.destroy_node()
        rclpy.shutdown()
        if node.poll() is None:
            node.kill()
            node.wait(10)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_lifecycle_transitions_over_dds(node_and_peer):
    node, p = node_and_peer
    assert p.get.wait_for_service(timeout_sec=20) and p.change.wait_for_service(timeout_sec=5)
    assert p.state() == State.PRIMARY_STATE_UNCONFIGURED
    # unconfigured: nothing listens, nothing comes out; activate is not a transition from here
    assert not p.transition(Transition.TRANSITION_ACTIVATE)
    p.send(100)
    p.settle()
    assert p.states == [] and p.diags == []

    assert p.transition(Transition.TRANSITION_CONFIGURE)
    assert p.state() == State.PRIMARY_STATE_INACTIVE
    p.send(100)  # inactive: no subscription, no output
    p.settle()
    assert p.states == [] and p.diags == []

    assert p.transition(Transition.TRANSITION_ACTIVATE)
    assert p.state() == State.PRIMARY_STATE_ACTIVE
    assert p.outputs_matched()
    time.sleep(0.3)
    first = p.sent
    n1 = p.send(800)
    assert p.settle(n1), f"{len(p.states)} of {n1} states"
    assert len(p.states) == n1
    assert p.states[0].header.stamp == p.msgs[first].header.stamp  # the first active sample
    assert spin_until(p.ex, lambda: len(p.diags) > 0, 3)

    assert p.transition(Transition.TRANSITION_DEACTIVATE)
    assert p.state() == State.PRIMARY_STATE_INACTIVE
    p.settle()
    n_diag = len(p.diags)
    p.send(200)  # inactive again: these samples are not processed
    p.settle()
    assert len(p.states) == n1 and len(p.diags) == n_diag

    assert p.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(p.ex, lambda: p.pub.get_subscription_count() > 0, 10)
    time.sleep(0.3)
    second = p.sent
    n2 = p.send(1000)
    assert p.settle(n1 + n2), f"{len(p.states)} of {n1 + n2} states"
    assert p.states[n1].header.stamp == p.msgs[second].header.stamp
    # the 200 samples sent while inactive left a 0.2 s stamp gap the node bridged: no
    # state for them
    stamps = {(s.header.stamp.sec, s.header.stamp.nanosec) for s in p.states}
    skipped = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in p.msgs[first + n1:second]]
    assert not stamps.intersection(skipped)

    assert p.transition(Transition.TRANSITION_DEACTIVATE)
    assert p.transition(Transition.TRANSITION_CLEANUP)
    assert p.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert p.transition(Transition.TRANSITION_CONFIGURE)
    assert p.transition(Transition.TRANSITION_ACTIVATE)
    assert p.outputs_matched()
    time.sleep(0.3)
    n3 = p.send(len(p.msgs) - p.sent)  # holds the impact (at 2.2 s of the stream)
    assert p.settle(n1 + n2 + n3), f"{len(p.states)} of {n1 + n2 + n3} states"
    # shutdown from active: the open impact is closed and published, the process ends
    assert p.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert spin_until(p.ex, lambda: node.poll() is not None, 10)
    spin_for(p.ex, 0.5)
    out = node.communicate()[0]
    assert node.returncode == 0, out
    assert "Traceback" not in out
    assert any(r.impact_complete for r in p.risks), out[-2000:]
    acc = [json.loads(line.split("accounting: ", 1)[1]) for line in out.splitlines()
           if "accounting: " in line]
    # the pipeline after the second configure counted exactly the samples sent while active
    assert acc and acc[-1]["samples_in"] == n3 == acc[-1]["processed"], acc
    assert "cleaned up" in out and "configured" in out


def test_bad_parameter_fails_configure_and_node_keeps_running(tmp_path):
    d = fresh_domain()
    env = ros_env(d)
    node = start(["brain_motion_lifecycle_node", "--ros-args", *REMAP, "-p", "state_decimation:=0"],
                 env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(domain_id=d)
    try:
        n = rclpy.create_node("lifecycle_test_peer2")
        change = n.create_client(ChangeState, f"/{NAME}/change_state")
        assert change.wait_for_service(timeout_sec=20)
        fut = change.call_async(ChangeState.Request(
            transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
        assert spin_until(n, lambda: fut.done(), 10)
        assert not fut.result().success
        get = n.create_client(GetState, f"/{NAME}/get_state")
        fut = get.call_async(GetState.Request())
        assert spin_until(n, lambda: fut.done(), 10)
        assert fut.result().current_state.id == State.PRIMARY_STATE_UNCONFIGURED
        assert node.poll() is None
        node.terminate()  # SIGTERM: ends cleanly
        node.wait(10)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        if node.poll() is None:
            node.kill()
    out = node.communicate()[0]
    assert node.returncode == 0, out
    assert "parameter state_decimation: must be >= 1" in out and "Traceback" not in out


def test_launch_file_switch_names_installed_executables():
    """launch/launch_ros are not wheels here (docs/ros2_wheels.md), so the launch file is
    not run; what can be checked: it parses, declares ``lifecycle`` (default false), and the
    executables it starts are console scripts of setup.py that exist in .venv."""
    import ast
    from rosenv import BIN, REPO
    src = (REPO / "launch" / "brain_motion.launch.py").read_text()
    tree = ast.parse(src)
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    args = {c.args[0].value: c for c in calls if getattr(c.func, "id", "") == "DeclareLaunchArgument"}
    assert "lifecycle" in args
    default = {k.arg: k.value.value for k in args["lifecycle"].keywords if k.arg == "default_value"}
    assert default == {"default_value": "false"}
    exes = {k.value.value for c in calls for k in c.keywords if k.arg == "executable"}
    assert exes == {"brain_motion_node", "brain_motion_lifecycle_node"}
    setup = (REPO / "setup.py").read_text()
    for e in exes:
        assert f'"{e} = brain_motion_node.' in setup and (BIN / e).exists(), e
    conds = {getattr(c.func, "id", "") for c in calls}
    assert {"IfCondition", "UnlessCondition", "LifecycleNode", "Node"} <= conds


def test_managed_node_serves_several_sensors(tmp_path):
    """The lifecycle node takes ``imu_topics`` as the plain node does (issue 14): after
    configure and activate, each sensor's samples come out on its own namespace's
    state/batch/risk topics, with its own statuses; deactivate stops both."""
    d = fresh_domain()
    env = ros_env(d)
    ns = [f"/{NAME}a", f"/{NAME}b"]
    node = start(["brain_motion_lifecycle_node", "--ros-args", "-r", f"__node:={NAME}",
                  "-p", f"imu_topics:=[{ns[0]}/head/imu,{ns[1]}/head/imu]",
                  "-p", "state_batch:=true", "-p", "qos_depth:=20000",
                  "-p", "overload_max_lag_s:=60.0", "-p", "diagnostics_period_s:=0.2",
                  "-p", f"state_file:={tmp_path / 'state.json'}"], env,
                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(domain_id=d)
    try:
        peer = Peer()
        from brain_motion_msgs.msg import BrainStateBatch
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=5000)
        got = {x: {"state": [], "batch": []} for x in ns}
        pubs = {}
        for x in ns:
            peer.n.create_subscription(BrainState, f"{x}/brain/state", got[x]["state"].append, qos)
            peer.n.create_subscription(BrainStateBatch, f"{x}/brain/state_batch",
                                       got[x]["batch"].append, qos)
            pubs[x] = peer.n.create_publisher(Imu, f"{x}/head/imu", QoSProfile(
                reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                depth=1000))
        diags = {}
        peer.n.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.update(
            {s.name: {k.key: k.value for k in s.values} for s in m.status}), 10)
        assert spin_until(peer.ex, lambda: peer.get.service_is_ready(), 20)
        assert peer.transition(Transition.TRANSITION_CONFIGURE)
        assert peer.transition(Transition.TRANSITION_ACTIVATE)
        assert spin_until(peer.ex, lambda: all(
            p.get_subscription_count() > 0 for p in pubs.values()) and all(
            peer.n.count_publishers(f"{x}/brain/{t}") > 0 for x in ns
            for t in ("state", "state_batch")), 20)
        peer.settle()
        k = {ns[0]: 300, ns[1]: 500}
        due = time.perf_counter()
        for i in range(max(k.values())):
            for x in ns:
                if i < k[x]:
                    pubs[x].publish(peer.msgs[i])
            due += 0.001
            while time.perf_counter() < due:
                peer.spin(0.0005)
        assert spin_until(peer.ex, lambda: all(
            len(got[x]["state"]) >= k[x] for x in ns), 15), \
            ([len(got[x]["state"]) for x in ns], [len(got[x]["batch"]) for x in ns], diags)
        assert spin_until(peer.ex, lambda: all(
            diags.get(f"brain_motion {x}: input", {}).get("processed") == str(k[x])
            for x in ns), 10), diags.keys()
        for x in ns:
            assert len(got[x]["state"]) == k[x]
            assert [s for b in got[x]["batch"] for s in b.states] == got[x]["state"]
            assert diags[f"brain_motion {x}: input"]["imu_topic"] == f"{x}/head/imu"
        assert peer.transition(Transition.TRANSITION_DEACTIVATE)
        for x in ns:
            pubs[x].publish(peer.msgs[k[x]])
        peer.settle()
        assert [len(got[x]["state"]) for x in ns] == [k[x] for x in ns]  # inactive: nothing
        assert peer.transition(Transition.TRANSITION_CLEANUP)
        assert sorted(p.name for p in tmp_path.glob("state*.json")) == \
            [f"state.{x.strip('/')}.json" for x in ns]
        peer.n.destroy_node()
    finally:
        rclpy.shutdown()
        if node.poll() is None:
            node.send_signal(__import__("signal").SIGINT)
            try:
                node.wait(15)
            except subprocess.TimeoutExpired:
                node.kill()
                node.wait(10)
        out = node.communicate()[0]
    assert node.returncode == 0, out[-2000:]
    assert "Traceback" not in out, out[-2000:]
