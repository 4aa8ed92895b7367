"""The fast CDR codecs against rclpy's own serialization of the same messages."""

import math

import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from brain_motion_msgs.msg import BrainState, InjuryRisk  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_node.io import cdr  # noqa: E402

FRAMES = ["", "a", "ab", "abc", "imu_link", "head", "mouthguard_0", "ü-frame"]


@pytest.mark.parametrize("frame", FRAMES)
def test_imu_both_ways(frame):
    m = Imu()
    m.header.stamp.sec = 1_700_000_123
    m.header.stamp.nanosec = 456_789
    m.header.frame_id = frame
    m.orientation_covariance[0] = -1.0
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = 1.5, -2.25, 1e-300
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = 0.0, 3.0, 9.81
    m.angular_velocity_covariance[4] = 0.01
    m.linear_acceleration_covariance[8] = 0.25
    mine = cdr.encode_imu(1_700_000_123_000_456_789, frame, (1.5, -2.25, 1e-300), (0.0, 3.0, 9.81),
                          (0, 0, 0, 0, 0.01, 0, 0, 0, 0), (0, 0, 0, 0, 0, 0, 0, 0, 0.25))
    assert deserialize_message(mine, Imu) == m
    assert len(mine) == len(serialize_message(m))
    s = cdr.decode_imu(serialize_message(m))
    assert s.stamp_ns == 1_700_000_123_000_456_789
    assert s.frame_id == frame
    assert s.angular_velocity == (1.5, -2.25, 1e-300)
    assert s.linear_acceleration == (0.0, 3.0, 9.81)
    assert s.angular_velocity_covariance[4] == 0.01
    assert s.linear_acceleration_covariance[8] == 0.25


@pytest.mark.parametrize("frame", FRAMES)
def test_project_messages_both_ways(frame):
    bs = BrainState()
    bs.header.stamp.sec, bs.header.stamp.nanosec = 5, 7
    bs.header.frame_id = frame
    bs.theta, bs.theta_rate, bs.theta_variance = 0.1, -2.0, 1e-6
    bs.skull_angular_velocity, bs.skull_angular_acceleration = 3.0, -4000.0
    bs.skull_specific_force_x, bs.skull_specific_force_z = 1.0, 9.81
    bs.impact_id = 42
    bs.model = "m/" + frame
    mine = cdr.encode_brain_state(5_000_000_007, frame, 0.1, -2.0, 1e-6, 3.0, -4000.0, 1.0, 9.81,
                                  42, "m/" + frame)
    assert deserialize_message(mine, BrainState) == bs
    d = cdr.decode_brain_state(serialize_message(bs))
    assert d["theta"] == 0.1 and d["impact_id"] == 42 and d["model"] == "m/" + frame
    assert d["stamp_ns"] == 5_000_000_007 and d["frame_id"] == frame
    # the per-plane fields (issue 13), appended after the model string
    planes = dict(theta_coronal=0.03, theta_axial=-0.2, theta_rate_coronal=1.5,
                  theta_rate_axial=-7.0, theta_variance_coronal=2e-6, theta_variance_axial=3e-7)
    for k, v in planes.items():
        setattr(bs, k, v)
    mine = cdr.encode_brain_state(5_000_000_007, frame, 0.1, -2.0, 1e-6, 3.0, -4000.0, 1.0, 9.81,
                                  42, "m/" + frame, *planes.values())
    assert deserialize_message(mine, BrainState) == bs
    d = cdr.decode_brain_state(serialize_message(bs))
    assert {k: d[k] for k in planes} == planes and d["model"] == "m/" + frame
    # the reusable writer/reader: two states back to back in one stream (a batch's body)
    buf = bytearray(cdr.CDR_LE_HEADER)
    cdr.write_brain_state(buf, 1, frame, 0.1, 0, 0, 0, 0, 0, 0, 7, "x", *planes.values())
    cdr.write_brain_state(buf, 2, frame + "b", 0.2, 0, 0, 0, 0, 0, 0, 8, "yy")
    a, end = cdr.read_brain_state(bytes(buf), 4)
    b, end2 = cdr.read_brain_state(bytes(buf), end)
    assert (a["impact_id"], a["theta_axial"], b["impact_id"], b["model"]) == (7, -0.2, 8, "yy")
    assert end2 == len(buf)

    r = InjuryRisk()
    r.header.frame_id = frame
    r.at_risk, r.risk, r.peak_theta, r.bric, r.damage, r.hic15 = True, 0.7, 0.05, 0.6, 0.4, 250.0
    r.peak_angular_velocity, r.peak_angular_acceleration, r.peak_linear_acceleration = 30.0, 6e3, 800.0
    r.impact_id, r.impact_complete, r.impact_incomplete = 3, True, False
    mine = cdr.encode_injury_risk(0, frame, True, 0.7, 0.05, 0.6, 0.4, 250.0, 30.0, 6e3, 800.0,
                                  3, True, False)
    assert deserialize_message(mine, InjuryRisk) == r
    d = cdr.decode_injury_risk(serialize_message(r))
    assert d["at_risk"] is True and d["impact_complete"] is True and d["impact_incomplete"] is False
    assert (d["risk"], d["hic15"], d["impact_id"]) == (0.7, 250.0, 3)
    r.peak_theta_coronal, r.peak_theta_axial, r.peak_theta_combined = 0.01, 0.3, 0.33
    r.dominant_plane = "axial"
    mine = cdr.encode_injury_risk(0, frame, True, 0.7, 0.05, 0.6, 0.4, 250.0, 30.0, 6e3, 800.0,
                                  3, True, False, 0.01, 0.3, 0.33, "axial")
    assert deserialize_message(mine, InjuryRisk) == r
    d = cdr.decode_injury_risk(serialize_message(r))
    assert (d["peak_theta_axial"], d["peak_theta_combined"], d["dominant_plane"]) == (0.3, 0.33, "axial")


def test_vector3_stamped():
    v = Vector3Stamped()
    v.header.frame_id = "head"
    v.vector.y = 0.02
    mine = cdr.encode_vector3_stamped(0, "head", (0.0, 0.02, 0.0))
    assert deserialize_message(mine, Vector3Stamped) == v
    assert cdr.decode_vector3_stamped(serialize_message(v)) == (0, "head", (0.0, 0.02, 0.0))


@pytest.mark.parametrize("cut", [0, 3, 10, 15, 40, 200, 299])
def test_truncated_imu_is_a_cdr_error(cut):
    data = cdr.encode_imu(1, "imu", (1, 2, 3), (4, 5, 6))
    assert len(data) > 299
    with pytest.raises(cdr.CdrError):
        cdr.decode_imu(data[:cut])


def test_corrupt_injury_risk_is_a_cdr_error():
    """Every cut of an InjuryRisk, and a frame_id length of 0 or past the end, is a CdrError."""
    import struct
    data = cdr.encode_injury_risk(5, "mouthguard", True, 0.7, 0.05, 0.6, 0.4, 250.0, 30.0, 6e3,
                                  800.0, 3, True, False, 0.01, 0.3, 0.33, "axial")
    assert cdr.decode_injury_risk(data)["frame_id"] == "mouthguard"
    for cut in range(len(data)):
        with pytest.raises(cdr.CdrError):
            cdr.decode_injury_risk(data[:cut])
    for n in (0, len(data), 2 ** 31):
        bad = bytearray(data)
        struct.pack_into("<I", bad, 12, n)
        with pytest.raises(cdr.CdrError):
            cdr.decode_injury_risk(bytes(bad))


def test_non_finite_values_survive_the_codec():
    data = cdr.encode_imu(1, "imu", (math.nan, math.inf, -math.inf), (0, 0, 0))
    s = cdr.decode_imu(data)
    assert math.isnan(s.angular_velocity[0]) and s.angular_velocity[1] == math.inf


def _state_record(i: int):
    """A StateRecord with distinct values (whatever fields BrainState has after the header)."""
    from brain_motion_node.core.pipeline import StateRecord
    vals = []
    for k, name in enumerate(StateRecord._fields[1:]):
        vals.append(7 * i + k if name == "impact_id" else (i + 1) * 0.1 * (k + 1) - 0.05 * k)
    return StateRecord(1_000_000_000 * i + 17 * i, *vals)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("k", [0, 1, 2, 5])
def test_brain_state_batch_is_rclpy_bytes(frame, k):
    """BrainStateBatch: rclpy reads our bytes as the message it would build, and we read
    its bytes, for every alignment a frame_id / model length gives (elements of a sequence
    are aligned relative to the message, not each to itself); each element equals the
    per-sample BrainState of the same record. (Not byte for byte: rclpy leaves padding
    bytes uninitialized.)"""
    from brain_motion_msgs.msg import BrainStateBatch
    from brain_motion_node.core.pipeline import StateRecord
    model = "laksari/" + frame * 3
    recs = [_state_record(i) for i in range(k)]
    m = BrainStateBatch()
    m.header.stamp.sec, m.header.stamp.nanosec = 9, 11
    m.header.frame_id = frame
    for r in recs:
        e = deserialize_message(cdr.encode_brain_state(r.stamp_ns, frame, *r[1:9], model, *r[9:]),
                                BrainState)
        m.states.append(e)
    mine = cdr.encode_brain_state_batch(9_000_000_011, frame, recs, model)
    assert deserialize_message(mine, BrainStateBatch) == m
    assert len(mine) == len(serialize_message(m))
    stamp, fid, states = cdr.decode_brain_state_batch(serialize_message(m))
    assert (stamp, fid, len(states)) == (9_000_000_011, frame, k)
    for r, d in zip(recs, states):
        assert d["stamp_ns"] == r.stamp_ns and d["frame_id"] == frame and d["model"] == model
        for name in StateRecord._fields[1:]:
            assert d[name] == getattr(r, name)


def test_brain_state_batch_truncated_is_an_error():
    recs = [_state_record(i) for i in range(3)]
    data = cdr.encode_brain_state_batch(0, "head", recs, "m")
    for cut in (5, 20, len(data) // 2, len(data) - 1):
        with pytest.raises(cdr.CdrError):
            cdr.decode_brain_state_batch(data[:cut])


@pytest.mark.parametrize("frame", FRAMES)
def test_batch_elements_are_the_per_sample_bytes(frame):
    """Each element of a batch is byte for byte what write_brain_state (the per-sample
    message's body, per-plane fields included) writes at the same place: the one-struct
    fast paths (the batch encoder and the node's brain_state_packer) equal the plain one
    for every start phase."""
    for k in range(1, 6):
        recs = [_state_record(i) for i in range(k)]
        model = "m" * (len(frame) + 3)
        fast = cdr.encode_brain_state_batch(123, frame, recs, model)
        slow = cdr._header(123, frame)
        cdr._pad_to(slow, 4)
        slow += cdr._U32.pack(k)
        packed = bytearray(slow)
        put = cdr.brain_state_packer(frame, model)
        for r in recs:
            cdr.write_brain_state(slow, r.stamp_ns, frame, *r[1:9], model, *r[9:])
            put(packed, r)
        assert fast == bytes(slow)
        assert bytes(packed) == bytes(slow)
    for r in (_state_record(3), _state_record(4)):
        single = bytearray(cdr.CDR_LE_HEADER)
        cdr.brain_state_packer(frame, "laksari")(single, r)
        assert bytes(single) == cdr.encode_brain_state(r.stamp_ns, frame, *r[1:9], "laksari", *r[9:])


def test_decode_imu_fields_equals_decode_imu():
    """The node's one-struct Imu decoder gives exactly decode_imu's values."""
    for frame in FRAMES:
        data = cdr.encode_imu(1_700_000_000_123_456_789, frame, (1.5, -2.25, float("nan")),
                              (0.0, 3.0, 9.81), tuple(range(9)), tuple(range(9, 18)))
        s = cdr.decode_imu(data)
        f = cdr.decode_imu_fields(data)
        assert f[0] == s.stamp_ns and f[1] == s.frame_id
        assert f[3] == s.linear_acceleration and f[4] == s.angular_velocity_covariance
        assert f[5] == s.linear_acceleration_covariance
        assert math.isnan(f[2][2]) and f[2][:2] == s.angular_velocity[:2]
        for bad in (data[:10], data[:-1], b"\x01\x00" + data[2:]):
            with pytest.raises(cdr.CdrError):
                cdr.decode_imu(bad)
            with pytest.raises(cdr.CdrError):
                cdr.decode_imu_fields(bad)
