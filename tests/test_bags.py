"""Bag I/O: our bags open in mcap-ros2-support and rosbags; damaged bags give what they hold."""

import filecmp
from pathlib import Path

import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from brain_motion_node.io import bags, cdr, msgdefs
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

REPO = Path(__file__).resolve().parents[1]


def _write_mixed(path: Path, n: int = 50) -> None:
    with bags.BagWriter(path) as w:
        for i in range(n):
            t = 1_000_000_000 + i * 1_000_000
            w.write(bags.IMU_TOPIC, bags.IMU_TYPE, t,
                    cdr.encode_imu(t, "mouthguard", (0.1 * i, -0.2, 0.3), (0.0, 0.0, 9.81)))
            w.write(bags.STATE_TOPIC, bags.STATE_TYPE, t,
                    cdr.encode_brain_state(t, "head", 1e-3 * i, 0.0, 1e-8, 0.1, 2.0, 0.0, 9.8, 1, "m"))
            if i % 10 == 0:
                w.write(bags.RISK_TOPIC, bags.RISK_TYPE, t,
                        cdr.encode_injury_risk(t, "head", i > 20, 0.5, 0.01, 0.2, 0.1, 3.0, 10.0,
                                               500.0, 100.0, 1, False, False))


def test_project_msgdefs_are_the_interface_files():
    for name in ("BrainState", "InjuryRisk"):
        assert filecmp.cmp(REPO / "msg_defs" / "msg" / f"{name}.msg",
                           REPO / "brain_motion_node" / "msgdefs" / f"{name}.msg", shallow=False)
    assert "MSG: std_msgs/Header" in msgdefs.schema_text(bags.STATE_TYPE)


def test_round_trip_read_by_mcap_ros2_support(tmp_path):
    p = tmp_path / "mixed.mcap"
    _write_mixed(p)
    got = {"/head/imu": [], "/brain/state": [], "/brain/injury_risk": []}
    for m in read_ros2_messages(str(p)):
        got[m.channel.topic].append(m.ros_msg)
    assert len(got["/head/imu"]) == 50 and len(got["/brain/state"]) == 50
    assert len(got["/brain/injury_risk"]) == 5
    assert got["/head/imu"][7].angular_velocity.x == pytest.approx(0.7)
    assert got["/head/imu"][7].header.frame_id == "mouthguard"
    assert got["/brain/state"][9].theta == pytest.approx(9e-3)
    assert got["/brain/state"][9].model == "m"
    assert got["/brain/injury_risk"][3].at_risk is True
    assert got["/brain/injury_risk"][3].hic15 == 3.0


def test_round_trip_read_by_rosbags(tmp_path):
    p = tmp_path / "mixed.mcap"
    _write_mixed(p)
    with AnyReader([p]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/brain/state"].msgtype == bags.STATE_TYPE
        thetas = [reader.deserialize(raw, c.msgtype).theta
                  for c, _t, raw in reader.messages(connections=[conns["/brain/state"]])]
        imus = [reader.deserialize(raw, c.msgtype)
                for c, _t, raw in reader.messages(connections=[conns["/head/imu"]])]
    assert thetas == pytest.approx([1e-3 * i for i in range(50)])
    assert imus[3].angular_velocity.x == pytest.approx(0.3)


def test_our_reader_recovers_every_message_before_a_truncation(tmp_path):
    p = tmp_path / "t.mcap"
    _write_mixed(p, 400)
    full = list(bags.read_messages(p))
    data = p.read_bytes()
    counts = []
    for frac in (0.2, 0.5, 0.9, 0.999):
        q = tmp_path / f"cut{frac}.mcap"
        q.write_bytes(data[: int(len(data) * frac)])
        rep = bags.ReadReport(str(q))
        got = list(bags.read_messages(q, None, rep))
        counts.append(len(got))
        # what was read is exactly a prefix of the intact bag
        assert [m.data for m in got] == [m.data for m in full[: len(got)]]
        if len(got) < len(full):
            assert not rep.complete and rep.problems
    assert counts == sorted(counts)


def test_garbage_appended_keeps_everything(tmp_path):
    p = tmp_path / "g.mcap"
    _write_mixed(p, 30)
    n = len(list(bags.read_messages(p)))
    p.write_bytes(p.read_bytes() + b"\x07garbage" * 100)
    assert len(list(bags.read_messages(p))) == n


@pytest.mark.parametrize("content,why", [(b"", "empty file"), (b"hello, not a bag\n" * 5, "not an MCAP")])
def test_not_a_bag(tmp_path, content, why):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(bags.BagError, match=why):
        list(bags.read_messages(p))


def test_missing_file():
    with pytest.raises(bags.BagError, match="no such file"):
        list(bags.read_messages("/nonexistent/bag.mcap"))


def test_unknown_topics_and_foreign_schemas_are_counted(tmp_path):
    p = tmp_path / "f.mcap"
    with bags.BagWriter(p) as w:
        w.write("/some/other", bags.VECTOR3_STAMPED_TYPE, 1, cdr.encode_vector3_stamped(1, "x", (0, 0, 0)))
        # a contract topic carrying a foreign type
        w.write(bags.IMU_TOPIC, bags.VECTOR3_STAMPED_TYPE, 2, cdr.encode_vector3_stamped(2, "x", (0, 0, 0)))
    rep = bags.ReadReport(str(p))
    got = list(bags.read_messages(p, {bags.IMU_TOPIC: bags.IMU_TYPE}, rep))
    assert got == []
    assert rep.ignored_topics == {"/some/other": 1}
    assert rep.foreign_schema == {bags.IMU_TOPIC: (bags.VECTOR3_STAMPED_TYPE, 1)}
    notes = " ".join(rep.notes())
    assert "/some/other" in notes and "contract says sensor_msgs/msg/Imu" in notes


def test_writer_is_atomic(tmp_path):
    p = tmp_path / "a.mcap"
    with pytest.raises(RuntimeError):
        with bags.BagWriter(p) as w:
            w.write(bags.IMU_TOPIC, bags.IMU_TYPE, 1, cdr.encode_imu(1, "x", (0, 0, 0), (0, 0, 0)))
            raise RuntimeError("interrupted")
    assert not p.exists() and not list(tmp_path.iterdir())


def test_discover_bags(tmp_path):
    spec = StreamSpec(rate_hz=200, duration_s=0.1, impacts=[ImpactSpec(0.02, 100, 0.01, 1)])
    write_stream_bag(tmp_path / "a.mcap", spec)
    write_stream_bag(tmp_path / "b.mcap", spec)
    (tmp_path / "r2").mkdir()
    write_stream_bag(tmp_path / "r2" / "r2_0.mcap", spec)
    (tmp_path / "r2" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    found = bags.discover_bags(tmp_path)
    assert [f.name for f in found] == ["a.mcap", "b.mcap", "r2"]
    assert bags.discover_bags(tmp_path / "r2") == [tmp_path / "r2"]
    assert len(list(bags.read_messages(tmp_path / "r2"))) == 20


def test_bundled_bags_are_reproducible(tmp_path):
    from brain_motion_node.evaluation.synth import bundled_specs
    spec = bundled_specs()["demo"]
    write_stream_bag(tmp_path / "demo.mcap", spec)
    assert (tmp_path / "demo.mcap").read_bytes() == (REPO / "bags" / "demo.mcap").read_bytes()
