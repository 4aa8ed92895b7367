"""Soak of the bag reader against damage (issue 7; result in docs/reliability.md).

Longer than CI can afford (tests/test_reliability_bags.py samples a few hundred offsets):

1. truncation at EVERY byte offset of a bag with uncompressed chunks: the messages read
   must be exactly those whose record ends before the cut (oracle: ``bytes.find`` of each
   message's unique CDR bytes), and the reader must never raise;
2. truncation at every byte offset of a zstd bag (one 0.7 MB chunk, rosbag2-sized): the
   result must be a prefix of the messages; reported: the most messages lost to one cut
   beyond those cut through (the compressed block the cut falls in);
3. random single-bit flips anywhere in a zstd bag of several chunks: the reader must never
   raise and never yield a message that is not in the intact bag (a damaged chunk fails its
   CRC and is skipped); reported: how often messages were lost, and how many.

    .venv/bin/python bench/soak_bags.py [--flips N] [--stride K] [--json OUT]

Prints a summary and writes JSON (default out/soak_bags.json). Deterministic (seeded).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from mcap.writer import CompressionType  # noqa: E402

from brain_motion_node.io import bags  # noqa: E402
from brain_motion_node.evaluation.synth import StreamSpec  # noqa: E402
from test_reliability_bags import SPEC, _records, _write  # noqa: E402


def _read_bytes(tmp: Path, data: bytes):
    tmp.write_bytes(data)
    rep = bags.ReadReport(str(tmp))
    try:
        got = [m.data for m in bags.read_messages(tmp, {bags.IMU_TOPIC: bags.IMU_TYPE}, rep)]
    except bags.BagError:
        return None, rep
    return got, rep


def soak_uncompressed(work: Path, stride: int) -> dict:
    src = work / "u.mcap"
    msgs = _write(src, compression=CompressionType.NONE, chunk_size=2048, spec=SPEC)
    data = src.read_bytes()
    ends = [data.find(m) + len(m) for m in msgs]
    bad, raised, n = [], 0, 0
    t0 = time.perf_counter()
    for k in range(8, len(data) + 1, stride):
        n += 1
        try:
            got, _rep = _read_bytes(work / "cut.mcap", data[:k])
        except Exception:  # noqa: BLE001
            raised += 1
            continue
        want = sum(1 for e in ends if e <= k)
        if got != msgs[:want]:
            bad.append(k)
    return {"bag_bytes": len(data), "messages": len(msgs), "offsets": n, "stride": stride,
            "raised": raised, "not_exact": len(bad), "first_not_exact": bad[:10],
            "seconds": round(time.perf_counter() - t0, 1)}


def soak_zstd(work: Path, stride: int) -> dict:
    src = work / "z.mcap"
    spec = StreamSpec(rate_hz=2000.0, duration_s=1.0, seed=3, impacts=SPEC.impacts)
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=4 * 2**20, spec=spec)
    data = src.read_bytes()
    (chunk,) = [(a, b) for op, a, b in _records(data) if op == 0x06]
    raised, not_prefix, n = 0, 0, 0
    prev = 0
    non_monotone = 0
    t0 = time.perf_counter()
    for k in range(8, len(data) + 1, stride):
        n += 1
        try:
            got, _rep = _read_bytes(work / "cut.mcap", data[:k])
        except Exception:  # noqa: BLE001
            raised += 1
            continue
        if got != msgs[:len(got)]:
            not_prefix += 1
        if len(got) < prev:
            non_monotone += 1
        prev = len(got)
    return {"bag_bytes": len(data), "messages": len(msgs), "chunk_bytes": chunk[1] - chunk[0],
            "offsets": n, "stride": stride, "raised": raised, "not_prefix": not_prefix,
            "non_monotone": non_monotone,
            "seconds": round(time.perf_counter() - t0, 1)}


def block_loss(work: Path) -> dict:
    """Most messages lost to a cut inside the zstd chunk beyond the one cut through."""
    src = work / "z.mcap"
    spec = StreamSpec(rate_hz=2000.0, duration_s=1.0, seed=3, impacts=SPEC.impacts)
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=4 * 2**20, spec=spec)
    data = src.read_bytes()
    (chunk,) = [(a, b) for op, a, b in _records(data) if op == 0x06]
    counts = []
    for k in range(chunk[0], chunk[1] + 1, 64):
        got, _ = _read_bytes(work / "cut.mcap", data[:k])
        counts.append(len(got))
    # recovered count is a staircase (one step per compressed block): the widest tread in
    # messages is the loss bound; the step sizes are the messages per block
    steps = sorted({b - a for a, b in zip(counts, counts[1:]) if b > a})
    return {"messages": len(msgs), "distinct_recovered_counts": sorted(set(counts)),
            "messages_per_block_max": max(steps) if steps else 0}


def soak_flips(work: Path, flips: int) -> dict:
    src = work / "f.mcap"
    spec = StreamSpec(rate_hz=2000.0, duration_s=1.0, seed=5, impacts=SPEC.impacts)
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=32 * 1024, spec=spec)
    data = bytearray(src.read_bytes())
    good = set(msgs)
    rng = random.Random(7)
    raised = wrong = lossy = 0
    lost_total = 0
    lost_max = 0
    noted = 0
    t0 = time.perf_counter()
    for _ in range(flips):
        i = rng.randrange(8, len(data))
        bit = 1 << rng.randrange(8)
        data[i] ^= bit
        try:
            got, rep = _read_bytes(work / "flip.mcap", bytes(data))
        except Exception:  # noqa: BLE001
            raised += 1
            got, rep = [], None
        data[i] ^= bit
        if got is None:
            continue  # the flip hit the magic: "not an MCAP file"
        if any(m not in good for m in got):
            wrong += 1
        lost = len(msgs) - len(got)
        if lost:
            lossy += 1
            lost_total += lost
            lost_max = max(lost_max, lost)
            if rep is not None and rep.notes():
                noted += 1
    return {"bag_bytes": len(data), "messages": len(msgs), "flips": flips, "raised": raised,
            "wrong_message_yielded": wrong, "flips_losing_messages": lossy,
            "of_which_noted": noted, "mean_lost_when_lossy": round(lost_total / max(lossy, 1), 1),
            "max_lost": lost_max, "seconds": round(time.perf_counter() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flips", type=int, default=3000)
    ap.add_argument("--stride", type=int, default=1, help="every K-th byte offset (1: all)")
    ap.add_argument("--json", default=str(REPO / "out" / "soak_bags.json"))
    a = ap.parse_args(argv)
    import tempfile
    with tempfile.TemporaryDirectory(prefix="bm_soak_") as d:
        work = Path(d)
        res = {"uncompressed_every_offset": soak_uncompressed(work, a.stride)}
        print("uncompressed:", res["uncompressed_every_offset"], flush=True)
        res["zstd_every_offset"] = soak_zstd(work, a.stride)
        print("zstd:", res["zstd_every_offset"], flush=True)
        res["zstd_block_loss"] = block_loss(work)
        print("zstd block loss:", {k: v for k, v in res["zstd_block_loss"].items()
                                   if k != "distinct_recovered_counts"}, flush=True)
        res["bit_flips"] = soak_flips(work, a.flips)
        print("bit flips:", res["bit_flips"], flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1))
    ok = (res["uncompressed_every_offset"]["raised"] == 0
          and res["uncompressed_every_offset"]["not_exact"] == 0
          and res["zstd_every_offset"]["raised"] == 0 and res["zstd_every_offset"]["not_prefix"] == 0
          and res["bit_flips"]["raised"] == 0 and res["bit_flips"]["wrong_message_yielded"] == 0)
    print("OK" if ok else "FAILED", "->", a.json)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
