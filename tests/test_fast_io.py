"""The offline evaluation's bulk I/O gives exactly what the per-message path gives.

fastread (chunks parsed directly, Imu rows decoded with numpy) against bags.read_messages +
cdr.decode_imu; cdr.encode_brain_states against cdr.encode_brain_state; the output bag of
evaluate_bag (fastwrite) against run_pipeline's callbacks, byte for byte and in file order,
and read back by mcap (CRCs checked), mcap-ros2-support and rosbags.
"""

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from brain_motion_node.io import bags, cdr, fastread, fastwrite, msgdefs
from brain_motion_node.evaluation import evaluate as ev
from brain_motion_node.core.pipeline import PipelineConfig

REPO = Path(__file__).resolve().parents[1]
SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1e308, -1e-300]


def _bits(x):
    return struct.pack("<d", x)


def _same_sample(col, i, ref):
    assert col.stamp_ns[i] == ref.stamp_ns and type(col.stamp_ns[i]) is int
    assert col.frame_id[i] == ref.frame_id
    for got, want in ((col.angular_velocity[i], ref.angular_velocity),
                      (col.linear_acceleration[i], ref.linear_acceleration),
                      (col.angular_velocity_covariance[i], ref.angular_velocity_covariance),
                      (col.linear_acceleration_covariance[i], ref.linear_acceleration_covariance)):
        assert len(got) == len(want)
        assert all(type(v) is float and _bits(v) == _bits(w) for v, w in zip(got, want))


def _imu(rng, stamp, frame, k):
    g = rng.normal(size=3)
    a = rng.normal(size=3) * 50
    gc = (0.0025, 0, 0, 0, 0.0025, 0, 0, 0, 0.0025) if k % 3 else tuple(rng.normal(size=9))
    if k % 7 == 0:
        g[k % 3] = SPECIAL[k % len(SPECIAL)]
    return cdr.encode_imu(stamp, frame, g, a, gc, (0.09,) * 9 if k % 5 else tuple(rng.normal(size=9)))


def test_decode_imu_rows_equals_decode_imu():
    rng = np.random.default_rng(3)
    stamps = [0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789, -1, -2_000_000_001,
              2**31 * 10**9 - 1]
    for frame in ("mouthguard", "", "h\u00e9ad", "x" * 13):
        msgs = [_imu(rng, stamps[k % len(stamps)], frame, k) for k in range(60)]
        rows = np.frombuffer(b"".join(msgs), np.uint8).reshape(len(msgs), -1)
        out = fastread.ImuColumns(np.zeros(len(msgs), np.int64), *cdr.decode_imu_rows(rows),
                                  fast=True)
        for i, m in enumerate(msgs):
            _same_sample(out, i, cdr.decode_imu(m))
    # rows that do not share one layout are left to decode_imu
    a = cdr.encode_imu(1, "abcd", (0, 0, 0), (0, 0, 0))
    b = cdr.encode_imu(1, "abce", (0, 0, 0), (0, 0, 0))
    assert cdr.decode_imu_rows(np.frombuffer(a + b, np.uint8).reshape(2, -1)) is None
    bad = bytearray(a)
    bad[1] = 0  # big-endian encapsulation
    assert cdr.decode_imu_rows(np.frombuffer(bytes(bad) + a, np.uint8).reshape(2, -1)) is None
    short = np.frombuffer(a[:200] * 2, np.uint8).reshape(2, -1)
    assert cdr.decode_imu_rows(short) is None
    with pytest.raises(cdr.CdrError):
        cdr.decode_imu(a[:200])


def test_encode_brain_states_equals_encode_brain_state():
    rng = np.random.default_rng(4)
    n = 40
    stamps = np.array([0, 1, -1, 10**9, -5_000_000_001, 1_700_000_000_123_456_789,
                       2**31 * 10**9 - 1] * 6, np.int64)[:n]
    v = rng.normal(size=(n, 7))
    v.flat[::11] = SPECIAL * 3 + [1.0] * (len(v.flat[::11]) - 3 * len(SPECIAL))
    ids = np.arange(n) % 4
    ids[-1] = 2**32 - 1
    for frame, model in (("head", "laksari2015-1dof-nonlinear/default"), ("", ""), ("h\u00e9", "m")):
        rows = cdr.encode_brain_states(stamps, v, ids, frame, model)
        for i in range(n):
            assert rows[i].tobytes() == cdr.encode_brain_state(
                int(stamps[i]), frame, *v[i].tolist(), int(ids[i]), model)
        # the per-plane fields appended after the model string (issue 13)
        planes = rng.normal(size=(n, 6))
        rows = cdr.encode_brain_states(stamps, v, ids, frame, model, planes)
        for i in range(n):
            assert rows[i].tobytes() == cdr.encode_brain_state(
                int(stamps[i]), frame, *v[i].tolist(), int(ids[i]), model, *planes[i].tolist())
    with pytest.raises(cdr.CdrError):
        cdr.encode_brain_states(np.array([2**31 * 10**9]), v[:1], ids[:1], "head", "m")


def _reference(path, topic=bags.IMU_TOPIC):
    rep = bags.ReadReport(str(path))
    msgs = sorted(bags.read_messages(path, {topic: bags.IMU_TYPE}, rep), key=lambda m: m.log_time_ns)
    return rep, msgs


def _check_columns(path, expect_fast=True):
    rep, msgs = _reference(path)
    rep2 = bags.ReadReport(str(path))
    cols = fastread.read_imu(path, rep2)
    assert cols.fast is expect_fast
    assert rep2 == rep
    assert cols.log_time_ns.tolist() == [m.log_time_ns for m in msgs]
    for i, m in enumerate(msgs):
        try:
            ref = cdr.decode_imu(m.data)
        except cdr.CdrError:
            assert cols.stamp_ns[i] is None
            continue
        _same_sample(cols, i, ref)
    return cols


@pytest.mark.parametrize("name", ["demo", "measured_zhan_impact1", "sim_pmhs_pulse"])
def test_fast_reader_equals_read_messages_on_bundled_bags(name):
    cols = _check_columns(REPO / "bags" / f"{name}.mcap")
    assert len(cols) > 1000


def _awkward_bag(path, compression="zstd", chunking=True):
    """Interleaved topics and sizes, frame changes, a foreign schema, an unknown topic, a
    malformed Imu, log times out of order, small chunks."""
    rng = np.random.default_rng(5)
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=4000, compression=compression, use_chunking=chunking)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(bags.IMU_TYPE, "ros2msg", b"")
        vid = w.register_schema(bags.VECTOR3_STAMPED_TYPE, "ros2msg",
                                msgdefs.schema_text(bags.VECTOR3_STAMPED_TYPE).encode())
        imu = w.register_channel(bags.IMU_TOPIC, "cdr", sid)
        ref = w.register_channel(bags.REFERENCE_TOPIC, "cdr", sid)
        foreign = w.register_channel(bags.IMU_TOPIC, "cdr", vid)
        other = w.register_channel("/other", "cdr", vid)
        for k in range(400):
            t = 1_000_000_000 + k * 500_000
            frame = "mouthguard" if k < 150 or k > 260 else ("mg2" if k % 2 else "mouthguard")
            data = _imu(rng, t, frame, k)
            if k == 77:
                data = data[:100]  # malformed
            lt = t - 3_000_000 if k % 50 == 0 else t  # a late arrival now and then
            w.add_message(imu, lt, data, lt, k)
            if k % 3 == 0:
                w.add_message(ref, t, _imu(rng, t, "reference", k), t, k)
            if k % 11 == 0:
                w.add_message(foreign, t, cdr.encode_vector3_stamped(t, "x", (1, 2, 3)), t, k)
                w.add_message(other, t, cdr.encode_vector3_stamped(t, "x", (1, 2, 3)), t, k)
        w.finish()


@pytest.mark.parametrize("compression,chunking", [("zstd", True), ("lz4", True), ("", True),
                                                  ("zstd", False)])
def test_fast_reader_equals_read_messages_on_an_awkward_bag(tmp_path, compression, chunking):
    from mcap.writer import CompressionType
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
    p = tmp_path / "awkward.mcap"
    _awkward_bag(p, comp[compression], chunking)
    cols = _check_columns(p)
    assert cols.stamp_ns.count(None) == 1
    rep = bags.ReadReport(str(p))
    fastread.read_imu(p, rep)
    assert rep.foreign_schema and rep.ignored_topics


def test_fast_reader_falls_back_on_damage(tmp_path):
    p = tmp_path / "a.mcap"
    _awkward_bag(p)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    cols = _check_columns(cut, expect_fast=False)
    assert 0 < len(cols) < 400
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(data + b"\x07garbage" * 10)
    _check_columns(junk, expect_fast=False)
    nope = tmp_path / "nope.mcap"
    nope.write_bytes(b"hello world, no bag")
    with pytest.raises(bags.BagError, match="not an MCAP"):
        fastread.read_imu(nope, bags.ReadReport("x"))


def _callbacks_output(bag, config):
    msgs = sorted(bags.read_messages(bag, {bags.IMU_TOPIC: bags.IMU_TYPE}),
                  key=lambda m: m.log_time_ns)
    out = []
    frame = config.output_frame_id
    p = ev.run_pipeline(msgs, config, None, None)
    model = p.model_name
    ev.run_pipeline(
        msgs, config,
        lambda t, s: out.append((bags.STATE_TOPIC, t, cdr.encode_brain_state(
            s.stamp_ns, frame, *s[1:9], model, *s[9:]))),
        lambda t, r: out.append((bags.RISK_TOPIC, t, cdr.encode_injury_risk(
            r.stamp_ns, frame, *r[1:]))),
        lambda t, d: out.append((bags.DIAGNOSTICS_TOPIC, t, d)))
    return out, p


@pytest.mark.parametrize("bag", ["demo", "awkward"])
def test_evaluate_output_equals_the_per_message_path(tmp_path, bag):
    if bag == "awkward":
        path = tmp_path / "awkward.mcap"
        _awkward_bag(path)
    else:
        path = REPO / "bags" / "demo.mcap"
    config = PipelineConfig()
    res = ev.evaluate_bag(path, tmp_path / "out", config)
    want, p = _callbacks_output(path, config)
    out = Path(res["output"])
    got = [(m.topic, m.log_time_ns, m.data) for m in bags.read_messages(out)]
    assert got == want  # same bytes, same log times, same file order
    assert res["samples_in"] == p.samples_in and res["processed"] == p.processed
    assert res["samples_rejected"] == {k: v for k, v in p.rejected.items() if v}
    if bag == "awkward":
        assert res["samples_rejected"].get("malformed") == 1
    # other readers: mcap with CRCs and the index, mcap-ros2-support, rosbags
    with open(out, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        summary = r.get_summary()
        assert summary.statistics.message_count == len(want)
        indexed = [(c.topic, m.log_time, m.data) for _s, c, m in r.iter_messages(log_time_order=False)]
    assert sorted(indexed, key=lambda x: (x[1], x[0])) == sorted(want, key=lambda x: (x[1], x[0]))
    thetas = [m.ros_msg.theta for m in read_ros2_messages(str(out), topics=[bags.STATE_TOPIC])]
    assert len(thetas) == sum(1 for w in want if w[0] == bags.STATE_TOPIC)
    with AnyReader([out]) as reader:
        n = sum(1 for c, _t, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert n == len(want)


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_fastwrite_compressions_and_empty_risks(tmp_path, compression):
    from brain_motion_node.core.pipeline import StateRecord
    states = [StateRecord(10**9 + i, 0.1 * i, 0.0, 1e-9, 1.0, 2.0, 3.0, 4.0, 0) for i in range(5000)]
    lt = np.arange(5000, dtype=np.int64) * 7
    p = tmp_path / "s.mcap"
    assert fastwrite.write_evaluation(p, "head", "m", states, lt, [], compression) == 5000
    got = list(bags.read_messages(p))
    assert [m.log_time_ns for m in got] == lt.tolist()
    assert got[4321].data == cdr.encode_brain_state(states[4321].stamp_ns, "head",
                                                    *states[4321][1:9], "m", *states[4321][9:])
    with open(p, "rb") as fh:
        assert make_reader(fh, validate_crcs=True).get_summary().statistics.chunk_count >= 1
    assert not (tmp_path / "s.mcap.partial").exists()
