"""Issue 14's 4 kHz targets over the rounds of several ``bench_realtime.py`` runs (round 12).

Run (from the repository root)::

    .venv/bin/python bench/pool_rounds.py out/run1.json out/run2.json ...
    .venv/bin/python bench/pool_rounds.py --kind node_batch+old out/ab.json

One round of ``bench_realtime.py`` measures the do-nothing subscriber (``null``) and the
process under test one after the other on the same stream. Each round gives the CPU ratio
(the node's CPU per message over the null's of the same round) and the node's p99 latency.
Over the rounds of all the files this prints, for the kind ``--kind`` (default
``node_batch``):

- the median of each, with a 95 % bootstrap interval of the median (``--resamples``
  resamples of the rounds, seeded), and in how many rounds each target was met
  (CPU ratio <= ``--cpu-target``, p99 < ``--p99-target-ms``), and both at once;
- the ratio of the summed CPU per message (node over null, every round weighted alike);
- samples lost (sent minus received by the node's subscriber);
- where the files have it (round 14 on), the share of CPU time the hypervisor stole in each
  round, and the p99 verdict over the rounds with less than ``--quiet-steal-pct`` steal
  beside the verdict over all of them (never instead of it).

The do-nothing subscriber's own CPU moves by up to half between rounds on this shared
2-core machine, so single rounds scatter around the target; the median and its interval
are what the round-12 verdict in ``docs/realtime.md`` is based on.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def rounds(paths, kind: str) -> list[dict]:
    """``{"ratio", "p99_ms", "cpu", "null_cpu", "lost", "file"}`` per round that has both
    ``null`` and ``kind``."""
    out = []
    for path in paths:
        by_round: dict = {}
        for r in json.loads(open(path).read())["results"]:
            by_round.setdefault(r.get("round"), {})[r["kind"]] = r
        for k in by_round.values():
            if kind in k and "null" in k:
                a, n = k[kind], k["null"]
                out.append({"ratio": a["cpu_us_per_msg"] / n["cpu_us_per_msg"],
                            "p99_ms": a["lat_p99_ms"], "cpu": a["cpu_us_per_msg"],
                            "null_cpu": n["cpu_us_per_msg"],
                            "lost": a["sent"] - a["received_out"], "file": path,
                            "steal_pct": a.get("steal_pct")})
    return out


def median_interval(x: np.ndarray, resamples: int, seed: int = 0) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the median of ``x``."""
    rng = np.random.default_rng(seed)
    meds = np.median(rng.choice(x, (resamples, x.size)), axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    return float(lo), float(hi)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", help="bench_realtime.py JSON files")
    ap.add_argument("--kind", default="node_batch")
    ap.add_argument("--cpu-target", type=float, default=1.5)
    ap.add_argument("--p99-target-ms", type=float, default=2.0)
    ap.add_argument("--resamples", type=int, default=10000)
    ap.add_argument("--quiet-steal-pct", type=float, default=1.0,
                    help="a round with less hypervisor steal than this is counted as quiet as well")
    a = ap.parse_args(argv)
    rs = rounds(a.files, a.kind)
    if not rs:
        print(f"no round with both null and {a.kind}", file=sys.stderr)
        return 1
    ratio = np.array([r["ratio"] for r in rs])
    p99 = np.array([r["p99_ms"] for r in rs])
    cpu_ok = ratio <= a.cpu_target
    p99_ok = p99 < a.p99_target_ms
    n = len(rs)
    print(f"{a.kind}: {n} rounds from {len(a.files)} file(s)")
    lo, hi = median_interval(ratio, a.resamples)
    print(f"CPU per message / null's: median {np.median(ratio):.2f}x (95 % interval {lo:.2f}-{hi:.2f}), "
          f"range {ratio.min():.2f}-{ratio.max():.2f}; <= {a.cpu_target:g}x in {cpu_ok.sum()} of {n}; "
          f"summed {sum(r['cpu'] for r in rs) / sum(r['null_cpu'] for r in rs):.2f}x; "
          f"null's own CPU {min(r['null_cpu'] for r in rs):.1f}-{max(r['null_cpu'] for r in rs):.1f} us/msg")
    lo, hi = median_interval(p99, a.resamples)
    print(f"p99 latency: median {np.median(p99):.2f} ms (95 % interval {lo:.2f}-{hi:.2f}), "
          f"range {p99.min():.2f}-{p99.max():.2f}; < {a.p99_target_ms:g} ms in {p99_ok.sum()} of {n}")
    print(f"both in the same round: {(cpu_ok & p99_ok).sum()} of {n}; samples lost: "
          f"{sum(r['lost'] for r in rs)}")
    steal = [r["steal_pct"] for r in rs if r.get("steal_pct") is not None]
    if steal:  # recorded since round 14: the hypervisor's share, beside the verdict
        quiet = [r for r in rs if r.get("steal_pct") is not None and r["steal_pct"] < a.quiet_steal_pct]
        print(f"steal during the node's rounds: median {np.median(steal):.1f} % "
              f"(range {min(steal):.1f}-{max(steal):.1f}); {len(quiet)} of {len(steal)} rounds "
              f"under {a.quiet_steal_pct:g} %"
              + (f", their p99 median {np.median([r['p99_ms'] for r in quiet]):.2f} ms, "
                 f"< {a.p99_target_ms:g} ms in {sum(r['p99_ms'] < a.p99_target_ms for r in quiet)} of {len(quiet)}"
                 if quiet else ""))
        print("per round (steal %, p99 ms): " + ", ".join(
            f"{r['steal_pct']:.1f} {r['p99_ms']:.2f}" for r in sorted(
                (r for r in rs if r.get("steal_pct") is not None), key=lambda r: r["steal_pct"])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
