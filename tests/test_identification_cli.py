"""``brain-motion fit`` / ``diagnose``: files written, params accepted downstream, errors."""

import json

import numpy as np
import pytest

from brain_motion_node.io import cdr
from brain_motion_node.io.bags import BagWriter, IMU_TOPIC, IMU_TYPE
from brain_motion_node.identification.cli import main
from brain_motion_node.identification.truth_sim import synthetic_kinematics, write_case
from brain_motion_node.model import load_params, simulate


@pytest.fixture(scope="module")
def small_bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident_cli")
    kin = synthetic_kinematics(n_impacts=9, seed=3)
    write_case(d / "brain.mcap", "brain", "null", kin)
    write_case(d / "sensing.mcap", "sensing", "sensor_lever_arm", kin)
    with BagWriter(d / "imu_only.mcap") as w:
        for i in range(100):
            st = 1_700_000_000_000_000_000 + i * 1_000_000
            w.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mg", (0, 0, 0), (0, 0, 9.8)))
    (d / "junk.mcap").write_bytes(b"not a bag at all")
    return d


def test_fit_brain_writes_params_the_model_and_node_accept(small_bags, tmp_path, capsys):
    assert main(["fit", str(small_bags / "brain.mcap"), "-o", str(tmp_path), "--quiet"]) == 0
    path = tmp_path / "fitted_params.yaml"
    p = load_params(path)
    assert abs(p.k - 78.6) < 0.1 * 78.6 and p.name == "fitted"
    t = np.arange(200) * 1e-3
    kin = {"t": t, "theta_s_dot": np.zeros(200), "theta_s_ddot": 1000 * np.exp(-t / 0.01),
           "f_x": np.zeros(200), "f_z": np.zeros(200)}
    assert np.all(np.isfinite(simulate(kin, str(path))["theta_b"]))
    from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
    Pipeline(PipelineConfig(model_params=str(path)))
    res = json.loads((tmp_path / "fit.json").read_text())
    assert res["layer"] == "brain" and "f_n_hz" in res["time_domain"]["derived"]
    # three kinds of interval beside each other (docs/identification.md)
    for q in ("f_n_hz", "zeta"):
        d = res["time_domain"]["derived"][q]
        for kind in ("ci95", "ci95_robust", "ci95_fold"):
            assert d[kind][0] < d["value"] < d[kind][1], (q, kind, d)
        # the bootstrap bias correction beside them (docs/identification.md)
        lo, hi = d["ci95_bias_corrected"]
        assert lo < d["value_bias_corrected"] < hi and abs(d["bias_over_sd"]) < 3, (q, d)
    assert set(res["time_domain"]["params"]["k"]) >= {"ci95", "ci95_robust", "ci95_fold", "ci95_bias_corrected"}
    assert res["time_domain"]["bias"]["draws_n"] == 16
    assert (tmp_path / "transmissibility.png").stat().st_size > 0


def test_fit_sensing_writes_a_node_params_file(small_bags, tmp_path):
    assert main(["fit", str(small_bags / "sensing.mcap"), "-o", str(tmp_path), "--quiet"]) == 0
    from brain_motion_node.cli import load_params_file
    from brain_motion_node.core.pipeline import PipelineConfig
    cfg = PipelineConfig.from_flat(load_params_file(str(tmp_path / "sensor_params.yaml")))
    # truth: the sensor sits 6 / 1.5 / -5 cm from the CG (truth_sim)
    assert np.allclose(cfg.estimator.lever_arm_m, (0.06, 0.015, -0.05), atol=0.01)


def test_diagnose_cli_runs_and_reports(small_bags, tmp_path, capsys):
    assert main(["diagnose", str(small_bags / "sensing.mcap"), "-o", str(tmp_path), "--quiet",
                 "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "selected sensor_lever_arm" in out
    d = json.loads((tmp_path / "diagnosis.json").read_text())
    # the truth's effect first; a band limit may follow (the simulated reference is noise-free,
    # see test_identification_cases.py)
    assert d["layer"] == "sensing" and d["selected"]["effects"][0] == "sensor_lever_arm"
    assert set(d["selected"]["effects"][1:]) <= {"sensor_bandwidth_zero_phase"}, d["selected"]["effects"]
    assert d["stability"]["frequency"]["sensor_lever_arm"] >= 0.8 and d["discovery"]["enabled"] is True


@pytest.mark.parametrize("args,msg", [
    (["diagnose", "/nonexistent/bags"], "no such file"),
    (["diagnose", "{d}/imu_only.mcap"], "nothing to compare"),
    (["diagnose", "{d}/junk.mcap"], "not an MCAP file"),
    (["fit", "{d}/brain.mcap", "--layer", "sensing"], "needs /head/kinematics_reference"),
    (["fit", "{d}/brain.mcap", "--prior", "no_such_set"], "no such file"),
    (["diagnose", "{d}/brain.mcap", "--params", "{d}/missing.yaml"], "no such file"),
    (["diagnose", "{d}/sensing.mcap", "--folds", "1"], "--folds must be 0 (off) or >= 2"),
    (["fit", "{d}/brain.mcap", "--bias-draws", "1"], "--bias-draws must be 0 (off) or >= 2"),
    (["fit", "{d}/brain.mcap", "--folds", "-3"], "--folds must be 0 (off) or >= 2"),
])
def test_errors_are_one_line_exit_2(small_bags, tmp_path, capsys, args, msg):
    argv = [a.format(d=small_bags) for a in args] + ["-o", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"brain-motion {args[0]}: error: ") and msg in err[0]
