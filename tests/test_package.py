"""Packaging: the shipped params file, the node's parameters, and a colcon build of both
packages as a standard ROS 2 workspace would do it (colcon from PyPI)."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from brain_motion_node.ros import param_docs
from brain_motion_node.cli import load_params_file
from brain_motion_node.core.pipeline import PipelineConfig

from rosenv import BIN, REPO, fresh_domain, ros_env

VENV = Path(sys.executable).parent.parent


def test_shipped_params_file_is_current():
    assert (REPO / "config" / "brain_motion.yaml").read_text() == param_docs.render(), \
        "regenerate: python -m brain_motion_node.ros.param_docs > config/brain_motion.yaml"


def test_every_parameter_is_documented_and_loads():
    flat = load_params_file(str(REPO / "config" / "brain_motion.yaml"))
    assert flat == PipelineConfig().flat()
    assert PipelineConfig.from_flat(flat) == PipelineConfig()
    data = yaml.safe_load((REPO / "config" / "brain_motion.yaml").read_text())
    assert list(data) == ["brain_motion"]


def test_unknown_or_bad_parameters_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown parameter"):
        PipelineConfig.from_flat({"estimator.no_such_thing": 1.0})
    with pytest.raises(ValueError, match="model must be"):
        PipelineConfig.from_flat({"model": "quadratic"})
    bad = tmp_path / "bad.yaml"
    bad.write_text("brain_motion:\n  ros__parameters:\n    model: [unclosed\n")
    r = subprocess.run([str(BIN / "brain-motion"), "evaluate", str(REPO / "bags" / "demo.mcap"),
                        "-o", str(tmp_path / "o"), "--params", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and "not valid YAML" in r.stderr and "Traceback" not in r.stderr


def _start_node(cmd, env, cwd=None):
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=cwd)
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "listening on" in line:
            break
    p.send_signal(signal.SIGINT)
    out = "".join(lines) + p.communicate(timeout=20)[0]
    return p.returncode, out


def test_node_starts_with_the_params_file():
    env = ros_env(fresh_domain())
    rc, out = _start_node([str(BIN / "brain_motion_node"), "--ros-args", "--params-file",
                           str(REPO / "config" / "brain_motion.yaml")], env)
    assert rc == 0 and "listening on /head/imu" in out and "Traceback" not in out, out


def test_node_refuses_a_bad_parameter_with_one_line():
    env = ros_env(fresh_domain())
    r = subprocess.run([str(BIN / "brain_motion_node"), "--ros-args", "-p", "model:=quadratic"],
                       env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout
    assert "parameter model: must be" in r.stderr
    r = subprocess.run([str(BIN / "brain_motion_node"), "--ros-args", "-p", "qos_depth:=abc"],
                       env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout
    assert "qos_depth" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _copy_tree(dst: Path) -> None:
    skip = {".venv", "out", "build", "install", "log", "__pycache__", ".git"}

    def ignore(_d, names):
        # and the in-tree kernel build of the editable install: colcon must make its own
        return [n for n in names if n in skip or n.endswith(".egg-info") or n.startswith("_ckernels")]
    shutil.copytree(REPO, dst, ignore=ignore)


@pytest.mark.skipif(not (BIN / "colcon").exists(), reason="colcon not installed in the venv")
def test_colcon_builds_both_packages_and_the_node_runs(tmp_path):
    ws = tmp_path / "ws"
    _copy_tree(ws / "src" / "brain_motion")
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f"{BIN}:{os.environ['PATH']}")
    # the command documented in README.md ("In a ROS 2 workspace")
    r = subprocess.run([str(BIN / "colcon"), "build", "--base-paths", "src/brain_motion",
                        "src/brain_motion/msg_defs", "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
                        "-DBUILD_TESTING=OFF"], cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Summary: 2 packages finished" in r.stdout
    inst = ws / "install"
    exe = inst / "brain_motion_node" / "lib" / "brain_motion_node" / "brain_motion_node"
    share = inst / "brain_motion_node" / "share" / "brain_motion_node"
    assert exe.exists()  # where `ros2 run brain_motion_node brain_motion_node` looks
    assert (share / "launch" / "brain_motion.launch.py").exists()
    assert (share / "config" / "brain_motion.yaml").exists()
    assert (inst / "share" / "ament_index" / "resource_index" / "packages" / "brain_motion_node").exists() or \
        (inst / "brain_motion_node" / "share" / "ament_index" / "resource_index" / "packages" / "brain_motion_node").exists()
    # run it as `ros2 run` would after `source install/setup.bash`
    run_env = ros_env(fresh_domain())
    cmd = ["bash", "-c", f"source {inst}/setup.bash && python -c 'import brain_motion_node, brain_motion_msgs; "
           f"print(brain_motion_node.__file__); print(brain_motion_msgs.__file__)' && exec {exe} --ros-args "
           f"--params-file {share}/config/brain_motion.yaml"]
    run_env["PATH"] = f"{BIN}:{run_env['PATH']}"
    rc, out = _start_node(cmd, run_env, cwd=tmp_path)
    assert rc == 0 and "listening on /head/imu" in out, out
    # the colcon build compiled the per-sample kernels too (Cython is in this environment)
    assert "kernels compiled" in out, out
    assert list((inst / "brain_motion_node").rglob("_ckernels*.so")), "no compiled kernels installed"
    files = out.splitlines()[:2]
    assert all(str(inst) in f for f in files), files  # the built packages, not the venv's
