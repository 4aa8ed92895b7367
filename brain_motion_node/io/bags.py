"""Bag I/O to the bag contract (docs/bag_contract.md): MCAP, profile ros2, CDR messages.

A bag is a storage file or a rosbag2 directory (``discover_bags`` is the one rule every
command uses). Storage files are read as rosbag2 stores them: MCAP, sqlite3 (``.db3``,
rosbag2's default through Humble; read with the standard library's sqlite3, checked
against rosbags' reader in tests/test_rosbag2_storage.py), file-compressed with zstd
(``.mcap.zstd``, ``.db3.zstd``: decompressed to a temporary copy) or, per
``metadata.yaml``, with each message compressed (``compression_mode: message``). A
rosbag2 directory's files are the ``relative_file_paths`` of its ``metadata.yaml``.

Reading is a single forward pass over the records (the summary section is not needed), so
a bag without a summary section, a truncated bag (even inside a compressed chunk: the
intact part of the chunk is decoded), a bag with a corrupted chunk (skipped, reading goes
on after it) or with garbage appended still yields every message that can be read; what
was skipped and why is recorded in a ``ReadReport``.
Messages are returned as raw CDR bytes; ``brain_motion_node.io.cdr`` decodes the contract
types. Nothing in a bag is ever executed: records are parsed as data only.

Writing uses mcap's ``Writer`` with the rosbag2 profile and full ros2msg schema texts, and
is atomic: data go to ``<name>.partial`` which is renamed over the target on close, so an
interrupted run leaves no half-written bag.
"""

from __future__ import annotations

import os
import struct
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterator

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Schema

from . import msgdefs

IMU_TOPIC = "/head/imu"
REFERENCE_TOPIC = "/head/kinematics_reference"
BRAIN_MEASURED_TOPIC = "/head/brain_rotation_measured"
STATE_TOPIC = "/brain/state"
RISK_TOPIC = "/brain/injury_risk"
DIAGNOSTICS_TOPIC = "/diagnostics"

IMU_TYPE = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED_TYPE = "geometry_msgs/msg/Vector3Stamped"
STATE_TYPE = "brain_motion_msgs/msg/BrainState"
RISK_TYPE = "brain_motion_msgs/msg/InjuryRisk"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"

#: Types the contract fixes for its input topics.
INPUT_TOPICS = {
    IMU_TOPIC: IMU_TYPE,
    REFERENCE_TOPIC: IMU_TYPE,
    BRAIN_MEASURED_TOPIC: VECTOR3_STAMPED_TYPE,
}
OUTPUT_TOPICS = {
    STATE_TOPIC: STATE_TYPE,
    RISK_TOPIC: RISK_TYPE,
    DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE,
}
MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagError(Exception):
    """A bag that cannot be used at all; the message is one line naming the file."""


@dataclass
class RawMessage:
    """One message as stored: topic, schema name, times in ns, CDR bytes."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class ReadReport:
    """What a read found: counts per topic, what was skipped and why."""

    path: str
    messages_by_topic: dict = field(default_factory=dict)
    ignored_topics: dict = field(default_factory=dict)
    foreign_schema: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)
    complete: bool = True

    def notes(self) -> list[str]:
        out = []
        for topic, n in sorted(self.ignored_topics.items()):
            out.append(f"ignored {n} message(s) on topic {topic} (not used)")
        for topic, (schema, n) in sorted(self.foreign_schema.items()):
            want = INPUT_TOPICS.get(topic, "?")
            out.append(
                f"skipped {n} message(s) on {topic}: schema {schema}, contract says {want}"
            )
        out.extend(self.problems)
        return out


SQLITE_MAGIC = b"SQLite format 3\x00"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
#: file names that are bags (storage files of rosbag2: MCAP or sqlite3, maybe file-compressed)
BAG_SUFFIXES = (".mcap", ".db3", ".mcap.zstd", ".db3.zstd")


def is_bag_file(p: Path) -> bool:
    return p.name.endswith(BAG_SUFFIXES) and not p.name.startswith(".")


@dataclass
class Rosbag2Info:
    """What ``metadata.yaml`` of a rosbag2 directory says about its storage files."""

    files: list
    storage: str = ""
    compression_mode: str = ""     # "", "file" or "message"
    compression_format: str = ""   # e.g. "zstd"


def read_rosbag2_metadata(d: Path) -> Rosbag2Info:
    """The storage files of the rosbag2 directory ``d`` in recording order, from its
    ``metadata.yaml`` (``relative_file_paths``; a file compressed or decompressed since,
    with or without ``.zstd``, is found too). Raises BagError naming what is wrong."""
    import yaml
    meta = d / "metadata.yaml"
    try:
        data = yaml.safe_load(meta.read_text(encoding="utf-8"))
        info = data["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
    except OSError as exc:
        raise BagError(f"{meta}: cannot read ({exc.strerror})") from None
    except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__})") from None
    rel = info.get("relative_file_paths") or []
    if not isinstance(rel, list):
        raise BagError(f"{meta}: relative_file_paths is not a list")
    files = []
    for r in rel:
        f = d / str(r)
        if not f.is_file():
            alt = (f.with_name(f.name[:-5]) if f.name.endswith(".zstd")
                   else f.with_name(f.name + ".zstd"))
            if not alt.is_file():
                raise BagError(f"{d}: metadata.yaml names {r}, which does not exist")
            f = alt
        files.append(f)
    if not files:  # an old or hand-made metadata file: the storage files beside it
        files = sorted(f for f in d.iterdir() if f.is_file() and is_bag_file(f))
    mode = str(info.get("compression_mode") or "").lower()
    return Rosbag2Info(files, str(info.get("storage_identifier") or ""),
                       "" if mode in ("", "none") else mode,
                       str(info.get("compression_format") or "").lower())


def resolve_bag_files(path: str | os.PathLike) -> list[Path]:
    """The storage file(s) of one bag, by the rule of :func:`discover_bags`: a file (``.mcap``,
    ``.db3``, either ``.zstd``), a rosbag2 directory (its ``metadata.yaml`` lists them), or
    a directory holding exactly one bag. Several bags in a directory without
    ``metadata.yaml`` are several bags, not one: BagError."""
    p = Path(path)
    found = discover_bags(p)
    if found != [p]:
        if len(found) == 1:
            return resolve_bag_files(found[0])
        raise BagError(f"{p}: directory holds {len(found)} bags and no metadata.yaml, so "
                       "they are separate bags: name one (or, for a rosbag2 recording that "
                       "lost its metadata, run `ros2 bag reindex` on it)")
    if p.is_file():
        return [p]
    files = read_rosbag2_metadata(p).files
    if not files:
        raise BagError(f"{p}: rosbag2 directory holds no storage file")
    return files


def message_compression(path: str | os.PathLike) -> str:
    """The per-message compression format of a rosbag2 directory ("" if none)."""
    p = Path(path)
    if p.is_dir() and (p / "metadata.yaml").exists():
        info = read_rosbag2_metadata(p)
        if info.compression_mode == "message":
            return info.compression_format or "zstd"
    return ""


def discover_bags(path: str | os.PathLike) -> list[Path]:
    """The bags under ``path``, the one rule every command uses.

    A file is a bag; a rosbag2 directory (one with ``metadata.yaml``) is one bag, however
    many files it splits into. In any other directory each bag file (``.mcap``, ``.db3``,
    ``.mcap.zstd``, ``.db3.zstd``) is a bag of its own, and so is each rosbag2 directory
    in it; a subdirectory without ``metadata.yaml`` contributes its bag files, one bag each.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such file or directory")
    if p.is_file() or (p / "metadata.yaml").exists():
        return [p]
    bags = sorted(f for f in p.iterdir() if f.is_file() and is_bag_file(f))
    for d in sorted(d for d in p.iterdir() if d.is_dir() and not d.name.startswith(".")):
        if (d / "metadata.yaml").exists():
            bags.append(d)
        else:
            bags += sorted(f for f in d.iterdir() if f.is_file() and is_bag_file(f))
    if not bags:
        raise BagError(f"{p}: no bags found (no {', '.join(BAG_SUFFIXES)} file or rosbag2 "
                       "directory)")
    return bags


def holds_input_topics(path: str | os.PathLike) -> bool:
    """True if ``path`` is a bag with a message on a contract input topic (an input bag)."""
    try:
        for _ in read_messages(path, INPUT_TOPICS):
            return True
    except BagError:
        return False
    return False


def bag_name(path: Path) -> str:
    """A bag's name: the file name without storage suffixes, or the directory name."""
    if not path.is_file():
        return path.name
    name = path.name
    for suf in (".zstd", ".mcap", ".db3"):
        if name.endswith(suf) and len(name) > len(suf):
            name = name[:-len(suf)]
    return name


def read_messages(
    path: str | os.PathLike,
    topics: dict[str, str] | None = None,
    report: ReadReport | None = None,
) -> Iterator[RawMessage]:
    """Yield the messages of a bag in file order.

    ``topics`` maps topic -> required schema name; other topics are counted in
    ``report.ignored_topics`` and messages with another schema in
    ``report.foreign_schema``. Damage (truncation, bad records) ends the pass with a note
    in ``report.problems`` and ``report.complete = False``; every message before it is
    yielded. Raises BagError only when the file is not an MCAP file at all.
    """
    if report is None:
        report = ReadReport(str(path))
    comp = message_compression(path)
    if comp and comp != "zstd":
        raise BagError(f"{path}: messages compressed with {comp}; only zstd is supported")
    for f in resolve_bag_files(path):
        if comp:
            import zstandard
            dec = zstandard.ZstdDecompressor()
            for m in _read_file(f, topics, report):
                try:
                    m.data = dec.decompress(m.data)
                except zstandard.ZstdError:
                    report.complete = False
                    report.problems.append(f"{f.name}: a message on {m.topic} does not "
                                           "decompress (zstd): skipped")
                    continue
                yield m
        else:
            yield from _read_file(f, topics, report)


def sniff(f: Path) -> str:
    """A storage file's format from its first bytes: "mcap", "sqlite3" or "zstd";
    raises BagError for anything else."""
    try:
        size = f.stat().st_size
        with open(f, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise BagError(f"{f}: cannot read ({exc.strerror})") from None
    if size == 0:
        raise BagError(f"{f}: empty file (0 bytes), not an MCAP bag")
    if head[:8] == MCAP_MAGIC:
        return "mcap"
    if head == SQLITE_MAGIC:
        return "sqlite3"
    if head[:4] == ZSTD_MAGIC:
        return "zstd"
    raise BagError(f"{f}: not an MCAP file (bad magic bytes; nor rosbag2 sqlite3 or zstd)")


@contextmanager
def storage_file(f: Path):
    """A plain (uncompressed) path for the storage file ``f``: ``f`` itself, or for a
    file-compressed split (zstd, ``.mcap.zstd`` / ``.db3.zstd``) a decompressed copy in a
    temporary directory, removed afterwards. A cut compressed stream gives what it holds
    (the reader then reports the truncation)."""
    if sniff(f) != "zstd":
        yield f
        return
    import tempfile
    import zstandard
    name = f.name[:-5] if f.name.endswith(".zstd") else f.name + ".raw"
    with tempfile.TemporaryDirectory(prefix="brain_motion_") as d:
        out = Path(d) / name
        with open(f, "rb") as src, open(out, "wb") as dst:
            reader = zstandard.ZstdDecompressor().stream_reader(src, read_across_frames=True)
            try:
                while True:
                    block = reader.read(1 << 20)
                    if not block:
                        break
                    dst.write(block)
            except zstandard.ZstdError as exc:
                if dst.tell() == 0:
                    raise BagError(f"{f}: does not decompress (zstd: {_one_line(exc)})") from None
        if sniff(out) == "zstd":
            raise BagError(f"{f}: compressed twice (zstd inside zstd)")
        yield out


def _read_file(f: Path, topics, report: ReadReport) -> Iterator[RawMessage]:
    with storage_file(f) as g:
        if sniff(g) == "sqlite3":
            yield from _read_sqlite(g, f.name, topics, report)
        else:
            yield from _read_mcap(g, topics, report)


def _read_sqlite(f: Path, name: str, topics, report: ReadReport) -> Iterator[RawMessage]:
    """The messages of a rosbag2 sqlite3 storage file (tables ``topics`` and ``messages``,
    as rosbag2_storage_default_plugins writes them), in timestamp order. Damage met while
    reading ends the pass with a note; the messages before it are kept."""
    import sqlite3
    try:
        con = sqlite3.connect(f"{f.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as exc:
        raise BagError(f"{name}: cannot open as sqlite3 ({_one_line(exc)})") from None
    try:
        try:
            rows = con.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
        except sqlite3.Error as exc:
            raise BagError(f"{name}: not a rosbag2 sqlite3 file ({_one_line(exc)})") from None
        keep = {}
        for tid, topic, type_name, fmt in rows:
            if fmt != "cdr":
                report.problems.append(f"{name}: topic {topic} is serialized as {fmt!r}, not "
                                       "cdr: skipped")
                continue
            if _classify(topic, type_name, topics, report):
                keep[tid] = (topic, type_name)
        try:
            for tid, n in con.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id"):
                if tid in keep:
                    continue
                topic, type_name = next(((t, ty) for i, t, ty, _f in rows if i == tid),
                                        ("<no topic record>", ""))
                if topics is not None and topic in topics:
                    s0, n0 = report.foreign_schema.get(topic, (type_name, 0))
                    report.foreign_schema[topic] = (s0, n0 + n)
                else:
                    report.ignored_topics[topic] = report.ignored_topics.get(topic, 0) + n
            if not keep:
                return
            ids = ",".join(str(int(t)) for t in keep)
            cur = con.execute(f"SELECT topic_id, timestamp, data FROM messages "
                              f"WHERE topic_id IN ({ids}) ORDER BY timestamp, id")
            seq = dict.fromkeys(keep, 0)
            for tid, stamp, data in cur:
                topic, type_name = keep[tid]
                report.messages_by_topic[topic] = report.messages_by_topic.get(topic, 0) + 1
                yield RawMessage(topic, type_name, int(stamp), int(stamp), seq[tid], bytes(data))
                seq[tid] += 1
        except sqlite3.Error as exc:
            report.complete = False
            report.problems.append(f"{name}: stopped reading ({type(exc).__name__}: "
                                   f"{_one_line(exc)}); messages before it were kept")
    finally:
        con.close()


def _read_mcap(f: Path, topics, report: ReadReport) -> Iterator[RawMessage]:
    size = f.stat().st_size
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    wanted: dict[int, bool] = {}

    from_summary: dict = {}

    def on_message(channel_id, sequence, log_time, publish_time, data):
        ok = wanted.get(channel_id)
        if ok is None:
            if channel_id not in channels and not from_summary.get("tried"):
                # its channel record was in a damaged chunk: the summary repeats it
                from_summary["tried"] = True
                with open(f, "rb") as fh2:
                    sch, chs = _summary_channels(fh2, size)
                for cid, (topic, sid) in chs.items():
                    if cid not in channels:
                        channels[cid] = (topic, sch.get(sid, schemas.get(sid, "")))
                        from_summary[cid] = True
                if chs:
                    report.problems.append(f"{f.name}: channel records missing from the data "
                                           "section were taken from the summary section")
            if channel_id not in channels:
                # a message before (or without) its channel record cannot be typed
                report.ignored_topics["<no channel record>"] = \
                    report.ignored_topics.get("<no channel record>", 0) + 1
                return None
            topic, schema = channels[channel_id]
            ok = _classify(topic, schema, topics, report)
            wanted[channel_id] = ok
        topic, schema = channels[channel_id]
        if ok:
            report.messages_by_topic[topic] = report.messages_by_topic.get(topic, 0) + 1
            return RawMessage(topic, schema, log_time, publish_time, sequence, bytes(data))
        if topics is not None and topic in topics:
            s, n = report.foreign_schema.get(topic, (schema, 0))
            report.foreign_schema[topic] = (s, n + 1)
        else:
            report.ignored_topics[topic] = report.ignored_topics.get(topic, 0) + 1
        return None

    def on_schema(sid, name):
        schemas[sid] = name

    def on_channel(cid, topic, schema_id):
        channels[cid] = (topic, schemas.get(schema_id, ""))
        wanted.pop(cid, None)

    with open(f, "rb") as fh:
        try:
            yield from _walk_records(f.name, fh, size, report, on_message, on_schema, on_channel)
        except Exception as exc:  # noqa: BLE001 - a damaged file must never raise out of a read
            report.complete = False
            report.problems.append(f"{f.name}: stopped reading ({type(exc).__name__}: "
                                   f"{_one_line(exc)}); messages before it were kept")


# MCAP opcodes (https://mcap.dev/spec)
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END = 0x0F
_MSG_HEAD = struct.Struct("<HIQQ")     # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")   # start, end, uncompressed_size, uncompressed_crc
_REC_HEAD = struct.Struct("<BQ")       # opcode, length


def _walk_records(name, fh, size, report, on_message, on_schema, on_channel):
    """One linear pass over the records of an MCAP file (no summary needed).

    Each record's length is checked against the bytes left before it is read, so a
    truncated file or garbage never makes the reader allocate or wait for more. A chunk
    that does not decompress or fails its CRC is skipped with a note and the pass goes on
    at the next record (its length is intact); a chunk cut by the end of the file gives
    the messages of its intact part (the compressed stream is decoded up to the cut). A
    damaged record (bad length, opcode 0, unparsable) in a file whose footer and summary
    are intact is skipped up to the next chunk of the summary's chunk index.
    """
    pos = 8
    fh.seek(pos)
    in_data = True
    index = None  # chunk start offsets from the summary, read only if needed

    def resync(at, why):
        """Where to go on after damage at ``at`` in the data section (None: stop there)."""
        nonlocal index
        if not in_data:
            return None
        if index is None:
            here = fh.tell()
            index = _chunk_starts(fh, size)
            fh.seek(here)
        nxt = next((o for o in index if o > at), None)
        if nxt is None:
            return None
        report.complete = False
        report.problems.append(f"{name}: {why} at byte {at}; resumed at byte {nxt}, the next "
                               f"chunk in the summary's index (bytes {at}..{nxt} skipped)")
        fh.seek(nxt)
        return nxt

    while True:
        left = size - pos
        if left == 0:
            if in_data:
                report.complete = False
                report.problems.append(f"{name}: file ends at byte {pos} without a data end or "
                                       "footer record (truncated); messages before it were kept")
            else:
                report.problems.append(f"{name}: file ends in the summary section (byte {pos}; "
                                       "no footer): every message was read, the index is missing")
            return
        if left < _REC_HEAD.size:
            _truncated(name, pos, in_data, report, "inside a record header")
            return
        op, length = _REC_HEAD.unpack(fh.read(_REC_HEAD.size))
        if op == 0:
            nxt = resync(pos, "invalid record (opcode 0)")
            if nxt is not None:
                pos = nxt
                continue
            report.complete = report.complete and not in_data
            report.problems.append(f"{name}: invalid record (opcode 0) at byte {pos}: "
                                   "the rest of the file is not MCAP and was ignored")
            return
        body_start = pos + _REC_HEAD.size
        if length > size - body_start:
            nxt = resync(pos, f"record length {length} runs past the end of the file")
            if nxt is not None:  # the file has its footer and index: a damaged length
                pos = nxt
                continue
            if op == _OP_CHUNK and in_data:
                body = fh.read(size - body_start)
                n = yield from _salvage_chunk(name, pos, body, report, on_message, on_schema,
                                              on_channel)
                _truncated(name, pos, True, report, f"inside a chunk of {length} bytes; "
                           f"{n} message(s) recovered from its intact part")
            else:
                _truncated(name, pos, in_data, report,
                           f"inside a record (opcode 0x{op:02x}, {length} bytes)")
            return
        if op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL, _OP_CHUNK) and in_data:
            body = fh.read(length)
            if op == _OP_CHUNK:
                yield from _read_chunk(name, pos, body, report, on_message, on_schema, on_channel)
            else:
                try:
                    m = _inner_record(op, memoryview(body), on_message, on_schema, on_channel)
                except Exception as exc:  # noqa: BLE001 - a damaged record
                    nxt = resync(pos, f"damaged record ({type(exc).__name__})")
                    if nxt is None:
                        raise
                    pos = nxt
                    continue
                if m is not None:
                    yield m
        elif op == _OP_FOOTER:
            fh.seek(body_start + length)
            tail = fh.read(8)
            rest = size - (body_start + length + len(tail))
            if tail != MCAP_MAGIC:
                report.problems.append(f"{name}: no closing magic after the footer: "
                                       f"{size - body_start - length} byte(s) after it ignored")
            elif rest > 0:
                report.problems.append(f"{name}: {rest} byte(s) after the end of the MCAP "
                                       "ignored (garbage appended)")
            if in_data:
                report.problems.append(f"{name}: footer without a data end record")
            return
        else:
            if op == _OP_DATA_END:
                in_data = False
            elif op > _OP_DATA_END and in_data:
                # allowed by the spec (a private record), but also what a damaged opcode
                # of a chunk looks like: say it
                report.problems.append(f"{name}: skipped a record of unknown opcode 0x{op:02x} "
                                       f"({length} bytes) at byte {pos}")
            fh.seek(body_start + length)
        pos = body_start + length


_OP_CHUNK_INDEX = 0x08
_FOOTER_SIZE = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc


def _summary_records(fh, size: int):
    """(summary_start, [(opcode, body bytes)]) of an intact summary section, else (0, [])."""
    try:
        if size < 8 + _FOOTER_SIZE + 8:
            return 0, []
        fh.seek(size - 8 - _FOOTER_SIZE)
        tail = fh.read(_FOOTER_SIZE + 8)
        if tail[-8:] != MCAP_MAGIC:
            return 0, []
        op, length, summary_start = struct.unpack_from("<BQQ", tail, 0)
        footer_at = size - 8 - _FOOTER_SIZE
        if op != _OP_FOOTER or length != 20 or not 8 < summary_start < footer_at:
            return 0, []
        fh.seek(summary_start)
        blob = fh.read(footer_at - summary_start)
    except (OSError, struct.error):
        return 0, []
    out, off = [], 0
    while off + _REC_HEAD.size <= len(blob):
        op, length = _REC_HEAD.unpack_from(blob, off)
        off += _REC_HEAD.size
        if length > len(blob) - off:
            break
        out.append((op, blob[off:off + length]))
        off += length
    return summary_start, out


def _chunk_starts(fh, size: int) -> list[int]:
    """Chunk start offsets from the summary's chunk index ([] if the file has no intact
    footer and summary): lets a pass resume after a damaged record instead of stopping."""
    summary_start, recs = _summary_records(fh, size)
    out = []
    for op, body in recs:
        if op == _OP_CHUNK_INDEX and len(body) >= 24:
            (start,) = struct.unpack_from("<Q", body, 16)
            if 8 <= start < summary_start:
                out.append(start)
    return sorted(set(out))


def _summary_channels(fh, size: int):
    """Schema names {id: name} and channels {id: (topic, schema_id)} the summary repeats."""
    schemas, channels = {}, {}
    for op, body in _summary_records(fh, size)[1]:
        try:
            if op == _OP_SCHEMA:
                rec = Schema.read(ReadDataStream(BytesIO(body)))
                schemas[rec.id] = rec.name
            elif op == _OP_CHANNEL:
                rec = Channel.read(ReadDataStream(BytesIO(body)))
                channels[rec.id] = (rec.topic, rec.schema_id)
        except Exception:  # noqa: BLE001 - a damaged summary record: not used
            continue
    return schemas, channels


def _truncated(name, pos, in_data, report, where):
    if in_data:
        report.complete = False
        report.problems.append(f"{name}: file truncated at byte {pos} ({where}); "
                               "messages before it were kept")
    else:
        report.problems.append(f"{name}: file cut in the summary section at byte {pos}: every "
                               "message was read, the index is missing")


def _inner_record(op, body: memoryview, on_message, on_schema, on_channel):
    """Parse a Message / Schema / Channel record body; returns a RawMessage or None."""
    if op == _OP_MESSAGE:
        cid, seq, log_t, pub_t = _MSG_HEAD.unpack_from(body, 0)
        return on_message(cid, seq, log_t, pub_t, body[_MSG_HEAD.size:])
    stream = ReadDataStream(BytesIO(body))
    if op == _OP_SCHEMA:
        rec = Schema.read(stream)
        on_schema(rec.id, rec.name)
    else:
        rec = Channel.read(stream)
        on_channel(rec.id, rec.topic, rec.schema_id)
    return None


def _chunk_head(body: bytes):
    start, end, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
    off = _CHUNK_HEAD.size
    (clen,) = struct.unpack_from("<I", body, off)
    off += 4
    comp = bytes(body[off:off + clen]).decode("utf-8", "replace")
    off += clen
    (dlen,) = struct.unpack_from("<Q", body, off)
    off += 8
    return start, end, usize, crc, comp, off, dlen


def _chunk_span(start, end) -> str:
    return f"log times {start * 1e-9:.3f}..{end * 1e-9:.3f} s"


def _read_chunk(name, pos, body, report, on_message, on_schema, on_channel):
    try:
        start, end, usize, crc, comp, off, dlen = _chunk_head(body)
        if off + dlen > len(body):
            raise ValueError("records length exceeds the chunk")
        data = decompress_chunk(comp, body[off:off + dlen], usize)
    except Exception as exc:  # noqa: BLE001 - corrupted compressed data raises anything
        report.complete = False
        report.problems.append(f"{name}: chunk at byte {pos} could not be decompressed "
                               f"({type(exc).__name__}: {_one_line(exc)}): its messages were "
                               "skipped, reading went on after it")
        return
    if crc != 0 and zlib.crc32(data) != crc:
        report.complete = False
        report.problems.append(f"{name}: chunk at byte {pos} ({_chunk_span(start, end)}) failed "
                               "its CRC check: its messages were skipped (which bytes are wrong "
                               "is unknown), reading went on after it")
        return
    n, bad = yield from _chunk_records(data, on_message, on_schema, on_channel)
    if bad:
        report.complete = False
        report.problems.append(f"{name}: chunk at byte {pos}: a damaged record after {n} "
                               f"message(s) ({bad}); the rest of the chunk was skipped")


def _salvage_chunk(name, pos, body, report, on_message, on_schema, on_channel):
    """Messages of the intact part of a chunk cut by the end of the file."""
    try:
        start, end, usize, crc, comp, off, dlen = _chunk_head(body)
    except (struct.error, ValueError):
        return 0
    part = bytes(body[off:])
    try:
        if comp == "":
            data = part
        elif comp == "zstd":
            import zstandard
            data = zstandard.ZstdDecompressor().decompressobj().decompress(part)
        elif comp == "lz4":
            import lz4.frame
            data = lz4.frame.LZ4FrameDecompressor().decompress(part)
        else:
            return 0
    except Exception:  # noqa: BLE001
        return 0
    n, _bad = yield from _chunk_records(data, on_message, on_schema, on_channel, partial=True)
    return n


def _chunk_records(data, on_message, on_schema, on_channel, partial=False):
    """Yield the messages of decompressed chunk records; returns (count, problem or '')."""
    mv = memoryview(data)
    size = len(data)
    off = 0
    n = 0
    while off < size:
        if size - off < _REC_HEAD.size:
            return n, "" if partial else "record header cut"
        op, length = _REC_HEAD.unpack_from(mv, off)
        off += _REC_HEAD.size
        if length > size - off:
            return n, "" if partial else f"record of {length} bytes runs past the chunk"
        if op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
            try:
                m = _inner_record(op, mv[off:off + length], on_message, on_schema, on_channel)
            except Exception as exc:  # noqa: BLE001
                return n, f"{type(exc).__name__}: {_one_line(exc)}"
            if op == _OP_MESSAGE:
                n += 1
            if m is not None:
                yield m
        off += length
    return n, ""


def decompress_chunk(comp: str, data: bytes, usize: int) -> bytes:
    """The records of an MCAP chunk (compression "", "zstd" or "lz4"); ValueError if unusable."""
    if comp == "":
        return bytes(data)
    if comp == "zstd":
        import zstandard
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    elif comp == "lz4":
        import lz4.frame
        out = lz4.frame.decompress(data)
    else:
        raise ValueError(f"unsupported chunk compression {comp!r}")
    if len(out) != usize:
        raise ValueError(f"decompressed {len(out)} bytes, the chunk says {usize}")
    return out


def _one_line(exc: BaseException) -> str:
    s = str(exc).strip().splitlines()
    return s[0] if s else type(exc).__name__


def _classify(topic: str, schema: str, topics, report: ReadReport) -> bool:
    if topics is None:
        return True
    want = topics.get(topic)
    return want is not None and want == schema


class BagWriter:
    """Write contract bags: ``add(topic, type, log_time_ns, cdr_bytes)``; atomic on close.

    Usage::

        with BagWriter("out.mcap") as w:
            w.write(IMU_TOPIC, IMU_TYPE, t_ns, cdr.encode_imu(...))
    """

    def __init__(self, path: str | os.PathLike, compression: str = "zstd"):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(self.path.name + ".partial")
        self._fh = open(self._tmp, "wb")
        # imported here: mcap.writer imports importlib.metadata (~15 ms), which the readers
        # and evaluate's own writer (fastwrite) never need
        from mcap.writer import CompressionType, Writer
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._w = Writer(self._fh, compression=comp)
        self._w.start(profile="ros2", library="brain_motion")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0
        self._closed = False

    def channel(self, topic: str, type_name: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(type_name)
            if sid is None:
                sid = self._w.register_schema(
                    name=type_name, encoding="ros2msg",
                    data=msgdefs.schema_text(type_name).encode("utf-8"))
                self._schemas[type_name] = sid
            cid = self._w.register_channel(
                topic=topic, message_encoding="cdr", schema_id=sid,
                metadata={"offered_qos_profiles": ""})
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def write(self, topic: str, type_name: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self.channel(topic, type_name)
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(channel_id=cid, log_time=int(log_time_ns), data=data,
                            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                            sequence=seq)
        self.count += 1

    def add_metadata(self, name: str, data: dict) -> None:
        """An MCAP metadata record (string key/values), e.g. what an importer converted."""
        self._w.add_metadata(name=name, data={str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop what was written (no output file is left)."""
        if self._closed:
            return
        self._closed = True
        self._fh.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
