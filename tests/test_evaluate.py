"""Offline evaluation over a directory of bags: --jobs 2 equals --jobs 1, resume, report."""

import json
import shutil
import subprocess
from pathlib import Path

from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

from rosenv import BIN, REPO


def _bags(d: Path) -> Path:
    d.mkdir()
    shutil.copy(REPO / "bags" / "demo.mcap", d / "demo.mcap")
    for i, (a, lin) in enumerate([(1500.0, 20.0), (4000.0, 50.0), (800.0, 8.0)]):
        write_stream_bag(d / f"sim{i}.mcap", StreamSpec(
            rate_hz=1000.0 + 500 * i, duration_s=1.0, seed=i,
            impacts=[ImpactSpec(0.3, a, 0.01, lin)]))
    return d


def _evaluate(args):
    return subprocess.run([str(BIN / "brain-motion"), "evaluate", *args], capture_output=True,
                          text=True, timeout=300)


def test_jobs_2_gives_the_same_results_as_jobs_1(tmp_path):
    bags = _bags(tmp_path / "bags")
    r1 = _evaluate([str(bags), "-o", str(tmp_path / "o1"), "--jobs", "1"])
    r2 = _evaluate([str(bags), "-o", str(tmp_path / "o2"), "--jobs", "2"])
    assert r1.returncode == 0 and r2.returncode == 0, r1.stderr + r2.stderr
    s1 = json.loads((tmp_path / "o1" / "summary.json").read_text())
    s2 = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert s1["impacts"] == s2["impacts"] and len(s1["impacts"]) >= 5
    for name in ("demo", "sim0", "sim1", "sim2"):
        assert (tmp_path / "o1" / f"{name}.mcap").read_bytes() == (tmp_path / "o2" / f"{name}.mcap").read_bytes()
    assert (tmp_path / "o1" / "summary.csv").read_text() == (tmp_path / "o2" / "summary.csv").read_text()
    # every sample accounted for, per bag
    for b in s1["bags"]:
        assert b["samples_in"] == b["processed"] + sum(b["samples_rejected"].values())
    # the report and its pictures
    report = (tmp_path / "o1" / "report.md").read_text()
    assert "figures/distributions.png" in report and "demo, impact 3" in report
    assert (tmp_path / "o1" / "figures" / "demo_impact3.png").stat().st_size > 10_000
    # progress: plain lines when not on a terminal
    assert "evaluate: 4/4" in r1.stderr


def test_resume_skips_bags_already_evaluated_with_the_same_parameters(tmp_path):
    bags = _bags(tmp_path / "bags")
    out = tmp_path / "o"
    assert _evaluate([str(bags), "-o", str(out)]).returncode == 0
    first = json.loads((out / "summary.json").read_text())
    again = _evaluate([str(bags), "-o", str(out)])
    assert again.returncode == 0 and "4 already evaluated" in again.stderr
    assert json.loads((out / "summary.json").read_text())["impacts"] == first["impacts"]
    params = tmp_path / "p.yaml"
    params.write_text("theta_threshold_rad: 0.05\n")
    other = _evaluate([str(bags), "-o", str(out), "--params", str(params)])
    assert other.returncode == 0 and "already evaluated" not in other.stderr
    flagged = json.loads((out / "summary.json").read_text())["impacts"]
    assert sum(i["at_risk"] for i in flagged) > sum(i["at_risk"] for i in first["impacts"])
