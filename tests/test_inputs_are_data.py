"""Inputs never execute code, and outputs never overwrite an input.

Every file a user hands the product is parsed as data: parameter files with
``yaml.safe_load`` (a ``!!python/object/apply:os.system`` tag is refused with one line and
runs nothing: the payload would create a marker file), NPZ files with
``allow_pickle=False``, bags by the MCAP framing and the CDR codec (schema texts and
metadata records are never interpreted). Every command that writes refuses, with one line
and before touching anything, an output path that is one of its inputs.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brain_motion_node.io import bags, cdr
from brain_motion_node.cli import load_params_file
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def _cli(args, timeout=60):
    return subprocess.run([str(BIN / "brain-motion"), *args], capture_output=True, text=True,
                          timeout=timeout)


def _one_error(r, *words) -> bool:
    errs = [ln for ln in r.stderr.splitlines() if ": error:" in ln]
    return (r.returncode == 2 and "Traceback" not in r.stderr and len(errs) == 1
            and all(w in errs[0] for w in words))


@pytest.fixture
def small_bag(tmp_path):
    p = tmp_path / "in" / "small.mcap"
    p.parent.mkdir()
    write_stream_bag(p, StreamSpec(rate_hz=500.0, duration_s=0.4, impacts=[
        ImpactSpec(0.1, 2000.0, 0.01, 20.0)]))
    return p


def _evil_yaml(tmp_path, marker: Path, ros_form: bool) -> Path:
    payload = f"!!python/object/apply:os.system [\"touch {marker}\"]"
    text = (f"brain_motion:\n  ros__parameters:\n    theta_threshold_rad: {payload}\n"
            if ros_form else f"m: {payload}\nI: 1.0\n")
    p = tmp_path / ("evil_ros.yaml" if ros_form else "evil_model.yaml")
    p.write_text(text)
    return p


def test_yaml_python_tags_are_refused_and_never_run(tmp_path, small_bag):
    marker = tmp_path / "PWNED"
    evil = _evil_yaml(tmp_path, marker, ros_form=True)
    with pytest.raises(ValueError, match="not valid YAML"):
        load_params_file(str(evil))
    r = _cli(["evaluate", str(small_bag), "-o", str(tmp_path / "o"), "--params", str(evil)])
    assert _one_error(r, "evil_ros.yaml", "not valid YAML"), r.stderr
    # the brain-model parameter sets (simulate --params, fit --prior) are read the same way
    evil_m = _evil_yaml(tmp_path, marker, ros_form=False)
    kin = tmp_path / "k.csv"
    kin.write_text("t,theta_s,theta_s_dot,theta_s_ddot,x_s_ddot,z_s_ddot\n0,0,0,0,0,0\n0.001,0,0,0,0,0\n")
    r = _cli(["simulate", str(kin), "--params", str(evil_m), "-o", str(tmp_path / "sim.csv")])
    assert _one_error(r, "evil_model.yaml"), r.stderr
    assert not marker.exists(), "a YAML tag executed code"
    assert not (tmp_path / "sim.csv").exists()


def test_node_params_file_with_a_python_tag_runs_nothing(tmp_path):
    """The node's params file goes through rcl's YAML parser (libyaml, data only)."""
    pytest.importorskip("rclpy")
    from rosenv import fresh_domain, ros_env
    marker = tmp_path / "PWNED_NODE"
    evil = _evil_yaml(tmp_path, marker, ros_form=True)
    p = subprocess.Popen([str(BIN / "brain_motion_node"), "--ros-args", "--params-file", str(evil),
                          "-p", f"state_file:={tmp_path / 's.json'}"], env=ros_env(fresh_domain()),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out = p.communicate(timeout=15)[0]
    except subprocess.TimeoutExpired:  # it started (the tag read as a string?): stop it
        p.send_signal(2)
        out = p.communicate(timeout=15)[0]
    assert not marker.exists(), "the node's params file executed code"
    # a string where a number is wanted is not accepted either: the node does not run on it
    assert p.returncode != 0 or "theta_threshold" in out, out[-500:]


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_npz_with_pickled_objects_is_refused(tmp_path):
    marker = tmp_path / "PWNED_NPZ"
    npz = tmp_path / "pairs.npz"
    arr = np.empty(1, dtype=object)
    arr[0] = _Evil(marker)
    np.savez(npz, mouthguard=arr, reference=np.zeros((3, 10, 6)))
    assert not marker.exists()
    r = _cli(["import", "mouthguard-pairs", str(npz), "-o", str(tmp_path / "out")])
    assert _one_error(r, "pairs.npz"), r.stderr
    assert not marker.exists(), "loading an NPZ unpickled an object"


def test_bags_are_data_schema_and_metadata_never_interpreted(tmp_path):
    marker = tmp_path / "PWNED_BAG"
    from mcap.writer import Writer
    p = tmp_path / "odd.mcap"
    code = f"!!python/object/apply:os.system ['touch {marker}']\n__import__('os').system('touch {marker}')"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library=code)
        sid = w.register_schema(bags.IMU_TYPE, "ros2msg", code.encode())  # not a schema text
        cid = w.register_channel(bags.IMU_TOPIC, "cdr", sid, metadata={"offered_qos_profiles": code})
        w.add_metadata("evil", {"yaml": code})
        w.add_attachment(0, 0, "x.pkl", "application/python-pickle", b"\x80\x04cos\nsystem\n.")
        for i in range(200):
            t = 1_000_000_000 + i * 2_000_000
            w.add_message(cid, t, cdr.encode_imu(t, "mouthguard", (0, 0.1, 0), (0, 0, 9.81)), t)
        w.finish()
    rep = bags.ReadReport(str(p))
    assert len(list(bags.read_messages(p, {bags.IMU_TOPIC: bags.IMU_TYPE}, rep))) == 200
    r = _cli(["evaluate", str(p), "-o", str(tmp_path / "o"), "--quiet"])
    assert r.returncode == 0, r.stderr
    assert not marker.exists()


def test_source_never_unpickles_or_evals_inputs():
    """A guard against regressions: no pickle, eval/exec, unsafe yaml or allow_pickle=True."""
    bad = re.compile(r"\bpickle\.loads?\(|\beval\(|\bexec\(|yaml\.load\((?!.*SafeLoader)|"
                     r"yaml\.unsafe_load|allow_pickle\s*=\s*True|marshal\.loads?\(")
    hits = []
    # the one exception: evaluate's figure worker talks pickle with its own parent over
    # the anonymous pipes the parent created (never a file or a socket; its docstring)
    ipc = REPO / "brain_motion_node" / "evaluation" / "figure_worker.py"
    for f in sorted((REPO / "brain_motion_node").rglob("*.py")):
        if f == ipc:
            assert not re.search(r"\bopen\(", f.read_text()), "figure_worker must not open files"
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if bad.search(line.split("#", 1)[0]):
                hits.append(f"{f.relative_to(REPO)}:{i}: {line.strip()}")
    assert not hits, hits


def test_outputs_never_overwrite_an_input(tmp_path, small_bag):
    src = small_bag.read_bytes()
    indir = small_bag.parent
    # evaluate -o the input directory, or the directory holding the input file
    for args in ([str(indir), "-o", str(indir)], [str(small_bag), "-o", str(indir)],
                 [str(small_bag), "-o", str(small_bag)]):
        r = _cli(["evaluate", *args])
        assert _one_error(r), (args, r.stderr)
        assert small_bag.read_bytes() == src and sorted(x.name for x in indir.iterdir()) == ["small.mcap"]
    # an output directory inside the input directory is allowed, and its outputs are never
    # taken for inputs on the next run
    for _ in range(2):
        r = _cli(["evaluate", str(indir), "-o", str(indir / "results"), "--quiet"])
        assert r.returncode == 0 and "evaluated 1 bag(s)" in r.stdout, r.stderr
    # record onto an existing input bag
    r = _cli(["record", str(small_bag), "--duration", "1"])
    assert _one_error(r, "will not overwrite"), r.stderr
    assert small_bag.read_bytes() == src
    # importers onto their input
    csv_in = tmp_path / "plain.csv"
    csv_in.write_text("t,gx,gy,gz\n0,0,0,0\n")
    before = csv_in.read_bytes()
    r = _cli(["import", "csv", str(csv_in), "-o", str(csv_in)])
    assert _one_error(r), r.stderr
    assert csv_in.read_bytes() == before
    npz = tmp_path / "pairs.npz"
    np.savez(npz, x=np.zeros(3))
    nb = npz.read_bytes()
    r = _cli(["import", "mouthguard-pairs", str(npz), "-o", str(npz)])
    assert _one_error(r), r.stderr
    assert npz.read_bytes() == nb
    # simulate onto its kinematics file
    kin = tmp_path / "k.csv"
    kin.write_text("t,theta_s,theta_s_dot,theta_s_ddot,x_s_ddot,z_s_ddot\n0,0,0,0,0,0\n0.001,0,0,1,0,0\n")
    kb = kin.read_bytes()
    r = _cli(["simulate", str(kin), "-o", str(kin)])
    assert _one_error(r, "overwrite"), r.stderr
    assert kin.read_bytes() == kb
