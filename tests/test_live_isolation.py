"""Reliability, round two (issue #11), over real DDS: ``brain-motion live`` runs isolated
and its children die with it; a second sensor on one topic is found and never merged;
the exit status of ``live`` tells the truth.

Real processes throughout (the CLI, the node, the player, the recorder), Fast DDS on this
host, bags read back with the mcap reader.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from brain_motion_node.io import cdr
from brain_motion_node.io.bags import IMU_TOPIC, IMU_TYPE, BagWriter
from brain_motion_node.evaluation.synth import StreamSpec, write_stream_bag

from rosenv import fresh_domain, ros_env, wait_until

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def _live(bag, out, *extra, env=None, **kw):
    return subprocess.Popen([str(BIN / "brain-motion"), "live", str(bag), "-o", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env or dict(os.environ), **kw)


def _bag_counts(path) -> dict:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None, path
    topics = {c.id: c.topic for c in summary.channels.values()}
    return {topics[k]: v for k, v in summary.statistics.channel_message_counts.items()}


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return st.rsplit(")", 1)[1].split()[0] != "Z"


def test_two_live_runs_at_once_with_the_defaults_do_not_mix(tmp_path):
    """demo (12000 samples, 3 impacts) and sim_sports_impact (8000, 1 impact) at once:
    each run's node gets its own bag's samples only (before: 21 412 states for 12 000
    samples, 3 impacts for a bag of 1). The user's own domain (ROS_DOMAIN_ID) is left alone."""
    env = dict(os.environ, ROS_DOMAIN_ID="0")
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the defaults a new user has
    # no load shedding: on a loaded test host a missing impact must not come from shedding
    # (rejected.overload: the node would be 30 s behind a 6 s bag), only from mixing
    params = tmp_path / "p.yaml"
    params.write_text("brain_motion:\n  ros__parameters:\n    qos_depth: 20000\n"
                      "    overload_max_lag_s: 30.0\n")
    extra = ("--params", str(params))
    a = _live(REPO / "bags" / "demo.mcap", tmp_path / "a", *extra, env=env)
    time.sleep(0.3)
    b = _live(REPO / "bags" / "sim_sports_impact.mcap", tmp_path / "b", *extra, env=env)
    out_a, err_a = a.communicate(timeout=240)
    out_b, err_b = b.communicate(timeout=240)
    assert a.returncode == 0 and b.returncode == 0, err_a + err_b
    domains = []
    for err in (err_a, err_b):
        line = next(ln for ln in err.splitlines() if "isolated on ROS domain" in ln)
        domains.append(int(line.split("ROS domain ")[1].split()[0]))
        assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in line
    assert domains[0] != domains[1] and 0 not in domains
    ca = _bag_counts(tmp_path / "a" / "demo_live.mcap")
    cb = _bag_counts(tmp_path / "b" / "sim_sports_impact_live.mcap")
    assert ca["/brain/state"] <= 12000 and cb["/brain/state"] <= 8000, (ca, cb)
    assert "impacts         : 3," in out_a and "impacts         : 1," in out_b, out_a + out_b
    for out, n in ((out_a, 12000), (out_b, 8000)):
        line = next(ln for ln in out.splitlines() if ln.startswith("IMU samples"))
        assert int(line.split(":")[1].split()[0]) <= n, line


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_killing_live_ends_its_children_and_finalises_the_recording(how, tmp_path):
    out = tmp_path / "o"
    live = _live(REPO / "bags" / "demo.mcap", out)
    try:
        # playing: the node has finished the demo's first impact (at 1.1 s of 6)
        log = out / "demo_node.log"
        assert wait_until(lambda: log.exists() and "impact 1 complete" in log.read_text(), 120)
        kids = _children(live.pid)
        assert len(kids) == 3, kids  # node, recorder, player
        live.send_signal(getattr(signal, how))
        live.wait(30)
        _out, err = live.communicate(timeout=30)
        gone = wait_until(lambda: not any(_alive(k) for k in kids), 20)
        assert gone, [k for k in kids if _alive(k)]
        if how == "SIGTERM":
            assert live.returncode == 143 and "Traceback" not in err, err
            assert sum("stopped by SIGTERM" in ln for ln in err.splitlines()) == 1, err
        # the recording is finalised under its name; no .partial left behind
        bag = out / "demo_live.mcap"
        assert wait_until(bag.exists, 20), list(out.iterdir())
        assert not list(out.glob("*.partial"))
        counts = _bag_counts(bag)
        assert 0 < counts["/brain/state"] < 12000, counts
    finally:
        if live.poll() is None:
            live.kill()
            live.wait()


def test_a_second_sensor_on_the_topic_is_reported_and_not_merged(tmp_path):
    """Two players on one /head/imu: a mouthguard bag with two impacts first, a headband bag
    started 1.5 s later. The node locks onto the first sensor and rejects the other as
    second_source: in its log, on /diagnostics, in its accounting; its impacts are the
    first bag's alone, as evaluate finds them."""
    from brain_motion_node.evaluation.synth import ImpactSpec
    env = ros_env(fresh_domain())
    first = tmp_path / "mouthguard.mcap"
    n1 = write_stream_bag(first, StreamSpec(rate_hz=500.0, duration_s=5.0, impacts=[
        ImpactSpec(1.0, 6500.0, 0.01, 80.0, rebound_scale=1.8, rebound_delay_s=0.004),
        ImpactSpec(3.5, 1500.0, 0.012, 20.0)]))
    second = tmp_path / "headband.mcap"
    n2 = write_stream_bag(second, StreamSpec(rate_hz=250.0, duration_s=2.0, frame_id="headband",
                                             start_stamp_s=1_700_000_001.0, seed=3))
    rec_bag = tmp_path / "rec.mcap"
    # deep queue, no shedding: on a loaded host every sample that arrives is looked at
    node = subprocess.Popen([str(BIN / "brain_motion_node"), "--ros-args", "-p",
                             "diagnostics_period_s:=0.5", "-p", "qos_depth:=20000", "-p",
                             "overload_max_lag_s:=30.0"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    rec = subprocess.Popen([str(BIN / "brain-motion"), "record", str(rec_bag), "--topics",
                            "/brain/injury_risk", "/diagnostics"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = rec.stdout.readline()
        assert line.startswith("recording:"), line
        p1 = subprocess.Popen([str(BIN / "brain-motion"), "play", str(first)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(2.0)
        p2 = subprocess.Popen([str(BIN / "brain-motion"), "play", str(second)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert p1.wait(120) == 0 and p2.wait(120) == 0
        time.sleep(3.0)  # the node catches up
    finally:
        node.send_signal(signal.SIGINT)
        node_out, _ = node.communicate(timeout=60)
        time.sleep(0.5)
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=60)
    acc = json.loads(node_out.split("accounting: ", 1)[1].splitlines()[0])
    msg = json.dumps(acc)
    assert acc["sources"]["locked_frame_id"] == "mouthguard", msg
    got2 = acc["rejected"]["second_source"]
    assert 0.9 * n2 <= got2 <= n2, msg
    assert 0.9 * n1 <= acc["processed"] <= n1, msg
    assert acc["lost_in_transport_estimated"] < 0.05 * n1, msg
    assert "second source" in node_out and "publishers on /head/imu" in node_out, node_out[-3000:]
    diag_warn, risks = [], {}
    from brain_motion_node.io.bags import ReadReport, read_messages
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    for m in read_messages(rec_bag, {"/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                                     "/brain/injury_risk": "brain_motion_msgs/msg/InjuryRisk"},
                           ReadReport(str(rec_bag))):
        if m.topic == "/diagnostics":
            for st in deserialize_message(m.data, DiagnosticArray).status:
                kv = {v.key: v.value for v in st.values}
                if st.message.startswith("second source"):
                    diag_warn.append((st.level, kv.get("publishers"),
                                      kv.get("second_source.frame_id.headband")))
        else:
            r = cdr.decode_injury_risk(m.data)
            risks[r["impact_id"]] = r
    assert diag_warn and all(lv in (b"\x01", 1) for lv, _p, _n in diag_warn), diag_warn
    assert any(p == "2" for _l, p, _n in diag_warn), diag_warn
    # the impacts are the first bag's, as evaluate gives them (offline, one source)
    ev = subprocess.run([str(BIN / "brain-motion"), "evaluate", str(first), "-o",
                         str(tmp_path / "ev"), "--no-report"], capture_output=True, text=True)
    assert ev.returncode == 0, ev.stderr
    want = json.loads((tmp_path / "ev" / "summary.json").read_text())["impacts"]
    assert len(want) == 2 and len(risks) == 2, (want, risks)
    assert [r["at_risk"] for _k, r in sorted(risks.items())] == [i["at_risk"] for i in want]


def test_live_exits_non_zero_when_every_sample_is_malformed(tmp_path):
    bag = tmp_path / "garbage.mcap"
    with BagWriter(bag) as w:
        for k in range(2000):
            t = 1_700_000_000_000_000_000 + k * 1_000_000
            w.write(IMU_TOPIC, IMU_TYPE, t, b"\x00\x01\x00\x00" + bytes(7))
    p = _live(bag, tmp_path / "o")
    out, err = p.communicate(timeout=180)
    errs = [ln for ln in err.splitlines() if ": error:" in ln]
    assert p.returncode == 2 and len(errs) == 1 and "Traceback" not in err, err
    assert "no usable sample" in errs[0] and "malformed" in errs[0], errs


def test_sigint_to_live_is_one_line_and_130(tmp_path):
    out = tmp_path / "o"
    live = _live(REPO / "bags" / "demo.mcap", out)
    try:
        log = out / "demo_node.log"
        assert wait_until(lambda: log.exists() and "impact 1 complete" in log.read_text(), 120)
        kids = _children(live.pid)
        live.send_signal(signal.SIGINT)
        _o, err = live.communicate(timeout=60)
        assert live.returncode == 130 and "Traceback" not in err, err
        assert sum("interrupted" in ln for ln in err.splitlines()) == 1, err
        assert wait_until(lambda: not any(_alive(k) for k in kids), 20)
        assert not list(out.glob("*.partial"))
    finally:
        if live.poll() is None:
            live.kill()
            live.wait()
