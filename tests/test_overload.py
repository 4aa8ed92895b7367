"""Overload (issue 7): a burst far above what the node sustains (20 kHz for 2 s), then
1 kHz for 2 s, over real DDS with three processes (publisher, node, receiver:
``bench/rt_roles.py``). The node keeps running, every sample it took is accounted for, the
drops are counted with a reason (``rejected.overload``) or are the DDS queue's (sent vs
``samples_in``, reported), it is back to no loss once the rate falls, the last state
arrives soon after the last sample, and its memory stays bounded.

No assertion on absolute timing except generous bounds on "not falling behind".
"""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rosenv import BIN, REPO, fresh_domain, ros_env, wait_until  # noqa: E402

ROLES = str(REPO / "bench" / "rt_roles.py")
BURST_HZ, BURST_S = 40000.0, 1.0
CALM_HZ, CALM_S = 1000.0, 2.0


def _rss_mb(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def _text(path):
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def _run(tmp_path, schedule, jitter_ns=0, max_drain_s=60.0):
    """Node + receiver + publisher; returns (node log, publisher, receiver, accounting, RSS)."""
    env = ros_env(fresh_domain())
    env["PYTHONUNBUFFERED"] = "1"
    logs = {k: open(tmp_path / f"{k}.log", "w") for k in ("node", "recv", "pub")}
    procs = {}
    try:
        procs["node"] = subprocess.Popen([str(BIN / "brain_motion_node")], env=env,
                                         stdout=logs["node"], stderr=subprocess.STDOUT)
        procs["recv"] = subprocess.Popen(
            [sys.executable, ROLES, "sink", "--topic", "/brain/state", "--type", "state",
             "--reliable", "--depth", "5000", "--idle", "3", "--diagnostics",
             "--npz", str(tmp_path / "states.npz"), "--out", str(tmp_path / "recv.json")],
            env=env, stdout=logs["recv"], stderr=subprocess.STDOUT)
        assert wait_until(lambda: "ready" in _text(tmp_path / "recv.log"), 30), \
            "receiver never saw the node: " + _text(tmp_path / "node.log")[-500:]
        procs["pub"] = subprocess.Popen(
            [sys.executable, ROLES, "publish", "--schedule", schedule, "--jitter-ns", str(jitter_ns),
             "--out", str(tmp_path / "pub.json")],
            env=env, stdout=logs["pub"], stderr=subprocess.STDOUT)
        assert wait_until(lambda: "start" in _text(tmp_path / "pub.log"), 30), _text(tmp_path / "pub.log")
        rss_before = _rss_mb(procs["node"].pid)
        rss_peak = rss_before
        deadline = None
        timed_out = False
        while procs["recv"].poll() is None:  # ends 3 s after the last state
            rss_peak = max(rss_peak, _rss_mb(procs["node"].pid))
            time.sleep(0.1)
            assert procs["node"].poll() is None, "the node died: " + _text(tmp_path / "node.log")[-2000:]
            if deadline is None and procs["pub"].poll() is not None:
                deadline = time.monotonic() + max_drain_s
            if deadline is not None and time.monotonic() > deadline:
                timed_out = True
                procs["recv"].send_signal(signal.SIGINT)  # still draining: falling behind
                procs["recv"].wait(20)
        assert procs["pub"].wait(30) == 0, _text(tmp_path / "pub.log")
        rss_after = _rss_mb(procs["node"].pid)
        procs["node"].send_signal(signal.SIGINT)
        procs["node"].wait(30)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        for f in logs.values():
            f.close()
    out = _text(tmp_path / "node.log")
    assert procs["node"].returncode == 0, out[-2000:]
    assert "Traceback" not in out, out[-2000:]
    pub = json.loads((tmp_path / "pub.json").read_text())
    recv = json.loads((tmp_path / "recv.json").read_text())
    m = re.search(r"accounting: (\{.*\})", out)
    assert m, out[-2000:]
    recv["drain_timed_out"] = timed_out
    return out, pub, recv, json.loads(m.group(1)), (rss_before, rss_peak, rss_after)


def test_burst_then_calm(tmp_path):
    out, pub, recv, acc, (rss_before, rss_peak, rss_after) = _run(
        tmp_path, f"{BURST_HZ:g}:{BURST_S:g},{CALM_HZ:g}:{CALM_S:g}")
    assert not recv["drain_timed_out"]
    burst, calm = pub["phases"]
    sent = pub["sent"]
    rejected = sum(acc["rejected"].values())
    dds_lost = sent - acc["samples_in"]
    summary = (f"sent {sent} (burst {burst['sent']} in {burst['elapsed_s']:.2f} s, calm {calm['sent']}); "
               f"node samples_in {acc['samples_in']} (DDS dropped {dds_lost} silently), "
               f"processed {acc['processed']}, rejected {acc['rejected']}; states received "
               f"{recv['count']}; RSS {rss_before:.0f} -> peak {rss_peak:.0f} -> {rss_after:.0f} MB")
    print(summary)

    # the accounting holds, and the node took no more than was sent
    assert acc["samples_in"] == acc["processed"] + rejected + acc["pending"], summary
    assert 0 <= dds_lost, summary
    assert set(k for k, v in acc["rejected"].items() if v) <= {"overload"}, summary
    # the burst is meant to be more than the node can do (since the burst take of issue 14
    # the node may keep up with it on a quiet machine: then nothing is shed, and that is
    # checked too); every shed sample is counted and said so in the log
    shed_logged = "overload:" in out
    assert (acc["rejected"]["overload"] > 0) == shed_logged, summary + "\n" + out[-1500:]
    if shed_logged:
        assert out.rindex("overload over:") > out.rindex("overload:"), "still shedding at the end"
    # no state without a processed sample (during the burst the test's own receiver, a
    # Python process on the same 2 cores, may miss states from the reliable writer's
    # bounded history: that is the receiver's overload, not the node's)
    assert recv["count"] <= acc["processed"], summary

    # after the burst: back to no loss. Every sample of the last second of the calm phase
    # came back as a state (neither shed nor dropped by DDS).
    st = np.load(tmp_path / "states.npz")
    stamps, lat = st["stamp_ns"], st["latency_ns"]
    period = int(1e9 / CALM_HZ)
    n_calm = calm["sent"]
    expected = calm["first_stamp_ns"] + period * np.arange(n_calm)
    tail = expected[expected >= calm["last_stamp_ns"] - 1_000_000_000 + period]
    got = np.isin(tail, stamps)
    assert got.all(), f"{(~got).sum()} of the last {len(tail)} calm samples missing; {summary}"
    # overload counter no longer rising in the calm phase's last second (diagnostics)
    diags = [d for d in recv["diagnostics"] if d["wall_ns"] >= calm["last_stamp_ns"] - 1_000_000_000]
    if len(diags) >= 1:
        assert diags[-1]["overload"] == acc["rejected"]["overload"], (diags, acc)
    # the garbage collector's pauses are reported (diagnostics and the last log lines)
    assert recv["diagnostics"] and all(np.isfinite(d["gc_max_pause_ms"]) for d in recv["diagnostics"])
    assert "longest garbage-collector pause" in out

    # not falling behind: the last sample's state arrived within a generous bound
    i_last = int(np.argmax(stamps))
    assert stamps[i_last] == calm["last_stamp_ns"], summary
    assert lat[i_last] < 5e9, f"last state {lat[i_last] * 1e-9:.2f} s after its stamp; {summary}"
    # bounded memory
    assert rss_peak - rss_before < 100 and rss_after - rss_before < 100, summary


def test_jittered_stamps_do_not_fall_behind(tmp_path):
    # regression: the theta-variance cache was keyed on the exact dt in ns, so +-1 us stamp
    # jitter made every sample solve a DARE + Lyapunov equation (1.4-13 ms) and the node fell
    # 16.8 s behind at 1 kHz (docs/realtime.md); dt is now binned (uncertainty.py)
    out, pub, recv, acc, _rss = _run(tmp_path, "4000:2", jitter_ns=1000, max_drain_s=8.0)
    summary = (f"sent {pub['sent']}, samples_in {acc['samples_in']}, processed {acc['processed']}, "
               f"rejected {acc['rejected']}, states {recv['count']}, drain timed out "
               f"{recv['drain_timed_out']}")
    print(summary)
    assert acc["samples_in"] == acc["processed"] + sum(acc["rejected"].values()) + acc["pending"]
    # the rule: drop with a counted reason instead of falling behind without bound
    assert not recv["drain_timed_out"], summary
    assert acc["processed"] == pub["sent"] or acc["rejected"]["overload"] > 0, summary
