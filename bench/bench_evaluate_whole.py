"""evaluate as a user runs it: the whole process, the default report, and its peak memory.

Run (from the repository root)::

    .venv/bin/python bench/bench_evaluate_whole.py            # both tables, ~3 min
    .venv/bin/python bench/bench_evaluate_whole.py --reps 5 --skip-memory

Speed, in one run with interleaved repetitions (best of ``--reps``), for a simulated bag of
50 s at 4 kHz with 10 impacts (``brain_motion_node.evaluation.synth``, written once to a temporary
folder):

- baseline: the rosbags decode-only rate (``AnyReader``, every ``/head/imu`` message
  deserialized, nothing else; timed inside its process around the read loop only, so its
  interpreter start-up and imports are not counted);
- ``brain-motion evaluate BAG -o OUT --no-resume``: the whole process (start-up, imports,
  reading, the pipeline, the output bag, summary, the default report: an overview figure
  and the flagged impacts), wall clock from spawn to exit, and its CPU time
  (``os.wait4``); also with ``--no-report`` and with ``--plot-impacts all``.

``--busy-core``: the same with one competing CPU-bound process (``python -c "while 1: pass"``,
un-niced) running for the whole table and killed after it: whether the ratio holds when
the second core is not free.

Memory: peak resident memory (the process's ``VmHWM``, polled) of
``brain-motion evaluate`` (default report) and of ``brain-motion play --rate 1000 --wait 0``
(no subscriber: it reads and publishes) for simulated 1 kHz bags of 1 and 10 minutes; the
target is 10 min within 1.3x of 1 min. Load average printed beside every row.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))


def load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def make_bag(path: Path, seconds: float, rate: float, n_impacts: int) -> Path:
    """Written by a child process (this one stays small; it spawns the measured ones)."""
    if path.exists():
        return path
    subprocess.run([sys.executable, __file__, "--make-bag", str(path), str(seconds), str(rate),
                    str(n_impacts)], check=True)
    return path


def _make_bag(path: Path, seconds: float, rate: float, n_impacts: int) -> None:
    from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag
    gap = (seconds - 2.0) / max(n_impacts, 1)
    impacts = [ImpactSpec(t0_s=1.5 + gap * i, peak_alpha_rad_s2=1500.0 + 1800.0 * (i % 5),
                          duration_s=0.010, peak_lin_g=20.0 + 10.0 * (i % 4)) for i in range(n_impacts)]
    write_stream_bag(path, StreamSpec(rate_hz=rate, duration_s=seconds, impacts=impacts, seed=5))


_ROSBAGS = r"""
import sys, time
from rosbags.highlevel import AnyReader
from pathlib import Path
t0 = time.perf_counter(); c0 = time.process_time(); n = 0
with AnyReader([Path(sys.argv[1])]) as r:
    conns = [c for c in r.connections if c.topic == "/head/imu"]
    for conn, _t, raw in r.messages(connections=conns):
        r.deserialize(raw, conn.msgtype); n += 1
print(n, time.perf_counter() - t0, time.process_time() - c0)
"""


def _hwm_kb(pid: int) -> int | None:
    """VmHWM of a live process (kB), None once it has exited (or is a zombie)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("State:") and "Z" in line.split()[1]:
                    return None
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except (OSError, ValueError):
        return []


def run(cmd, env=None) -> dict:
    """Spawn and wait: wall s, CPU s (user + sys of it and its children, os.wait4), peak
    RSS MB of the process and of its child processes (evaluate's figure worker), stdout.

    Peak RSS is each process's own ``VmHWM`` (/proc/<pid>/status, polled every 20 ms; the
    high-water mark of its address space after exec), not ``ru_maxrss``: on Linux that also
    counts what the process had before exec, i.e. this (parent) process's size.
    ``rss_children_mb``: the sum over its children of their peaks."""
    t0 = time.perf_counter()
    with open(os.devnull, "w") as dn:
        fo = tempfile.TemporaryFile(mode="w+")
        p = subprocess.Popen(cmd, stdout=fo, stderr=dn, env=env)
        hwm = 0
        kids: dict = {}
        while True:
            h = _hwm_kb(p.pid)
            if h is None:
                break
            hwm = max(hwm, h)
            for c in _children(p.pid):
                hc = _hwm_kb(c)
                if hc is not None:
                    kids[c] = max(kids.get(c, 0), hc)
            time.sleep(0.02)
        _pid, status, ru = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    fo.seek(0)
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mb": hwm / 1024.0,
            "rss_children_mb": sum(kids.values()) / 1024.0, "out": fo.read(), "rc": p.returncode}


def speed(work: Path, reps: int) -> list[dict]:
    bag = make_bag(work / "sim_50s_4khz_10imp.mcap", 50.0, 4000.0, 10)
    n = 200_000
    modes = {"default report": [], "--no-report": ["--no-report"], "--plot-impacts all": ["--plot-impacts", "all"]}
    best = {"rosbags": None, **{k: None for k in modes}}
    loads = []
    for rep in range(reps):
        loads.append(load())
        r = run([sys.executable, "-c", _ROSBAGS, str(bag)])
        cnt, wall, cpu = r["out"].split()
        assert int(cnt) == n, r
        rec = {"wall_s": float(wall), "cpu_s": float(cpu), "rss_mb": r["rss_mb"]}
        if best["rosbags"] is None or rec["wall_s"] < best["rosbags"]["wall_s"]:
            best["rosbags"] = rec
        for k, extra in modes.items():
            out = work / f"out_{rep}_{k.strip('-').replace(' ', '_')}"
            r = run([str(BIN / "brain-motion"), "evaluate", str(bag), "-o", str(out), "--no-resume",
                      "--quiet", *extra])
            assert r["rc"] == 0, r
            if best[k] is None or r["wall_s"] < best[k]["wall_s"]:
                best[k] = r
        loads.append(load())
    rows = []
    b = best["rosbags"]
    rows.append({"what": "rosbags decode-only (read loop only)", "samples_s_wall": n / b["wall_s"],
                 "samples_s_cpu": n / b["cpu_s"], "wall_s": b["wall_s"], "cpu_s": b["cpu_s"]})
    for k in modes:
        r = best[k]
        rows.append({"what": f"brain-motion evaluate, whole process, {k}", "samples_s_wall": n / r["wall_s"],
                     "samples_s_cpu": n / r["cpu_s"], "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
                     "ratio_wall": b["wall_s"] / r["wall_s"], "ratio_cpu": b["cpu_s"] / r["cpu_s"]})
    print(f"\n50 s x 4 kHz, 10 impacts ({n} samples), best of {reps}; load {min(loads):.1f}-{max(loads):.1f}")
    print("| what | samples/s (wall) | samples/s (CPU) | wall s | CPU s | ratio to rosbags (wall / CPU) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r['ratio_wall']:.2f} / {r['ratio_cpu']:.2f}" if "ratio_wall" in r else "1"
        print(f"| {r['what']} | {r['samples_s_wall']:.0f} | {r['samples_s_cpu']:.0f} | {r['wall_s']:.2f} | "
              f"{r['cpu_s']:.2f} | {ratio} |")
    return rows


def memory(work: Path) -> list[dict]:
    rows = []
    from rosenv import fresh_domain, ros_env
    for minutes in (1, 10):
        bag = make_bag(work / f"sim_{minutes}min_1khz.mcap", 60.0 * minutes, 1000.0, 2 * minutes)
        l0 = load()
        r = run([str(BIN / "brain-motion"), "evaluate", str(bag), "-o", str(work / f"mem_{minutes}"),
                  "--no-resume", "--quiet"])
        assert r["rc"] == 0, r
        env = ros_env(fresh_domain())
        q = run([str(BIN / "brain-motion"), "play", str(bag), "--rate", "1000", "--wait", "0"], env=env)
        rows.append({"minutes": minutes, "samples": int(60_000 * minutes), "evaluate_rss_mb": r["rss_mb"],
                     "evaluate_figure_worker_rss_mb": r["rss_children_mb"],
                     "evaluate_wall_s": r["wall_s"], "play_rss_mb": q["rss_mb"], "play_rc": q["rc"],
                     "play_wall_s": q["wall_s"], "load": l0})
    print("\npeak resident memory (VmHWM, polled), 1 kHz bags")
    print("| bag | samples | evaluate peak MB | its figure worker peak MB | evaluate wall s | play peak MB | play wall s | load |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['minutes']} min | {r['samples']} | {r['evaluate_rss_mb']:.0f} | "
              f"{r['evaluate_figure_worker_rss_mb']:.0f} | {r['evaluate_wall_s']:.1f} | "
              f"{r['play_rss_mb']:.0f} | {r['play_wall_s']:.1f} | {r['load']:.1f} |")
    a, b = rows
    both = [r["evaluate_rss_mb"] + r["evaluate_figure_worker_rss_mb"] for r in rows]
    print(f"10 min / 1 min: evaluate {b['evaluate_rss_mb'] / a['evaluate_rss_mb']:.2f}x "
          f"(with its figure worker {both[1] / both[0]:.2f}x), "
          f"play {b['play_rss_mb'] / a['play_rss_mb']:.2f}x (target <= 1.3x)")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--busy-core", action="store_true",
                    help="one competing CPU-bound process during the speed table")
    ap.add_argument("--work", default="", help="folder for the bags (kept: reruns reuse them)")
    ap.add_argument("--json", default=str(REPO / "out" / "bench_evaluate_whole.json"))
    ap.add_argument("--make-bag", nargs=4, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.make_bag:
        p, sec, rate, k = a.make_bag
        _make_bag(Path(p), float(sec), float(rate), int(k))
        return 0
    work = Path(a.work or tempfile.mkdtemp(prefix="bm_bench_eval_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"work dir {work}; load average {Path('/proc/loadavg').read_text().strip()}; "
          f"{os.cpu_count()} CPUs", flush=True)
    res = {"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    if not a.skip_speed:
        hog = None
        if a.busy_core:
            make_bag(work / "sim_50s_4khz_10imp.mcap", 50.0, 4000.0, 10)  # not while it runs
            hog = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
            time.sleep(1.0)
            print(f"busy core: pid {hog.pid} spinning", flush=True)
        try:
            res["speed"] = speed(work, a.reps)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
        res["busy_core"] = bool(a.busy_core)
    if not a.skip_memory:
        res["memory"] = memory(work)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
