"""Open-ended discovery (identification/discovery.py) on cases outside the candidate list.

Units: STLSQ against pysindy's STLSQ (code we did not write) and against a known sparse
truth; the library terms inside the brain model's integrator against the truth
simulator's RK4 solution of the same effect.

Cases (truth_sim: measured skull kinematics driving a simulated brain, 1e-3 rad noise),
each with one effect that is NOT in the candidate list: the discovered term is named,
its shape parameter recovered, and the test error comes back to the error of the null
case on the same impacts (the noise floor of these impacts); a mimic-prone case shows the
list effect that resembled the truth removed and the selection not called complete; a
case outside the library too ends ``unexplained: true`` against that floor; the null
cases discover nothing.
"""

import json
import math

import numpy as np
import pytest

from brain_motion_node.identification.brain_layer import prepare_brain, predict_brain
from brain_motion_node.identification.dataset import load_impacts
from brain_motion_node.identification.diagnose import diagnose
from brain_motion_node.identification.discovery import sparse_search, stlsq
from brain_motion_node.identification.truth_sim import BRAIN_CASES, brain_truth, load_skull_kinematics
from brain_motion_node.model import load_params

N_IMPACTS = 30
BRAIN = ("null", "outside", "outside_piecewise", "outside_coulomb", "outside_lowpass_input",
         "outside_softening")
SENSING = ("null", "outside")


# ------------------------------------------------------------------ units

def _sparse_problem(seed=3, n=3000, p=12):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, p))
    X[:, 5] = 0.8 * X[:, 4] + 0.6 * X[:, 5]  # correlated columns, as in a term library
    beta = np.zeros(p)
    beta[[1, 4, 9]] = (0.7, -1.3, 0.4)
    y = X @ beta + rng.normal(0.0, 0.05, n)
    return X, y, beta


def test_stlsq_matches_pysindy_and_recovers_the_sparse_truth():
    X, y, beta = _sparse_problem()
    for lam in (0.05, 0.2, 0.5, 1.0):
        ours = stlsq(X, y, lam)
        ps = pytest.importorskip("pysindy")
        opt = ps.STLSQ(threshold=lam, alpha=0.0, max_iter=20, normalize_columns=False)
        opt.fit(X, y)
        theirs = np.abs(np.asarray(opt.coef_).ravel()) > 0
        assert np.array_equal(ours, theirs), (lam, ours, theirs)
    assert np.array_equal(np.nonzero(stlsq(X, y, 0.2))[0], [1, 4, 9])


def test_cross_validated_support_is_the_true_one_and_none_on_noise():
    X, y, _beta = _sparse_problem()
    rows = [np.arange(i, i + 100) for i in range(0, 3000, 100)]
    peaks = np.array([np.max(np.abs(y[r])) for r in rows])
    sup, path, cv0 = sparse_search(X, y, rows, peaks)
    assert sorted(sup) == [1, 4, 9]
    noise = np.random.default_rng(9).normal(size=3000)
    sup, _path, _cv0 = sparse_search(X, noise, rows, np.array([np.max(np.abs(noise[r])) for r in rows]))
    assert sup is None


@pytest.fixture(scope="module")
def kinematics(measured_dir):
    kin = load_skull_kinematics(measured_dir, 6)
    assert kin is not None
    return kin


@pytest.mark.parametrize("case,key,param", [
    ("outside", "maxwell_branch#0", ("k_v", "tau_v_s")),
    ("outside_piecewise", "stiffness_piecewise#0", ("k_p", "theta_knee_rad")),
    ("outside_coulomb", "damping_coulomb#0", ("M_f_Nm", "omega_eps_rad_s")),
    ("outside_lowpass_input", None, None),
])
def test_library_terms_in_the_integrator_reproduce_the_truth_simulator(kinematics, tmp_path, case, key, param):
    """The model with the library term at the true values = RK4 truth of the same effect."""
    from brain_motion_node.identification.truth_sim import write_case
    write_case(tmp_path / "c.mcap", "brain", case, kinematics)
    # the same impacts without noise: compare against brain_truth directly
    imps = load_impacts(tmp_path / "c.mcap")
    data = prepare_brain(imps)[0]
    prior = load_params("subject1")
    _eff, tp = BRAIN_CASES[case]
    if key is None:
        # low-passed input: the library's input term at the truth's corner, coefficient
        # b_theta * I_cor = -(I + m(d^2 - alpha d_z + beta d_x)) of the linearised model
        coef = (prior.I + prior.m * (prior.d_x ** 2 + prior.d_z ** 2 - prior.alpha * prior.d_z
                                     + prior.beta * prior.d_x))
        p = {"xi:accel_lowpass#0": coef, "sh:accel_lowpass#0": tp["fc_hz"]}
    else:
        p = {"xi:" + key: tp[param[0]], "sh:" + key: tp[param[1]]}
    pred = predict_brain(data, prior, [p])[0]
    checked = []
    for j, k in enumerate(kinematics):
        truth = brain_truth(k, BRAIN_CASES[case][0], tp)
        n = truth.size
        peak = np.max(np.abs(truth))
        err = np.sqrt(np.mean((pred[j, :n] - truth) ** 2)) / peak
        # the bag's IMU carries noise and is smoothed; the no-effect model differs by the
        # effect's size (several %), the model with the term by the smoothing only
        base = predict_brain(data, prior, [{}])[0]
        err0 = np.sqrt(np.mean((base[j, :n] - truth) ** 2)) / peak
        assert err < 0.012, (j, err, err0)
        if err0 > 0.02:  # impacts where the effect matters (the knee is not reached in all)
            assert err < 0.35 * err0, (j, err, err0)
            checked.append(j)
    assert checked


# ------------------------------------------------------------------ cases

@pytest.fixture(scope="module")
def cases_dir(truth_cases):
    # write_cases(out, ..., n_impacts=30) of these cases, shared by the session (conftest.py)
    assert N_IMPACTS == 30
    truth_cases(("sensing",), SENSING)
    return truth_cases(("brain",), BRAIN)[0]


@pytest.fixture(scope="module")
def runs(cases_dir):
    return {}


def _run(cases_dir, runs, layer, case, **kw):
    key = (layer, case, tuple(sorted(kw.items())))
    if key not in runs:
        path = cases_dir / f"{layer}_{case}.mcap"
        # the main split only (folds=0; the folds repeat discovery in test_identification_loop.py)
        runs[key] = diagnose(path, None, figures=False, **{"folds": 0, **kw})
    return runs[key]


def _floor(cases_dir, runs, layer):
    """Test nrmse of the null case: the error no model of these impacts can beat."""
    return _run(cases_dir, runs, layer, "null")["selected"]["test"]["nrmse"]


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_null_case_discovers_nothing(cases_dir, runs, layer):
    r = _run(cases_dir, runs, layer, "null")
    assert r["discovered"] == []
    assert r["selected"]["effect"] is None
    assert r["unexplained"] is False
    # the list's model is at the noise floor: discovery is not triggered
    assert r["discovery"]["triggered"] is False
    assert r["discovery"]["before"]["above_noise_floor"]["above"] is False


# case -> (library kind, shape truth key, relative tolerance on the shape)
FOUND = {
    "outside": ("maxwell_branch", "tau_v_s", 0.10),
    "outside_piecewise": ("stiffness_piecewise", "theta_knee_rad", 0.10),
    "outside_coulomb": ("damping_coulomb", "omega_eps_rad_s", 0.25),
    "outside_lowpass_input": ("accel_lowpass", "fc_hz", 0.10),
}


@pytest.mark.parametrize("case", list(FOUND))
def test_an_effect_outside_the_list_is_discovered_and_the_error_is_back_at_the_floor(cases_dir, runs, case):
    r = _run(cases_dir, runs, "brain", case)
    kind, tkey, tol = FOUND[case]
    terms = r["discovered"]
    assert len(terms) == 1, json.dumps(terms)
    t = terms[0]
    assert t["param"].startswith(f"xi:{kind}#"), t
    truth = BRAIN_CASES[case][1][tkey]
    assert abs(t["shape"]["value"] - truth) <= tol * truth, t
    lo, hi = t["ci95"]
    assert lo < t["coefficient"] < hi and t["physics"]
    floor = _floor(cases_dir, runs, "brain")
    base = r["baseline"]["test"]["nrmse"]
    final = r["selected"]["test"]["nrmse"]
    assert base > 2.0 * floor  # the effect is there
    assert final <= 1.3 * floor, (final, floor)
    # against this case's own noise floor (residual.noise_floor): at it for the terms that are
    # the truth's form; the Maxwell and low-passed-input refits end 1.1-1.25x above it (the
    # refit's optimum trades k, c against the branch; the input term is the linearised
    # form), and the floor rule then says unexplained - whatever the black box says
    nf = r["residual"]["noise_floor"]
    assert r["selected"]["test_over_noise_floor"] < 1.3, (final, nf["nrmse"])
    assert r["unexplained_reasons"]["predictable_by_black_box"] is False
    assert r["unexplained"] is r["unexplained_reasons"]["above_noise_floor"]
    if case in EXACT_FORM:
        assert r["unexplained"] is False, (final, nf["nrmse"], nf["uncertainty"])


EXACT_FORM = ("outside_piecewise", "outside_coulomb")


def test_the_coulomb_moment_is_recovered(cases_dir, runs):
    r = _run(cases_dir, runs, "brain", "outside_coulomb")
    t = r["discovered"][0]
    assert abs(t["coefficient"] - BRAIN_CASES["outside_coulomb"][1]["M_f_Nm"]) < 0.1 * 0.6


@pytest.mark.parametrize("case,mimic", [("outside_piecewise", "stiffness_cubic"),
                                        ("outside_lowpass_input", "second_mode")])
def test_a_mimic_is_not_called_complete(cases_dir, runs, case, mimic):
    """The list picks the effect that resembles the truth; discovery replaces it."""
    r = _run(cases_dir, runs, "brain", case)
    s = r["selected"]
    assert s["list_selection"]["effect"] == mimic
    floor = _floor(cases_dir, runs, "brain")
    assert s["list_selection"]["test"]["nrmse"] > 1.45 * floor  # the list alone stays well above the floor
    assert s["list_complete"] is False
    assert s["mimic"] is True
    assert mimic in [p["effect"] for p in r["discovery"]["pruned"]]
    assert s["effect"] is None  # the list effect is gone from the final model
    assert s["test"]["nrmse"] < 0.5 * s["list_selection"]["test"]["nrmse"]


def test_outside_list_and_library_is_unexplained_against_the_floor(cases_dir, runs):
    floor = _floor(cases_dir, runs, "brain")
    r = _run(cases_dir, runs, "brain", "outside_softening")
    assert r["baseline"]["test"]["nrmse"] > 2.0 * floor
    assert r["selected"]["test"]["nrmse"] > 1.1 * floor
    # discovery ran (the list's model stays above the case's own noise floor) and did not
    # bring the error back to it: unexplained by the floor rule
    assert r["discovery"]["triggered"] is True
    assert r["discovery"]["reached_target"] is False
    assert r["unexplained_reasons"]["above_noise_floor"] is True
    assert r["unexplained"] is True


def test_sensing_outside_gyro_g_sensitivity_is_discovered(cases_dir, runs):
    from brain_motion_node.identification.truth_sim import SENSING_CASES
    G = np.array(SENSING_CASES["outside"][1]["G_rad_s_per_m_s2"])
    r = _run(cases_dir, runs, "sensing", "outside")
    found = {d["param"]: d["coefficient"] for d in r["discovered"]}
    # the on-axis leaks (4e-3 rad/s per m/s^2) are found, with the sign of a correction
    for i, ax in enumerate("xyz"):
        assert abs(found[f"xi:omega_{ax}:f_{ax}"] + G[i, i]) < 0.1 * G[i, i], found
    # every discovered term is an acceleration leaking into a rate channel
    assert all(p.split(":")[1].startswith("omega") and p.split(":")[2].startswith("f_") for p in found)
    floor = _floor(cases_dir, runs, "sensing")
    assert r["baseline"]["test"]["nrmse"] > 2.5 * floor
    assert r["selected"]["test"]["nrmse"] <= 1.3 * floor
    assert r["unexplained"] is False


def test_report_shows_before_and_after(cases_dir, tmp_path):
    r = diagnose(cases_dir / "brain_outside_coulomb.mcap", tmp_path, figures=False, folds=0)
    md = (tmp_path / "report.md").read_text()
    assert "## Discovery beyond the list" in md
    assert "tanh(theta'" in md
    d = json.loads((tmp_path / "diagnosis.json").read_text())
    assert d["discovered"][0]["term"] == r["discovered"][0]["term"]
    assert math.isfinite(d["discovery"]["before"]["test"]["nrmse"])
    assert d["selected"]["test"]["nrmse"] == d["discovery"]["after"]["test"]["nrmse"]
