"""One BLAS thread per process by default (issue 14, round 12): brain-motion sets
``OPENBLAS_NUM_THREADS=1`` before numpy loads unless the user set it (the node, the
lifecycle node, the figure worker and the tests do too)."""

import os
import subprocess
import sys


def _threads_seen(env_value):
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    code = ("import brain_motion_node.cli, os, numpy; "
            "print(os.environ['OPENBLAS_NUM_THREADS'])")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.strip()


def test_cli_sets_one_blas_thread_unless_told_otherwise():
    assert _threads_seen(None) == "1"
    assert _threads_seen("3") == "3"

