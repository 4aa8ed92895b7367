"""The shipped Foxglove layout (config/foxglove_brain_motion.json): valid layout JSON of
Foxglove's format (configById + a mosaic layout tree of panel ids), and every message path
in it names a topic our output bags have and a field that exists, both in the message
definitions (msg_defs/ and the ROS 2 wheels' .msg files) and in a bag written by evaluate
(decoded by mcap-ros2-support, which is what Foxglove's ROS 2 decoder mirrors)."""

import json
import re
import sys
from pathlib import Path

import pytest
from mcap_ros2.reader import read_ros2_messages

from brain_motion_node.io import bags
from brain_motion_node.evaluation.evaluate import evaluate_bag
from brain_motion_node.core.pipeline import PipelineConfig

from rosenv import REPO

LAYOUT = REPO / "config" / "foxglove_brain_motion.json"
SHARE = Path(sys.executable).parents[1] / "share"  # the wheels' interface definitions

PANEL_ID = re.compile(r"^[A-Za-z0-9 ]+![A-Za-z0-9]+$")
# /topic.field.field[0].field{key=="x"} with optional FoxQL functions .@name or .@name(arg)
PATH = re.compile(r"^(?P<topic>/[A-Za-z0-9_/]+)(?P<fields>(?:\.[A-Za-z_][A-Za-z0-9_]*"
                  r"(?:\[[0-9:]*\])?(?:\{[^}]*\})?)*)(?P<funcs>(?:\.@[a-z]+(?:\([^)]*\))?)*)$")
FIELD = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)(\[[0-9:]*\])?")
FUNCS = {"abs", "sqrt", "negative", "mul", "add", "sub", "div", "derivative", "degrees"}


def _layout():
    return json.loads(LAYOUT.read_text())


def _tree_ids(node):
    """Panel ids of a mosaic layout tree (a panel id, or {first, second, direction})."""
    if node is None:
        return []
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    return _tree_ids(node["first"]) + _tree_ids(node["second"])


def _paths(layout):
    """(panel id, path) of every message path in the layout."""
    out = []
    for pid, cfg in layout["configById"].items():
        for p in cfg.get("paths", []):
            out.append((pid, p["value"]))
        for key in ("topicPath", "topicToRender"):
            if key in cfg:
                out.append((pid, cfg[key]))
    return out


def test_layout_is_valid_foxglove_layout_json():
    lay = _layout()
    assert set(lay) >= {"configById", "layout"}
    ids = set(lay["configById"])
    assert all(PANEL_ID.match(i) for i in ids), ids
    placed = _tree_ids(lay["layout"])
    for pid, cfg in lay["configById"].items():
        if pid.startswith("Tab!"):
            assert 0 <= cfg["activeTabIdx"] < len(cfg["tabs"])
            for tab in cfg["tabs"]:
                assert isinstance(tab["title"], str)
                placed += _tree_ids(tab["layout"])
    # every panel configured is placed exactly once, and every placed panel configured
    assert sorted(placed) == sorted(ids)
    for pid, cfg in lay["configById"].items():
        kind = pid.split("!")[0]
        if kind in ("Plot", "StateTransitions"):
            assert cfg["paths"] and all(
                isinstance(p["value"], str) and p.get("timestampMethod", "receiveTime")
                in ("receiveTime", "headerStamp") for p in cfg["paths"])
    panels = {pid.split("!")[0] for pid in ids}
    assert {"Plot", "StateTransitions", "DiagnosticSummary", "DiagnosticStatusPanel"} <= panels


# -- message definitions ---------------------------------------------------------------
_PRIMITIVE = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
              "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}


def _msg_file(type_name: str) -> Path:
    pkg, _msg, name = type_name.split("/")
    if pkg == "brain_motion_msgs":
        return REPO / "msg_defs" / "msg" / f"{name}.msg"
    return SHARE / pkg / "msg" / f"{name}.msg"


def _fields(type_name: str) -> dict:
    """field name -> (type name, is array) from the .msg file (constants skipped)."""
    pkg = type_name.split("/")[0]
    out = {}
    for line in _msg_file(type_name).read_text().splitlines():
        parts = line.split("#", 1)[0].split()
        if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue  # blank, comment or constant
        typ, name = parts[:2]
        arr = "[" in typ
        base = typ.split("[")[0].split("<=")[0]
        if base not in _PRIMITIVE:
            if "/" not in base:
                base = f"{pkg}/msg/{base}"
            elif base.count("/") == 1:
                a, b = base.split("/")
                base = f"{a}/msg/{b}"
        out[name] = (base, arr)
    return out


def _check_definition(type_name: str, fields: list) -> None:
    t = type_name
    for name, index in fields:
        f = _fields(t)
        assert name in f, f"{type_name}: no field {name} in {t}"
        t, arr = f[name]
        assert bool(index) == arr or (not index), f"{name}: index on a non-array"
        if arr and not index:
            assert name == fields[-1][0], f"{name}: array needs an index to go deeper"


def _split(path):
    m = PATH.match(path)
    assert m, f"not a message path: {path}"
    fields = FIELD.findall(m["fields"])
    funcs = re.findall(r"@([a-z]+)", m["funcs"])
    assert set(funcs) <= FUNCS, funcs
    return m["topic"], fields, funcs


def test_every_path_names_a_topic_and_field_of_the_definitions():
    paths = _paths(_layout())
    assert len(paths) >= 15
    planes = set()
    for pid, path in paths:
        topic, fields, _funcs = _split(path)
        assert topic in bags.OUTPUT_TOPICS, f"{pid}: {topic} is not an output topic"
        _check_definition(bags.OUTPUT_TOPICS[topic], fields)
        planes |= {n for n, _i in fields if n.startswith("theta")}
    # every plane is plotted with its rate and its variance (the 2-sigma band)
    for suffix in ("", "_coronal", "_axial"):
        for f in ("theta", "theta_rate", "theta_variance"):
            assert f + suffix in planes, f + suffix


@pytest.fixture(scope="module")
def output_bag(tmp_path_factory):
    return evaluate_bag(REPO / "bags" / "demo.mcap", tmp_path_factory.mktemp("fox"),
                        PipelineConfig())["output"]


def _get(msg, fields):
    v = msg
    for name, index in fields:
        v = getattr(v, name)
        if index and index != "[:]":
            v = v[int(index[1:-1])]
    return v


def test_every_path_resolves_in_a_bag_written_by_evaluate(output_bag):
    last = {}
    for m in read_ros2_messages(output_bag):
        last.setdefault(m.channel.topic, m.ros_msg)
    missing = [t for _p, path in _paths(_layout()) for t in [_split(path)[0]] if t not in last]
    assert not missing, f"topics not in an evaluate output bag: {sorted(set(missing))}"
    for pid, path in _paths(_layout()):
        topic, fields, funcs = _split(path)
        v = _get(last[topic], fields)
        if pid.startswith("Plot!"):
            assert isinstance(v, (int, float)) and not isinstance(v, str), (path, v)
            if "sqrt" in funcs:
                assert v >= 0, path
