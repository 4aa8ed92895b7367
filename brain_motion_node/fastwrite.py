"""Fast MCAP writer for the offline evaluation's output (``/brain/state``, ``/brain/injury_risk``,
``/diagnostics``).

``bags.BagWriter`` (mcap's ``Writer``) costs about 4 us per message in Python. The
evaluation knows all its output at the end of a bag, so this module writes the same
records in bulk: the ``BrainState`` messages are encoded with numpy
(``cdr.encode_brain_states``, byte-identical to ``cdr.encode_brain_state``), their MCAP
message records are built as one array, the (few) ``InjuryRisk`` records are spliced in
at their place in the output order (and so are the ``/diagnostics`` records), and the stream is cut into chunks of about 1 MiB,
zstd-compressed, with message indexes, chunk indexes, statistics and summary offsets, as
mcap's ``Writer`` lays them out (profile ros2, full ros2msg schemas, CRCs of chunks and
summary; tests read the result back with mcap, mcap-ros2-support and rosbags). Chunks are
lz4-compressed by default (zstd costs more per sample than the whole pipeline saves). Like
``BagWriter`` it is atomic: data go to ``<name>.partial``, renamed over the target at the
end.
"""

from __future__ import annotations

import os
import struct
import zlib
from itertools import chain
from operator import itemgetter
from pathlib import Path

import numpy as np

from . import cdr, msgdefs
from .bags import (DIAGNOSTICS_TOPIC, DIAGNOSTICS_TYPE, RISK_TOPIC, RISK_TYPE, STATE_TOPIC,
                   STATE_TYPE)

CHUNK_SIZE = 1024 * 1024
_MAGIC = b"\x89MCAP0\r\n"
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07


def write_evaluation(path, frame_id: str, model: str, states, state_log_ns, risks,
                     compression: str = "lz4", diagnostics=()) -> int:
    """Write ``path`` (MCAP): ``states`` (StateRecords, in output order) with log times
    ``state_log_ns`` (int64 array), and ``risks``: ``(after, log_ns, RiskRecord)`` in output
    order, each written right after the first ``after`` states. Returns messages written.

    diagnostics: ``(after, log_ns, DiagnosticArray CDR bytes, risks_before)`` in output
    order, each written after the first ``after`` states and ``risks_before`` risks.

    compression: chunk compression, "lz4" (default: about 10x faster to write than zstd
    for these records, files about 15 % larger), "zstd" (as ``BagWriter``) or "none".
    """
    if compression == "lz4":
        import lz4.frame
        compress, comp_name = lz4.frame.compress, "lz4"
    elif compression == "zstd":
        import zstandard
        compress, comp_name = zstandard.compress, "zstd"
    elif compression == "none":
        compress, comp_name = bytes, ""
    else:
        raise ValueError(f"compression must be lz4, zstd or none, got {compression!r}")
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Schema,
                              Statistics, SummaryOffset)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n_s = len(states)
    n_r = len(risks)

    # -- the records between states (risks, diagnostics), in output order ---------------
    extras = []  # (after, log ns, topic, encoded message)
    ri = 0
    for after_d, t_d, b_d, nr in list(diagnostics) + [(None, None, None, n_r)]:
        while ri < nr:
            a_r, t_r, r = risks[ri]
            extras.append((a_r, t_r, RISK_TOPIC,
                           cdr.encode_injury_risk(r.stamp_ns, frame_id, *r[1:])))
            ri += 1
        if b_d is not None:
            extras.append((after_d, t_d, DIAGNOSTICS_TOPIC, b_d))
    n_r = len(extras)

    # -- channels, in order of first use (as BagWriter registers them) -----------------
    order = []
    for a_e, _t, topic, _b in extras:
        if n_s and a_e > 0 and STATE_TOPIC not in order:
            order.append(STATE_TOPIC)
        if topic not in order:
            order.append(topic)
    if n_s and STATE_TOPIC not in order:
        order.append(STATE_TOPIC)
    types = {STATE_TOPIC: STATE_TYPE, RISK_TOPIC: RISK_TYPE, DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE}
    schemas, channels, cid = [], [], {}
    for i, topic in enumerate(order, start=1):
        schemas.append(Schema(id=i, name=types[topic], encoding="ros2msg",
                              data=msgdefs.schema_text(types[topic]).encode("utf-8")))
        channels.append(Channel(id=i, topic=topic, message_encoding="cdr", schema_id=i,
                                metadata={"offered_qos_profiles": ""}))
        cid[topic] = i

    # -- the message records, in output order ------------------------------------------
    if n_s:
        # columns without a Python object per state (fields 1..7 and 9..14 are floats; the
        # int fields are taken exactly, apart)
        nf = len(states[0])
        flat = np.fromiter(chain.from_iterable(states), dtype=np.float64,
                           count=nf * n_s).reshape(n_s, nf)
        body = cdr.encode_brain_states(
            np.fromiter(map(itemgetter(0), states), dtype=np.int64, count=n_s),
            flat[:, 1:8],
            np.fromiter(map(itemgetter(8), states), dtype=np.int64, count=n_s), frame_id, model,
            flat[:, 9:15] if nf > 9 else None)
        data_len = body.shape[1]
        size = _MSG_HEAD.size + data_len
        recs = np.empty((n_s, size), np.uint8)
        dt = np.dtype({"names": ["op", "len", "ch", "seq", "log", "pub"],
                       "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
                       "offsets": [0, 1, 9, 11, 15, 23], "itemsize": size})
        head = recs.reshape(-1).view(dt)
        lt = np.asarray(state_log_ns, dtype=np.int64)
        head["op"] = _OP_MESSAGE
        head["len"] = size - 9
        head["ch"] = cid[STATE_TOPIC]
        head["seq"] = np.arange(n_s, dtype=np.uint32)
        head["log"] = lt
        head["pub"] = lt
        recs[:, _MSG_HEAD.size:] = body
        stream = recs.reshape(-1)
    else:
        size = 0
        lt = np.zeros(0, np.int64)
        stream = np.zeros(0, np.uint8)
    risk_bytes = []
    seqs = dict.fromkeys(order, 0)
    for _after, t, topic, d in extras:
        risk_bytes.append(_MSG_HEAD.pack(_OP_MESSAGE, _MSG_HEAD.size - 9 + len(d),
                                         cid[topic], seqs[topic], int(t), int(t)) + d)
        seqs[topic] += 1
    after = np.array([a for a, _t, _tp, _d in extras], dtype=np.int64)
    rsize = np.array([len(b) for b in risk_bytes], dtype=np.int64)
    # offsets in the whole record stream
    before = np.concatenate([[0], np.cumsum(rsize)])  # risk bytes before risk j
    s_idx = np.arange(n_s, dtype=np.int64)
    s_off = s_idx * size + before[np.searchsorted(after, s_idx, side="right")]
    r_off = after * size + before[:-1]
    if n_r:
        pieces, prev = [], 0
        raw = memoryview(stream) if n_s else b""  # no copy before the join
        for j in range(n_r):
            a = int(after[j])
            pieces.append(raw[prev * size:a * size])
            pieces.append(risk_bytes[j])
            prev = a
        pieces.append(raw[prev * size:])
        data = b"".join(pieces)
    else:
        data = stream.tobytes()
    total = len(data)
    # all records by offset: (offset, end, log time, channel, record index)
    rec_off = np.concatenate([s_off, r_off])
    rec_end = np.concatenate([s_off + size, r_off + rsize])
    rec_log = np.concatenate([lt, np.array([int(t) for _a, t, _tp, _d in extras], dtype=np.int64)])
    rec_ch = np.concatenate([np.full(n_s, cid.get(STATE_TOPIC, 0), np.int64),
                             np.array([cid[tp] for _a, _t, tp, _d in extras], dtype=np.int64)])
    srt = np.argsort(rec_off, kind="stable")
    rec_off, rec_end, rec_log, rec_ch = rec_off[srt], rec_end[srt], rec_log[srt], rec_ch[srt]

    # -- the file ------------------------------------------------------------------------
    tmp = path.with_name(path.name + ".partial")
    fh = open(tmp, "wb")
    try:
        rb = RecordBuilder()
        fh.write(_MAGIC)
        Header(profile="ros2", library="brain_motion").write(rb)
        fh.write(rb.end())
        prefix = RecordBuilder()
        for s in schemas:
            s.write(prefix)
        for c in channels:
            c.write(prefix)
        prefix_bytes = prefix.end()
        chunk_indexes = []
        n_rec = len(rec_off)
        i = 0
        first = True
        while i < n_rec:
            start = int(rec_off[i])
            pre = prefix_bytes if first else b""
            # like mcap's Writer: a chunk ends after the record that takes it past CHUNK_SIZE
            j = int(np.searchsorted(rec_end, start + CHUNK_SIZE - len(pre), side="right"))
            j = min(max(j + 1, i + 1), n_rec)
            stop = int(rec_end[j - 1])
            chunk_data = pre + data[start:stop]
            offs = rec_off[i:j] - start + len(pre)
            logs = rec_log[i:j]
            chs = rec_ch[i:j]
            compressed = compress(chunk_data)
            chunk = Chunk(compression=comp_name, data=compressed,
                          message_start_time=int(logs.min()), message_end_time=int(logs.max()),
                          uncompressed_crc=zlib.crc32(chunk_data),
                          uncompressed_size=len(chunk_data))
            chunk_start = fh.tell()
            chunk.write(rb)
            fh.write(rb.end())
            chunk_length = fh.tell() - chunk_start
            index_start = fh.tell()
            index_offsets = {}
            for topic in order:
                c = cid[topic]
                m = chs == c
                if not m.any():
                    continue
                pairs = np.empty((int(m.sum()), 2), dtype="<u8")
                pairs[:, 0] = logs[m]
                pairs[:, 1] = offs[m]
                entries = pairs.tobytes()
                index_offsets[c] = fh.tell()
                fh.write(struct.pack("<BQHI", _OP_MESSAGE_INDEX, 2 + 4 + len(entries), c,
                                     len(entries)))
                fh.write(entries)
            chunk_indexes.append(ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time, chunk_start_offset=chunk_start,
                chunk_length=chunk_length, message_index_offsets=index_offsets,
                message_index_length=fh.tell() - index_start, compression=comp_name,
                compressed_size=len(compressed), uncompressed_size=len(chunk_data)))
            first = False
            i = j
        assert i == n_rec and (n_rec == 0 or int(rec_end[-1]) == total)
        DataEnd(0).write(rb)
        fh.write(rb.end())

        # -- summary, as mcap's Writer.finish() lays it out -------------------------------
        summary_start = fh.tell()
        sb = RecordBuilder()
        offsets = []

        def group(opcode, items):
            g0 = sb.count
            for it in items:
                it.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                         group_length=sb.count - g0))

        counts = {cid[t]: int((rec_ch == cid[t]).sum()) for t in order}
        stats = Statistics(
            message_count=n_rec, schema_count=len(schemas), channel_count=len(channels),
            attachment_count=0, metadata_count=0, chunk_count=len(chunk_indexes),
            message_start_time=int(rec_log.min()) if n_rec else 0,
            message_end_time=int(rec_log.max()) if n_rec else 0,
            channel_message_counts=counts)
        group(Opcode.SCHEMA, schemas)
        group(Opcode.CHANNEL, channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, [])
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     summary_offset_start), crc)
        fh.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(rb)
        fh.write(rb.end())
        fh.write(_MAGIC)
        fh.flush()
        os.fsync(fh.fileno())
        fh.close()
        os.replace(tmp, path)
    except BaseException:
        fh.close()
        tmp.unlink(missing_ok=True)
        raise
    return n_rec
