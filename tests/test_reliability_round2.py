"""Reliability, round two (issue #11), the parts without DDS: impossible values refused,
second sources never merged, one parameter reader for the node and evaluate, unique and
complete evaluate outputs, interrupts and full disks, output-directory errors.

Real files and real processes throughout: bags written by the product's writer and read
back with the mcap reader, the CLI run as a subprocess, the node started as a process for
the parameter checks, a real tmpfs mounted (as root) for the full disk and the read-only
directory.
"""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from brain_motion_node.io import cdr
from brain_motion_node.evaluation import evaluate as ev
from brain_motion_node.io.bags import IMU_TOPIC, IMU_TYPE, BagWriter
from brain_motion_node.ros.param_check import ParamError, read_params_file, validate
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics, write_stream_bag

from rosenv import fresh_domain, ros_env

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000


def _cli(args, timeout=120, **kw):
    return subprocess.run([str(BIN / "brain-motion"), *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def _error_lines(r):
    return [ln for ln in r.stderr.splitlines() if ": error:" in ln]


def _one_error(r, *words) -> bool:
    errs = _error_lines(r)
    return (r.returncode == 2 and "Traceback" not in r.stderr + r.stdout and len(errs) == 1
            and all(w in errs[0] for w in words))


def _stream(n=2000, rate=1000.0, impact=True):
    spec = StreamSpec(rate_hz=rate, duration_s=n / rate,
                      impacts=[ImpactSpec(0.8, 6000.0, 0.01, 60.0)] if impact else [])
    t, omega, _a, f = kinematics(spec)
    return [(T0 + int(round(ti * 1e9)), tuple(omega[i]), tuple(f[i])) for i, ti in enumerate(t)]


def _run(samples, config=None):
    """samples: (stamp, frame, gyro, accel). Returns (states, pipeline)."""
    p = Pipeline(config or PipelineConfig())
    out = []
    for t, fr, g, a in samples:
        s, _r = p.process(t, fr, g, a)
        out.extend(s)
    s, _r = p.finish()
    out.extend(s)
    return out, p


def _write_bag(path, samples):
    """Log time = arrival order (as a recorder writes it), stamps as given."""
    with BagWriter(path) as w:
        for k, (t, fr, g, a) in enumerate(samples):
            w.write(IMU_TOPIC, IMU_TYPE, T0 + k * 1000, cdr.encode_imu(t, fr, g, a))


# -- impossible values ----------------------------------------------------------------------
def test_one_implausible_sample_in_a_quiet_stretch_is_rejected_and_changes_nothing():
    quiet = [(t, "imu", g, a) for t, g, a in _stream(impact=False)]
    ref, p_ref = _run(quiet)
    assert not p_ref.impacts
    t, fr, g, a = quiet[1000]
    for glitch in ((t, fr, (1e300, 0.0, 0.0), a), (t, fr, (0.0, -6000.0, 0.0), a),
                   (t, fr, g, (0.0, 0.0, 2.1e5)), (t, fr, g, (-1e300, 0.0, 0.0))):
        got, p = _run(quiet[:1000] + [glitch] + quiet[1001:])
        c = p.counters()
        assert c["rejected"]["implausible"] == 1 and c["processed"] == len(quiet) - 1, glitch
        assert not p.impacts, glitch  # before: clamped to full scale, a phantom impact
        assert got[:1000] == ref[:1000] and len(got) == len(ref) - 1


def test_values_at_full_scale_are_saturation_not_implausible():
    """Saturated readings (at full scale, and up to 10x it) are still processed."""
    # a declared 2000 deg/s gyro (the default declares none: docs/estimation.md)
    cfg = PipelineConfig.from_flat({"estimator.gyro_full_scale_rad_s": 34.9})
    fs_g = cfg.estimator.gyro_full_scale_rad_s
    fs_a = cfg.estimator.accel_full_scale_m_s2
    s = [(t, "imu", g, a) for t, g, a in _stream(impact=False)]
    s[500] = (s[500][0], "imu", (fs_g, 0.0, 0.0), (fs_a, 0.0, 0.0))
    s[600] = (s[600][0], "imu", (-9.0 * fs_g, 0.0, 0.0), (0.0, 9.0 * fs_a, 0.0))
    _states, p = _run(s, cfg)
    c = p.counters()
    assert c["rejected"]["implausible"] == 0 and c["processed"] == len(s)
    # at full scale: saturated; beyond it (9x): a value no sensor of that range reads,
    # used as data and counted (issue 13)
    assert c["estimator"]["saturated_gyro"] >= 1 and c["estimator"]["above_full_scale"] >= 1
    # a configured wider range moves the limit with it (10x full scale)
    wide = PipelineConfig.from_flat({"estimator.gyro_full_scale_rad_s": 1000.0})
    s[700] = (s[700][0], "imu", (9000.0, 0.0, 0.0), s[700][3])
    _states, p = _run(s, wide)
    assert p.counters()["rejected"]["implausible"] == 0
    s[700] = (s[700][0], "imu", (6000.0, 0.0, 0.0), s[700][3])
    _states, p = _run(s, cfg)
    assert p.counters()["rejected"]["implausible"] == 1


def test_an_all_implausible_bag_is_unusable_not_at_risk(tmp_path):
    bag = tmp_path / "huge.mcap"
    _write_bag(bag, [(t, "imu", (1e300, 1e300, 1e300), (1e300, 0.0, 0.0))
                     for t, _g, _a in _stream(n=500)])
    r = _cli(["evaluate", str(bag), "-o", str(tmp_path / "out"), "--no-report"])
    assert _one_error(r, "no usable sample", "implausible 500"), r.stderr
    assert not list((tmp_path / "out").glob("*.mcap"))


def test_simulate_refuses_implausible_values(tmp_path):
    src = tmp_path / "k.csv"
    rows = ["t,theta_s,theta_s_dot,theta_s_ddot,x_s_ddot,z_s_ddot"]
    rows += [f"{i * 1e-3},0,0,0,0,0" for i in range(50)]
    rows[20] = "0.019,0,1e300,0,0,0"
    src.write_text("\n".join(rows) + "\n")
    out = tmp_path / "o.csv"
    r = _cli(["simulate", str(src), "-o", str(out)])
    assert _one_error(r, "line 21", "theta_s_dot", "implausible"), r.stderr
    assert not out.exists() and not list(tmp_path.glob("*.partial"))
    rows[20] = "0.019,0,0,0,0,3e5"  # 30 600 g
    src.write_text("\n".join(rows) + "\n")
    assert _one_error(_cli(["simulate", str(src), "-o", str(out)]), "z_s_ddot", "implausible")
    rows[20] = "0.019,0,30,2e4,500,0"  # a hard but real impact: accepted
    src.write_text("\n".join(rows) + "\n")
    r = _cli(["simulate", str(src), "-o", str(out)])
    assert r.returncode == 0 and out.exists(), r.stderr
    assert "nan" not in out.read_text().lower()


# -- second sources -------------------------------------------------------------------------
def _interleave(a, b):
    out = []
    for x, y in zip(a, b):
        out += [x, y]
    return out


@pytest.mark.parametrize("offset_s", [100.0, -100.0, 0.2, -0.2, 0.03, -0.003, -0.0004])
def test_a_second_clock_on_one_topic_is_never_merged(offset_s):
    """Two sensors with one frame_id, clocks offset by offset_s, interleaved 1:1: the first
    sensor's brain is computed exactly as if it were alone; every sample of the second is
    rejected as second_source."""
    first = [(t, "imu", g, a) for t, g, a in _stream()]
    ref, p_ref = _run(first)
    assert len(p_ref.impacts) == 1
    off = int(offset_s * 1e9)
    second = [(t + off, "imu", (0.01, 0.0, 0.0), (0.0, 0.0, 9.8)) for t, _f, _g, _a in first]
    got, p = _run(_interleave(first, second))
    c = p.counters()
    assert got == ref
    assert c["rejected"]["second_source"] == len(second)
    assert sum(c["rejected"].values()) == len(second)
    assert c["sources"]["second_sources"] == [{"kind": "clock", "frame_id": "imu",
                                               "samples": len(second)}]
    assert "second source" in p.second_source_note()


def test_a_second_frame_id_on_one_topic_is_never_merged():
    first = [(t, "mouthguard", g, a) for t, g, a in _stream()]
    ref, _ = _run(first)
    second = [(t + 123_456, "headband", (3.0, 0.0, 0.0), (0.0, 0.0, 9.8))
              for t, _f, _g, _a in first[::3]]
    mixed = sorted(first + second, key=lambda s: s[0])
    got, p = _run(mixed)
    assert got == ref
    assert p.counters()["sources"] == {
        "locked_frame_id": "mouthguard",
        "second_sources": [{"kind": "frame_id", "frame_id": "headband", "samples": len(second)}]}


def test_a_reordered_sample_and_a_clock_reset_are_not_second_sources():
    s = [(t, "imu", g, a) for t, g, a in _stream()]
    late = [s[i] for i in range(100, 1900, 150)]  # 12 stray late copies, each alone
    mixed = list(s)
    for k, x in enumerate(late):
        mixed.insert(120 + 150 * k + k, (x[0] - 1, x[1], x[2], x[3]))
    _got, p = _run(mixed)
    assert p.counters()["rejected"]["second_source"] == 0
    reset = s[:1000] + [(t - 10**13, f, g, a) for t, f, g, a in s[1000:]]
    _got, p = _run(reset)
    c = p.counters()
    assert c["events"]["clock_reset"] == 1 and sum(c["rejected"].values()) == 0


def test_evaluate_reports_a_second_source_in_summary_and_on_the_console(tmp_path):
    first = [(t, "imu_a", g, a) for t, g, a in _stream()]
    second = [(t + 50 * 10**9, "imu_a", (0.0, 0.0, 0.0), (0.0, 0.0, 9.8)) for t, *_ in first]
    bag = tmp_path / "two.mcap"
    _write_bag(bag, _interleave(first, second))
    alone = tmp_path / "one.mcap"
    _write_bag(alone, first)
    r = _cli(["evaluate", str(bag), "-o", str(tmp_path / "o2"), "--no-report"])
    assert r.returncode == 0, r.stderr
    assert "second source" in r.stderr
    s = json.loads((tmp_path / "o2" / "summary.json").read_text())
    b = s["bags"][0]
    assert b["samples_rejected"] == {"second_source": len(second)}
    assert b["sources"]["second_sources"][0]["kind"] == "clock"
    assert any("second source" in n for n in b["notes"])
    r1 = _cli(["evaluate", str(alone), "-o", str(tmp_path / "o1"), "--no-report"])
    s1 = json.loads((tmp_path / "o1" / "summary.json").read_text())
    strip = lambda i: {k: v for k, v in i.items() if k not in ("bag", "samples_in", "samples_rejected")}
    assert [strip(i) for i in s["impacts"]] == [strip(i) for i in s1["impacts"]] and s1["impacts"]


# -- parameters: one reader, one validator ----------------------------------------------------
def _node_error(params_file: Path) -> tuple[int, str]:
    env = ros_env(fresh_domain())
    p = subprocess.Popen([str(BIN / "brain_motion_node"), "--ros-args", "--params-file",
                          str(params_file)], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    # the node either exits (a refused file) or says it is listening (accepted): stop it
    # then instead of waiting out the timeout; a node that does neither is stopped at 20 s
    watchdog = threading.Timer(20.0, p.send_signal, (signal.SIGINT,))
    watchdog.start()
    lines = []
    try:
        for line in p.stdout:
            lines.append(line)
            if "listening on" in line:
                p.send_signal(signal.SIGINT)
                lines.append(p.communicate(timeout=20)[0])
                return 0, "".join(lines)
        p.wait(timeout=20)
        return p.returncode, "".join(lines)
    finally:
        watchdog.cancel()
        if p.poll() is None:
            p.kill()
            p.wait()


BAD_FILES = {
    "true for a float": ("brain_motion:\n  ros__parameters:\n    theta_threshold_rad: true\n",
                         "parameter theta_threshold_rad: expected a number"),
    "unknown key": ("brain_motion:\n  ros__parameters:\n    segmenter:\n      gap: 0.4\n",
                    "parameter segmenter.gap: unknown (did you mean segmenter.gap_s?)"),
    "qos_depth 0": ("brain_motion:\n  ros__parameters:\n    qos_depth: 0\n",
                    "parameter qos_depth: must be >= 1"),
    "diagnostics period 0": ("/**:\n  ros__parameters:\n    diagnostics_period_s: 0.0\n",
                             "parameter diagnostics_period_s: must be > 0"),
    "gap 0 in a wildcard section": ("/**:\n  ros__parameters:\n    segmenter:\n      gap_s: 0.0\n",
                                    "parameter segmenter.gap_s: must be > 0"),
    "string for an int": ("/brain_motion:\n  ros__parameters:\n    state_decimation: '2'\n",
                          "parameter state_decimation: expected an integer"),
    "rotation not proper": ("brain_motion:\n  ros__parameters:\n    estimator:\n"
                            "      sensor_to_head_rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]\n",
                            "parameter estimator.sensor_to_head_rotation: must be a proper rotation"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_node_and_evaluate_refuse_the_same_file_with_the_same_line(case, tmp_path):
    text, want = BAD_FILES[case]
    f = tmp_path / "p.yaml"
    f.write_text(text)
    bag = tmp_path / "b.mcap"
    write_stream_bag(bag, StreamSpec(rate_hz=500.0, duration_s=0.2))
    r = _cli(["evaluate", str(bag), "-o", str(tmp_path / "o"), "--params", str(f)])
    assert _one_error(r, want), r.stderr
    rc, out = _node_error(f)
    assert rc == 2 and "Traceback" not in out, out
    node_line = [ln for ln in out.splitlines() if ": error:" in ln]
    assert len(node_line) == 1 and want in node_line[0], out
    # the same text after the program name
    assert node_line[0].split(": error: ", 1)[1] == _error_lines(r)[0].split(": error: ", 1)[1]


def test_a_stiffness_that_is_not_positive_is_refused_at_start(tmp_path):
    model = tmp_path / "soft.yaml"
    src = (REPO / "brain_motion_node" / "params" / "subject1.yaml").read_text()
    lines = [("k: -1.0" if ln.startswith("k:") else ln) for ln in src.splitlines()]
    model.write_text("\n".join(lines) + "\n")
    f = tmp_path / "p.yaml"
    f.write_text(f"brain_motion:\n  ros__parameters:\n    model_params: {model}\n")
    bag = tmp_path / "b.mcap"
    write_stream_bag(bag, StreamSpec(rate_hz=500.0, duration_s=0.2))
    r = _cli(["evaluate", str(bag), "-o", str(tmp_path / "o"), "--params", str(f)])
    assert _one_error(r, "parameter model_params", "k"), r.stderr
    rc, out = _node_error(f)
    assert rc == 2 and "parameter model_params" in out and "Traceback" not in out, out


def test_sections_wildcards_and_other_nodes_are_read_as_rcl_reads_them(tmp_path):
    """Which section applies: ``/**`` and the node's own, later over earlier; another node's
    section is not ours (a bad value there is ignored by both). Checked against the real node:
    it prints the threshold it took."""
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    theta_threshold_rad: 0.31\n"
                 "brain_motion_player:\n  ros__parameters:\n    theta_threshold_rad: true\n"
                 "/brain_motion:\n  ros__parameters:\n    segmenter:\n      gap_s: 0.7\n")
    raw = read_params_file(f)
    assert raw == {"theta_threshold_rad": 0.31, "segmenter.gap_s": 0.7}
    pipe, _node = validate(raw)
    assert pipe["theta_threshold_rad"] == 0.31 and pipe["segmenter.gap_s"] == 0.7
    rc, out = _node_error(f)
    assert rc == 0 and "flag at peak |theta| > 0.31 rad" in out, out
    # ints are numbers for float parameters in both (rcl reads `1` as an integer)
    f.write_text("brain_motion:\n  ros__parameters:\n    segmenter:\n      gap_s: 1\n")
    assert validate(read_params_file(f))[0]["segmenter.gap_s"] == 1.0
    rc, out = _node_error(f)
    assert rc == 0 and "listening on" in out, out
    with pytest.raises(ParamError, match="^parameter qos_depth: expected an integer"):
        validate({"qos_depth": 10.0})


# -- evaluate outputs -----------------------------------------------------------------------
def _rosbag2_dir(d: Path, spec: StreamSpec) -> Path:
    d.mkdir(parents=True)
    write_stream_bag(d / f"{d.name}_0.mcap", spec)
    (d / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
        f"  relative_file_paths: [{d.name}_0.mcap]\n")
    return d


def test_a_file_and_a_rosbag2_dir_of_one_name_get_distinct_outputs(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_stream_bag(src / "a.mcap", StreamSpec(rate_hz=1000.0, duration_s=1.0,
                                                 impacts=[ImpactSpec(0.3, 3000.0, 0.01, 30.0)]))
    _rosbag2_dir(src / "a", StreamSpec(rate_hz=1000.0, duration_s=1.0, seed=2,
                                       impacts=[ImpactSpec(0.5, 6000.0, 0.01, 60.0)]))
    out = tmp_path / "out"
    r = _cli(["evaluate", str(src), "-o", str(out), "--no-report"])
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    names = [b["bag"] for b in s["bags"]]
    assert len(set(names)) == 2 and len({b["output"] for b in s["bags"]}) == 2, names
    assert sorted(p.name for p in out.glob("*.mcap")) == ["a.mcap.mcap", "a.rosbag2.mcap"]
    assert len(s["impacts"]) == 2 and len({i["bag"] for i in s["impacts"]}) == 2
    # two files of one name in two folders (a recursive discovery): the second gets -2
    x, y = tmp_path / "x" / "b.mcap", tmp_path / "y" / "b.mcap"
    for f in (x, y):
        f.parent.mkdir()
        shutil.copy(src / "a.mcap", f)
    assert ev.output_names([x, y]) == {x: "b.mcap", y: "b.mcap-2"}


def test_resume_evaluates_again_an_output_that_is_not_complete(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for k in range(3):
        write_stream_bag(src / f"b{k}.mcap", StreamSpec(
            rate_hz=1000.0, duration_s=1.0, seed=k, impacts=[ImpactSpec(0.3, 3000.0, 0.01, 30.0)]))
    out = tmp_path / "out"
    assert _cli(["evaluate", str(src), "-o", str(out), "--no-report"]).returncode == 0
    good = {p.name: p.read_bytes() for p in out.glob("*.mcap")}
    # truncated to 100 bytes; same size but the footer destroyed; intact
    (out / "b0.mcap").write_bytes(good["b0.mcap"][:100])
    damaged = bytearray(good["b1.mcap"])
    damaged[-30:] = b"\0" * 30
    (out / "b1.mcap").write_bytes(bytes(damaged))
    r = _cli(["evaluate", str(src), "-o", str(out), "--no-report"])
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["skipped_already_evaluated"] == 1
    assert "b0.mcap: 100 bytes" in r.stderr, r.stderr
    assert "b1.mcap: no summary section" in r.stderr or "b1.mcap: unreadable" in r.stderr
    assert {p.name: p.read_bytes() for p in out.glob("*.mcap")} == good
    r = _cli(["evaluate", str(src), "-o", str(out), "--no-report"])
    assert json.loads((out / "summary.json").read_text())["skipped_already_evaluated"] == 3


def test_mostly_rejected_is_said_and_nothing_usable_fails(tmp_path):
    s = [(t, "imu", g, a) for t, g, a in _stream(n=2000)]
    bad = [(t, f, (math.nan, 0.0, 0.0), a) if i % 1000 else (t, f, g, a)
           for i, (t, f, g, a) in enumerate(s)]
    bag = tmp_path / "mostly.mcap"
    _write_bag(bag, bad)
    r = _cli(["evaluate", str(bag), "-o", str(tmp_path / "o"), "--no-report"])
    assert r.returncode == 0
    assert "warning: mostly: 1998 of 2000 samples rejected (non_finite 1998)" in r.stderr, r.stderr
    none = tmp_path / "none.mcap"
    _write_bag(none, [(t, f, (math.nan, 0.0, 0.0), a) for t, f, g, a in s])
    assert _one_error(_cli(["evaluate", str(none), "-o", str(tmp_path / "o2")]), "no usable sample")


# -- interrupts -----------------------------------------------------------------------------
def _bags_dir(d: Path, n: int) -> Path:
    d.mkdir()
    for k in range(n):
        shutil.copy(REPO / "bags" / "demo.mcap", d / f"demo{k}.mcap")
    return d


_started = [0.0]


def _interrupt_when(cmd, ready, timeout=120, **kw):
    """Start cmd, wait until ready() (or it ends), SIGINT it; (returncode, stderr, hit)."""
    _started[0] = time.monotonic()
    p = subprocess.Popen([str(BIN / "brain-motion"), *cmd], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, **kw)
    deadline = time.monotonic() + timeout
    hit = False
    while time.monotonic() < deadline and p.poll() is None:
        if ready():
            hit = True
            break
        time.sleep(0.01)
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    _out, err = p.communicate(timeout=60)
    return p.returncode, err, hit


def test_sigint_in_every_phase_of_evaluate_is_one_line_and_130(tmp_path):
    src = _bags_dir(tmp_path / "in", 6)
    phases = {
        "start-up": lambda out: time.monotonic() - _started[0] > 0.15,
        "bags": lambda out: (out / "evaluated.jsonl").exists() and
        (out / "evaluated.jsonl").stat().st_size > 0,
        "report": lambda out: (out / "summary.json").exists(),
        "figures": lambda out: (out / "figures").exists() and any((out / "figures").iterdir()),
    }
    for phase, ready in phases.items():
        for jobs in ("1", "2"):
            out = tmp_path / f"o_{phase}_{jobs}"
            rc, err, hit = _interrupt_when(["evaluate", str(src), "-o", str(out), "--jobs", jobs],
                                           lambda: ready(out))
            assert hit, (phase, jobs, "the run ended before the phase was reached")
            assert rc == 130, (phase, jobs, rc, err[-2000:])
            assert "Traceback" not in err, (phase, jobs, err[-3000:])
            lines = [ln for ln in err.splitlines() if "interrupted" in ln]
            assert len(lines) == 1 and lines[0].startswith("brain-motion evaluate: interrupted"), err
            # whatever is under a final name is complete
            assert not list(out.rglob("*.partial*")) or phase == "start-up", list(out.rglob("*"))
            for f in out.glob("*.json"):
                json.loads(f.read_text())
    # a rerun after the report-phase interrupt completes
    out = tmp_path / "o_report_1"
    r = _cli(["evaluate", str(src), "-o", str(out)], timeout=300)
    assert r.returncode == 0 and (out / "report.md").exists(), r.stderr


@pytest.mark.parametrize("cmd", ["simulate", "import", "play"])
def test_sigint_stops_the_other_commands_with_one_line(cmd, tmp_path):
    if cmd == "simulate":
        src = tmp_path / "k.csv"
        n = 400_000
        import numpy as np
        t = np.arange(n) * 1e-4
        np.savetxt(src, np.column_stack([t, 0 * t, 0 * t, 100 * np.sin(t), 0 * t, 0 * t]),
                   delimiter=",", header="t,theta_s,theta_s_dot,theta_s_ddot,x_s_ddot,z_s_ddot",
                   comments="")
        args = ["simulate", str(src), "-o", str(tmp_path / "o.csv")]
    elif cmd == "import":
        import numpy as np
        src = tmp_path / "big.csv"
        n = 200_000
        t = np.arange(n) * 1e-4
        cols = np.column_stack([t] + [0 * t] * 3 + [0 * t, 0 * t, 9.8 + 0 * t])
        np.savetxt(src, cols, delimiter=",", comments="",
                   header="t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z")
        args = ["import", "csv", str(src), "-o", str(tmp_path / "o.mcap")]
    else:
        args = ["play", str(REPO / "bags" / "demo.mcap"), "--wait", "0"]
    env = ros_env(fresh_domain())
    t0 = time.monotonic()
    rc, err, _hit = _interrupt_when(args, lambda: time.monotonic() - t0 > 2.0, env=env)
    assert rc == 130, (cmd, rc, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    assert sum("interrupted" in ln for ln in err.splitlines()) == 1, err
    assert not list(tmp_path.glob("*.partial"))


# -- outputs that cannot be written -----------------------------------------------------------
def _mount_tmpfs(path: Path, size: str, ro: bool = False) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if ro else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                       capture_output=True, text=True)
    return r.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def tmpfs(tmp_path):
    mounted = []

    def make(name, size, ro=False):
        p = tmp_path / name
        if os.geteuid() != 0 or not _mount_tmpfs(p, size, ro):
            pytest.skip("needs root to mount a tmpfs (a real full disk / read-only directory)")
        mounted.append(p)
        return p
    yield make
    for p in mounted:
        _umount(p)


def test_disk_full_while_writing_the_report_is_one_line_and_nothing_half_written(tmp_path, tmpfs):
    src = _bags_dir(tmp_path / "in", 2)
    probe = tmp_path / "probe"
    assert _cli(["evaluate", str(src), "-o", str(probe), "--no-report"]).returncode == 0
    need = sum(f.stat().st_size for f in probe.iterdir() if f.is_file())
    # room for the bags, the journal and the summaries, not for the figures
    full = tmpfs("full", str(need + 64 * 1024))
    r = _cli(["evaluate", str(src), "-o", str(full)])
    assert _one_error(r, "No space left on device"), r.stderr
    left = sorted(p.relative_to(full).as_posix() for p in full.rglob("*") if p.is_file())
    assert not [p for p in left if ".partial" in p], left
    assert "report.md" not in left
    for p in full.rglob("*"):
        if p.is_file():
            assert p.stat().st_size > 0, p  # no 0-byte PNG
            if p.suffix == ".png":
                assert p.read_bytes()[-8:] == b"IEND\xaeB`\x82", p  # complete PNGs only
            if p.suffix == ".json":
                json.loads(p.read_text())


def test_output_directory_errors_are_one_line_and_exit_2(tmp_path, tmpfs):
    bag = tmp_path / "b.mcap"
    write_stream_bag(bag, StreamSpec(rate_hz=500.0, duration_s=0.3))
    csv_in = tmp_path / "k.csv"
    csv_in.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n" + "".join(
        f"{i * 1e-3},0,0,0,0,0,9.8\n" for i in range(100)))
    blocker = tmp_path / "file_in_the_way"
    blocker.write_text("x")
    ro = tmpfs("ro", "1m", ro=True)
    env = ros_env(fresh_domain())
    for where in (blocker, blocker / "sub", ro, ro / "sub"):
        cases = {
            "evaluate": ["evaluate", str(bag), "-o", str(where)],
            "live": ["live", str(bag), "-o", str(where)],
            "record": ["record", str(where / "r.mcap"), "--duration", "1"],
            "import csv": ["import", "csv", str(csv_in), "-o", str(where / "k.mcap")],
            "import csv dir": ["import", "csv", str(csv_in), "-o", str(where)],
        }
        if where == blocker:
            cases["record"] = ["record", str(where), "--duration", "1"]
        for name, args in cases.items():
            r = _cli(args, env=env, timeout=60)
            assert _one_error(r), (name, str(where), r.returncode, r.stderr[-2000:])


def test_record_refuses_to_overwrite_unless_asked(tmp_path):
    bag = tmp_path / "b.mcap"
    write_stream_bag(bag, StreamSpec(rate_hz=500.0, duration_s=0.3))
    assert _cli(["evaluate", str(bag), "-o", str(tmp_path / "ev"), "--no-report"]).returncode == 0
    earlier = tmp_path / "ev" / "b.mcap"  # an earlier recording of the output topics
    before = earlier.read_bytes()
    other = tmp_path / "notes.mcap"
    other.write_text("my notes")
    env = ros_env(fresh_domain())
    for target in (earlier, other):
        r = _cli(["record", str(target), "--duration", "1"], env=env)
        assert _one_error(r, "exists", "--overwrite"), r.stderr
    assert earlier.read_bytes() == before and other.read_text() == "my notes"
    r = _cli(["record", str(other), "--duration", "1", "--overwrite"], env=env)
    assert r.returncode == 0 and other.read_bytes()[:8] == b"\x89MCAP0\r\n", r.stderr
    # an input bag never, even when asked
    r = _cli(["record", str(bag), "--duration", "1", "--overwrite"], env=env)
    assert _one_error(r, "input bag"), r.stderr
