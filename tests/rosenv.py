"""Helpers for the tests that run real ROS 2 processes over real DDS (Fast DDS, localhost)."""

import os
import signal
import subprocess
import tempfile
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def ros_env(domain_id: int) -> dict:
    """Environment for a test's ROS processes: its own domain, discovery on localhost only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    # the node keeps impact state across restarts under ROS_HOME: one per test
    env["ROS_HOME"] = tempfile.mkdtemp(prefix="bm_ros_home_")
    return env


_next = [0]


def fresh_domain() -> int:
    # distinct per test and per concurrent test run (pid), within 0..101 (Fast DDS port limit ~232)
    _next[0] += 1
    return 1 + (os.getpid() * 7 + _next[0]) % 100


def set_process_domain(domain_id: int) -> None:
    """Make this (test) process's rclpy use the domain (before rclpy.init)."""
    os.environ.update({k: v for k, v in ros_env(domain_id).items()
                       if k.startswith("ROS_")})
    os.environ.pop("ROS_LOCALHOST_ONLY", None)


def start(cmd, env, **kw) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / cmd[0]), *cmd[1:]], env=env, **kw)


def wait_until(pred, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


def spin_until(ex, pred, timeout: float) -> bool:
    """Run the callbacks of ``ex`` (an executor, or a node for rclpy's global executor) until
    ``pred()`` holds or ``timeout`` [s] has passed; returns ``pred()``.

    ``spin_once`` runs at most one callback, so a wait that spins once per ``wait_until``
    step takes one message per step: a backlog of a few hundred states (a slow machine:
    the test process could not keep up while it published) then needs tens of seconds, and
    such a wait failed CI with every state queued in the test's own reader. This spins
    without sleeping between callbacks."""
    if hasattr(ex, "spin_once"):
        once = ex.spin_once
    else:
        import rclpy
        def once(timeout_sec):
            rclpy.spin_once(ex, timeout_sec=timeout_sec)
    deadline = time.monotonic() + timeout
    while not pred():
        left = deadline - time.monotonic()
        if left <= 0:
            return pred()
        once(timeout_sec=min(0.05, left))
    return True


def spin_for(ex, seconds: float) -> None:
    """Run the callbacks of the executor ``ex`` for ``seconds``."""
    spin_until(ex, lambda: False, seconds)


def interrupt_and_drain(node, ex, timeout: float = 15.0, drain: int = 20) -> None:
    """SIGINT the node process, spin the executor ``ex`` until the process has exited, then
    ``drain`` x 50 ms more: what it published last (an open impact's end, the accounting)."""
    node.send_signal(signal.SIGINT)
    spin_until(ex, lambda: node.poll() is not None, timeout)
    spin_for(ex, drain * 0.05)


def reap(node) -> str:
    """The node process's output, killing it first if it still runs (a test that failed)."""
    if node.poll() is None:
        node.send_signal(signal.SIGCONT)  # a stopped process dies only once it runs again
        node.kill()
    return node.communicate()[0]
