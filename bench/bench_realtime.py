"""Real-time benchmark of brain_motion_node over real DDS (issue 4), and the 4 kHz soak.

Run (from the repository root)::

    .venv/bin/python bench/bench_realtime.py                    # 1, 4, 8 kHz, 10 s each
    .venv/bin/python bench/bench_realtime.py --rates 4000 --duration 30
    .venv/bin/python bench/bench_realtime.py --soak 600         # node at 4 kHz for 10 min

Every measurement is three separate processes on one fresh ROS domain (localhost only):
a publisher (``bench/rt_roles.py publish``: sensor_msgs/Imu, preserialized, FIFO bursts
every 1 ms, ``header.stamp`` = the sample's wall-clock time), the process under test, and,
where the process under test publishes, a receiver (``rt_roles.py sink``, reliable). For
each rate, in the same run and one after the other:

``null``   publisher -> do-nothing rclpy subscriber (raw, EventsExecutor): the baseline
``null_ws``  the same subscriber receiving with one rcl wait set per burst (take until
           empty), brain_motion_node's receive loop doing nothing: a second baseline
``relay``  publisher -> relay (raw in, the same bytes out, brain_motion_node's QoS) -> receiver
``node``   publisher -> brain_motion_node -> receiver on /brain/state
``node_nostate``  publisher -> brain_motion_node with ``publish_state:=false`` (no receiver):
           separates the cost of publishing /brain/state from the rest of the node
``node_batch``  publisher -> brain_motion_node with ``publish_state:=false state_batch:=true``
           -> receiver on /brain/state_batch (every state, one message per burst; the
           receiver counts and times each state inside)
``node_batch_ws``  node_batch with a receiver that takes with one rcl wait set per burst
           (as ``null_ws`` and ``bench_latency_parts.py``'s receivers do) instead of the
           EventsExecutor: how much of a p99 is the receiver's own (round 14)
``node_both``  the same with the per-sample /brain/state too (receiver on the batch)
``floor``  publisher -> ``rt_roles.py sink --waitset --batch-to``: the node's receive loop and
           one BrainStateBatch per burst (the node's QoS, profile and encoder) without the
           pipeline -> receiver: the part of the node's cost no pipeline change can remove

Reported per rate and configuration: sent, received by the process under test (the node:
its accounting, ``samples_in`` / ``processed`` / ``rejected``), messages at the receiver,
loss %, p50/p99 latency (receive wall time - stamp: the sample's age when its output
arrived; includes up to one 1 ms FIFO tick), CPU per message of the process under test
(``/proc/<pid>/stat`` utime+stime from the first sample sent to the end of the drain,
divided by the messages it received) and its ratio to the do-nothing subscriber, and its
resident memory (``VmRSS``) at the start and the end. The machine has 2 cores and others
may be using them: compare the ratios, and look at the load average printed beside them,
at the share of the CPU time the machine wanted during the stream that the hypervisor gave
to something else (``steal %``, ``/proc/stat``: runnable, and not running), and at the machine's own
wake-up tail (``bench/wakeup_probe.py``, 1 s just before each measurement: p99 of a
cross-process wake-up, and of a timer wake-up in brackets).

Results: a table on stdout, ``--json`` (default ``out/bench_realtime.json``) and
``out/figures/realtime_rates.png`` (``--rates-figure``); the soak writes
``out/figures/realtime_rss.png`` (``--figure``: RSS, loss and latency per 10 s, load). The
committed figures in ``docs/figures/`` are written only when a path there is given (two
development runs had overwritten them with the old defaults).
``--subscriber-profile XML`` gives the receiver of the node's output its own Fast DDS
profile (round 9: the 333 ms stalls are that receiver's shared-memory port waits).
``--jitter-ns J`` jitters the stamps (+-J ns, seeded); ``--profile`` runs py-spy on the
process under test; ``--replot FILE.json`` redraws the figures. docs/realtime.md has the
results and what they mean.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ROLES = str(REPO / "bench" / "rt_roles.py")
CLK_TCK = os.sysconf("SC_CLK_TCK")

sys.path.insert(0, str(REPO / "tests"))
from rosenv import ros_env as _tests_ros_env  # noqa: E402

sys.path.insert(0, str(REPO / "bench"))
from wakeup_probe import host_cpu_ticks, probe as wakeup_probe, steal_pct, wait_for_quiet  # noqa: E402


def ros_env(domain_id: int) -> dict:
    """The tests' environment (a domain of our own, localhost discovery, own ROS_HOME),
    with unbuffered output so that the roles' logs arrive as they happen."""
    env = _tests_ros_env(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    return env


_next = [0]


def fresh_domain() -> int:
    _next[0] += 1
    return 1 + (os.getpid() * 11 + 3 * _next[0]) % 100


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process, s (None once it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_threads_cpu_s(pid: int) -> dict | None:
    """utime + stime per thread name (``/proc/<pid>/task/*/comm``), s: where a process's CPU
    goes between the Python thread and the DDS threads (None once it is gone)."""
    out: dict = {}
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                name = (task / "comm").read_text().strip()
                text = (task / "stat").read_text()
            except OSError:
                continue
            fields = text[text.rindex(")") + 2:].split()
            name = re.sub(r"\d+$", "", name) or name  # "dds.shm.1234" and the like, one row
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    except OSError:
        return None
    return out


def proc_rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def loadavg() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


class Monitor:
    """Polls CPU time and RSS of one process (``sample``), keeping the last live values."""

    def __init__(self, pid: int):
        self.pid = pid
        self.series = []  # (monotonic, cpu_s, rss_mb)
        self.last = None
        self.threads_first = None  # per-thread CPU, s, at the first and the last sample
        self.threads_last = None

    def sample(self):
        c, r = proc_cpu_s(self.pid), proc_rss_mb(self.pid)
        th = proc_threads_cpu_s(self.pid)
        if c is not None and r is not None:
            if th:
                self.threads_last = th
                if self.threads_first is None:
                    self.threads_first = th
            self.last = (time.monotonic(), c, r)
            self.series.append(self.last)
        return self.last


def _start(args, env, log_path):
    f = open(log_path, "w")
    return subprocess.Popen(args, env=env, stdout=f, stderr=subprocess.STDOUT, text=True), f


def _wait_line(path: Path, pattern: str, timeout: float, proc=None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if pattern in path.read_text():
                return True
        except OSError:
            pass
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _stop(p: subprocess.Popen, timeout: float = 20.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def kind_parts(kind: str) -> tuple[str, float, float]:
    """``node_batch@4~1`` -> ("node_batch", 4.0, 1.0): the base kind, its
    ``state_batch_period_s`` (after @) and its ``receive_period_s`` (after ~), in ms. A
    trailing ``+old`` runs the node from the source tree named by ``BENCH_OLD_TREE`` (an
    A/B against another commit, interleaved in one run: ``git worktree add`` and
    ``python setup.py build_ext --inplace`` there)."""
    m = re.fullmatch(r"([a-z_]+)(?:@([0-9.]+))?(?:~([0-9.]+))?(?:\+old)?", kind)
    if m is None:
        raise ValueError(f"unknown kind {kind!r}")
    return m[1], float(m[2] or 0), float(m[3] or 0)


def run_one(kind: str, schedule: str, work: Path, monitor_period: float = 0.25,
            node_args=(), rss_out: list | None = None, profile: bool = False,
            jitter_ns: int = 0, subscriber_profile: str = "", settle_s: float = 1.0,
            quiet_steal_pct: float = 0.0, quiet_wait_s: float = 0.0) -> dict:
    """One measurement: kind in null / relay / node / node_nostate (the node with
    ``publish_state:=false``, no receiver) / node_batch (the batch topic only) /
    node_batch@MS (the same with ``state_batch_period_s`` MS milliseconds); schedule as
    for rt_roles publish; ``settle_s``: the publisher's wait between its first matched
    subscriber and the stream (rt_roles publish --settle). ``subscriber_profile``: a Fast
    DDS XML profile for the receiver of
    the node's output only (FASTRTPS_DEFAULT_PROFILES_FILE; default: Fast DDS' own).
    ``quiet_steal_pct`` > 0: first wait (at most ``quiet_wait_s``) until the hypervisor
    steals less than that share of a wake-up probe's CPU time (``wakeup_probe.wait_for_quiet``)."""
    quiet = wait_for_quiet(quiet_steal_pct, quiet_wait_s) if quiet_steal_pct > 0 else None
    wake = wakeup_probe(1.0)  # the machine's own wake-up tail, just before (round 14)
    d = fresh_domain()
    env = ros_env(d)
    recv_env = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=subscriber_profile) \
        if subscriber_profile else env
    tag = f"{kind}_{schedule.replace(':', '-').replace(',', '_')}"
    py = sys.executable
    procs = []
    files = []
    try:
        recv = None
        if kind in ("null", "null_ws"):
            dut, f = _start([py, ROLES, "sink", "--idle", "2", "--out", str(work / f"{tag}_dut.json"),
                             "--npz", str(work / f"{tag}_dut.npz")]
                            + (["--waitset"] if kind == "null_ws" else []), env, work / f"{tag}_dut.log")
            files.append(f)
        elif kind == "relay":
            dut, f = _start([py, ROLES, "sink", "--relay-to", "/relay/imu"], env, work / f"{tag}_dut.log")
            files.append(f)
            recv, f = _start([py, ROLES, "sink", "--topic", "/relay/imu", "--reliable", "--idle", "2",
                              "--out", str(work / f"{tag}_recv.json")],
                             recv_env, work / f"{tag}_recv.log")
            files.append(f)
        elif kind == "floor":
            # brain_motion_node's receive loop and batch publish without its pipeline, on the
            # node's Fast DDS profile: what no change to the pipeline can go below
            fenv = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(REPO / "config" / "fastdds_brain_motion.xml"))
            dut, f = _start([py, ROLES, "sink", "--waitset", "--batch-to", "/brain/state_batch"], fenv,
                            work / f"{tag}_dut.log")
            files.append(f)
            recv, f = _start([py, ROLES, "sink", "--topic", "/brain/state_batch", "--type", "batch",
                              "--reliable", "--idle", "2", "--npz", str(work / f"{tag}_recv.npz"),
                              "--out", str(work / f"{tag}_recv.json")],
                             recv_env, work / f"{tag}_recv.log")
            files.append(f)
        elif kind_parts(kind)[0] == "node_nostate":
            rx_ms = kind_parts(kind)[2]
            dut, f = _start([str(BIN / "brain_motion_node"), "--ros-args", "-p", "publish_state:=false",
                             *(["-p", f"receive_period_s:={rx_ms * 1e-3}"] if rx_ms else []),
                             *node_args], env, work / f"{tag}_dut.log")
            files.append(f)
        else:
            base_kind, hold_ms, rx_ms = kind_parts(kind)
            extra = {"node_batch": ["-p", "publish_state:=false", "-p", "state_batch:=true"],
                     "node_batch_ws": ["-p", "publish_state:=false", "-p", "state_batch:=true"],
                     "node_both": ["-p", "state_batch:=true"]}.get(base_kind, [])
            if hold_ms:
                extra += ["-p", f"state_batch_period_s:={hold_ms * 1e-3}"]
            if rx_ms:
                extra += ["-p", f"receive_period_s:={rx_ms * 1e-3}"]
            batch = bool(extra)
            dut_env = env
            if kind.endswith("+old"):
                dut_env = dict(env, PYTHONPATH=os.environ["BENCH_OLD_TREE"])
            dut, f = _start([str(BIN / "brain_motion_node"), "--ros-args", *extra, *node_args],
                            dut_env, work / f"{tag}_dut.log")
            files.append(f)
            recv, f = _start([py, ROLES, "sink", "--topic", "/brain/state_batch" if batch else "/brain/state",
                              "--type", "batch" if batch else "state",
                              "--reliable", "--idle", "2", "--diagnostics", "--npz", str(work / f"{tag}_recv.npz"),
                              "--out", str(work / f"{tag}_recv.json")]
                             + (["--waitset"] if base_kind == "node_batch_ws" else []),
                             recv_env, work / f"{tag}_recv.log")
            files.append(f)
        procs = [p for p in (dut, recv) if p is not None]
        if recv is not None and not _wait_line(work / f"{tag}_recv.log", "ready", 30, recv):
            raise RuntimeError(f"{tag}: the receiver found no publisher")
        pub, f = _start([py, ROLES, "publish", "--schedule", schedule, "--jitter-ns", str(jitter_ns),
                         "--settle", str(settle_s), "--out", str(work / f"{tag}_pub.json")], env,
                        work / f"{tag}_pub.log")
        files.append(f)
        procs.append(pub)
        mon = Monitor(dut.pid)
        if not _wait_line(work / f"{tag}_pub.log", "start", 40, pub):
            raise RuntimeError(f"{tag}: publisher did not start: {(work / f'{tag}_pub.log').read_text()}")
        start = mon.sample()
        load0 = loadavg()
        ticks0 = host_cpu_ticks()
        steal_t0 = time.monotonic()
        if profile:  # py-spy (pip install py-spy) on the process under test: collapsed stacks
            dur = sum(float(x.split(":")[1]) for x in schedule.split(","))
            spy = subprocess.Popen([str(BIN / "py-spy"), "record", "--pid", str(dut.pid), "--nonblocking",
                                    "--duration", str(int(dur)), "--rate", "100", "--format", "raw",
                                    "-o", str(work / f"{tag}_pyspy.txt")],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(spy)
        sink_proc = recv if recv is not None else dut if kind.startswith("null") else pub
        while sink_proc.poll() is None:
            time.sleep(monitor_period)
            s = mon.sample()
            if rss_out is not None and s is not None:
                rss_out.append((s[0] - start[0], s[2], loadavg()))
            if pub.poll() is not None and time.monotonic() - start[0] > 3600:
                break
        if kind_parts(kind)[0] == "node_nostate":
            time.sleep(2.0)  # the same 2 s drain as the receivers' idle time
        end = mon.last if kind.startswith("null") else mon.sample()
        ticks1 = host_cpu_ticks()
        steal_t1 = time.monotonic()
        pub.wait(30)
        load1 = loadavg()
        for p in procs:
            if profile and p is procs[-1]:
                p.wait(60)
            _stop(p)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in files:
            f.close()
    pubr = json.loads((work / f"{tag}_pub.json").read_text())
    res = {"kind": kind, "schedule": schedule, "sent": pubr["sent"], "phases": pubr["phases"],
           "publisher_cpu_us_per_msg": pubr["cpu_s"] / max(pubr["sent"], 1) * 1e6,
           "cpu_s": end[1] - start[1], "wall_s": end[0] - start[0],
           "rss_start_mb": start[2], "rss_end_mb": end[2],
           "rss_max_mb": max(s[2] for s in mon.series), "load_start": load0, "load_end": load1,
           "subscriber_profile": subscriber_profile, "wakeup_probe": wake, "quiet_wait": quiet,
           "steal_pct": steal_pct(ticks0, ticks1),
           # the same in milliseconds stolen per second, both CPUs together: not relative to
           # what the process under test wanted (a light load shows a larger share)
           "steal_ms_per_s": (ticks1[0] - ticks0[0]) / CLK_TCK * 1e3 / max(steal_t1 - steal_t0, 1e-9)}
    if kind.startswith("null"):
        r = json.loads((work / f"{tag}_dut.json").read_text())
        res["received_dut"] = r["count"]
        res["received_out"] = r["count"]
    else:
        r = {}
        if recv is not None:
            r = json.loads((work / f"{tag}_recv.json").read_text())
            res["received_out"] = r["count"]
            res["diagnostics"] = r.get("diagnostics", [])
        log = (work / f"{tag}_dut.log").read_text()
        if kind.startswith("node"):
            m = re.search(r"accounting: (\{.*\})", log)
            acc = json.loads(m.group(1)) if m else None
            res["accounting"] = acc
            res["received_dut"] = acc["samples_in"] if acc else None
            res["overload_log"] = [l for l in log.splitlines() if "overload:" in l or "overload over:" in l]
            if recv is None:  # no receiver: what the node processed is its output
                res["received_out"] = acc["processed"] if acc else 0
        else:
            res["received_dut"] = None  # the relay does not count; its output is checked
    for k in ("lat_p50_ms", "lat_p99_ms", "lat_p99_steady_ms", "lat_max_ms", "max_receive_gap_ms"):
        res[k] = r.get(k)
    # the latencies on CLOCK_MONOTONIC (round 14): the wall clock of this machine was seen
    # slewing by 50 ms per second, which the wall-clock latencies above carry in full
    res["wall_clock_drift_ms"] = r.get("wall_clock_drift_ms")
    npz = work / (f"{tag}_dut.npz" if kind.startswith("null") else f"{tag}_recv.npz")
    if npz.is_file() and pubr.get("clock_origin"):
        mono = mono_latencies(npz, pubr["clock_origin"])
        if mono:
            for k in ("lat_p50_ms", "lat_p99_ms", "lat_p99_steady_ms", "lat_max_ms"):
                res[k.replace("lat_", "lat_wall_")] = res[k]
                res[k] = mono[k]
            res["latency_clock"] = "monotonic"
    res["loss_pct"] = 100.0 * (1 - res["received_out"] / max(res["sent"], 1))
    n_dut = res["received_dut"] if res["received_dut"] is not None else res["received_out"]
    res["cpu_us_per_msg"] = res["cpu_s"] / max(n_dut, 1) * 1e6
    if mon.threads_first and mon.threads_last:  # exited threads drop out: a lower bound each
        res["threads_us_per_msg"] = {
            k: (v - mon.threads_first.get(k, 0.0)) / max(n_dut, 1) * 1e6
            for k, v in sorted(mon.threads_last.items(), key=lambda kv: -kv[1])
            if v - mon.threads_first.get(k, 0.0) > 0}
    return res


def mono_latencies(npz_path: Path, origin: dict, steady_after_s: float = 3.0) -> dict:
    """p50 / p99 / max latency [ms] of a receiver's samples on CLOCK_MONOTONIC: a sample
    stamped ``s`` was due at ``origin["mono_ns"] + s - origin["wall_ns"]`` (the publisher's
    stamps are its origin plus i / rate) and arrived at its ``recv_mono_ns``. Immune to the
    wall clock being slewed or stepped during the run; ``{}`` without the receive times."""
    import numpy as np
    d = np.load(npz_path)
    if "recv_mono_ns" not in d.files or d["recv_mono_ns"].size != d["stamp_ns"].size or not d["stamp_ns"].size:
        return {}
    st = d["stamp_ns"]
    lat = (d["recv_mono_ns"] - (origin["mono_ns"] + (st - origin["wall_ns"]))) * 1e-6
    steady = lat[st >= st.min() + int(steady_after_s * 1e9)]
    return {"lat_p50_ms": float(np.percentile(lat, 50)), "lat_p99_ms": float(np.percentile(lat, 99)),
            "lat_max_ms": float(lat.max()),
            "lat_p99_steady_ms": float(np.percentile(steady, 99)) if steady.size else None}


def _fmt(x, f="{:.1f}"):
    return "-" if x is None else f.format(x)


def _baselines(results: list[dict]) -> tuple[dict, dict]:
    """CPU us/msg of null and null_ws per (round, schedule): a ratio is taken against the
    baseline of its own round (``--repeat``)."""
    base, base_ws = {}, {}
    for r in results:
        key = (r.get("round", 0), r["schedule"])
        if r["kind"] == "null":
            base[key] = r["cpu_us_per_msg"]
        elif r["kind"] == "null_ws":
            base_ws[key] = r["cpu_us_per_msg"]
    return base, base_ws


STALL_MS = 50.0  # a delivery gap this long at 4-8 kHz is a stall (docs/realtime.md, round 6)


def summary(results: list[dict]) -> str:
    """Over the rounds of ``--repeat``: per rate and kind, the median and range of the CPU
    per message and of its ratio to the same round's do-nothing subscriber, the p99
    latency's median and range, in how many rounds p99 was below 2 ms, and how many
    rounds had a stall (a delivery gap of STALL_MS or more)."""
    import statistics as st
    base, _ = _baselines(results)
    rows = ["| rate Hz | process | rounds | CPU us/msg median (range) | ratio to null median (range) | "
            "p99 ms median (range) | rounds p99 < 2 ms | p99 after 3 s, ms, median (range) | "
            "rounds p99 after 3 s < 2 ms | rounds with a stall | load | steal % median (range) | "
            "wake-up p99 us median (range) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict = {}
    for r in results:
        groups.setdefault((r["phases"][0]["rate_hz"], r["kind"]), []).append(r)
    for (rate, kind), rs in groups.items():
        cpu = [r["cpu_us_per_msg"] for r in rs]
        ratios = [r["cpu_us_per_msg"] / base[(r.get("round", 0), r["schedule"])] for r in rs
                  if base.get((r.get("round", 0), r["schedule"]))]
        p99 = [r["lat_p99_ms"] for r in rs if r.get("lat_p99_ms") is not None]
        steady = [r["lat_p99_steady_ms"] for r in rs if r.get("lat_p99_steady_ms") is not None]
        gaps = [r.get("max_receive_gap_ms") for r in rs if r.get("max_receive_gap_ms") is not None]
        loads = [x for r in rs for x in (r["load_start"], r["load_end"])]
        steal = [r["steal_pct"] for r in rs if r.get("steal_pct") is not None]
        wakes = [r["wakeup_probe"]["p99_us"] for r in rs
                 if (r.get("wakeup_probe") or {}).get("p99_us") is not None]

        def rng(v, f="{:.1f}"):
            return f"{f.format(st.median(v))} ({f.format(min(v))}-{f.format(max(v))})" if v else "-"
        rows.append(f"| {rate:.0f} | {kind} | {len(rs)} | {rng(cpu)} | {rng(ratios, '{:.2f}')} | "
                    f"{rng(p99, '{:.2f}')} | {sum(x < 2.0 for x in p99) if p99 else '-'} of {len(p99)} | "
                    f"{rng(steady, '{:.2f}')} | {sum(x < 2.0 for x in steady) if steady else '-'} of {len(steady)} | "
                    f"{sum(g >= STALL_MS for g in gaps) if gaps else '-'} of {len(gaps)} | "
                    f"{min(loads):.1f}-{max(loads):.1f} | {rng(steal)} | {rng(wakes, '{:.0f}')} |")
    return "\n".join(rows)


def table(results: list[dict]) -> str:
    rows = ["| rate Hz | process | sent | in (node acct.) | out received | received Hz | loss % | p50 ms | "
            "p99 ms | longest gap ms | CPU us/msg | ratio to null | ratio to null_ws | main thread us/msg | RSS start/end MB | load | steal % | wake-up p99 us (timer) | wall clock drift ms |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base, base_ws = _baselines(results)
    for r in results:
        rate = r["phases"][0]["rate_hz"]
        key = (r.get("round", 0), r["schedule"])
        b = base.get(key)
        ratio = r["cpu_us_per_msg"] / b if b else None
        bw = base_ws.get(key)
        ratio_ws = r["cpu_us_per_msg"] / bw if bw else None
        th = r.get("threads_us_per_msg") or {}
        main = max(th.values()) if th else None  # the Python thread: the largest by far
        acc = r.get("accounting")
        din = "-" if r["received_dut"] is None else str(r["received_dut"])
        if acc:
            rej = {k: v for k, v in acc["rejected"].items() if v}
            din += f" ({acc['processed']} proc." + (f", rej. {rej}" if rej else "") + ")"
        dur = sum(p["duration_s"] for p in r["phases"])
        rows.append(f"| {rate:.0f} | {r['kind']} | {r['sent']} | {din} | {r['received_out']} | "
                    f"{r['received_out'] / dur:.0f} | "
                    f"{r['loss_pct']:.2f} | {_fmt(r['lat_p50_ms'], '{:.2f}')} | {_fmt(r['lat_p99_ms'], '{:.2f}')} | "
                    f"{_fmt(r.get('max_receive_gap_ms'))} | {r['cpu_us_per_msg']:.1f} | {_fmt(ratio, '{:.2f}')} | {_fmt(ratio_ws, '{:.2f}')} | "
                    f"{_fmt(main)} | {r['rss_start_mb']:.0f} / {r['rss_end_mb']:.0f} | "
                    f"{r['load_start']:.1f}-{r['load_end']:.1f} | {_fmt(r.get('steal_pct'), '{:.1f}')} | {_wake(r)} | "
                    f"{_fmt(r.get('wall_clock_drift_ms'), '{:.2f}')} |")
    return "\n".join(rows)


def _wake(r: dict) -> str:
    w = r.get("wakeup_probe") or {}
    if w.get("p99_us") is None:
        return "-"
    return f"{w['p99_us']:.0f} ({w['timer_late_p99_us']:.0f})"


def soak_windows(npz_path: Path, phase: dict, window_s: float = 10.0) -> list[dict]:
    """Per window of stamps: samples sent, states received, p50/p99 latency (ms)."""
    import numpy as np
    d = np.load(npz_path)
    stamps, lat = d["stamp_ns"], d["latency_ns"] * 1e-6
    t0 = phase["first_stamp_ns"]
    rate = phase["rate_hz"]
    n = int(np.ceil(phase["duration_s"] / window_s))
    k = ((stamps - t0) * 1e-9 // window_s).astype(int)
    out = []
    for w in range(n):
        m = k == w
        sent = int(min(rate * window_s, phase["sent"] - w * rate * window_s))
        out.append({"t_s": w * window_s, "sent": sent, "received": int(m.sum()),
                    "p50_ms": float(np.percentile(lat[m], 50)) if m.any() else None,
                    "p99_ms": float(np.percentile(lat[m], 99)) if m.any() else None})
    return out


def plot_soak(res: dict, path: Path, load: list | None = None) -> None:
    """RSS of the node over the soak, and per 10 s window the loss and p99 latency."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    series, wins = res["rss_series"], res.get("windows") or []
    acc = res.get("accounting") or {}
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.6), sharex=True)
    ax = axes[0]
    t = [s[0] for s in series]
    r = [s[1] for s in series]
    ax.plot(t, r, lw=1.2, color="C0", label="node VmRSS")
    ax.set_ylabel("node VmRSS, MB")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_ylim(max(0.0, min(r) - 20), max(r) + 20)
    ax.grid(alpha=0.3)
    rate = res["phases"][0]["rate_hz"]
    ax.set_title(f"brain_motion_node, {rate / 1000:g} kHz for {res['phases'][0]['duration_s']:g} s: "
                 f"RSS {res['rss_start_mb']:.0f} -> {res['rss_end_mb']:.0f} MB (max {res['rss_max_mb']:.0f}); "
                 f"{res['sent']} sent, {res['received_out']} states, "
                 f"shed {(acc.get('rejected') or {}).get('overload', 0)}", fontsize=8.5)
    ax = axes[1]
    if wins:
        tw = [w["t_s"] + 5 for w in wins]
        loss = [100.0 * (1 - w["received"] / w["sent"]) if w["sent"] else 0 for w in wins]
        ax.bar(tw, loss, width=8, color="C3", alpha=0.6, label="loss per 10 s, %")
        ax.set_ylabel("loss, %", color="C3")
        ax2 = ax.twinx()
        ax2.plot(tw, [w["p99_ms"] for w in wins], "o-", ms=2.5, color="C2", label="p99 latency")
        ax2.plot(tw, [w["p50_ms"] for w in wins], "-", color="C1", label="p50 latency")
        ax2.set_yscale("log")
        ax2.set_ylabel("latency per 10 s, ms")
        ax2.legend(loc="upper right", fontsize=8)
    ax.legend(loc="upper left", fontsize=8)
    if load:
        ax3 = axes[0].twinx()
        ax3.plot([x[0] for x in load], [x[1] for x in load], "k:", lw=1,
                 label="machine load average (1 min)")
        ax3.legend(loc="upper right", fontsize=8)
        ax3.set_ylabel("load average (1 min, 2 CPUs)", fontsize=8)
        ax3.set_ylim(0, max(x[1] for x in load) * 1.3)
    ax.set_xlabel("time since the first sample, s")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _labels(kinds) -> dict:
    label = {"null": "do-nothing subscriber", "null_ws": "do-nothing subscriber, wait set",
             "relay": "relay (raw in -> raw out)",
             "node": "brain_motion_node", "node_nostate": "node, publish_state:=false",
             "node_batch": "node, batch only", "node_batch_ws": "node, batch only, receiver on a wait set",
             "node_both": "node, per-sample + batch",
             "floor": "node's loop + batch publish, no pipeline"}
    out = {}
    for k in kinds:
        base, hold_ms, rx_ms = kind_parts(k)
        out[k] = label[base] + (f", held {hold_ms:g} ms" if hold_ms else "") \
            + (f", wake {rx_ms:g} ms" if rx_ms else "") \
            + (" (BENCH_OLD_TREE)" if k.endswith("+old") else "")
    return out


_ORDER = ("null", "null_ws", "relay", "floor", "node", "node_nostate", "node_batch", "node_batch_ws", "node_both")


def plot_repeats(results: list[dict], path: Path) -> None:
    """``--repeat``: per rate and kind, the CPU ratio to its round's do-nothing subscriber
    and the p99 latency, as the median over the rounds with the min-max range, beside the
    issue's targets (1.5x, 2 ms)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    base, _ = _baselines(results)
    kinds = sorted({r["kind"] for r in results},
                   key=lambda k: (_ORDER.index(kind_parts(k)[0]), *kind_parts(k)[1:], k.endswith("+old")))
    rates = sorted({r["phases"][0]["rate_hz"] for r in results})
    label = _labels(kinds)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    w = 0.8 / max(len(kinds), 1)
    for j, k in enumerate(kinds):
        for i, rate in enumerate(rates):
            rs = [r for r in results if r["kind"] == k and r["phases"][0]["rate_hz"] == rate]
            ratio = [r["cpu_us_per_msg"] / base[(r.get("round", 0), r["schedule"])] for r in rs
                     if base.get((r.get("round", 0), r["schedule"]))]
            p99 = [r["lat_p99_ms"] for r in rs if r.get("lat_p99_ms") is not None]
            x = i + (j - (len(kinds) - 1) / 2) * w
            # the baseline's ratio is 1 by definition: only its latency is drawn
            for ax, v in ((axes[0], [] if k == "null" else ratio), (axes[1], p99)):
                if v:
                    m = float(np.median(v))
                    ax.bar(x, m, w, color=f"C{j}", label=label[k])
                    ax.errorbar(x, m, yerr=[[m - min(v)], [max(v) - m]], color="k", lw=1, capsize=2)
                    ax.plot([x] * len(v), v, ".", color="k", ms=3)
            steady = [r["lat_p99_steady_ms"] for r in rs if r.get("lat_p99_steady_ms") is not None]
            if steady:  # the same rounds without their first 3 s (start-up stalls)
                axes[1].plot([x] * len(steady), steady, "x", color="w", mec="k", ms=5,
                             label="p99 after the first 3 s (each round)")
    axes[0].axhline(1.5, color="r", ls="--", lw=1, label="target 1.5x")
    axes[1].axhline(2.0, color="r", ls="--", lw=1, label="target 2 ms")
    axes[1].set_yscale("log")
    axes[0].set_ylabel("CPU per sample / do-nothing subscriber's (same round)")
    axes[1].set_ylabel("p99 latency, sample stamp to its state, ms")
    for ax in axes:
        ax.set_xticks(range(len(rates)), [f"{x / 1000:g} kHz" for x in rates])
        ax.grid(alpha=0.3, axis="y")
    legend: dict = {}  # one entry per label, from both panels (the baseline is only in one)
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(lab, h)
    fig.legend(list(legend.values()), list(legend), fontsize=8, loc="lower center", ncol=3)
    loads = [r["load_start"] for r in results] + [r["load_end"] for r in results]
    rounds = len({r.get("round", 0) for r in results})
    lost = sum(r["loss_pct"] > 0 for r in results)
    fig.suptitle(f"brain_motion node over DDS: median of {rounds} interleaved rounds (bars), each "
                 f"round (dots), range (whiskers); {lost or 'no'} run(s) with loss; load "
                 f"{min(loads):.1f}-{max(loads):.1f} on 2 CPUs", fontsize=9)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_rates(results: list[dict], path: Path) -> None:
    """Per rate: CPU per message of each process under test, and the loss."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kinds = sorted({r["kind"] for r in results},
                   key=lambda k: (_ORDER.index(kind_parts(k)[0]), *kind_parts(k)[1:], k.endswith("+old")))
    rates = sorted({r["phases"][0]["rate_hz"] for r in results})
    label = _labels(kinds)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    w = 0.8 / len(kinds)
    for j, k in enumerate(kinds):
        by = {r["phases"][0]["rate_hz"]: r for r in results if r["kind"] == k}
        xs = [i + (j - (len(kinds) - 1) / 2) * w for i, _ in enumerate(rates)]
        axes[0].bar(xs, [by[x]["cpu_us_per_msg"] if x in by else 0 for x in rates], w, label=label[k])
        axes[1].bar(xs, [by[x]["loss_pct"] if x in by else 0 for x in rates], w, label=label[k])
    for ax in axes:
        ax.set_xticks(range(len(rates)), [f"{x / 1000:g} kHz" for x in rates])
        ax.grid(alpha=0.3, axis="y")
    budget = [1e6 / x for x in rates]
    axes[0].plot(range(len(rates)), budget, "k_", ms=30, mew=2, label="1 core's budget per sample")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("CPU per message, us (process under test)")
    axes[1].set_ylabel("loss, % of sent (at the last receiver)")
    if not any(r["loss_pct"] for r in results):
        # an all-zero panel would show an axis around 0 and nothing else
        axes[1].set_ylim(0.0, 1.0)
        axes[1].text(0.5, 0.5, "no sample lost in any run", transform=axes[1].transAxes,
                     ha="center", va="center", fontsize=10)
    # the legend below the bars: inside the axes it covered the budget marks
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=3)
    loads = [r["load_start"] for r in results] + [r["load_end"] for r in results]
    fig.suptitle(f"brain_motion real time over DDS, 10 s per bar, one run; machine load average "
                 f"{min(loads):.1f}-{max(loads):.1f} on 2 CPUs", fontsize=9)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def soak_text(r: dict) -> str:
    series = r["rss_series"]
    after60 = [s[1] for s in series if s[0] <= 60]
    lost_w = [w for w in r["windows"] if w["received"] < w["sent"]]
    return (f"soak: RSS start {r['rss_start_mb']:.1f} MB, after 60 s {after60[-1] if after60 else float('nan'):.1f} MB, "
            f"end {r['rss_end_mb']:.1f} MB, max {r['rss_max_mb']:.1f} MB; {len(lost_w)} of {len(r['windows'])} "
            f"10-s windows with loss; accounting {r.get('accounting')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="1000,4000,8000")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per rate and process")
    ap.add_argument("--kinds", default="null,relay,node,node_nostate")
    ap.add_argument("--node-args", default="",
                    help="extra ROS args for the node, e.g. \"-p state_decimation:=2\"")
    ap.add_argument("--soak", type=float, default=0.0, help="instead: the node alone at 4 kHz for SOAK s")
    ap.add_argument("--soak-rate", type=float, default=4000.0)
    ap.add_argument("--json", default=str(REPO / "out" / "bench_realtime.json"))
    ap.add_argument("--figure", default=str(REPO / "out" / "figures" / "realtime_rss.png"))
    ap.add_argument("--jitter-ns", type=int, default=0,
                    help="stamp jitter of the publisher, +-ns (a host-clock stamped sensor)")
    ap.add_argument("--rates-figure", default=str(REPO / "out" / "figures" / "realtime_rates.png"))
    ap.add_argument("--replot", default="", help="only redraw the figure(s) from a saved --json")
    ap.add_argument("--work", default="")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds of every kind, interleaved (each ratio against its own round's "
                         "null); a summary over the rounds is printed last")
    ap.add_argument("--settle", type=float, default=1.0,
                    help="seconds the publisher waits after its subscriber matched before the stream "
                         "(5: discovery's one-time stalls, docs/realtime.md round 10, are over by then)")
    ap.add_argument("--subscriber-profile", default="",
                    help="a Fast DDS XML profile for the receiver of the node's output only "
                         "(e.g. bench/fastdds_subscriber_shm60.xml: docs/realtime.md round 9)")
    ap.add_argument("--quiet-steal", type=float, default=0.0,
                    help="before each measurement wait until the hypervisor steals less than this "
                         "percent of a wake-up probe's CPU time (bench/wakeup_probe.py; 0: do not wait)")
    ap.add_argument("--quiet-wait", type=float, default=120.0,
                    help="at most this many seconds of --quiet-steal waiting per measurement")
    ap.add_argument("--profile", action="store_true",
                    help="py-spy the process under test (perturbs the CPU numbers; a separate run)")
    a = ap.parse_args(argv)
    if a.subscriber_profile and not Path(a.subscriber_profile).is_file():
        ap.error(f"--subscriber-profile: no such file: {a.subscriber_profile}")
    if a.replot:
        saved = json.loads(Path(a.replot).read_text())["results"]
        if "rss_series" in saved[0]:
            plot_soak(saved[0], Path(a.figure), saved[0].get("load_series")
                      or [(x[0], x[2]) for x in saved[0]["rss_series"] if len(x) > 2])
            print(soak_text(saved[0]))
            print(f"wrote {a.figure}")
        else:
            repeated = len({r.get("round", 0) for r in saved}) > 1
            (plot_repeats if repeated else plot_rates)(saved, Path(a.rates_figure))
            print(table(saved))
            if repeated:
                print(summary(saved))
            print(f"wrote {a.rates_figure}")
        return 0
    work = Path(a.work or tempfile.mkdtemp(prefix="bm_bench_rt_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"work dir {work}; load average {Path('/proc/loadavg').read_text().strip()}; "
          f"{os.cpu_count()} CPUs", flush=True)
    results = []
    if a.soak > 0:
        series = []
        sched = f"{a.soak_rate:g}:{a.soak:g}"
        r = run_one("node", sched, work, monitor_period=1.0, rss_out=series)
        r["rss_series"] = series
        npz = work / f"node_{sched.replace(':', '-')}_recv.npz"
        r["windows"] = soak_windows(npz, r["phases"][0])
        r["load_series"] = [(x[0], x[2]) for x in series]
        results.append(r)
        print(table(results))
        print(soak_text(r))
        if a.figure:
            plot_soak(r, Path(a.figure), [(x[0], x[2]) for x in series])
            print(f"wrote {a.figure}")
    else:
        kinds = a.kinds.split(",")
        for rnd, rate, kind in ((n, float(x), k) for n in range(a.repeat)
                                for x in a.rates.split(",") for k in kinds):
            wdir = work / f"round{rnd}" if a.repeat > 1 else work  # each round's files kept
            wdir.mkdir(parents=True, exist_ok=True)
            r = run_one(kind, f"{rate:g}:{a.duration:g}", wdir, profile=a.profile,
                         jitter_ns=a.jitter_ns, node_args=tuple(a.node_args.split()),
                         subscriber_profile=str(Path(a.subscriber_profile).resolve())
                         if a.subscriber_profile else "", settle_s=a.settle,
                         quiet_steal_pct=a.quiet_steal, quiet_wait_s=a.quiet_wait)
            r["round"] = rnd
            r["settle_s"] = a.settle
            results.append(r)
            q = r.get("quiet_wait")
            print(f"  {kind:5s} {rate:6.0f} Hz: sent {r['sent']}, out {r['received_out']}, "
                  f"CPU {r['cpu_us_per_msg']:.1f} us/msg, p99 {_fmt(r['lat_p99_ms'], '{:.2f}')} ms, "
                  f"steal {_fmt(r.get('steal_pct'))} %"
                  + (f" (waited {q['waited_s']:.0f} s for quiet: {'yes' if q['quiet'] else 'no'})" if q else ""),
                  flush=True)
            if r.get("threads_us_per_msg"):
                print("        by thread, us/msg: " + ", ".join(
                    f"{k} {v:.1f}" for k, v in r["threads_us_per_msg"].items() if v >= 0.5), flush=True)
        print(table(results))
        if a.repeat > 1:
            print(summary(results))
        if a.rates_figure:
            (plot_repeats if a.repeat > 1 else plot_rates)(results, Path(a.rates_figure))
            print(f"wrote {a.rates_figure}")
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                               "cpus": os.cpu_count(), "results": results}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
