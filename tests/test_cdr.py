"""The fast CDR codecs against rclpy's own serialization of the same messages."""

import math

import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from brain_motion_msgs.msg import BrainState, InjuryRisk  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from brain_motion_node import cdr  # noqa: E402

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


def test_non_finite_values_survive_the_codec():
    data = cdr.encode_imu(1, "imu", (math.nan, math.inf, -math.inf), (0, 0, 0))
    s = cdr.decode_imu(data)
    assert math.isnan(s.angular_velocity[0]) and s.angular_velocity[1] == math.inf
