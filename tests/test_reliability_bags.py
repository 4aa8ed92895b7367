"""Broken bags: every readable message is recovered, what was skipped is said, nothing hangs.

Cases: truncation at a few hundred deterministic byte offsets plus every record boundary
(uncompressed chunks, unchunked, zstd and lz4 chunks), garbage appended, a zero-length
file, a non-MCAP file, a foreign schema on a contract topic, a bag without a summary
section and one cut before its summary, a chunk with a CRC mismatch and a corrupted
compressed chunk. Then atomic outputs: ``evaluate`` killed with SIGKILL part-way leaves only
complete outputs under final names, and a rerun resumes and equals a clean run.

The oracle for truncation is independent of the reader under test: in a bag with
uncompressed chunks a message is readable after a cut at byte k iff its record ends at or
before k (its CDR bytes are unique and found with ``bytes.find``).
"""

import json
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import CompressionType, IndexType, Writer

from brain_motion_node.io import bags, cdr, msgdefs
from brain_motion_node.evaluation.evaluate import JOURNAL, _read_journal, evaluate
from brain_motion_node.core.pipeline import PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics, write_stream_bag

BIN = Path(sys.executable).parent
SPEC = StreamSpec(rate_hz=1000.0, duration_s=0.3, seed=7,
                  impacts=[ImpactSpec(0.1, 3000.0, 0.010, 30.0)])


def _imu_records(spec=SPEC):
    t, omega, _a, f = kinematics(spec)
    t0 = int(round(spec.start_stamp_s * 1e9))
    return [(t0 + i * 1_000_000, cdr.encode_imu(t0 + i * 1_000_000, "mouthguard", omega[i], f[i]))
            for i in range(len(t))]


def _write(path: Path, compression=CompressionType.NONE, chunk_size=2048, chunking=True,
           summary=True, extra_topics=(), imu_schema=bags.IMU_TYPE, spec=SPEC):
    """A contract bag written with mcap's Writer directly (so chunking and summary vary)."""
    recs = _imu_records(spec)
    with open(path, "wb") as fh:
        kw = {} if summary else dict(use_statistics=False, use_summary_offsets=False,
                                     repeat_channels=False, repeat_schemas=False,
                                     index_types=IndexType.NONE)
        w = Writer(fh, compression=compression, chunk_size=chunk_size, use_chunking=chunking, **kw)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(imu_schema, "ros2msg", msgdefs.schema_text(imu_schema).encode())
        cid = w.register_channel(bags.IMU_TOPIC, "cdr", sid)
        extra = []
        for topic, type_name in extra_topics:
            s2 = w.register_schema(type_name, "ros2msg", msgdefs.schema_text(type_name).encode())
            extra.append(w.register_channel(topic, "cdr", s2))
        for i, (t, data) in enumerate(recs):
            w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=i)
            for c in extra:
                w.add_message(c, log_time=t, data=data, publish_time=t, sequence=i)
        w.finish()
    return [d for _t, d in recs]


def _records(data: bytes):
    """(opcode, start, end) of the top-level records, by the MCAP framing (spec, not our reader)."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, pos + 9 + n))
        pos += 9 + n
        if op == 0x02:  # footer
            break
    return out


def _cut_offsets(data: bytes, n_sampled: int = 200):
    rng = random.Random(2015)
    offs = {rng.randrange(0, len(data) + 1) for _ in range(n_sampled)}
    for _op, a, b in _records(data):
        offs.update({a + 1, a + 9, b - 1, b})
    offs.update(range(0, 20))
    return sorted(o for o in offs if 0 <= o <= len(data))


def _read(path):
    rep = bags.ReadReport(str(path))
    got = [m.data for m in bags.read_messages(path, {bags.IMU_TOPIC: bags.IMU_TYPE}, rep)]
    return got, rep


@pytest.mark.parametrize("chunking", [True, False], ids=["chunked", "unchunked"])
def test_truncation_at_every_sampled_offset_recovers_exactly_the_intact_messages(tmp_path, chunking):
    src = tmp_path / "b.mcap"
    msgs = _write(src, chunking=chunking)
    data = src.read_bytes()
    ends = [data.find(m) + len(m) for m in msgs]
    assert all(e > len(m) for e, m in zip(ends, msgs)) and ends == sorted(ends)
    cut = tmp_path / "cut.mcap"
    offsets = _cut_offsets(data)
    assert len(offsets) > 250
    for k in offsets:
        cut.write_bytes(data[:k])
        if k < 8:
            with pytest.raises(bags.BagError):  # not even the magic: not an MCAP file
                _read(cut)
            continue
        got, rep = _read(cut)
        want = sum(1 for e in ends if e <= k)
        assert got == msgs[:want], f"cut at {k}: {len(got)} read, {want} intact"
        if want < len(msgs):
            assert not rep.complete and rep.problems, k
        if k < len(data):
            assert rep.problems, f"cut at {k} of {len(data)} not reported"


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4], ids=["zstd", "lz4"])
def test_truncated_compressed_chunks_give_a_growing_prefix(tmp_path, compression):
    src = tmp_path / "z.mcap"
    # one chunk of ~0.7 MB uncompressed (rosbag2's default chunk is 768 KiB): the compressors
    # frame it in blocks of 64-128 KiB, so a cut loses at most the block it falls in
    long = StreamSpec(rate_hz=2000.0, duration_s=1.0, seed=3, impacts=SPEC.impacts)
    msgs = _write(src, compression=compression, chunk_size=4 * 2**20, spec=long)
    data = src.read_bytes()
    chunks = [(a, b) for op, a, b in _records(data) if op == 0x06]
    counts = []
    cut = tmp_path / "cut.mcap"
    for k in _cut_offsets(data, 200):
        if k < 8:
            continue
        cut.write_bytes(data[:k])
        got, rep = _read(cut)
        assert got == msgs[:len(got)], k  # a prefix, never a reordering or a wrong message
        counts.append((k, len(got)))
        if all(b <= k for _a, b in chunks):
            assert len(got) == len(msgs), k
    assert [n for _k, n in counts] == sorted(n for _k, n in counts)
    # a cut inside the (single) chunk still yields the part before it, not nothing
    assert len(chunks) == 1
    inside = [n for k, n in counts if chunks[0][0] + 2000 < k < chunks[0][1] - 2000]
    assert inside and max(inside) > 0


def test_garbage_appended_and_foreign_files(tmp_path):
    src = tmp_path / "g.mcap"
    msgs = _write(src)
    src.write_bytes(src.read_bytes() + bytes(range(256)) * 40)
    got, rep = _read(src)
    assert got == msgs and rep.complete
    assert any("garbage appended" in p for p in rep.problems)
    # garbage where the data section should go on: everything before it is kept
    g2 = tmp_path / "g2.mcap"
    data = src.read_bytes()
    first_chunk_end = next(b for op, _a, b in _records(data) if op == 0x06)
    g2.write_bytes(data[:first_chunk_end] + b"\xff" * 9 + b"garbage" * 100)
    got, rep = _read(g2)
    assert 0 < len(got) < len(msgs) and got == msgs[:len(got)] and not rep.complete


def _chunk_payload(rec: bytes) -> bytes:
    """The uncompressed records of one chunk record (parsed by the spec, for the oracle)."""
    body = rec[9:]
    _s, _e, usize, _crc, clen = struct.unpack_from("<QQQII", body, 0)
    comp = body[32:32 + clen].decode()
    (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
    raw = body[40 + clen:40 + clen + dlen]
    if comp == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
    return raw


def _crc_ok_chunks(data: bytes):
    return [(a, b) for op, a, b in _records(data) if op == 0x06]


@pytest.mark.parametrize("damage", ["crc", "zstd"])
def test_a_damaged_chunk_is_skipped_and_reading_goes_on(tmp_path, damage):
    src = tmp_path / "d.mcap"
    comp = CompressionType.NONE if damage == "crc" else CompressionType.ZSTD
    msgs = _write(src, compression=comp, chunk_size=4096)
    data = bytearray(src.read_bytes())
    chunks = _crc_ok_chunks(bytes(data))
    assert len(chunks) >= 3
    a, b = chunks[1]
    lost_ids = {m for m in msgs if m in _chunk_payload(bytes(data[a:b]))}
    assert lost_ids and len(lost_ids) < len(msgs) // 2
    mid = (a + b) // 2
    data[mid] ^= 0x5A  # one flipped byte inside the chunk's records
    data[mid + 1] ^= 0xA5
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    got, rep = _read(bad)
    assert not rep.complete
    note = " ".join(rep.problems)
    assert ("CRC" in note) if damage == "crc" else ("CRC" in note or "decompress" in note), note
    assert "reading went on" in note
    assert got == [m for m in msgs if m not in lost_ids]  # only that chunk is lost, in order
    # evaluate (whatever reader it uses) neither takes the damaged chunk's bytes for samples
    # nor stops at it, and says so
    s = evaluate(str(bad), str(tmp_path / "out"), PipelineConfig(), report=False)
    (b,) = s["bags"]
    assert b["samples_in"] == len(msgs) - len(lost_ids) and not b["read_complete"]
    assert "reading went on" in " ".join(b["notes"])


def test_missing_summary_and_cut_before_summary(tmp_path):
    ns = tmp_path / "nosummary.mcap"
    msgs = _write(ns, summary=False)
    got, rep = _read(ns)
    assert got == msgs and rep.complete and not rep.problems
    full = tmp_path / "full.mcap"
    _write(full)
    data = full.read_bytes()
    data_end = next(b for op, _a, b in _records(data) if op == 0x0F)
    assert data_end < len(data) - 100  # there is a summary after the data end
    cut = tmp_path / "cut_summary.mcap"
    cut.write_bytes(data[:data_end + 40])
    got, rep = _read(cut)
    assert got == msgs and rep.complete
    assert any("summary section" in p and "every message was read" in p for p in rep.problems)
    # evaluate says it per bag, in summary.json and report.md
    out = tmp_path / "out"
    s = evaluate(str(cut), str(out), PipelineConfig())
    (b,) = s["bags"]
    assert b["read_complete"] and b["samples_in"] == len(msgs)
    assert any("summary section" in n for n in b["notes"])
    assert "summary section" in (out / "report.md").read_text()


def test_foreign_schema_on_a_contract_topic(tmp_path):
    both = tmp_path / "both.mcap"
    msgs = _write(both, extra_topics=[(bags.REFERENCE_TOPIC, bags.VECTOR3_STAMPED_TYPE),
                                      ("/vendor/raw", bags.IMU_TYPE)])
    out = tmp_path / "o"
    s = evaluate(str(both), str(out), PipelineConfig(), report=False)
    (b,) = s["bags"]
    assert b["samples_in"] == len(msgs)
    notes = " ".join(b["notes"])
    assert "/vendor/raw" in notes  # unknown topics ignored, said
    only = tmp_path / "foreign_imu.mcap"
    _write(only, imu_schema=bags.VECTOR3_STAMPED_TYPE)
    r = _cli(["evaluate", str(only), "-o", str(tmp_path / "o2")])
    assert r.returncode == 2 and _one_error(r)
    assert "schema geometry_msgs/msg/Vector3Stamped, contract says sensor_msgs/msg/Imu" in r.stderr


def _cli(args, timeout=60):
    return subprocess.run([str(BIN / "brain-motion"), *args], capture_output=True, text=True,
                          timeout=timeout)


def _one_error(r) -> bool:
    lines = r.stderr.strip().splitlines()
    return "Traceback" not in r.stderr and sum(": error:" in ln for ln in lines) == 1


def test_evaluate_cli_exit_status_on_damaged_bags(tmp_path):
    """Never hangs (timeout), never a traceback: 0 with >= 1 usable sample, 2 with one line if none."""
    src = tmp_path / "src.mcap"
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=8192)
    data = src.read_bytes()
    chunks = [(a, b) for op, a, b in _records(data) if op == 0x06]
    cases = {
        "zero": (b"", 2, "empty file"),
        "text": (b"this is not a bag\n" * 20, 2, "not an MCAP file"),
        "cut_in_first_chunk_header": (data[:chunks[0][0] + 20], 2, "no sensor_msgs/msg/Imu"),
        "cut_after_two_chunks": (data[:chunks[1][1] + 5], 0, None),
    }
    for name, (content, rc, why) in cases.items():
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(content)
        r = _cli(["evaluate", str(p), "-o", str(tmp_path / f"out_{name}"), "--quiet"])
        assert r.returncode == rc, (name, r.stderr)
        assert "Traceback" not in r.stderr, (name, r.stderr)
        if rc == 2:
            assert _one_error(r) and why in r.stderr, (name, r.stderr)
            assert not list((tmp_path / f"out_{name}").glob("*.mcap")) if (tmp_path / f"out_{name}").exists() else True
        else:
            summary = json.loads((tmp_path / f"out_{name}" / "summary.json").read_text())
            (b,) = summary["bags"]
            assert 0 < b["samples_in"] <= len(msgs)
            if name == "cut_after_two_chunks":
                assert not b["read_complete"] and "truncated" in " ".join(b["notes"])
                assert "truncated" in r.stderr  # said on the terminal too
                assert "truncated" in (tmp_path / f"out_{name}" / "report.md").read_text()


def test_in_process_evaluate_over_many_cuts_never_raises(tmp_path):
    src = tmp_path / "src.mcap"
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=4096)
    data = src.read_bytes()
    d = tmp_path / "cuts"
    d.mkdir()
    rng = random.Random(11)
    data_end = next(b for op, _a, b in _records(data) if op == 0x0F)
    offs = sorted({rng.randrange(8, len(data)) for _ in range(25)})
    for k in offs:
        (d / f"cut_{k:06d}.mcap").write_bytes(data[:k])
    s = evaluate(str(d), str(tmp_path / "out"), PipelineConfig(), report=False)
    assert len(s["bags"]) == len(offs)
    prev = 0
    for k, b in zip(offs, s["bags"]):
        if "error" in b:
            assert "no sensor_msgs/msg/Imu message" in b["error"] and prev == 0, (k, b["error"])
            continue
        assert b["samples_in"] >= prev and b["samples_in"] == b["processed"]
        if k < data_end:
            assert b["samples_in"] < len(msgs) and not b["read_complete"], k
        else:  # cut in the summary: every message was read, the missing index is noted
            assert b["samples_in"] == len(msgs) and b["read_complete"] and b["notes"], k
        prev = b["samples_in"]
    assert prev > 0


# -- atomic outputs: SIGKILL part-way, then resume ------------------------------------------
def _bag_dir(d: Path, n: int = 10) -> list[str]:
    d.mkdir()
    names = []
    for i in range(n):
        # impacts in three of them (each impact adds a figure to report.md, and time)
        spec = StreamSpec(rate_hz=2000.0, duration_s=1.0, seed=100 + i,
                          impacts=[ImpactSpec(0.2, 1000.0 + 400.0 * i, 0.010, 20.0 + 3 * i)]
                          if i in (0, 4, 9) else [])
        write_stream_bag(d / f"bag{i:02d}.mcap", spec)
        names.append(f"bag{i:02d}")
    return names


def _comparable(summary: dict) -> list:
    keep = []
    for b in summary["bags"]:
        keep.append({k: v for k, v in b.items() if k not in ("path", "output", "input_id", "figures")})
    return keep


def test_sigkill_mid_run_leaves_only_complete_outputs_and_a_rerun_completes(tmp_path):
    names = _bag_dir(tmp_path / "in")
    clean = tmp_path / "clean"
    evaluate(str(tmp_path / "in"), str(clean), PipelineConfig(), report=False)
    out = tmp_path / "out"
    p = subprocess.Popen([str(BIN / "brain-motion"), "evaluate", str(tmp_path / "in"), "-o", str(out),
                          "--jobs", "1", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        # the resume state (a journal line appended after each bag's output) has one: kill
        journal = out / "evaluated.jsonl"
        if journal.exists() and journal.read_text().count("\n") >= 1:
            break
        time.sleep(0.005)
    assert p.poll() is None, "evaluate finished before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    finals = sorted(out.glob("*.mcap"))
    assert 1 <= len(finals) < len(names), [f.name for f in finals]
    for f in finals:  # every output under its final name is a complete, readable MCAP
        rep = bags.ReadReport(str(f))
        n = sum(1 for _ in bags.read_messages(f, None, rep))
        assert rep.complete and not rep.problems, (f.name, rep.problems)
        assert f.read_bytes() == (clean / f.name).read_bytes() and n > 0
    assert not (out / "summary.json").exists() or json.loads((out / "summary.json").read_text())
    left = sorted(x.name for x in out.glob("*.partial"))  # allowed, must be cleaned by the rerun
    done_at_kill = _read_journal(out)

    r = _cli(["evaluate", str(tmp_path / "in"), "-o", str(out), "--jobs", "1"], 300)
    assert r.returncode == 0, r.stderr
    assert not list(out.rglob("*.partial")), left
    got = json.loads((out / "summary.json").read_text())
    want = json.loads((clean / "summary.json").read_text())
    # resumed: what the killed run had recorded as done is not redone (an output renamed in
    # place but not yet recorded is evaluated again: same bytes)
    assert got["skipped_already_evaluated"] == len(done_at_kill) >= 1
    assert _comparable(got) == _comparable(want)
    assert got["impacts"] == want["impacts"]
    for n in names:
        assert (out / f"{n}.mcap").read_bytes() == (clean / f"{n}.mcap").read_bytes(), n
    # a changed input is evaluated again, not taken from the resume state
    time.sleep(0.01)
    write_stream_bag(tmp_path / "in" / "bag03.mcap",
                     StreamSpec(rate_hz=2000.0, duration_s=0.5, seed=5,
                                impacts=[ImpactSpec(0.2, 2500.0, 0.010, 25.0)]))
    s = evaluate(str(tmp_path / "in"), str(out), PipelineConfig(), report=False)
    assert s["skipped_already_evaluated"] == len(names) - 1
    assert next(b for b in s["bags"] if b["bag"] == "bag03")["samples_in"] == 1000


def test_a_damaged_record_length_resumes_at_the_next_indexed_chunk(tmp_path):
    """A corrupted length field would end a linear pass; with the footer and summary intact,
    the reader goes on at the next chunk of the chunk index: only the damaged chunk is lost."""
    src = tmp_path / "l.mcap"
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=4096)
    data = bytearray(src.read_bytes())
    chunks = _crc_ok_chunks(bytes(data))
    a, b = chunks[1]
    lost = {m for m in msgs if m in _chunk_payload(bytes(data[a:b]))}
    struct.pack_into("<Q", data, a + 1, 2**40)  # the chunk's length: far past the end
    bad = tmp_path / "bad_len.mcap"
    bad.write_bytes(bytes(data))
    got, rep = _read(bad)
    assert got == [m for m in msgs if m not in lost] and lost
    assert not rep.complete and any("resumed at byte" in p for p in rep.problems), rep.problems
    # without an index to resume from (the summary is gone) it stops there, keeping the prefix
    nosum = tmp_path / "nosum.mcap"
    _write(nosum, compression=CompressionType.ZSTD, chunk_size=4096, summary=False)
    d2 = bytearray(nosum.read_bytes())
    a2, _b2 = _crc_ok_chunks(bytes(d2))[1]
    struct.pack_into("<Q", d2, a2 + 1, 2**40)
    nosum.write_bytes(bytes(d2))
    got2, rep2 = _read(nosum)
    assert 0 < len(got2) < len(msgs) - len(lost) and got2 == msgs[:len(got2)]
    assert not rep2.complete


def test_a_damaged_first_chunk_does_not_take_the_channel_with_it(tmp_path):
    """The first chunk holds the schema and channel records; when it fails its CRC the
    later chunks' messages are typed from the summary's copies, not dropped as unknown."""
    src = tmp_path / "c.mcap"
    msgs = _write(src, compression=CompressionType.ZSTD, chunk_size=4096)
    data = bytearray(src.read_bytes())
    a, b = _crc_ok_chunks(bytes(data))[0]
    lost = {m for m in msgs if m in _chunk_payload(bytes(data[a:b]))}
    data[b - 40] ^= 0x10
    bad = tmp_path / "bad_first.mcap"
    bad.write_bytes(bytes(data))
    got, rep = _read(bad)
    assert got == [m for m in msgs if m not in lost] and len(got) > len(msgs) // 2
    assert any("taken from the summary" in p for p in rep.problems)


def test_a_bag_whose_every_sample_is_rejected_is_unusable(tmp_path):
    src = tmp_path / "wrong_frame.mcap"
    msgs = _write(src)
    cfg = PipelineConfig.from_flat({"sensor_frame_id": "headband"})  # the bag says mouthguard
    s = evaluate(str(src), str(tmp_path / "o"), cfg, report=False)
    (b,) = s["bags"]
    assert f"{len(msgs)} read, all rejected (wrong_frame {len(msgs)})" in b["error"]
    assert not list((tmp_path / "o").glob("*.mcap*"))  # no output bag, no .partial


def test_resume_journal_survives_a_torn_line_and_is_compacted(tmp_path):
    names = _bag_dir(tmp_path / "in")
    out = tmp_path / "out"
    first = evaluate(str(tmp_path / "in"), str(out), PipelineConfig(), report=False)
    lines = (out / JOURNAL).read_text().splitlines()
    assert len(lines) == len(names)  # one line per bag after the run (compacted)
    # a kill in the middle of an append leaves a torn last line: it is ignored, and the
    # bag it named (here: the first one, whose line we drop) is evaluated again
    torn = "\n".join(lines[1:]) + "\n" + lines[0][: len(lines[0]) // 2]
    (out / JOURNAL).write_text(torn)
    assert len(_read_journal(out)) == len(names) - 1
    again = evaluate(str(tmp_path / "in"), str(out), PipelineConfig(), report=False)
    assert again["skipped_already_evaluated"] == len(names) - 1
    assert again["impacts"] == first["impacts"]
    assert len((out / JOURNAL).read_text().splitlines()) == len(names)
    # the single-file resume state of older versions is still honoured, then replaced
    legacy = {k: v for k, v in _read_journal(out).items()}
    (out / JOURNAL).unlink()
    (out / "evaluated.json").write_text(json.dumps(legacy))
    third = evaluate(str(tmp_path / "in"), str(out), PipelineConfig(), report=False)
    assert third["skipped_already_evaluated"] == len(names)
    assert not (out / "evaluated.json").exists() and (out / JOURNAL).exists()
