"""Two hosts: the player on one, the node on the other, joined by a network link.

Two Linux network namespaces stand for two machines (each has its own interfaces, loopback
and routes; nothing is shared but the veth pair between them, 10.x addresses). The player
(`brain-motion play`) and the recorder (`brain-motion record`) run in namespace A, the node in
namespace B, so the IMU stream crosses the link one way and the node's outputs the other.
The impacts must come back with exactly the theta_b that `evaluate` gives, every sample
must reach the node, and the veth packet counters must show that the data went over the
link (not through shared memory or loopback). The node runs with a deep input queue and
no load shedding in reach (overload is tests/test_overload.py's subject), so that a
missing sample can only be one the link lost.

Two discovery set-ups, the ones docs/reliability.md gives for a deployment on two machines:
- ``multicast``: ROS 2 Jazzy's default (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, multicast on
  the link): nothing to configure.
- ``static_peers``: no multicast discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and each
  side names the other in ROS_STATIC_PEERS (unicast only, for networks that block multicast).

Needs root (CAP_NET_ADMIN) and iproute2; skipped with the reason otherwise.
"""

import json
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from brain_motion_node.evaluation.evaluate import evaluate
from brain_motion_node.core.pipeline import PipelineConfig
from brain_motion_node.evaluation.report import load_outputs
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

from rosenv import BIN, REPO, fresh_domain, ros_env

IP = shutil.which("ip")


def _ip(*args, check=True):
    return subprocess.run([IP, *args], capture_output=True, text=True, timeout=20, check=check)


def _link_stats(ns: str, dev: str) -> dict:
    out = _ip("-n", ns, "-j", "-s", "link", "show", "dev", dev).stdout
    st = json.loads(out)[0]["stats64"]
    return {"rx": st["rx"]["packets"], "tx": st["tx"]["packets"]}


@pytest.fixture
def two_hosts():
    """Namespaces A and B joined by a veth pair; yields (ns_a, ns_b, ip_a, ip_b, dev_a)."""
    if IP is None:
        pytest.skip("iproute2 ('ip') not installed: cannot build network namespaces")
    if os.geteuid() != 0:
        pytest.skip(f"network namespaces need root (CAP_NET_ADMIN); running as uid {os.geteuid()}")
    tag = f"{os.getpid() % 100000}"
    ns_a, ns_b = f"bm{tag}a", f"bm{tag}b"
    dev_a, dev_b = f"bm{tag}va", f"bm{tag}vb"
    net = 10 + os.getpid() % 240
    ip_a, ip_b = f"10.231.{net}.1", f"10.231.{net}.2"
    r = _ip("netns", "add", ns_a, check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
    try:
        _ip("netns", "add", ns_b)
        _ip("link", "add", dev_a, "type", "veth", "peer", "name", dev_b)
        _ip("link", "set", dev_a, "netns", ns_a)
        _ip("link", "set", dev_b, "netns", ns_b)
        for ns, dev, addr in ((ns_a, dev_a, ip_a), (ns_b, dev_b, ip_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up", "multicast", "on")
        yield ns_a, ns_b, ip_a, ip_b, dev_a
    finally:
        for ns in (ns_a, ns_b):  # deleting a namespace deletes its end of the veth pair
            _ip("netns", "del", ns, check=False)


def _udp_errors(ns: str) -> int:
    """UDP datagrams the namespace's kernel dropped for a full socket receive buffer."""
    lines = subprocess.run([IP, "netns", "exec", ns, "cat", "/proc/net/snmp"], capture_output=True,
                           text=True, timeout=10).stdout.splitlines()
    udp = [ln.split() for ln in lines if ln.startswith("Udp:")]
    if len(udp) < 2 or "RcvbufErrors" not in udp[0]:
        return 0
    return int(udp[1][udp[0].index("RcvbufErrors")])


def _in_ns(ns, cmd, env, **kw):
    # `ip netns exec` keeps the environment and execs the command: the Popen pid is the command
    return subprocess.Popen([IP, "netns", "exec", ns, *cmd], env=env, **kw)


def _read_until(proc, prefix, timeout):
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if line.startswith(prefix):
                return True, seen
        elif proc.poll() is not None:
            break
    return False, seen


@pytest.mark.parametrize("discovery", ["multicast", "static_peers"])
def test_impacts_cross_the_link(tmp_path, two_hosts, discovery):
    ns_a, ns_b, ip_a, ip_b, dev_a = two_hosts
    if discovery == "multicast":
        bag = REPO / "bags" / "demo.mcap"  # 2 kHz, 6 s, three impacts
    else:  # shorter: 1 kHz, 2 s, one impact
        bag = tmp_path / "one_impact.mcap"
        write_stream_bag(bag, StreamSpec(rate_hz=1000.0, duration_s=2.0, seed=4, impacts=[
            ImpactSpec(t0_s=0.8, peak_alpha_rad_s2=5000.0, duration_s=0.010, peak_lin_g=50.0)]))
    env = ros_env(fresh_domain())
    env_a, env_b = dict(env), dict(env)
    if discovery == "multicast":
        for e in (env_a, env_b):
            e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
            e.pop("ROS_STATIC_PEERS", None)
    else:
        env_a.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=ip_b)
        env_b.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=ip_a)
    out = tmp_path / "live.mcap"
    procs = []
    before = _link_stats(ns_a, dev_a)
    udp_before = _udp_errors(ns_b)
    try:
        # load shedding is tests/test_overload.py's subject; here a host busy with other
        # test runs must not shed (or overflow the DDS queue), so that any sample missing
        # is one the link lost: a deep queue and a lag bound far above any stall
        node = _in_ns(ns_b, [str(BIN / "brain_motion_node"), "--ros-args",
                             "-p", f"state_file:={tmp_path / 'node.state.json'}",
                             "-p", "qos_depth:=20000", "-p", "overload_max_lag_s:=30.0"], env_b,
                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(node)
        rec = _in_ns(ns_a, [str(BIN / "brain-motion"), "record", str(out)], env_a,
                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(rec)
        ok, seen = _read_until(rec, "recording:", 40)
        assert ok, f"the recorder in {ns_a} never saw the node's publishers in {ns_b}: {seen}"
        play = subprocess.run([IP, "netns", "exec", ns_a, str(BIN / "brain-motion"), "play",
                               str(bag), "--wait", "30"],
                              env=env_a, capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stderr
        assert "no subscriber" not in play.stderr, play.stderr
        time.sleep(1.0)
        node.send_signal(signal.SIGINT)
        node_out = node.communicate(timeout=30)[0]
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    after = _link_stats(ns_a, dev_a)
    udp_lost = _udp_errors(ns_b) - udp_before
    assert rec.returncode == 0 and node.returncode == 0, node_out[-800:]
    acc = json.loads(node_out.split("accounting: ", 1)[1].splitlines()[0])

    off = evaluate(str(bag), str(tmp_path / "eval"), PipelineConfig(), report=False)
    n = off["bags"][0]["samples_in"]
    live = load_outputs(out)
    ref = load_outputs(tmp_path / "eval" / f"{bag.stem}.mcap")
    missing = np.flatnonzero(~np.isin(ref["stamp_ns"], live["stamp_ns"]))
    assert acc["samples_in"] == n and acc["processed"] == off["bags"][0]["processed"], (
        f"{n - acc['samples_in']} of {n} IMU samples lost on the way to the node "
        f"(UDP receive-buffer drops in {ns_b}: {udp_lost}); missing sample indices "
        f"{missing[:20].tolist()}...{missing[-5:].tolist()}; packets A sent {after['tx'] - before['tx']}, "
        f"A received {after['rx'] - before['rx']}; node said: {node_out[-1500:]}")
    assert len(live["t"]) == len(ref["t"]) == off["bags"][0]["processed"]
    assert np.array_equal(live["stamp_ns"], ref["stamp_ns"])
    assert np.array_equal(live["theta"], ref["theta"])  # bit for bit across the link
    final = {r["impact_id"]: r for r in live["risks"] if r["impact_complete"]}
    want = {i["impact_id"]: i for i in off["impacts"]}
    assert final.keys() == want.keys() and final
    for k, imp in want.items():
        assert final[k]["peak_theta"] == imp["peak_theta_rad"] and final[k]["at_risk"] == imp["at_risk"]
    # the samples went over the veth: A sent at least one packet per IMU sample and got one
    # back per BrainState (UDP; no loopback or shared memory between the namespaces)
    assert after["tx"] - before["tx"] >= n, (before, after)
    assert after["rx"] - before["rx"] >= len(live["t"]), (before, after)
