"""rosbag2 as users have it: sqlite3 storage, metadata.yaml's relative_file_paths, file- and
message-compressed bags, and the one rule for what is a bag (issue 12, issue 11).

The bags are written by code we did not write: rosbags' rosbag2 Writer (sqlite3 and mcap
storage, zstd file and message compression) and the ``rosbags-convert`` command; the
numbers ``evaluate`` gives on them must be those it gives on the MCAP original.
"""

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
import zstandard
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore

from brain_motion_node.io import bags
from brain_motion_node.evaluation.evaluate import evaluate_bag
from brain_motion_node.core.pipeline import PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

from rosenv import BIN, REPO

DEMO = REPO / "bags" / "demo.mcap"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _messages(path):
    return list(bags.read_messages(path))


def _rosbags_copy(src, dst, storage=StoragePlugin.SQLITE3, compression=None):
    """Every message of ``src`` written by rosbags' Writer into the rosbag2 dir ``dst``."""
    msgs = _messages(src)
    w = Writer(dst, version=8, storage_plugin=storage)
    if compression is not None:
        w.set_compression(compression, CompressionFormat.ZSTD)
    w.open()
    conns = {}
    for m in msgs:
        c = conns.get(m.topic)
        if c is None:
            c = conns[m.topic] = w.add_connection(m.topic, m.schema_name, typestore=TYPESTORE)
        w.write(c, m.log_time_ns, m.data)
    w.close()
    return msgs


def _outputs(path):
    """(topic, log time, bytes) of an evaluation output, in file order."""
    return [(m.topic, m.log_time_ns, m.data) for m in bags.read_messages(path)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    res = evaluate_bag(DEMO, out, PipelineConfig())
    return res, _outputs(res["output"])


def _same_evaluation(bag, tmp_path, reference):
    ref, ref_out = reference
    res = evaluate_bag(Path(bag), tmp_path / "out", PipelineConfig())
    for key in ("samples_in", "processed", "samples_rejected", "impacts"):
        assert res[key] == ref[key], key
    assert _outputs(res["output"]) == ref_out  # same bytes, same log times, same order
    return res


@pytest.mark.parametrize("storage,compression,suffix", [
    (StoragePlugin.SQLITE3, None, ".db3"),
    (StoragePlugin.SQLITE3, CompressionMode.FILE, ".db3.zstd"),
    (StoragePlugin.MCAP, CompressionMode.FILE, ".mcap.zstd"),
    (StoragePlugin.SQLITE3, CompressionMode.MESSAGE, ".db3"),
    (StoragePlugin.MCAP, CompressionMode.MESSAGE, ".mcap"),
])
def test_rosbags_written_bags_evaluate_as_the_mcap_original(tmp_path, reference, storage,
                                                            compression, suffix):
    d = tmp_path / "bag"
    want = _rosbags_copy(DEMO, d, storage, compression)
    meta = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = meta["relative_file_paths"]
    assert len(files) == 1 and files[0].endswith(suffix), files
    # every message comes back, byte for byte
    got = _messages(d)
    assert sorted((m.topic, m.log_time_ns, m.data) for m in got) == \
        sorted((m.topic, m.log_time_ns, m.data) for m in want)
    assert bags.discover_bags(d) == [d]
    _same_evaluation(d, tmp_path, reference)


def test_sqlite3_reader_agrees_with_rosbags_reader(tmp_path):
    d = tmp_path / "bag"
    _rosbags_copy(DEMO, d)
    with AnyReader([d], default_typestore=TYPESTORE) as r:
        theirs = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
    ours = [(m.topic, m.log_time_ns, m.data) for m in _messages(d)]
    assert ours == theirs and len(ours) > 1000
    # a lone .db3 file (no metadata.yaml) is a bag too
    db3 = next(d.glob("*.db3"))
    lone = tmp_path / "lone.db3"
    shutil.copy(db3, lone)
    assert [(m.topic, m.log_time_ns, m.data) for m in _messages(lone)] == ours
    assert bags.bag_name(lone) == "lone"


def test_rosbags_convert_sqlite3_bag(tmp_path, reference):
    exe = BIN / "rosbags-convert"
    if not exe.exists():
        pytest.skip("rosbags-convert not installed")
    dst = tmp_path / "converted"
    r = subprocess.run([str(exe), "--src", str(DEMO), "--dst", str(dst), "--dst-storage", "sqlite3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert list(dst.glob("*.db3"))
    _same_evaluation(dst, tmp_path, reference)


def test_split_bag_follows_relative_file_paths(tmp_path, reference):
    """Two splits named against sort order, listed in recording order; a stray file
    beside them is not part of the bag; one split is zstd-compressed by the zstd tool's
    format (the zstandard library, as rosbag2's file compression writes it)."""
    msgs = sorted(_messages(DEMO), key=lambda m: m.log_time_ns)
    half = len(msgs) // 2
    d = tmp_path / "rec"
    d.mkdir()
    for name, part in (("z_first.mcap", msgs[:half]), ("a_second.mcap", msgs[half:])):
        with bags.BagWriter(d / name) as w:
            for m in part:
                w.write(m.topic, m.schema_name, m.log_time_ns, m.data)
    raw = (d / "a_second.mcap").read_bytes()
    (d / "a_second.mcap.zstd").write_bytes(zstandard.ZstdCompressor(level=3).compress(raw))
    (d / "a_second.mcap").unlink()
    write_stream_bag(d / "stray.mcap", StreamSpec(rate_hz=1000.0, duration_s=0.5, seed=3,
                                                  impacts=[ImpactSpec(0.2, 3000.0, 0.01, 30.0)]))
    meta = {"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "mcap", "compression_format": "zstd",
        "compression_mode": "FILE", "relative_file_paths": ["z_first.mcap", "a_second.mcap.zstd"],
        "message_count": len(msgs)}}
    (d / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert bags.resolve_bag_files(d) == [d / "z_first.mcap", d / "a_second.mcap.zstd"]
    assert len(_messages(d)) == len(msgs)
    _same_evaluation(d, tmp_path, reference)
    # metadata naming a file that is not there: one line naming it
    meta["rosbag2_bagfile_information"]["relative_file_paths"].append("gone.mcap")
    (d / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(bags.BagError, match="gone.mcap"):
        bags.resolve_bag_files(d)


def test_a_cut_compressed_split_keeps_what_it_holds(tmp_path):
    raw = DEMO.read_bytes()
    z = zstandard.ZstdCompressor(level=3).compress(raw)
    cut = tmp_path / "cut.mcap.zstd"
    cut.write_bytes(z[: len(z) // 2])
    rep = bags.ReadReport(str(cut))
    n = sum(1 for _ in bags.read_messages(cut, None, rep))
    assert 0 < n < len(_messages(DEMO))
    assert not rep.complete and rep.problems
    junk = tmp_path / "junk.mcap.zstd"
    junk.write_bytes(b"\x28\xb5\x2f\xfd" + b"\x00" * 50)
    with pytest.raises(bags.BagError):
        list(bags.read_messages(junk))


def _sim(path, seed, t_impact):
    write_stream_bag(path, StreamSpec(rate_hz=1000.0, duration_s=1.0, seed=seed,
                                      impacts=[ImpactSpec(t_impact, 4000.0, 0.01, 40.0)]))


def test_a_folder_of_unrelated_bags_is_not_one_bag(tmp_path):
    """Issue 11: several .mcap files without metadata.yaml are separate bags (each impact
    reported), whatever their names; a rosbag2 directory in the folder is one bag; the
    same rule for evaluate, fit's reader, play and the CLI."""
    d = tmp_path / "run"
    d.mkdir()
    _sim(d / "run_0.mcap", 1, 0.3)  # named as rosbag2 names splits: still two recordings
    _sim(d / "run_1.mcap", 2, 0.6)
    sub = d / "lab"
    _rosbags_copy(d / "run_0.mcap", sub)
    loose = d / "loose"
    loose.mkdir()
    _sim(loose / "x.mcap", 4, 0.4)
    found = bags.discover_bags(d)
    assert found == [d / "run_0.mcap", d / "run_1.mcap", sub, loose / "x.mcap"]
    out = tmp_path / "out"
    r = subprocess.run([str(BIN / "brain-motion"), "evaluate", str(d), "-o", str(out),
                        "--no-report"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    per_bag = {b["bag"]: len(b["impacts"]) for b in s["bags"]}
    assert per_bag == {"run_0": 1, "run_1": 1, "lab": 1, "x": 1}
    # a folder of two bags is not a bag for the commands that take one bag
    with pytest.raises(bags.BagError, match="separate bags"):
        bags.resolve_bag_files(d)
    r = subprocess.run([str(BIN / "brain-motion"), "play", str(d)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "separate bags" in r.stderr.strip().splitlines()[-1]
    # fit / diagnose read impacts with the same rule
    from brain_motion_node.identification.dataset import load_impacts
    assert len(load_impacts(d)) == 4


def _what(j):
    """A result without where and how long (paths, timings): what was found."""
    if isinstance(j, dict):
        return {k: _what(v) for k, v in j.items()
                if k not in ("params_file", "input", "elapsed_s", "timings")}
    if isinstance(j, list):
        return [_what(v) for v in j]
    return j


def test_fit_and_diagnose_read_sqlite3_and_compressed_bags(tmp_path):
    """The same identification from the two measured Zhan impacts as MCAP originals and as
    a sqlite3 rosbag2 directory plus a lone zstd-compressed .mcap.zstd."""
    orig, conv = tmp_path / "orig", tmp_path / "conv"
    orig.mkdir()
    conv.mkdir()
    for i in (1, 2):
        shutil.copy(REPO / "bags" / f"measured_zhan_impact{i}.mcap", orig)
    # same names and order as the originals: a zstd-compressed file, then a sqlite3 rosbag2 dir
    (conv / "measured_zhan_impact1.mcap.zstd").write_bytes(zstandard.ZstdCompressor().compress(
        (orig / "measured_zhan_impact1.mcap").read_bytes()))
    _rosbags_copy(orig / "measured_zhan_impact2.mcap", conv / "measured_zhan_impact2")
    assert bags.discover_bags(conv) == [conv / "measured_zhan_impact1.mcap.zstd",
                                        conv / "measured_zhan_impact2"]
    out = {}
    for name, d in (("orig", orig), ("conv", conv)):
        for cmd in ("fit", "diagnose"):
            o = tmp_path / f"{cmd}_{name}"
            # what is read is under test, not the bias bootstrap: off (it is the slow part)
            r = subprocess.run([str(BIN / "brain-motion"), cmd, str(d), "-o", str(o), "--quiet",
                                "--bias-draws", "0"]
                               + (["--no-figures", "--no-discovery", "--folds", "2"]
                                  if cmd == "diagnose" else []),
                               capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, r.stderr
            res = {}
            for f in sorted(o.glob("*.json")):
                res[f.name] = _what(json.loads(f.read_text()))
            assert res, f"{cmd} wrote no JSON"
            out[(name, cmd)] = res
    for cmd in ("fit", "diagnose"):
        a, b = out[("orig", cmd)], out[("conv", cmd)]
        assert a == b, cmd
