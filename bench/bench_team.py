"""How many 1 kHz sensors one brain_motion_node serves on this machine, with no loss.

Run (from the repository root)::

    .venv/bin/python bench/bench_team.py                       # N = 1, 4, 8, 12, 16, 20, 24; 10 s each
    .venv/bin/python bench/bench_team.py --sensors 16 --duration 30
    .venv/bin/python bench/bench_team.py --node-args "-p publish_state:=true"
    .venv/bin/python bench/bench_team.py --soak 300            # 16 sensors, the node alone, 5 min: RSS over time

For each number of sensors N, in the same run and one after the other (three processes
on a fresh ROS domain each, bench/rt_roles.py):

``null``  one publisher process with N ``sensor_msgs/Imu`` topics ``/aK/head/imu`` at
          ``--rate`` each (1 ms FIFO bursts, the same data on each) -> one do-nothing
          rclpy subscriber of all N topics: the baseline
``node``  the same publisher -> one ``brain_motion_node`` with ``imu_topics`` = the N
          topics, ``state_batch:=true publish_state:=false`` (launch/team.launch.py's
          defaults; ``--node-args`` adds or overrides) -> one receiver of all N
          ``/aK/brain/state_batch`` topics (reliable), counting every state

"No loss" means: the node took every sample sent (its accounting per sensor, summed),
processed every one (nothing shed, nothing rejected) and every state reached the
receiver. Reported per N: those counts, CPU per sample of the process under test and its
ratio to the baseline, p50/p99 latency (sample stamp to its state at the receiver), node
RSS at the start and the end, load average. The largest N without loss is printed last.

``--soak S`` runs only the node with ``--sensors`` (default 16) for S seconds and records
its RSS every second: printed per 30 s, and drawn with the load in ``--figure``
(``docs/figures/team_rss.png``); "flat" is judged on the second half of the run.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import write_result  # noqa: E402
import bench_realtime as rt  # noqa: E402


NODE_CMD: list = []  # --node-cmd: the node's command (a wrapper) instead of brain_motion_node
SETTLE_S: list = [1.0]  # --settle: the publisher's wait before its stream (rt_roles publish)


def run(kind: str, n: int, rate: float, duration: float, work: Path, node_args=(),
        rss_series: list | None = None) -> dict:
    env = rt.ros_env(rt.fresh_domain())
    imu = ",".join(f"/a{k}/head/imu" for k in range(n))
    out_topics = ",".join(f"/a{k}/brain/state_batch" for k in range(n))
    tag = f"{kind}_{n}"
    py = sys.executable
    files, procs = [], []
    try:
        recv = None
        if kind == "null":
            dut, f = rt._start([py, rt.ROLES, "sink", "--topic", imu, "--idle", "2",
                                "--out", str(work / f"{tag}_dut.json")], env, work / f"{tag}_dut.log")
            files.append(f)
        else:
            dut, f = rt._start([*(NODE_CMD or [str(rt.BIN / "brain_motion_node")]), "--ros-args",
                                "-p", f"imu_topics:=[{imu}]", "-p", "state_batch:=true",
                                "-p", "publish_state:=false", *node_args], env, work / f"{tag}_dut.log")
            files.append(f)
            recv, f = rt._start([py, rt.ROLES, "sink", "--topic", out_topics, "--type", "batch",
                                 "--reliable", "--idle", "2", "--out", str(work / f"{tag}_recv.json")],
                                env, work / f"{tag}_recv.log")
            files.append(f)
        procs = [p for p in (dut, recv) if p is not None]
        if recv is not None and not rt._wait_line(work / f"{tag}_recv.log", "ready", 60, recv):
            raise RuntimeError(f"{tag}: the receiver found no publisher")
        pub, f = rt._start([py, rt.ROLES, "publish", "--topic", imu, "--schedule", f"{rate:g}:{duration:g}",
                            "--wait", "60", "--settle", str(SETTLE_S[0]), "--out", str(work / f"{tag}_pub.json")],
                           env, work / f"{tag}_pub.log")
        files.append(f)
        procs.append(pub)
        mon = rt.Monitor(dut.pid)
        if not rt._wait_line(work / f"{tag}_pub.log", "start", 60, pub):
            raise RuntimeError(f"{tag}: publisher did not start")
        start = mon.sample()
        load0 = rt.loadavg()
        last = recv if recv is not None else dut
        t_rss = 0.0
        while last.poll() is None:
            time.sleep(0.25)
            sm = mon.sample()
            if rss_series is not None and sm is not None and sm[0] - t_rss >= 1.0:
                t_rss = sm[0]
                rss_series.append((sm[0] - start[0], sm[2], rt.loadavg()))
        end = mon.last if kind == "null" else mon.sample()
        pub.wait(30)
        load1 = rt.loadavg()
        for p in procs:
            rt._stop(p)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in files:
            f.close()
    pubr = json.loads((work / f"{tag}_pub.json").read_text())
    res = {"kind": kind, "sensors": n, "rate_hz": rate, "sent": pubr["sent"], "cpu_s": end[1] - start[1],
           "rss_start_mb": start[2], "rss_end_mb": end[2], "load_start": load0, "load_end": load1}
    if kind == "null":
        r = json.loads((work / f"{tag}_dut.json").read_text())
        res.update(taken=r["count"], processed=r["count"], received=r["count"], shed=0)
    else:
        r = json.loads((work / f"{tag}_recv.json").read_text())
        log = (work / f"{tag}_dut.log").read_text()
        accs = [json.loads(m) for m in re.findall(r"accounting[^:{]*: (\{.*\})", log)]
        res.update(taken=sum(a["samples_in"] for a in accs), processed=sum(a["processed"] for a in accs),
                   shed=sum(a["rejected"]["overload"] for a in accs),
                   lost_counted=sum(a["lost_in_transport"] for a in accs),
                   received=r["count"], accountings=len(accs))
    res["lat_p50_ms"], res["lat_p99_ms"] = r.get("lat_p50_ms"), r.get("lat_p99_ms")
    res["cpu_us_per_sample"] = res["cpu_s"] / max(res["taken"], 1) * 1e6
    res["no_loss"] = res["taken"] == res["processed"] == res["received"] == res["sent"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sensors", default="1,4,8,12,16,20,24")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--node-args", default="")
    ap.add_argument("--settle", type=float, default=1.0,
                    help="seconds the publisher waits after its subscriber matched before the stream "
                         "(5: Fast DDS discovery's one-time stalls are over by then, docs/realtime.md round 10)")
    ap.add_argument("--node-cmd", default="",
                    help="command that runs the node (e.g. a wrapper script), default brain_motion_node")
    ap.add_argument("--soak", type=float, default=0.0, help="the node alone for SOAK s: RSS over time")
    ap.add_argument("--figure", default=str(rt.REPO / "docs" / "figures" / "team_rss.png"))
    ap.add_argument("--json", default=str(rt.REPO / "out" / "bench_team.json"))
    a = ap.parse_args(argv)
    NODE_CMD[:] = a.node_cmd.split()
    SETTLE_S[0] = a.settle
    work = Path(tempfile.mkdtemp(prefix="bm_bench_team_"))
    print(f"work dir {work}; load average {Path('/proc/loadavg').read_text().strip()}", flush=True)
    if a.soak > 0:
        return soak(a, work)
    rows = []
    for n in (int(x) for x in a.sensors.split(",")):
        for kind in ("null", "node"):
            r = run(kind, n, a.rate, a.duration, work, tuple(a.node_args.split()))
            rows.append(r)
            print(f"  {n:3d} sensors {kind:4s}: sent {r['sent']}, taken {r['taken']}, processed "
                  f"{r['processed']}, received {r['received']}, CPU {r['cpu_us_per_sample']:.1f} us/sample, "
                  f"load {r['load_start']:.1f}", flush=True)
    print("\n| sensors x rate | process | sent | taken | processed (shed) | states received | no loss | "
          "CPU us/sample | ratio to null | cores used | p50 / p99 ms | RSS start/end MB | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    base = {r["sensors"]: r["cpu_us_per_sample"] for r in rows if r["kind"] == "null"}
    for r in rows:
        ratio = r["cpu_us_per_sample"] / base[r["sensors"]] if base.get(r["sensors"]) else None
        lat = "-" if r["lat_p50_ms"] is None else f"{r['lat_p50_ms']:.2f} / {r['lat_p99_ms']:.2f}"
        print(f"| {r['sensors']} x {r['rate_hz'] / 1000:g} kHz | {r['kind']} | {r['sent']} | {r['taken']} | "
              f"{r['processed']} ({r['shed']}) | {r['received']} | {'yes' if r['no_loss'] else '**no**'} | "
              f"{r['cpu_us_per_sample']:.1f} | {rt._fmt(ratio, '{:.2f}')} | "
              f"{r['cpu_us_per_sample'] * r['sensors'] * r['rate_hz'] * 1e-6:.2f} | {lat} | "
              f"{r['rss_start_mb']:.0f} / {r['rss_end_mb']:.0f} | {r['load_start']:.1f}-{r['load_end']:.1f} |")
    ok = [r["sensors"] for r in rows if r["kind"] == "node" and r["no_loss"]]
    print(f"\nlargest number of {a.rate / 1000:g} kHz sensors served with no loss: "
          f"{max(ok) if ok else 0} (of {a.sensors}); load average now {Path('/proc/loadavg').read_text().split()[0]}")
    write_result(a.json, rows=rows)
    return 0


def soak(a, work: Path) -> int:
    n = int(a.sensors) if a.sensors.isdigit() else 16
    series: list = []
    r = run("node", n, a.rate, a.soak, work, tuple(a.node_args.split()), rss_series=series)
    r["rss_series"] = series
    print(f"{n} sensors x {a.rate / 1000:g} kHz for {a.soak:g} s: sent {r['sent']}, taken {r['taken']}, "
          f"processed {r['processed']} (shed {r['shed']}), states received {r['received']}, "
          f"no loss: {r['no_loss']}; CPU {r['cpu_us_per_sample']:.1f} us/sample; "
          f"p50 / p99 {rt._fmt(r['lat_p50_ms'], '{:.2f}')} / {rt._fmt(r['lat_p99_ms'], '{:.2f}')} ms")
    print("| t s | node RSS MB | load |\n|---|---|---|")
    step = 30.0
    nxt = 0.0
    for t, rss, load in series:
        if t >= nxt:
            print(f"| {t:.0f} | {rss:.1f} | {load:.1f} |")
            nxt += step
    if series:
        t, rss, _ = series[-1]
        print(f"| {t:.0f} | {rss:.1f} | {series[-1][2]:.1f} |")
        half = [x for x in series if x[0] >= series[-1][0] / 2]
        grow = (half[-1][1] - half[0][1]) / max(half[-1][0] - half[0][0], 1e-9) * 60.0
        r["rss_growth_second_half_mb_per_min"] = grow
        print(f"RSS {series[0][1]:.1f} -> {rss:.1f} MB (max {max(x[1] for x in series):.1f}); "
              f"second half: {half[0][1]:.1f} -> {half[-1][1]:.1f} MB, {grow:+.2f} MB/min")
        if a.figure:
            plot_soak(r, Path(a.figure))
            print(f"wrote {a.figure}")
    write_result(a.json, soak=r)
    return 0


def plot_soak(r: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    series = r["rss_series"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot([x[0] for x in series], [x[1] for x in series], color="C0", lw=1.3, label="node VmRSS")
    ax.set_xlabel("time since the first sample, s")
    ax.set_ylabel("node VmRSS, MB")
    lo, hi = min(x[1] for x in series), max(x[1] for x in series)
    ax.set_ylim(lo - 10, hi + 10)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot([x[0] for x in series], [x[2] for x in series], "k:", lw=1, label="load average (1 min, 2 CPUs)")
    ax2.set_ylabel("load average", fontsize=8)
    ax2.set_ylim(0, max(max(x[2] for x in series) * 1.3, 1.0))
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)
    ax.set_title(f"brain_motion_node, {r['sensors']} sensors x {r['rate_hz'] / 1000:g} kHz: {r['sent']} sent, "
                 f"{r['received']} states received, shed {r['shed']}; RSS {series[0][1]:.0f} -> "
                 f"{series[-1][1]:.0f} MB", fontsize=8.5)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
