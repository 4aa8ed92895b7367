"""Fast read of ``/head/imu`` from MCAP bags: chunks parsed directly, Imu records decoded
with numpy (the offline evaluation's input path; docs/performance.md). A file-compressed
split (``.mcap.zstd``) is decompressed to a temporary copy first; rosbag2 sqlite3 storage
and per-message compression are read by ``bags.read_messages`` (the fallback below).

``bags.read_messages`` goes through mcap's ``StreamReader``, which builds a Python object
per record (about 5 us per message here) before ``cdr.decode_imu`` decodes it (another
5 us). For a well-formed bag this module does the same job in bulk:

- the file is walked record by record (opcode, length); chunks are decompressed with
  ``zstandard`` / ``lz4`` / not at all, as the chunk says;
- inside a chunk, consecutive message records of the same length (a topic of a
  fixed-layout type: every Imu with the same ``frame_id``) are found with a galloping
  check of their record headers and viewed as one 2-D uint8 array, one row per record;
- the rows of the wanted channels are decoded by ``cdr.decode_imu_rows`` (same values as
  ``cdr.decode_imu``, tested), rows of anything irregular one by one with ``decode_imu``.

Anything unusual -- no end magic, a truncated or oversized record, an unknown
compression, a chunk that does not decompress to its declared size, bytes after the
footer, any exception while parsing -- drops the fast result and the bag is read again by
``bags.read_messages`` (so damage tolerance, notes and the ``ReadReport`` are exactly
those of the normal reader). For a well-formed bag the ``ReadReport`` is filled as
``bags.read_messages`` fills it (counts per topic, ignored topics, foreign schemas).
Nothing in a bag is executed: records are parsed as data only.
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import bags, cdr

_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_CHUNK_HEAD = struct.Struct("<QQQI")
_RECORD_SIZE_LIMIT = 256 * 2**20  # as bags.read_messages' StreamReader
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
# message record: opcode u8, length u64, channel u16, sequence u32, log_time u64,
# publish_time u64, data
_MSG_HEAD = 31


class _Unusual(Exception):
    """The fast path does not handle this file; read it with bags.read_messages."""


@dataclass
class ImuColumns:
    """Decoded ``/head/imu`` samples, one list entry per message, in arrival order.

    ``stamp_ns[i]`` is None for a message that ``cdr.decode_imu`` rejects (malformed);
    the other fields of that entry are then None too. Vectors are sequences of floats as
    ``cdr.decode_imu`` gives them (gyro and accel 3, covariances 9, row-major).
    """

    log_time_ns: np.ndarray
    stamp_ns: list
    frame_id: list
    angular_velocity: list
    linear_acceleration: list
    angular_velocity_covariance: list
    linear_acceleration_covariance: list
    fast: bool  # True if the fast reader read every file of the bag

    def __len__(self) -> int:
        return len(self.stamp_ns)


def read_imu(path, report: bags.ReadReport, topic: str = bags.IMU_TOPIC,
             schema: str = bags.IMU_TYPE) -> ImuColumns:
    """Every ``topic`` message of the bag at ``path``, decoded, sorted by log time (stable).

    Fills ``report`` as ``bags.read_messages(path, {topic: schema}, report)`` does;
    raises ``bags.BagError`` as it does (e.g. not an MCAP file).
    """
    files = bags.resolve_bag_files(path)
    trial = bags.ReadReport(report.path)
    segments: list = []
    try:
        if bags.message_compression(path):
            raise _Unusual("messages compressed one by one")
        for f in files:
            with bags.storage_file(f) as g:  # a file-compressed split: decompressed copy
                _read_file(g, topic, schema, trial, segments)
        fast = True
    except _Unusual:
        fast = False
    except bags.BagError:
        raise
    except Exception:  # noqa: BLE001 - malformed bytes can raise anything: use the normal reader
        fast = False
    if fast:
        _merge(report, trial)
        cols = _decode_segments(segments)
    else:
        segments = []
        raw = []
        for m in bags.read_messages(path, {topic: schema}, report):
            raw.append(m)
        cols = _decode_raw(raw)
    lt, rest = cols
    order = None
    if len(lt) > 1 and not bool(np.all(lt[1:] >= lt[:-1])):
        order = np.argsort(lt, kind="stable")  # arrival order, as the node sees it
        lt = lt[order]
        idx = order.tolist()
        rest = [[col[i] for i in idx] for col in rest]
    return ImuColumns(lt, *rest, fast=fast)


def _merge(report: bags.ReadReport, trial: bags.ReadReport) -> None:
    for k, v in trial.messages_by_topic.items():
        report.messages_by_topic[k] = report.messages_by_topic.get(k, 0) + v
    for k, v in trial.ignored_topics.items():
        report.ignored_topics[k] = report.ignored_topics.get(k, 0) + v
    for k, (s, v) in trial.foreign_schema.items():
        s0, n0 = report.foreign_schema.get(k, (s, 0))
        report.foreign_schema[k] = (s0, n0 + v)


# -- file walk ---------------------------------------------------------------------------
def _read_file(f: Path, topic, schema, report, segments) -> None:
    try:
        size = f.stat().st_size
        with open(f, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise bags.BagError(f"{f}: cannot read ({exc.strerror})") from None
    if size == 0:
        raise bags.BagError(f"{f}: empty file (0 bytes), not an MCAP bag")
    if head != bags.MCAP_MAGIC:
        if bags.sniff(f) == "sqlite3":
            raise _Unusual("rosbag2 sqlite3 storage: read by bags.read_messages")
        raise bags.BagError(f"{f}: not an MCAP file (bad magic bytes)")
    with open(f, "rb") as fh:
        buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        _walk(buf, _State(topic, schema, report, segments))
    finally:
        buf.close()  # nothing kept refers to it: chunks are decompressed or copied


def _walk(buf, state) -> None:
    for _ in _walk_iter(buf, state):
        pass


def _walk_iter(buf, state):
    """:func:`_walk` one record at a time: yields after each top-level record (a chunk
    appends its messages to ``state.segments``), so that a caller can take them as they
    come (streaming); raises _Unusual where :func:`_walk` would."""
    n = len(buf)
    if n < 16 or buf[n - 8:n] != bags.MCAP_MAGIC:
        raise _Unusual("no end magic (truncated or appended to)")
    pos = 8
    end_of_records = n - 8
    footer = False
    while pos < end_of_records:
        if pos + 9 > end_of_records:
            raise _Unusual("truncated record header")
        op = buf[pos]
        (ln,) = _U64.unpack_from(buf, pos + 1)
        body = pos + 9
        end = body + ln
        if ln > _RECORD_SIZE_LIMIT or end > end_of_records:
            raise _Unusual("record beyond the end of the file")
        if op == _OP_CHUNK:
            state.chunk(buf, body, end)
        elif op == _OP_MESSAGE or op == _OP_SCHEMA or op == _OP_CHANNEL:
            state.records(bytes(buf[pos:end]))
        elif op == _OP_FOOTER:
            footer = True
            pos = end
            break
        pos = end
        yield pos
    if not footer or pos != end_of_records:
        raise _Unusual("no footer right before the end magic")


class NotStreamable(Exception):
    """The bag cannot be read piece by piece in arrival order (damage the fast reader does
    not handle, or messages out of log-time order across pieces): read it whole."""


def iter_imu(path, report: bags.ReadReport, topic: str = bags.IMU_TOPIC,
             schema: str = bags.IMU_TYPE, piece: int = 16384):
    """:func:`read_imu` in pieces of about ``piece`` messages, in file order (streaming:
    memory holds one piece and one chunk, not the bag). Each piece is sorted by log time;
    raises NotStreamable (possibly after some pieces) when a piece starts before the end
    of the one before it, or the file needs the tolerant reader: the caller then starts
    again with :func:`read_imu`. ``report`` is filled once the last piece is out."""
    files = bags.resolve_bag_files(path)
    trial = bags.ReadReport(report.path)
    last = None
    if bags.message_compression(path):
        raise NotStreamable("messages compressed one by one: read by bags.read_messages")
    for f0 in files:
        try:
            size = f0.stat().st_size
        except OSError as exc:
            raise bags.BagError(f"{f0}: cannot read ({exc.strerror})") from None
        if size == 0:
            raise bags.BagError(f"{f0}: empty file (0 bytes), not an MCAP bag")
        with bags.storage_file(f0) as f:  # a file-compressed split: decompressed copy
            with open(f, "rb") as fh:
                if fh.read(8) != bags.MCAP_MAGIC:
                    # rosbag2 sqlite3 storage, or not a bag: the whole-bag reader reads it
                    # (bags.read_messages) or says what is wrong, in its words
                    raise NotStreamable(f"{f0}: not MCAP storage")
                buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            box = [last]
            yield from _iter_file(buf, topic, schema, trial, piece, box)
            last = box[0]
    _merge(report, trial)


def _iter_file(buf, topic, schema, trial, piece, last_box):
    """The pieces of one mapped file (``last_box[0]``: the last log time so far)."""
    last = last_box[0]
    if True:  # (the body of iter_imu's loop over files, one level in)
        try:
            segments: list = []
            state = _State(topic, schema, trial, segments)
            pending = 0
            walk = _walk_iter(buf, state)
            released = 0
            while True:
                try:
                    at = next(walk, StopIteration)
                    done = at is StopIteration
                except _Unusual as exc:
                    raise NotStreamable(str(exc)) from None
                except Exception as exc:  # noqa: BLE001 - malformed bytes: the tolerant reader
                    raise NotStreamable(f"{type(exc).__name__}: {exc}") from None
                pending = sum(len(x[0]) for x in segments)
                if pending and (pending >= piece or done):
                    cols = _piece(segments, last)
                    segments.clear()
                    last = last_box[0] = int(cols.log_time_ns[-1])
                    yield cols
                if done:
                    break
                # the file's pages already read leave this process (they stay in the page
                # cache): a mapping's touched pages count in its resident memory, which
                # would otherwise grow with the bag
                if at - released >= _RELEASE_BYTES and hasattr(buf, "madvise"):
                    upto = at // mmap.PAGESIZE * mmap.PAGESIZE
                    if upto > released:
                        buf.madvise(mmap.MADV_DONTNEED, released, upto - released)
                        released = upto
        finally:
            buf.close()


_RELEASE_BYTES = 4 << 20


def _piece(segments, last) -> "ImuColumns":
    lt, rest = _decode_segments(segments)
    if len(lt) > 1 and not bool(np.all(lt[1:] >= lt[:-1])):
        order = np.argsort(lt, kind="stable")
        lt = lt[order]
        idx = order.tolist()
        rest = [[col[i] for i in idx] for col in rest]
    if last is not None and len(lt) and int(lt[0]) < last:
        raise NotStreamable("messages out of log-time order across pieces")
    return ImuColumns(lt, *rest, fast=True)


class _State:
    """Schemas, channels and the wanted-channel table while walking one file."""

    def __init__(self, topic, schema, report, segments):
        self.topic = topic
        self.schema = schema
        self.report = report
        self.segments = segments
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}
        self.wanted: dict[int, bool] = {}

    def chunk(self, buf, body, end) -> None:
        _s, _e, usize, crc = _CHUNK_HEAD.unpack_from(buf, body)
        p = body + _CHUNK_HEAD.size
        (clen,) = _U32.unpack_from(buf, p)
        compression = bytes(buf[p + 4:p + 4 + clen]).decode("utf-8")
        p += 4 + clen
        (rlen,) = _U64.unpack_from(buf, p)
        p += 8
        if p + rlen != end or usize > _RECORD_SIZE_LIMIT * 16:
            raise _Unusual("chunk length mismatch")
        data = buf[p:p + rlen]
        if compression == "":
            records = data  # a view: no copy of uncompressed chunks
        else:
            try:
                records = bags.decompress_chunk(compression, data, usize)
            except ValueError as exc:  # unknown compression, wrong size
                raise _Unusual(str(exc)) from None
        if len(records) != usize:
            raise _Unusual("chunk does not decompress to its declared size")
        if crc and zlib.crc32(records) != crc:  # damaged bytes: bags.read_messages skips the chunk
            raise _Unusual("chunk CRC mismatch")
        self.records(records)

    def records(self, buf: bytes) -> None:
        """Schema, channel and message records back to back (a chunk's content)."""
        n = len(buf)
        pos = 0
        while pos < n:
            if pos + 9 > n:
                raise _Unusual("truncated record in chunk")
            op = buf[pos]
            (ln,) = _U64.unpack_from(buf, pos + 1)
            end = pos + 9 + ln
            if end > n:
                raise _Unusual("record beyond the end of its chunk")
            if op == _OP_MESSAGE:
                if ln < _MSG_HEAD - 9:
                    raise _Unusual("short message record")
                k = _run_length(buf, pos, 9 + ln, n)
                self.messages(buf, pos, 9 + ln, k)
                pos += k * (9 + ln)
                continue
            if op == _OP_SCHEMA:
                from mcap.data_stream import ReadDataStream
                from mcap.records import Schema
                rec = Schema.read(ReadDataStream(io.BytesIO(bytes(buf[pos + 9:end]))))
                self.schemas[rec.id] = rec.name
            elif op == _OP_CHANNEL:
                from mcap.data_stream import ReadDataStream
                from mcap.records import Channel
                rec = Channel.read(ReadDataStream(io.BytesIO(bytes(buf[pos + 9:end]))))
                self.channels[rec.id] = (rec.topic, self.schemas.get(rec.schema_id, ""))
                self.wanted.pop(rec.id, None)
            pos = end

    def _classify(self, cid: int) -> bool:
        ok = self.wanted.get(cid)
        if ok is None:
            topic, schema = self.channels.get(cid, ("?", "?"))
            ok = topic == self.topic and schema == self.schema
            self.wanted[cid] = ok
        return ok

    def messages(self, buf, pos, stride, k) -> None:
        """k message records of ``stride`` bytes each from ``pos``."""
        rows = np.frombuffer(buf, np.uint8, count=k * stride, offset=pos).reshape(k, stride)
        ch = rows[:, 9:11].copy().view("<u2")[:, 0]
        first = int(ch[0])
        if bool(np.all(ch == first)):
            ids, counts = [first], [k]
        else:
            u, c = np.unique(ch, return_counts=True)
            ids, counts = u.tolist(), c.tolist()
        keep = None
        rep = self.report
        for cid, cnt in zip(ids, counts):
            if self._classify(cid):
                topic = self.channels[cid][0]
                rep.messages_by_topic[topic] = rep.messages_by_topic.get(topic, 0) + cnt
                if len(ids) > 1:
                    m = ch == cid
                    keep = m if keep is None else (keep | m)
                else:
                    keep = True
            else:
                topic, schema = self.channels.get(cid, ("?", "?"))
                if topic == self.topic:
                    s, c = rep.foreign_schema.get(topic, (schema, 0))
                    rep.foreign_schema[topic] = (s, c + cnt)
                else:
                    rep.ignored_topics[topic] = rep.ignored_topics.get(topic, 0) + cnt
        if keep is None:
            return
        if keep is not True:
            rows = rows[keep]
        log = rows[:, 15:23].copy().view("<u8")[:, 0].astype(np.int64)
        self.segments.append((log, rows[:, _MSG_HEAD:]))


def _run_length(buf, pos, stride, n) -> int:
    """How many records from ``pos`` on have the same opcode and length as the first."""
    maxcnt = (n - pos) // stride
    head = np.frombuffer(buf, np.uint8, count=9, offset=pos)
    k = 1
    w = 16
    while k < maxcnt:
        c = min(w, maxcnt - k)
        a = np.frombuffer(buf, np.uint8, count=c * stride, offset=pos + k * stride)
        ok = (a.reshape(c, stride)[:, :9] == head).all(axis=1)
        if not bool(ok.all()):
            return k + int(np.argmin(ok))
        k += c
        w *= 4
    return k


# -- decode ------------------------------------------------------------------------------
def _decode_segments(segments):
    lts = []
    cols = ([], [], [], [], [], [])
    for log, rows in segments:
        lts.append(log)
        out = cdr.decode_imu_rows(rows)
        if out is None:
            out = _decode_each(bytes(r) for r in rows)
        for c, o in zip(cols, out):
            c.extend(o)
    lt = np.concatenate(lts) if lts else np.zeros(0, np.int64)
    return lt, list(cols)


def _decode_raw(raw):
    lt = np.array([m.log_time_ns for m in raw], dtype=np.int64)
    return lt, list(_decode_each(m.data for m in raw))


def _decode_each(datas):
    cols = ([], [], [], [], [], [])
    st, fr, g, a, gc, ac = cols
    for d in datas:
        try:
            s = cdr.decode_imu(d)
        except cdr.CdrError:
            st.append(None)
            fr.append(None)
            g.append(None)
            a.append(None)
            gc.append(None)
            ac.append(None)
            continue
        st.append(s.stamp_ns)
        fr.append(s.frame_id)
        g.append(s.angular_velocity)
        a.append(s.linear_acceleration)
        gc.append(s.angular_velocity_covariance)
        ac.append(s.linear_acceleration_covariance)
    return cols
