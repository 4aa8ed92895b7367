"""The sensing correction applied to brain-layer kinematics (identification/sensing_correction.py)
and ``brain-motion fit --sensing-correction``.

- It is the sensing layer's forward model: on the same impact its omega and f equal
  :func:`.sensing_layer.predict_one`'s for the same parameters.
- Its rotation is what the node's ``sensor_to_head_rotation`` does: the kinematics with the
  misalignment as a correction equal those with the placement composed into the config.
- On a case with a known truth (a misaligned IMU, the brain driven by band-limited
  kinematics) ``fit`` is biased without the correction and recovers the truth with it.
- A diagnosis it cannot use is a one-line error, exit 2.
"""

import dataclasses
import json

import numpy as np
import pytest

from brain_motion_node.core.estimation import EstimatorConfig
from brain_motion_node.identification.cli import main
from brain_motion_node.identification.dataset import Impact
from brain_motion_node.identification.kinematics import skull_kinematics
from brain_motion_node.identification.sensing_correction import (apply_to_kinematics, correct_impacts,
                                                                 correction_from_diagnosis, split_correction)
from brain_motion_node.identification.sensing_layer import _band_limit, _rodrigues, predict_one, prepare_sensing
from brain_motion_node.identification.truth_sim import _specific_force, synthetic_kinematics

PARAMS = {"rx_m": 0.01, "ry_m": -0.02, "rz_m": 0.015, "phix_rad": 0.05, "phiy_rad": -0.1, "phiz_rad": 0.18,
          "gain_w": -0.06, "gain_f": 0.1, "fcw0_hz": 55.0, "fcf0_hz": 40.0}


def _impact(seed=0, ref=True):
    k = synthetic_kinematics(1, seed=seed)[0]
    rng = np.random.default_rng(seed)
    n = k["t"].size
    g = k["omega"] + rng.normal(0, 0.07, (n, 3))
    f = _specific_force(k) + rng.normal(0, 0.6, (n, 3))
    return Impact("c#0", k["t"], 0, 1e-3, g, f, k["omega"] if ref else None, _specific_force(k) if ref else None)


@pytest.mark.parametrize("keys", [tuple(PARAMS), ("phix_rad", "phiy_rad", "phiz_rad"), ("fcw0_hz", "fcf0_hz"),
                                  ("gain_w", "gain_f", "fcw0_hz", "fcf0_hz")])
def test_correction_is_the_sensing_models_prediction(keys):
    p = {k: PARAMS[k] for k in keys}
    imp = _impact(1)
    pred = predict_one(prepare_sensing([imp])[0], p)[0]
    sk = apply_to_kinematics(skull_kinematics(imp), imp.dt_s, p)
    np.testing.assert_allclose(sk.omega, pred[:, :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sk.f_cg, pred[:, 3:], rtol=0, atol=1e-9)
    # alpha through the same linear operations as omega: rotation, gain, the rotation filter
    raw = skull_kinematics(imp)
    al = raw.alpha @ _rodrigues(np.array([p.get(k, 0.0) for k in ("phix_rad", "phiy_rad", "phiz_rad")])).T
    al = al * (1.0 + p.get("gain_w", 0.0))
    if "fcw0_hz" in p:
        al = _band_limit(al[None], p["fcw0_hz"], imp.dt_s, True)[0]
    np.testing.assert_allclose(sk.alpha, al, rtol=0, atol=1e-9)
    # and the impact's own correction is what skull_kinematics applies
    sk2 = skull_kinematics(dataclasses.replace(imp, sensing_correction=p))
    np.testing.assert_array_equal(sk2.omega, sk.omega)
    np.testing.assert_array_equal(sk2.alpha, sk.alpha)


def test_rotation_as_correction_equals_the_nodes_sensor_to_head_rotation():
    """The placement (misalignment, lever arm) composed into the config's
    sensor_to_head_rotation / lever_arm_m (what a node params file carries) gives the same
    kinematics as applying it after the smoother (the RTS smoother is the same linear
    filter on every axis, so it commutes with a constant rotation), also on top of a declared
    placement."""
    imp = _impact(2, ref=False)
    R0 = _rodrigues(np.array([0.3, -0.2, 0.4]))
    base = EstimatorConfig(sensor_to_head_rotation=R0.tolist(), lever_arm_m=[0.02, 0.0, -0.03])
    p = {k: PARAMS[k] for k in ("rx_m", "ry_m", "rz_m", "phix_rad", "phiy_rad", "phiz_rad")}
    cfg, rest = split_correction(p, base)
    assert rest == {}
    a = skull_kinematics(imp, cfg)
    b = skull_kinematics(dataclasses.replace(imp, sensing_correction=p), base)
    for x, y in ((a.omega, b.omega), (a.alpha, b.alpha), (a.f_cg, b.f_cg)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-8 * np.abs(y).max())
    imps, cfg2 = correct_impacts([imp], PARAMS, base)
    assert imps[0].sensing_correction == {k: PARAMS[k] for k in ("gain_w", "gain_f", "fcw0_hz", "fcf0_hz")}
    np.testing.assert_allclose(np.asarray(cfg2.sensor_to_head_rotation), np.asarray(cfg.sensor_to_head_rotation))


def _diag(effects, params, layer="sensing", terms=()):
    return {"layer": layer, "selected": {"effects": list(effects), "discovered_terms": list(terms),
                                         "params": {k: {"value": v} for k, v in params.items()}}}


PHI = np.array([0.04, -0.09, 0.16])
FC_HZ = 25.0


@pytest.fixture(scope="module")
def corrected_case(tmp_path_factory):
    """Brain bags with a known truth (subject1, f_n 15.284 Hz, zeta 0.2547): the brain is
    driven by the skull kinematics low-passed zero-phase at 25 Hz (what the reference sensor
    would read), the IMU reads the unfiltered kinematics in a frame rotated by R(phi)^T
    (v_sensor = R^T v_head); and the sensing diagnosis that names both."""
    from brain_motion_node.io import cdr
    from brain_motion_node.io.bags import BRAIN_MEASURED_TOPIC, IMU_TOPIC, IMU_TYPE, VECTOR3_STAMPED_TYPE, BagWriter
    from brain_motion_node.identification.truth_sim import BRAIN_NOISE_RAD, brain_truth
    d = tmp_path_factory.mktemp("corr")
    rng = np.random.default_rng(4)
    R = _rodrigues(PHI)
    start = 1_700_000_000_000_000_000
    with BagWriter(d / "brain.mcap") as wr:
        for k in synthetic_kinematics(12, seed=5):
            n = k["t"].size
            kb = dict(k)
            # the band-limited motion: omega filtered, alpha its derivative filtered, acc filtered
            kb["omega"], kb["alpha"], kb["acc"] = (_band_limit(k[c][None], FC_HZ, 1e-3, True)[0]
                                                  for c in ("omega", "alpha", "acc"))
            th = brain_truth(kb, None, {}) + rng.normal(0, BRAIN_NOISE_RAD, n)
            g = (k["omega"] + rng.normal(0, 0.07, (n, 3))) @ R  # = R^T omega per row
            f = (_specific_force(k) + rng.normal(0, 0.6, (n, 3))) @ R
            for i in range(n):
                st = start + i * 1_000_000
                wr.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mouthguard", g[i], f[i]))
                wr.write(BRAIN_MEASURED_TOPIC, VECTOR3_STAMPED_TYPE, st,
                         cdr.encode_vector3_stamped(st, "head", (0.0, th[i], 0.0)))
            start += n * 1_000_000 + 1_000_000_000
    p = {"phix_rad": PHI[0], "phiy_rad": PHI[1], "phiz_rad": PHI[2], "fcw0_hz": FC_HZ, "fcf0_hz": FC_HZ}
    (d / "diagnosis.json").write_text(json.dumps(_diag(["sensor_misalignment", "sensor_bandwidth_zero_phase"], p)))
    (d / "rot_only.json").write_text(json.dumps(_diag(["sensor_misalignment"], {k: p[k] for k in p if "phi" in k})))
    return d


def _fit(d, out, *extra):
    assert main(["fit", str(d / "brain.mcap"), "-o", str(out), "--quiet", "--folds", "0", "--bias-draws", "0",
                 *extra]) == 0
    return json.loads((out / "fit.json").read_text())


def test_fit_with_the_sensing_correction_recovers_the_truth(corrected_case, tmp_path):
    from brain_motion_node.model import load_params
    truth = load_params("subject1")
    plain = _fit(corrected_case, tmp_path / "plain")["time_domain"]["derived"]
    rot = _fit(corrected_case, tmp_path / "rot", "--sensing-correction",
               str(corrected_case / "rot_only.json"))["time_domain"]["derived"]
    res = _fit(corrected_case, tmp_path / "corr", "--sensing-correction", str(corrected_case / "diagnosis.json"))
    full = res["time_domain"]["derived"]
    err = {name: abs(d["f_n_hz"]["value"] - truth.f_n_hz) for name, d in
           (("plain", plain), ("rotation", rot), ("full", full))}
    # the uncorrected and the rotation-only fits see a wider-band input than the truth: biased
    # (measured 0.23 and 0.21 Hz); with the band limit too the error is 0.0005 Hz
    assert err["plain"] > 0.15 and err["rotation"] > 0.15, err
    assert err["full"] < 0.02, err
    lo, hi = full["f_n_hz"]["ci95"]
    assert lo - 0.05 <= truth.f_n_hz <= hi + 0.05, full["f_n_hz"]
    assert abs(full["zeta"]["value"] - truth.zeta) < 0.01, full["zeta"]
    sc = res["sensing_correction"]
    np.testing.assert_allclose(np.array(sc["estimator"]["sensor_to_head_rotation"]), _rodrigues(PHI), atol=1e-12)
    assert sc["applied_to_kinematics"] == {"fcw0_hz": FC_HZ, "fcf0_hz": FC_HZ}
    # the placement part as a node params file the node's own loader reads
    from brain_motion_node.core.pipeline import PipelineConfig
    from brain_motion_node.ros.param_check import load_pipeline_params
    est = PipelineConfig.from_flat(load_pipeline_params(sc["sensor_params_file"])).estimator
    np.testing.assert_allclose(np.asarray(est.sensor_to_head_rotation), _rodrigues(PHI), atol=1e-8)


@pytest.mark.parametrize("diag, msg", [
    (_diag(["sensor_misalignment"], {"phix_rad": 0.1, "phiy_rad": 0, "phiz_rad": 0}, layer="brain"),
     "not a sensing-layer diagnosis"),
    (_diag(["sensor_mount_dynamics"], {"fm_hz": 70.0, "zeta_m": 0.3}), "cannot apply sensor_mount_dynamics"),
    (_diag([], {}, terms=["omega_x: omega_y"]), "cannot apply omega_x: omega_y"),
    ("not json", "not a readable diagnosis.json"),
])
def test_a_diagnosis_it_cannot_apply_is_one_line_exit_2(corrected_case, tmp_path, capsys, diag, msg):
    path = tmp_path / "d.json"
    path.write_text(diag if isinstance(diag, str) else json.dumps(diag))
    assert main(["fit", str(corrected_case / "brain.mcap"), "-o", str(tmp_path / "o"),
                 "--sensing-correction", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("brain-motion fit: error: ") and msg in err[0], err


def test_correction_from_diagnosis_reads_the_selection():
    c = correction_from_diagnosis(_diag(["sensor_misalignment", "sensor_gain"],
                                        {"phix_rad": 0.1, "phiy_rad": 0.2, "phiz_rad": 0.3, "gain_w": 0.05,
                                         "gain_f": -0.1, "theta0": 9.0}))
    assert c["effects"] == ["sensor_misalignment", "sensor_gain"]
    assert c["params"] == {"phix_rad": 0.1, "phiy_rad": 0.2, "phiz_rad": 0.3, "gain_w": 0.05, "gain_f": -0.1}


def test_the_loop_diagnose_the_sensor_then_fit_the_brain_with_its_correction(tmp_path):
    """The user's path end to end with the shipped commands: ``diagnose`` on IMU/reference
    pairs of a misaligned sensor (truth_sim's sensing case, phi = (0.06, -0.12, 0.09) rad),
    then ``fit --sensing-correction`` on brain bags recorded with the same sensor (its IMU
    misaligned the same way): the diagnosis's diagnosis.json is read as it is written, and
    the corrected fit is closer to the truth than the plain one."""
    from brain_motion_node.identification.truth_sim import SENSING_CASES, write_case
    from brain_motion_node.model import load_params
    kin = synthetic_kinematics(9, seed=11)
    write_case(tmp_path / "pairs.mcap", "sensing", "sensor_misalignment", kin)
    assert main(["diagnose", str(tmp_path / "pairs.mcap"), "-o", str(tmp_path / "sens"), "--quiet", "--folds", "0",
                 "--no-discovery", "--no-figures"]) == 0
    diag = json.loads((tmp_path / "sens" / "diagnosis.json").read_text())
    # (with a noise-free reference the diagnosis may add a high band limit: the reference is
    # smoother than the noisy IMU; applicable too)
    assert "sensor_misalignment" in diag["selected"]["effects"], diag["selected"]["effects"]
    phi = np.array(SENSING_CASES["sensor_misalignment"][1]["phi_rad"])
    # brain bags of the same sensor: write_case's null brain case with the IMU rotated into the sensor frame
    from brain_motion_node.io import cdr
    from brain_motion_node.io.bags import BRAIN_MEASURED_TOPIC, IMU_TOPIC, IMU_TYPE, VECTOR3_STAMPED_TYPE, BagWriter
    from brain_motion_node.identification.truth_sim import BRAIN_NOISE_RAD, brain_truth
    rng = np.random.default_rng(12)
    R = _rodrigues(phi)
    start = 1_700_000_000_000_000_000
    with BagWriter(tmp_path / "brain.mcap") as wr:
        for k in synthetic_kinematics(12, seed=13):
            n = k["t"].size
            th = brain_truth(k, None, {}) + rng.normal(0, BRAIN_NOISE_RAD, n)
            g = (k["omega"] + rng.normal(0, 0.07, (n, 3))) @ R
            f = (_specific_force(k) + rng.normal(0, 0.6, (n, 3))) @ R
            for i in range(n):
                st = start + i * 1_000_000
                wr.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mouthguard", g[i], f[i]))
                wr.write(BRAIN_MEASURED_TOPIC, VECTOR3_STAMPED_TYPE, st,
                         cdr.encode_vector3_stamped(st, "head", (0.0, th[i], 0.0)))
            start += n * 1_000_000 + 1_000_000_000
    truth = load_params("subject1")
    plain = _fit(tmp_path, tmp_path / "plain")["time_domain"]["derived"]
    corr = _fit(tmp_path, tmp_path / "corr", "--sensing-correction", str(tmp_path / "sens" / "diagnosis.json"))
    d = corr["time_domain"]["derived"]
    err = {"plain": abs(plain["f_n_hz"]["value"] - truth.f_n_hz), "corrected": abs(d["f_n_hz"]["value"] - truth.f_n_hz),
           "plain_zeta": abs(plain["zeta"]["value"] - truth.zeta), "corrected_zeta": abs(d["zeta"]["value"] - truth.zeta)}
    # measured: f_n off by 0.0105 -> 0.0060 Hz, zeta by 0.0021 -> 0.00015 (the synthetic
    # pulses are mostly sagittal, so the misalignment moves f_n little)
    assert err["corrected"] < 0.75 * err["plain"] and err["corrected_zeta"] < 0.25 * err["plain_zeta"], err
    np.testing.assert_allclose(np.array(corr["sensing_correction"]["estimator"]["sensor_to_head_rotation"]), R,
                               atol=0.02)


def test_the_bootstrap_goes_through_the_correction_once(corrected_case, tmp_path):
    """The bias bootstrap rebuilds the IMU from the smoothed kinematics and runs the input
    pipeline again: with a band-limit correction its draws must start from the uncorrected
    kinematics (else they are filtered twice and the 'bias' is the second filter's). On the
    corrected case the fit is unbiased, so the bootstrap's f_n bias estimate is ~0
    (measured -0.0006 Hz; with the draws built from the corrected kinematics +0.030 Hz)."""
    assert main(["fit", str(corrected_case / "brain.mcap"), "-o", str(tmp_path), "--quiet", "--folds", "0",
                 "--bias-draws", "8", "--sensing-correction", str(corrected_case / "diagnosis.json")]) == 0
    res = json.loads((tmp_path / "fit.json").read_text())["time_domain"]["derived"]["f_n_hz"]
    assert abs(res["bias_estimate"]) < 0.01, res
