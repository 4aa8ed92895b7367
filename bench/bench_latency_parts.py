"""Where the node's latency goes, sample stamp to its state at a subscriber (issue 14, round 11).

Run (from the repository root)::

    .venv/bin/python bench/bench_latency_parts.py                       # 3 rounds of direct, node
    .venv/bin/python bench/bench_latency_parts.py --repeat 5 --figure docs/figures/latency_parts_s11.png
    BENCH_OLD_TREE=$OLD .venv/bin/python bench/bench_latency_parts.py --kinds node,node+old

The same publisher as ``bench_realtime.py`` (``rt_roles.py publish``: 4 kHz, FIFO bursts every
1 ms, ``header.stamp`` the sample's wall-clock time, an impact every 2 s) and receivers that
keep each message's DDS ``source_timestamp`` and ``received_timestamp`` beside the time they
took it (``rt_roles.py parts``: one rcl wait per burst; ``bench_realtime.py``'s receivers
use the EventsExecutor, so the totals here differ from its by up to 0.1 ms). Per kind, in
interleaved rounds, each on a fresh ROS domain:

``direct``  publisher -> receiver on /head/imu. Parts: *publisher* (stamp -> the
            end of the sample's publish, which the publisher records, ``rt_roles.py publish
            --npz``: the sample's age in the FIFO, the tick's lateness, the publishes before
            it in its burst), *transport* (-> the reader has it: DDS ``received_timestamp``),
            *receiver* (-> taken by the receiver's thread).
``node``    publisher -> brain_motion_node (``state_batch:=true publish_state:=false``) ->
            receiver on /brain/state_batch. Parts, joined on the stamp: *publisher*;
            *node* (the end of the sample's publish -> the node's write of its batch, DDS
            ``source_timestamp``: the transport in, the node's wake-up, its work on the
            burst); *transport* (-> ``received_timestamp``); *receiver*.
``node+old`` the same with the node from ``BENCH_OLD_TREE`` (as in ``bench_realtime.py``).

Reported per round: p50 and p99 of each part and of the total, the p99 inside the 150 ms
after each impact's onset and outside them, and by the sample's place in its 1 ms burst.
Results: a table on stdout, ``--json`` (default ``out/bench_latency_parts.json``) and a
figure (``--figure``, default ``out/figures/latency_parts.png``: the distribution of each
part; ``--replot FILE.json`` draws it again). All clocks are the host's ``CLOCK_REALTIME``. The load average and the share of CPU time the hypervisor stole (``steal %``, as in ``bench_realtime.py``) are printed beside.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_realtime as rt  # noqa: E402
from rt_roles import _wall_minus_mono_ns  # noqa: E402

CYCLE_S = 2.0          # rt_roles publish --cycle: one impact every 2 s ...
IMPACT_AT_S = 0.6      # ... at 30 % of the cycle (rt_roles._cycle)
IMPACT_WINDOW_S = (-0.005, 0.15)
SKIP_S = 0.5           # the first half second (start of the stream) is left out


def run_one(kind: str, work: Path, seconds: float, settle_s: float) -> dict:
    env = rt.ros_env(rt.fresh_domain())
    py = sys.executable
    tag = kind.replace("+", "_")
    files, procs = [], []
    try:
        def start(args, name, penv=env):
            p, f = rt._start(args, penv, work / f"{tag}_{name}.log")
            files.append(f)
            procs.append(p)
            return p

        out = work / f"{tag}_out.npz"
        written = work / f"{tag}_pub.npz"
        if kind == "direct":
            # the publisher waits for it
            recv = start([py, rt.ROLES, "parts", "--topic", "/head/imu", "--npz", str(out)], "out")
        else:
            nenv = dict(env, PYTHONPATH=os.environ["BENCH_OLD_TREE"]) if kind.endswith("+old") else env
            start([str(rt.BIN / "brain_motion_node"), "--ros-args", "-p", "publish_state:=false",
                   "-p", "state_batch:=true"], "node", nenv)
            recv = start([py, rt.ROLES, "parts", "--topic", "/brain/state_batch", "--type", "batch",
                          "--reliable", "--npz", str(out)], "out")
            if not rt._wait_line(work / f"{tag}_out.log", "ready", 30, recv):
                raise RuntimeError(f"{kind}: the receiver found no publisher")
        load0 = rt.loadavg()
        ticks0 = rt.host_cpu_ticks()
        offset0 = _wall_minus_mono_ns()
        pub = start([py, rt.ROLES, "publish", "--schedule", f"4000:{seconds:g}", "--settle", str(settle_s),
                     "--npz", str(written), "--out", str(work / f"{tag}_pub.json")], "pub")
        pub.wait(seconds + settle_s + 120)
        recv.wait(60)  # the receiver ends after 2 s without a message
        load1 = rt.loadavg()
        ticks1 = rt.host_cpu_ticks()
        drift_ms = (_wall_minus_mono_ns() - offset0) * 1e-6
    finally:
        for p in reversed(procs):
            rt._stop(p)
        for f in files:
            f.close()
    # every part here is on the wall clock (the DDS timestamps are): a run in which it moved
    # against CLOCK_MONOTONIC is not a measurement of the latency (round 14)
    return {"kind": kind, "load": [load0, load1], "steal_pct": rt.steal_pct(ticks0, ticks1),
            "wall_clock_drift_ms": drift_ms,
            **analyse(kind, written, out)}


def analyse(kind: str, written_npz: Path, out_npz: Path) -> dict:
    import numpy as np
    w = np.load(written_npz)
    order = np.argsort(w["stamp_ns"], kind="stable")
    wst, pub_write = w["stamp_ns"][order], w["written_ns"][order]
    out = np.load(out_npz)
    o2 = np.argsort(out["stamp_ns"], kind="stable")
    st = out["stamp_ns"][o2]
    # join on the stamp: every output carries its sample's stamp
    idx = np.searchsorted(wst, st)
    ok = (idx < wst.size) & (wst[np.minimum(idx, wst.size - 1)] == st)
    idx, st = idx[ok], st[ok]
    src, rcv, tk = (out[k][o2][ok] for k in ("source_ns", "received_ns", "taken_ns"))
    pw = pub_write[idx]
    parts = {"publisher": pw - st}
    if kind == "direct":
        parts["transport"] = rcv - pw  # the DDS source stamp is the publisher's write, too
    else:
        parts["node"] = src - pw
        parts["transport"] = rcv - src
    parts["receiver"] = tk - rcv
    total = tk - st
    keep = st >= st[0] + int(SKIP_S * 1e9)
    ms = {k: v[keep] * 1e-6 for k, v in parts.items()}
    tot = total[keep] * 1e-6
    t = (st[keep] - st[0]) * 1e-9
    ph = t % CYCLE_S - IMPACT_AT_S
    inside = (ph >= IMPACT_WINDOW_S[0]) & (ph < IMPACT_WINDOW_S[1])
    # the place in the publisher's 1 ms burst: 0 the oldest (written first) .. 3 the newest
    period = 250_000
    first = int(st[0])
    place = ((st[keep] - first) // period) % 4
    # the burst boundary: the place whose samples are the oldest when written
    pub_age = ms["publisher"]
    oldest = int(np.argmax([np.median(pub_age[place == k]) for k in range(4)]))
    by_place = [(oldest + j) % 4 for j in range(4)]
    pct = lambda v, q: float(np.percentile(v, q)) if v.size else float("nan")  # noqa: E731
    res = {"samples": int(tot.size),
           "parts": {k: {"p50_ms": pct(v, 50), "p99_ms": pct(v, 99), "mean_ms": float(v.mean())}
                     for k, v in ms.items()},
           "total": {"p50_ms": pct(tot, 50), "p99_ms": pct(tot, 99), "max_ms": float(tot.max())},
           "p99_inside_impacts_ms": pct(tot[inside], 99), "p99_outside_impacts_ms": pct(tot[~inside], 99),
           "share_over_2ms_inside_impacts": float((tot[inside] > 2.0).sum() / max(1, (tot > 2.0).sum())),
           "impact_window_share": float(inside.mean()),
           "by_place_in_burst": [{"place": j, "p50_ms": pct(tot[place == k], 50), "p99_ms": pct(tot[place == k], 99),
                                  "publisher_p50_ms": pct(pub_age[place == k], 50)}
                                 for j, k in enumerate(by_place)]}
    res["_dist"] = {k: np.sort(v)[:: max(1, v.size // 2000)].tolist() for k, v in ms.items()}
    res["_dist"]["total"] = np.sort(tot)[:: max(1, tot.size // 2000)].tolist()
    return res


def plot(results: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    kinds = list(dict.fromkeys(r["kind"] for r in results))
    fig, axes = plt.subplots(1, len(kinds), figsize=(6.2 * len(kinds), 4.4), sharey=True, squeeze=False)
    colors = {"publisher": "tab:gray", "node": "tab:red", "transport": "tab:blue", "receiver": "tab:green",
              "total": "black"}
    for ax, kind in zip(axes[0], kinds):
        rs = [r for r in results if r["kind"] == kind]
        for name, c in colors.items():
            for i, r in enumerate(rs):
                v = r["_dist"].get(name)
                if v is None:
                    continue
                y = 1.0 - (np.arange(len(v)) + 0.5) / len(v)
                ax.step(v, y, where="post", color=c, lw=1.6 if name == "total" else 1.0, alpha=0.8,
                        label=name if i == 0 else None)
        ax.axvline(2.0, color="k", ls=":", lw=0.8)
        ax.axhline(0.01, color="k", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(0.005, 20)
        ax.set_ylim(1e-4, 1.1)
        ax.set_xlabel("ms")
        ax.set_title(f"{kind}: {len(rs)} round(s), 4 kHz")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    axes[0][0].set_ylabel("share of samples over (1 - CDF); dotted: 2 ms, p99")
    fig.suptitle("Sample stamp to its state at a subscriber, by part (bench_latency_parts.py)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(results: list[dict]) -> str:
    names = ["publisher", "node", "transport", "receiver"]
    lines = ["| round | kind | " + " | ".join(f"{n} p50 / p99 ms" for n in names)
             + " | total p50 / p99 ms | p99 in / out of impacts ms | of > 2 ms: in impacts | load | steal % | wall clock drift ms |",
             "|---|---|" + "---|" * len(names) + "---|---|---|---|---|---|"]
    for r in results:
        cells = []
        for n in names:
            p = r["parts"].get(n)
            cells.append(f"{p['p50_ms']:.2f} / {p['p99_ms']:.2f}" if p else "-")
        lines.append(f"| {r['round']} | {r['kind']} | " + " | ".join(cells)
                     + f" | {r['total']['p50_ms']:.2f} / **{r['total']['p99_ms']:.2f}** | "
                     f"{r['p99_inside_impacts_ms']:.2f} / {r['p99_outside_impacts_ms']:.2f} | "
                     f"{100 * r['share_over_2ms_inside_impacts']:.0f} % | {r['load'][0]:.1f}-{r['load'][1]:.1f} | "
                     f"{rt._fmt(r.get('steal_pct'), '{:.1f}')} | {rt._fmt(r.get('wall_clock_drift_ms'), '{:.2f}')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kinds", default="direct,node")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--settle", type=float, default=5.0,
                    help="the publisher's wait after matching (5 s: past Fast DDS's one-time "
                         "discovery stall, docs/realtime.md round 10)")
    ap.add_argument("--work", default="")
    ap.add_argument("--json", default="out/bench_latency_parts.json")
    ap.add_argument("--figure", default="out/figures/latency_parts.png")
    ap.add_argument("--replot", default="", help="redraw the figure and the table from this JSON")
    a = ap.parse_args(argv)
    if a.replot:
        results = json.loads(Path(a.replot).read_text())["results"]
        print(table(results))
        plot(results, Path(a.figure))
        print(f"wrote {a.figure}")
        return 0
    work = Path(a.work or tempfile.mkdtemp(prefix="bm_bench_parts_"))
    kinds = a.kinds.split(",")
    print(f"work dir {work}; load average {Path('/proc/loadavg').read_text().strip()}", flush=True)
    results = []
    for rnd in range(a.repeat):
        for kind in kinds:
            wdir = work / f"round{rnd}"
            wdir.mkdir(parents=True, exist_ok=True)
            r = run_one(kind, wdir, a.duration, a.settle)
            r["round"] = rnd
            results.append(r)
            print(f"round {rnd} {kind}: total p50 {r['total']['p50_ms']:.2f} p99 {r['total']['p99_ms']:.2f} ms; "
                  + ", ".join(f"{k} p99 {v['p99_ms']:.2f}" for k, v in r["parts"].items()), flush=True)
    print(table(results))
    for kind in kinds:
        rs = [r for r in results if r["kind"] == kind]
        p99 = sorted(r["total"]["p99_ms"] for r in rs)
        print(f"{kind}: p99 median {p99[len(p99) // 2]:.2f} ms, {sum(x < 2.0 for x in p99)} of {len(p99)} "
              f"rounds < 2 ms")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                                        "cpus": os.cpu_count(), "results": results}))
    plot(results, Path(a.figure))
    print(f"wrote {a.json} and {a.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
