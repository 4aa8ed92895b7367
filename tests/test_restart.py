"""A node killed during an impact and started again marks that impact incomplete and goes on."""

import signal
import subprocess
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from brain_motion_msgs.msg import BrainState, InjuryRisk  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_node.core.pipeline import Pipeline, PipelineConfig  # noqa: E402
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics  # noqa: E402

from rosenv import BIN, fresh_domain, ros_env, wait_until  # noqa: E402


def _samples(t_offset_s=0.0):
    spec = StreamSpec(rate_hz=1000.0, duration_s=0.4,
                      impacts=[ImpactSpec(0.1, 4000.0, 0.012, 50.0)])
    t, omega, _a, f = kinematics(spec)
    return [(1_000_000_000_000 + int(round((ti + t_offset_s) * 1e9)), omega[i], f[i])
            for i, ti in enumerate(t)]


def test_pipeline_snapshot_and_resume():
    p = Pipeline(PipelineConfig())
    samples = _samples()
    for t, g, a in samples[:140]:  # into the impact (it triggers near 0.1 s)
        p.process(t, "imu", tuple(g), tuple(a))
    snap = p.snapshot()
    assert snap["open_impact"]["impact_id"] == 1 and snap["last_impact_id"] == 1
    q = Pipeline(PipelineConfig())
    (r,) = q.resume(snap)
    assert r.impact_id == 1 and r.impact_incomplete and r.impact_complete
    assert r.peak_theta == pytest.approx(snap["open_impact"]["peak_theta_rad"])
    for t, g, a in _samples(10.0):
        q.process(t, "imu", tuple(g), tuple(a))
    q.finish()
    assert [s.impact_id for s in q.impacts] == [1, 2]
    assert q.impacts[0].end_reason == "restart" and not q.impacts[0].complete
    assert q.impacts[1].complete


def _imu(t_ns, g, a):
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    m.header.frame_id = "mouthguard"
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in g)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in a)
    return m


def test_node_killed_during_an_impact(tmp_path):
    d = fresh_domain()
    env = ros_env(d)
    state = tmp_path / "state.json"
    cmd = [str(BIN / "brain_motion_node"), "--ros-args", "-p", f"state_file:={state}"]
    rclpy.init(domain_id=d)
    risks = []
    procs = []
    waits = []
    try:
        n = rclpy.create_node("restart_peer")
        n.create_subscription(InjuryRisk, "/brain/injury_risk", risks.append, QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000))
        pub = n.create_publisher(Imu, "/head/imu", QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1000))
        ex = EventsExecutor()
        ex.add_node(n)

        def spin(sec):
            end = time.monotonic() + sec
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)

        def run_node():
            # A killed node stays known to its peers until its DDS lease ends (2 s with the
            # profile the node ships, config/fastdds_brain_motion.xml; 20 s by default), and
            # until then the publisher's samples do not reach a node restarted on the same
            # ports. Wait for the old one to be forgotten, as an operator's restart would.
            t0 = time.monotonic()
            assert wait_until(lambda: (spin(0.05), pub.get_subscription_count() == 0)[1], 30)
            waits.append(time.monotonic() - t0)
            p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            procs.append(p)
            assert wait_until(lambda: (spin(0.05), pub.get_subscription_count() == 1
                                       and n.count_publishers("/brain/injury_risk") > 0)[1], 20)
            spin(0.5)
            return p

        def send(samples):
            due = time.perf_counter()
            for t, g, a in samples:
                pub.publish(_imu(t, g, a))
                due += 0.001
                while time.perf_counter() < due:
                    ex.spin_once(timeout_sec=0.0005)

        first = run_node()
        samples = _samples()
        send(samples[:150])            # the impact has started
        spin(0.5)
        assert any(r.impact_id == 1 and not r.impact_complete for r in risks)
        first.send_signal(signal.SIGKILL)  # no chance to close anything
        first.wait(10)
        assert state.exists()

        second = run_node()
        # quiet samples until the restarted node answers: the data path is up again
        states = []
        n.create_subscription(BrainState, "/brain/state", states.append, QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000))
        probe_t = samples[0][0] + 3_000_000_000
        for k in range(2000):
            pub.publish(_imu(probe_t + k * 1_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 9.80665)))
            spin(0.005)
            if states:
                break
        assert states, "the restarted node never answered"
        send(_samples(5.0))            # a new impact after the restart
        spin(1.0)
        second.send_signal(signal.SIGINT)
        out = second.communicate(timeout=20)[0]
        spin(0.5)
        n.destroy_node()
    finally:
        rclpy.shutdown()
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert waits[1] < 5.0, f"peers took {waits[1]:.1f} s to forget the killed node"
    assert "closed as incomplete" in out
    closed = [r for r in risks if r.impact_id == 1 and r.impact_complete]
    assert len(closed) == 1 and closed[0].impact_incomplete
    second_impact = [r for r in risks if r.impact_id == 2 and r.impact_complete]
    accounting = [line for line in out.splitlines() if "accounting:" in line]
    assert len(second_impact) == 1 and not second_impact[0].impact_incomplete, accounting
