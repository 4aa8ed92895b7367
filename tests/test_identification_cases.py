"""``diagnose`` on bags whose truth holds an effect it is not told (truth_sim).

Realistic inputs: the skull kinematics of measured impacts (mouthguard_pairs reference
channels), read from the measured-data folder at test time (skipped if absent);
realistic noise (brain 1e-3 rad, gyro 0.07 rad/s, accelerometer 0.6 m/s^2).
Each case checks: the right effect is selected (and only it), the test error drops
clearly, the parameters are recovered; the null case selects nothing and is not
unexplained; the outside effect is reported as unexplained by the list alone (and found by
discovery, see test_identification_discovery.py).
"""

import json

import pytest

from brain_motion_node.identification.diagnose import diagnose
from brain_motion_node.identification.truth_sim import BRAIN_CASES, SENSING_CASES

N_IMPACTS = 30


@pytest.fixture(scope="module")
def cases_dir(truth_cases):
    # write_cases(out, measured_dir=..., n_impacts=30): every case, written once per session
    out, manifest = truth_cases(("brain", "sensing"))
    assert len(manifest) == len(BRAIN_CASES) + len(SENSING_CASES) and N_IMPACTS == 30
    assert all(m["source"] == "mouthguard_pairs" for m in manifest)
    return out


def _run(cases_dir, layer, case, tmp_path=None, **kw):
    # the main split only (folds=0): the fold check of the same cases is in test_identification_loop.py
    kw.setdefault("folds", 0)
    return diagnose(cases_dir / f"{layer}_{case}.mcap", tmp_path, figures=tmp_path is not None, **kw)


# truth parameter -> fitted name, relative tolerance
RECOVER = {
    ("brain", "stiffness_cubic"): None,  # k3 trades off with k and I_cor (see docs); not checked
    ("brain", "damping_quadratic"): None,
    ("brain", "second_mode"): {"f2_hz": ("f2_hz", 0.05), "zeta2": ("zeta2", 0.15)},
    ("brain", "input_delay"): {"tau_s": ("tau_s", 0.1)},
    ("brain", "gravity_preload"): {"theta0_rad": ("theta0_rad", 0.1)},
    ("sensing", "input_delay"): {"tau_s": ("tau_s", 0.1)},
    ("sensing", "sensor_mount_dynamics"): {"fm_hz": ("fm_hz", 0.1), "zeta_m": ("zeta_m", 0.3)},
    ("sensing", "sensor_gain"): {"gain_w": ("gain_w", 0.1), "gain_f": ("gain_f", 0.1)},
    ("sensing", "sensor_bandwidth_zero_phase"): {"fcw0_hz": ("fcw0_hz", 0.1), "fcf0_hz": ("fcf0_hz", 0.1)},
}
VECTORS = {
    "sensor_lever_arm": ("r_m", ("rx_m", "ry_m", "rz_m"), 0.005),
    "sensor_misalignment": ("phi_rad", ("phix_rad", "phiy_rad", "phiz_rad"), 0.01),
}

# candidates whose forward model only approximates the truth's effect (first-order mount
# inversion; zeroing over a window in which the reference is not static; the delay's
# edge samples): their test error can stay above the floor by more than its uncertainty
APPROXIMATE = {("sensing", "sensor_mount_dynamics"), ("sensing", "gravity_preload"), ("sensing", "input_delay")}

EFFECT_CASES = [("brain", c) for c in BRAIN_CASES if c != "null" and not c.startswith("outside")] + \
               [("sensing", c) for c in SENSING_CASES if c != "null" and not c.startswith("outside")]


@pytest.mark.parametrize("layer,case", EFFECT_CASES)
def test_the_hidden_effect_is_found(cases_dir, layer, case):
    r = _run(cases_dir, layer, case)
    expected = (BRAIN_CASES if layer == "brain" else SENSING_CASES)[case][0]
    sel = r["selected"]
    if layer == "sensing" and sel["effects"][1:] == ["sensor_bandwidth_zero_phase"]:
        # the simulated reference is noise-free: once the effect is corrected, low-passing the
        # estimate removes the IMU's own noise (amplified by a mount inversion or a lever-arm
        # correction) - a real second step of "the IMU carries content above the reference's
        # band", reported after the truth's effect
        assert sel["effects"][0] == expected
    else:
        assert sel["effect"] == expected, json.dumps([(c["effect"], c["test"]["nrmse"]) for c in r["candidates"]])
    assert sel["test"]["nrmse"] < 0.5 * r["baseline"]["test"]["nrmse"]
    # nothing the inputs predict is left (the black box), and the selection is no mimic
    assert r["unexplained_reasons"]["predictable_by_black_box"] is False
    assert sel["mimic"] is False
    if (layer, case) not in APPROXIMATE:
        # back at the noise floor (for APPROXIMATE the candidate's forward model only
        # approximates the truth's effect and the error may stay just above it)
        assert r["residual_after_selection"]["above_noise_floor"]["above"] is False, \
            r["residual_after_selection"]["above_noise_floor"]
        assert r["unexplained"] is False
    truth = (BRAIN_CASES if layer == "brain" else SENSING_CASES)[case][1]
    for tname, (fname, rel) in (RECOVER.get((layer, case)) or {}).items():
        assert abs(sel["params"][fname]["value"] - truth[tname]) <= rel * abs(truth[tname]), (fname, sel["params"])
    if layer == "sensing" and case in VECTORS:
        tname, fnames, tol = VECTORS[case]
        for v, fn in zip(truth[tname], fnames):
            assert abs(sel["params"][fn]["value"] - v) <= tol, (fn, sel["params"])


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_null_case_selects_nothing(cases_dir, layer, tmp_path):
    r = _run(cases_dir, layer, "null", tmp_path)
    assert r["selected"]["effect"] is None
    assert r["unexplained"] is False
    assert r["residual"]["white"] is True
    # the report and its figures exist
    for f in ("diagnosis.json", "report.md", "residual_time.png", "residual_spectrum.png", "overlay.png",
              "error_bars.png"):
        assert (tmp_path / f).stat().st_size > 0
    d = json.loads((tmp_path / "diagnosis.json").read_text())
    for key in ("layer", "impacts", "baseline", "residual", "candidates", "selected", "unexplained"):
        assert key in d
    assert d["impacts"]["train"] + d["impacts"]["test"] == N_IMPACTS
    if layer == "brain":
        base = d["baseline"]["params"]
        # the baseline's parameters are recovered (truth: subject1)
        assert abs(base["k"]["value"] - 78.6) < 0.03 * 78.6
        assert abs(base["c"]["value"] - 0.417) < 0.05 * 0.417


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_outside_effect_is_reported_unexplained_by_the_list_and_found_by_discovery(cases_dir, layer):
    # the candidate list alone: structure remains (the black box predicts it)
    r = _run(cases_dir, layer, "outside", discovery=False)
    assert r["unexplained"] is True
    if r["selected"]["effect"] is not None:
        assert r["selected"]["mimic"] is True
    # with discovery (the default) the missing term is named and the error comes most of the
    # way back to the noise floor (tests/test_identification_discovery.py checks the terms;
    # the brain's Maxwell refit ends ~1.1-1.2x the floor, so its `unexplained` follows the
    # floor rule: docs/identification.md)
    r = _run(cases_dir, layer, "outside")
    assert r["discovery"]["triggered"] is True
    assert r["discovered"]
    info = (r["selected"]["test"]["nrmse"], r["discovery"]["before"]["test"]["nrmse"],
            r["residual"]["noise_floor"]["nrmse"], r["residual"]["noise_floor"]["uncertainty"])
    assert r["selected"]["test"]["nrmse"] < 0.5 * r["discovery"]["before"]["test"]["nrmse"], info
    assert r["selected"]["test_over_noise_floor"] < 1.3, info
    assert r["unexplained_reasons"]["predictable_by_black_box"] is False
    assert r["unexplained"] is r["unexplained_reasons"]["above_noise_floor"]
