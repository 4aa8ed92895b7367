"""Time from SIGINT to exit of ``brain_motion_node`` without subscribers (and, for the
record, from start to its "listening on" line), on its own ROS domain.

Run: ``.venv/bin/python bench/bench_node_stop.py [--runs 3]`` (from the repository root).
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rosenv import BIN, fresh_domain, ros_env  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args(argv)
    for _ in range(a.runs):
        env = ros_env(fresh_domain())
        t0 = time.monotonic()
        p = subprocess.Popen([str(BIN / "brain_motion_node")], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
        try:
            for line in p.stdout:
                if "listening on" in line:
                    break
            t1 = time.monotonic()
            p.send_signal(signal.SIGINT)
            p.communicate(timeout=30)
            t2 = time.monotonic()
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        print(f"start -> listening {t1 - t0:.2f} s, SIGINT -> exit {t2 - t1:.2f} s, exit status {p.returncode}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
