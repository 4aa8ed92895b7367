#!/usr/bin/env python3
"""``evaluate`` speed on the storage forms of rosbag2, against the MCAP original.

Run: ``.venv/bin/python bench/bench_storage_formats.py [--reps 3]`` (from the repository
root). ``bags/demo.mcap`` is copied by rosbags' rosbag2 Writer into a sqlite3 bag
(``.db3``) and into an MCAP bag with zstd file compression (``.mcap.zstd``) in a temporary
folder; ``evaluate_bag`` runs on each in one process, interleaved, best of ``--reps``, CPU
time. Prints samples/s and the ratio to the MCAP original (the baseline of the same run).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rosbags.rosbag2 import Writer  # noqa: E402
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from brain_motion_node.io import bags  # noqa: E402
from brain_motion_node.evaluation.evaluate import evaluate_bag  # noqa: E402
from brain_motion_node.core.pipeline import PipelineConfig  # noqa: E402


def rosbags_copy(src: Path, dst: Path, storage, compression=None) -> None:
    ts = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(dst, version=8, storage_plugin=storage)
    if compression is not None:
        w.set_compression(compression, CompressionFormat.ZSTD)
    w.open()
    conns = {}
    for m in bags.read_messages(src):
        c = conns.get(m.topic) or conns.setdefault(
            m.topic, w.add_connection(m.topic, m.schema_name, typestore=ts))
        w.write(c, m.log_time_ns, m.data)
    w.close()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    demo = REPO / "bags" / "demo.mcap"
    n = sum(1 for _ in bags.read_messages(demo, {bags.IMU_TOPIC: bags.IMU_TYPE}))
    with tempfile.TemporaryDirectory(prefix="bm_storage_") as d:
        d = Path(d)
        rosbags_copy(demo, d / "db3", StoragePlugin.SQLITE3)
        rosbags_copy(demo, d / "zstd", StoragePlugin.MCAP, CompressionMode.FILE)
        forms = {"mcap": demo, "db3": d / "db3", "mcap.zstd": d / "zstd"}
        best = dict.fromkeys(forms, float("inf"))
        print(f"load average {os.getloadavg()[0]:.2f} (start), {n} samples")
        for _ in range(a.reps):
            for k, b in forms.items():
                t = time.process_time()
                evaluate_bag(b, d / "out", PipelineConfig())
                best[k] = min(best[k], time.process_time() - t)
        for k in forms:
            print(f"{k:10s}: {n / best[k]:8.0f} samples/s CPU, ratio to mcap "
                  f"{best['mcap'] / best[k]:.2f}")
        print(f"load average {os.getloadavg()[0]:.2f} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
