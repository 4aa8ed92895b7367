"""Fast MCAP writer for the offline evaluation's output (``/brain/state``, ``/brain/injury_risk``,
``/diagnostics``).

``bags.BagWriter`` (mcap's ``Writer``) costs about 4 us per message in Python. This
module writes the same records in bulk: the ``BrainState`` messages are encoded with
numpy (``cdr.encode_brain_states``, byte-identical to ``cdr.encode_brain_state``, the
per-plane fields included), their MCAP message records are built as one array, the (few)
``InjuryRisk`` and ``/diagnostics`` records are spliced in at their place in the output
order, and the stream is cut into chunks of about 1 MiB with message indexes, chunk
indexes, statistics and summary offsets, as mcap's ``Writer`` lays them out (profile
ros2, full ros2msg schemas, CRCs of chunks and summary; tests read the result back with
mcap, mcap-ros2-support and rosbags). Chunks are lz4-compressed by default (zstd costs
more per sample than the whole pipeline saves). ``EvaluationWriter`` takes the output
piece by piece (streaming evaluate: memory holds about one chunk) and writes the same
file whatever the pieces are; ``write_evaluation`` is one piece. Like ``BagWriter`` it is
atomic: data go to ``<name>.partial``, renamed over the target at the end.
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
#: every output bag declares these channels (in the first chunk, as mcap's Writer lays
#: out a file whose channels are all registered before its first message): the topic of
#: the first record first, then the others in this order (the order of first use in a
#: usual bag: states, a status each second, risks at impacts)
_TOPICS = (STATE_TOPIC, DIAGNOSTICS_TOPIC, RISK_TOPIC)
_TYPES = {STATE_TOPIC: STATE_TYPE, RISK_TOPIC: RISK_TYPE, DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE}


def write_evaluation(path, frame_id: str, model: str, states, state_log_ns, risks,
                     compression: str = "lz4", diagnostics=()) -> int:
    """Write ``path`` (MCAP): ``states`` (StateRecords, in output order) with log times
    ``state_log_ns`` (int64 array), and ``risks``: ``(after, log_ns, RiskRecord)`` in output
    order, each written right after the first ``after`` states. Returns messages written.

    diagnostics: ``(after, log_ns, DiagnosticArray CDR bytes, risks_before)`` in output
    order, each written after the first ``after`` states and ``risks_before`` risks.

    compression: chunk compression, "lz4" (default: about 10x faster to write than zstd
    for these records, files about 15 % larger), "zstd" (as ``BagWriter``) or "none".
    The same as one :meth:`EvaluationWriter.add` of everything.
    """
    w = EvaluationWriter(path, frame_id, model, compression)
    try:
        w.add(states, state_log_ns, risks, diagnostics)
        return w.close()
    except BaseException:
        w.abort()
        raise


def state_columns(states) -> tuple:
    """StateRecords as columns without a Python object per state: ``(stamp_ns int64 (N,),
    every field as float64 (N, fields), impact_id int64 (N,))`` (the int fields taken
    exactly, apart; the output bag's encoder and the report's figures both use them)."""
    n_s = len(states)
    nf = len(states[0]) if n_s else 15
    flat = np.fromiter(chain.from_iterable(states), dtype=np.float64,
                       count=nf * n_s).reshape(n_s, nf)
    return (np.fromiter(map(itemgetter(0), states), dtype=np.int64, count=n_s), flat,
            np.fromiter(map(itemgetter(8), states), dtype=np.int64, count=n_s))


class EvaluationWriter:
    """The evaluation's output bag written as it goes (streaming): :meth:`add` the output
    of each piece of the input, :meth:`close` at the end. Full chunks (about CHUNK_SIZE,
    cut where mcap's Writer cuts them) are compressed and written as soon as the records
    after them exist, so memory holds at most about one chunk of records; the file is the
    same whatever the pieces are (tests/test_streaming.py). The three channels,
    /brain/state, /diagnostics and /brain/injury_risk, are declared in the first chunk
    (the first record's first, see ``_TOPICS``), also when one of them never gets a
    message. Atomic, as ``BagWriter``: data go to ``<name>.partial``, renamed over the
    target by :meth:`close`.
    """

    def __init__(self, path, frame_id: str, model: str, compression: str = "lz4"):
        if compression == "lz4":
            import lz4.frame
            self._compress, self._comp = lz4.frame.compress, "lz4"
        elif compression == "zstd":
            import zstandard
            self._compress, self._comp = zstandard.compress, "zstd"
        elif compression == "none":
            self._compress, self._comp = bytes, ""
        else:
            raise ValueError(f"compression must be lz4, zstd or none, got {compression!r}")
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frame_id, self.model = frame_id, model
        self._tmp = self.path.with_name(self.path.name + ".partial")
        self._fh = open(self._tmp, "wb")
        try:
            self._rb = RecordBuilder()
            self._fh.write(_MAGIC)
            Header(profile="ros2", library="brain_motion").write(self._rb)
            self._fh.write(self._rb.end())
        except BaseException:
            self.abort()
            raise
        self._cid = None  # topic -> channel id, fixed by the first record
        self._schemas, self._channels, self._order = [], [], []
        self._prefix = b""
        self._first_chunk = True
        # records written to the pending buffer but not yet to a chunk
        self._data = bytearray()
        self._off = np.zeros(0, np.int64)   # offsets in self._data
        self._end = np.zeros(0, np.int64)
        self._log = np.zeros(0, np.int64)
        self._ch = np.zeros(0, np.int64)
        self._n_state = 0
        self._seqs = dict.fromkeys(_TOPICS, 0)  # messages so far per topic (their sequence)
        self._counts: dict = {}
        self._t_min = None
        self._t_max = None
        self._chunk_indexes = []
        self._n_rec = 0

    def _declare(self, first_topic: str) -> None:
        from mcap.data_stream import RecordBuilder
        from mcap.records import Channel, Schema
        self._order = [first_topic] + [t for t in _TOPICS if t != first_topic]
        self._cid = {}
        for i, topic in enumerate(self._order, start=1):
            self._schemas.append(Schema(id=i, name=_TYPES[topic], encoding="ros2msg",
                                        data=msgdefs.schema_text(_TYPES[topic]).encode("utf-8")))
            self._channels.append(Channel(id=i, topic=topic, message_encoding="cdr", schema_id=i,
                                          metadata={"offered_qos_profiles": ""}))
            self._cid[topic] = i
        prefix = RecordBuilder()
        for x in self._schemas:
            x.write(prefix)
        for x in self._channels:
            x.write(prefix)
        self._prefix = prefix.end()

    def add(self, states, state_log_ns, risks, diagnostics=(), columns=None) -> None:
        """The output of one piece: StateRecords in output order with their log times,
        ``(after, log_ns, RiskRecord)`` with ``after`` counted within this piece, and
        ``(after, log_ns, DiagnosticArray bytes, risks_before)`` (``after`` and
        ``risks_before`` counted within this piece). ``columns``: :func:`state_columns`
        of ``states`` if the caller has them already."""
        n_s = len(states)
        frame_id, model = self.frame_id, self.model
        # -- the records between states (risks, diagnostics), in output order -----------
        extras = []  # (after, log ns, topic, encoded message)
        ri, n_risk = 0, len(risks)
        for after_d, t_d, b_d, nr in list(diagnostics) + [(None, None, None, n_risk)]:
            while ri < nr:
                a_r, t_r, r = risks[ri]
                extras.append((a_r, t_r, RISK_TOPIC,
                               cdr.encode_injury_risk(r.stamp_ns, frame_id, *r[1:])))
                ri += 1
            if b_d is not None:
                extras.append((after_d, t_d, DIAGNOSTICS_TOPIC, b_d))
        n_r = len(extras)
        if not n_s and not n_r:
            return
        if self._cid is None:
            self._declare(STATE_TOPIC if n_s and (not n_r or extras[0][0] > 0) else extras[0][2])
        cid = self._cid
        if n_s:
            # columns without a Python object per state (fields 1..7 and 9..14 are floats;
            # the int fields are taken exactly, apart)
            stamps, flat, impact_ids = columns if columns is not None else state_columns(states)
            nf = flat.shape[1]
            body = cdr.encode_brain_states(stamps, flat[:, 1:8], impact_ids, frame_id,
                                           model, flat[:, 9:15] if nf > 9 else None)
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
            head["seq"] = (np.arange(n_s, dtype=np.int64) + self._n_state).astype(np.uint32)
            head["log"] = lt
            head["pub"] = lt
            recs[:, _MSG_HEAD.size:] = body
            stream = recs.reshape(-1)
        else:
            size = 0
            lt = np.zeros(0, np.int64)
            stream = np.zeros(0, np.uint8)
        risk_bytes = []
        seqs = self._seqs
        for _after, t, topic, d in extras:
            risk_bytes.append(_MSG_HEAD.pack(_OP_MESSAGE, _MSG_HEAD.size - 9 + len(d),
                                             cid[topic], seqs[topic], int(t), int(t)) + d)
            seqs[topic] += 1
        after = np.array([a for a, _t, _tp, _d in extras], dtype=np.int64)
        rsize = np.array([len(b) for b in risk_bytes], dtype=np.int64)
        # offsets in this piece's record stream
        before = np.concatenate([[0], np.cumsum(rsize)])  # extra bytes before extra j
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
        rec_off = np.concatenate([s_off, r_off])
        rec_end = np.concatenate([s_off + size, r_off + rsize])
        rec_log = np.concatenate([lt, np.array([int(t) for _a, t, _tp, _d in extras],
                                               dtype=np.int64)])
        rec_ch = np.concatenate([np.full(n_s, cid[STATE_TOPIC], np.int64),
                                 np.array([cid[tp] for _a, _t, tp, _d in extras], dtype=np.int64)])
        srt = np.argsort(rec_off, kind="stable")
        base = len(self._data)
        self._data += data
        self._off = np.concatenate([self._off, rec_off[srt] + base])
        self._end = np.concatenate([self._end, rec_end[srt] + base])
        self._log = np.concatenate([self._log, rec_log[srt]])
        self._ch = np.concatenate([self._ch, rec_ch[srt]])
        self._n_state += n_s
        if n_s:
            self._counts[cid[STATE_TOPIC]] = self._counts.get(cid[STATE_TOPIC], 0) + n_s
        for _a, _t, tp, _d in extras:
            self._counts[cid[tp]] = self._counts.get(cid[tp], 0) + 1
        if len(rec_log):
            lo, hi = int(rec_log.min()), int(rec_log.max())
            self._t_min = lo if self._t_min is None else min(self._t_min, lo)
            self._t_max = hi if self._t_max is None else max(self._t_max, hi)
        self._flush(final=False)

    def _flush(self, final: bool) -> None:
        """Write the pending records as chunks; unless ``final``, only chunks whose end is
        known (the record that takes a chunk past CHUNK_SIZE is there)."""
        n = len(self._off)
        i = 0
        while i < n:
            start = int(self._off[i])
            pre = self._prefix if self._first_chunk else b""
            # like mcap's Writer: a chunk ends after the record that takes it past CHUNK_SIZE
            j = int(np.searchsorted(self._end, start + CHUNK_SIZE - len(pre), side="right"))
            if j >= n and not final:
                break  # the chunk's last record may still come
            j = min(max(j + 1, i + 1), n)
            self._chunk(i, j, pre)
            self._first_chunk = False
            i = j
        if i:
            cut = int(self._off[i]) if i < n else len(self._data)
            del self._data[:cut]
            self._off = self._off[i:] - cut
            self._end = self._end[i:] - cut
            self._log = self._log[i:]
            self._ch = self._ch[i:]

    def _chunk(self, i: int, j: int, pre: bytes) -> None:
        from mcap.records import Chunk, ChunkIndex
        fh, rb = self._fh, self._rb
        start = int(self._off[i])
        stop = int(self._end[j - 1])
        chunk_data = pre + bytes(self._data[start:stop])
        offs = self._off[i:j] - start + len(pre)
        logs = self._log[i:j]
        chs = self._ch[i:j]
        compressed = self._compress(chunk_data)
        chunk = Chunk(compression=self._comp, data=compressed,
                      message_start_time=int(logs.min()), message_end_time=int(logs.max()),
                      uncompressed_crc=zlib.crc32(chunk_data),
                      uncompressed_size=len(chunk_data))
        chunk_start = fh.tell()
        chunk.write(rb)
        fh.write(rb.end())
        chunk_length = fh.tell() - chunk_start
        index_start = fh.tell()
        index_offsets = {}
        for topic in self._order:
            c = self._cid[topic]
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
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=index_offsets,
            message_index_length=fh.tell() - index_start, compression=self._comp,
            compressed_size=len(compressed), uncompressed_size=len(chunk_data)))
        self._n_rec += j - i

    def close(self) -> int:
        """Write the last chunk and the summary; rename into place. Returns messages written."""
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
        self._flush(final=True)
        fh, rb = self._fh, self._rb
        try:
            DataEnd(0).write(rb)
            fh.write(rb.end())
            # -- summary, as mcap's Writer.finish() lays it out -----------------------------
            summary_start = fh.tell()
            sb = RecordBuilder()
            offsets = []

            def group(opcode, items):
                g0 = sb.count
                for it in items:
                    it.write(sb)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                             group_length=sb.count - g0))

            stats = Statistics(
                message_count=self._n_rec, schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=0, metadata_count=0,
                chunk_count=len(self._chunk_indexes),
                message_start_time=self._t_min or 0, message_end_time=self._t_max or 0,
                channel_message_counts=dict(sorted(self._counts.items())))
            group(Opcode.SCHEMA, self._schemas)
            group(Opcode.CHANNEL, self._channels)
            group(Opcode.STATISTICS, [stats])
            group(Opcode.CHUNK_INDEX, self._chunk_indexes)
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
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self._n_rec

    def abort(self) -> None:
        """Drop the partial file (an error, or the caller starts again)."""
        if not self._fh.closed:
            self._fh.close()
        self._tmp.unlink(missing_ok=True)
