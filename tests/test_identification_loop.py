"""The statistics of the loop: noise floor, fold stability, intervals that cover the truth.

- ``noise_floor``: the high-frequency white-noise estimate against white noise of known
  level (alone, and under a smooth signal), and on simulated brain impacts against the
  exact floor of the measurement noise the simulation added.
- ``diagnose`` with the 5-fold stability check on cases built with truth_sim (measured
  skull kinematics, undeclared effects): the effect inside the list is chosen in every
  fold, its test error is back at the noise floor, nothing else is reported; the null case
  selects nothing in any fold and is at the floor; the effect outside the list is
  ``unexplained``.
- The same effects on the two disjoint halves of the measured mouthguard pairs.
- Interval coverage on replicate datasets with a known truth (f_n 15.0 Hz, zeta 0.25):
  where the old study's bias came from (the truth's input), the impact-level intervals
  cover when the model is right and hold where the local ones fail; the bootstrap bias
  correction finds a smoother's bias and its one-step form matches full refits (the full
  study is scripts/coverage_study.py).
"""

import math

import numpy as np
import pytest

from brain_motion_node.identification.diagnose import diagnose, fold_assignment, run_layer
from brain_motion_node.identification.noise_floor import above_floor, hf_noise
from brain_motion_node.identification.truth_sim import BRAIN_NOISE_RAD

N_IMPACTS = 30


# -- the noise estimate itself ------------------------------------------------------------

def test_hf_noise_recovers_white_noise_level():
    rng = np.random.default_rng(1)
    est = [hf_noise(rng.normal(0.0, 0.37, 200), 1e-3)["sigma"] for _ in range(400)]
    # 2 x 19 bins per record: the mean of sigma^2 is unbiased
    assert abs(math.sqrt(np.mean(np.square(est))) - 0.37) < 0.01


def test_hf_noise_ignores_a_smooth_signal():
    rng = np.random.default_rng(2)
    t = np.arange(200) * 1e-3
    # an impact-like pulse 1000x the noise level, band-limited far below the HF band
    sig = 0.3 * np.exp(-((t - 0.06) / 0.01) ** 2) * np.sin(2 * np.pi * 15 * t) + 0.05 * t
    est = [hf_noise(sig + rng.normal(0.0, 3e-4, t.size), 1e-3)["sigma"] for _ in range(200)]
    assert abs(math.sqrt(np.mean(np.square(est))) / 3e-4 - 1.0) < 0.05


# -- diagnose with the stability check on built cases ----------------------------------

@pytest.fixture(scope="module")
def cases(truth_cases):
    # write_cases(out, ..., n_impacts=30) of these cases, shared by the session (conftest.py)
    assert N_IMPACTS == 30
    return truth_cases(("brain", "sensing"), ["null", "second_mode", "outside",
                                              "sensor_misalignment", "outside_piecewise"])[0]


@pytest.fixture(scope="module")
def results(cases):
    memo = {}

    def get(name):
        if name not in memo:
            memo[name] = diagnose(cases / f"{name}.mcap", None, figures=False, folds=5)
        return memo[name]
    return get


def test_noise_floor_matches_the_simulated_measurement_noise(results):
    r = results("brain_null")
    nf = r["residual"]["noise_floor"]
    # exact floor of the added measurement noise: median over test impacts of sigma / peak
    from brain_motion_node.identification.dataset import load_impacts
    assert set(nf) >= {"nrmse", "uncertainty", "uncertainty_method", "components"}
    assert nf["uncertainty"] > 0
    # the measurement part estimates sigma = 1e-3 rad from the data alone
    names = set(r["impacts"]["test_names"])
    # (peaks from the same bag)
    imps = [i for i in load_impacts(r["input"]) if i.name in names]
    exact = float(np.median([BRAIN_NOISE_RAD / np.nanmax(np.abs(i.brain)) for i in imps]))
    assert abs(nf["components"]["measurement"] / exact - 1.0) < 0.10, (nf["components"], exact)
    # the floor (true model's expected test error) is not below the measurement part
    assert nf["nrmse"] >= nf["components"]["measurement"]


@pytest.mark.parametrize("case", ["sensing_null", "sensing_outside"])
def test_flexible_bound_reaches_the_floor_where_the_truth_is_linear(results, case):
    """The floor's upper side (a non-causal FIR of the estimated channels fitted on train):
    where the truth is linear and time-invariant - no effect, or the gyro g-sensitivity
    outside the list - it comes down to the noise floor of the data (measured 0.95-0.97x
    on 30 impacts), and below the baseline where an effect is in the data."""
    r = results(case)
    fb = r["residual"]["flexible_bound"]
    fl = r["residual"]["noise_floor"]["nrmse"]
    assert 0.8 < fb["nrmse"] / fl < 1.25, (fb["nrmse"], fl)
    if case == "sensing_outside":
        assert r["baseline"]["test"]["nrmse"] > 2.0 * fb["nrmse"]
    assert results("brain_null")["residual"].get("flexible_bound") is None  # sensing only


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_null_case_is_stable_and_at_the_floor(results, layer):
    r = results(f"{layer}_null")
    st = r["stability"]
    assert st["folds"] == 5
    assert r["selected"]["effect"] is None
    assert all(f < 0.8 for f in st["frequency"].values()), st["frequency"]
    # nothing in more than one fold
    assert all(f <= 0.2 for f in st["frequency"].values()), st["frequency"]
    assert r["residual_after_selection"]["above_noise_floor"]["above"] is False
    assert r["unexplained"] is False


@pytest.mark.parametrize("layer,case,effect", [("brain", "second_mode", "second_mode"),
                                               ("sensing", "sensor_misalignment", "sensor_misalignment")])
def test_effect_in_the_list_is_chosen_in_every_fold_and_reaches_the_floor(results, layer, case, effect):
    r = results(f"{layer}_{case}")
    st = r["stability"]
    assert r["selected"]["effects"] == [effect]
    assert st["frequency"][effect] == 1.0
    assert st["same_effects_in_every_fold"] is True
    assert all(f == 0.0 for e, f in st["frequency"].items() if e != effect), st["frequency"]
    nf = r["residual"]["noise_floor"]
    # the baseline stands far above the floor, the selected model is back at it
    assert above_floor(r["baseline"]["test"]["nrmse"], nf)["above"] is True
    assert r["residual_after_selection"]["above_noise_floor"]["above"] is False
    assert r["unexplained"] is False
    # parameter spread over the folds and the fold intervals are reported
    ps = st["effect_params"][effect]
    assert all(len(v["values"]) == 5 for v in ps.values())
    for n, v in r["selected"]["params"].items():
        lo, hi = v["ci95_fold"]
        assert lo < v["value"] < hi
        assert "ci95_robust" in v


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_effect_outside_the_list_is_unexplained_by_the_list_and_discovered_in_every_fold(results, cases, layer):
    # the candidate list alone (no discovery): the noise floor rule says unexplained
    r0 = diagnose(cases / f"{layer}_outside.mcap", None, figures=False, folds=0, discovery=False)
    assert r0["unexplained"] is True
    assert r0["unexplained_reasons"]["above_noise_floor"] is True
    assert r0["discovery"]["triggered"] is False and r0["discovered"] == []
    # the whole loop: the list's model stays above the floor, so discovery runs; the folds
    # repeat it and every reported term is in >= 80 % of the folds' final models
    r = results(f"{layer}_outside")
    assert r["discovery"]["triggered"] is True
    assert r["discovered"], r["stability"]
    st = r["stability"]
    for t in r["discovered"]:
        assert t["stability"] >= 0.8, (t["term"], st["discovered_frequency"])
        for kind in ("ci95", "ci95_robust", "ci95_fold"):
            lo, hi = t[kind]
            assert lo < t["coefficient"] < hi, (kind, t)
    assert all(f < 0.8 for f in st["frequency"].values()), st["frequency"]
    assert r["selected"]["test"]["nrmse"] < 0.5 * r["baseline"]["test"]["nrmse"]
    # the final model is closer to the floor than the list's
    assert r["selected"]["test_over_noise_floor"] < 0.5 * r["discovery"]["before"]["above_noise_floor"]["ratio"]


def test_a_mimic_chosen_by_the_list_in_every_fold_is_pruned_in_every_fold(results):
    """Outside the list: a tether beyond a knee angle; the list picks stiffness_cubic (the
    effect that resembles it) on the main split and on every fold, discovery finds the
    piecewise term and prunes the cubic on every fold: the cubic is not reported."""
    r = results("brain_outside_piecewise")
    st = r["stability"]
    assert st["list_frequency"]["stiffness_cubic"] >= 0.8, st["list_frequency"]
    assert st["frequency"]["stiffness_cubic"] < 0.8, st["frequency"]
    assert r["selected"]["effect"] is None
    assert st["discovered_frequency"]["stiffness_piecewise"] >= 0.8, st["discovered_frequency"]
    assert [t["param"].split("#")[0] for t in r["discovered"]] == ["xi:stiffness_piecewise"]
    assert r["selected"]["mimic"] is True
    assert r["residual_after_selection"]["above_noise_floor"]["above"] is False
    assert r["unexplained"] is False


def _write_lowpassed_imu(path, kin, fc_hz, seed=0):
    """Sensing bags whose IMU is low-passed (2nd-order Butterworth, causal) before its noise:
    the two sensors are filtered differently, an effect not in the candidate list."""
    from scipy import signal

    from brain_motion_node.io import cdr
    from brain_motion_node.io.bags import IMU_TOPIC, IMU_TYPE, REFERENCE_TOPIC, BagWriter
    from brain_motion_node.identification.truth_sim import ACCEL_NOISE_M_S2, GYRO_NOISE_RAD_S, sensing_imu
    rng = np.random.default_rng(seed)
    start = 1_700_000_000_000_000_000
    with BagWriter(path) as wr:
        for k in kin:
            dt = float(k["t"][1] - k["t"][0])
            dt_ns = int(round(dt * 1e9))
            w, f = sensing_imu(k, None, {})
            b, a = signal.butter(2, fc_hz, fs=1.0 / dt)
            w = signal.lfilter(b, a, w, axis=0) + rng.normal(0, GYRO_NOISE_RAD_S, w.shape)
            f = signal.lfilter(b, a, f, axis=0) + rng.normal(0, ACCEL_NOISE_M_S2, f.shape)
            for i in range(k["t"].size):
                st = start + i * dt_ns
                wr.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mouthguard", w[i], f[i]))
                wr.write(REFERENCE_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "head", k["omega"][i], k["acc"][i]))
            start += k["t"].size * dt_ns + 1_000_000_000


def test_a_mimic_the_black_box_misses_is_caught_by_the_floor(measured_dir, tmp_path):
    """The IMU low-passed at 150 Hz (outside the list): a list effect (a delay) lowers the
    error a lot and the black box finds little left (< 10 %), but the error stays far
    above the noise floor: unexplained."""
    from brain_motion_node.identification.truth_sim import load_skull_kinematics
    kin = load_skull_kinematics(measured_dir, N_IMPACTS)
    _write_lowpassed_imu(tmp_path / "lp.mcap", kin, 150.0)
    r = diagnose(tmp_path / "lp.mcap", None, figures=False, folds=0)
    assert r["selected"]["effect"] is not None
    assert r["selected"]["test_relative_drop"] > 0.5
    assert r["unexplained_reasons"]["predictable_by_black_box"] is False
    assert r["unexplained_reasons"]["above_noise_floor"] is True
    assert r["unexplained"] is True
    assert r["selected"]["test_over_noise_floor"] > 1.5


def test_fold_assignment_is_by_name_and_even():
    class I:
        def __init__(self, n):
            self.name = n
    imps = [I(f"bag#{i}") for i in range(23)]
    fa = fold_assignment(imps, 5)
    counts = np.bincount(fa)
    assert counts.size == 5 and counts.max() - counts.min() <= 1
    # an impact's fold depends on its name, not on its position
    assert fold_assignment(list(reversed(imps)), 5) == list(reversed(fa))


# -- real data: disjoint halves of one sensor give the same effects -------------------

@pytest.fixture(scope="module")
def mouthguard_halves(measured_dir, tmp_path_factory):
    """The whole diagnosis (list, floor, discovery, 5-fold stability) on two disjoint halves
    of the 100 measured mouthguard pairs (alternate impacts in crc32(name) order)."""
    from pathlib import Path

    from brain_motion_node.identification.dataset import disjoint_parts, pair_impacts, split_impacts
    src = Path(measured_dir) / "mouthguard_pairs.npz"
    if not src.is_file():
        pytest.skip("mouthguard_pairs.npz not in the measured-data folder")
    imps = pair_impacts(src, tmp_path_factory.mktemp("mouthguard"))  # the reader of scripts/real_pairs_loop.py
    halves = disjoint_parts(imps, 2)  # the halves of scripts/real_pairs_loop.py
    # the two halves are independent runs: one process each (the 2-core CI machine does
    # them side by side; the numbers are the same as one after the other)
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as ex:
        return list(ex.map(_diagnose_half, [split_impacts(h) for h in halves]))


def _diagnose_half(split):
    return run_layer("sensing", split[0], split[1], folds=5).result


def test_mouthguard_halves_agree_on_the_misalignment_and_stay_unexplained(mouthguard_halves):
    """What holds on the real pairs: the sensor misalignment is chosen in every fold of both
    halves and reported on both; no discovered term survives the folds; both halves stay far
    above their noise floor (unexplained)."""
    for r in mouthguard_halves:
        assert "sensor_misalignment" in r["selected"]["effects"], r["selected"]["effects"]
        assert r["stability"]["frequency"]["sensor_misalignment"] == 1.0
        assert all(f < 0.8 for f in r["stability"]["discovered_frequency"].values())
        assert r["discovered"] == []
        assert r["unexplained"] is True and r["unexplained_reasons"]["above_noise_floor"] is True


def test_mouthguard_halves_give_the_same_effects(mouthguard_halves):
    """Issue 15: disjoint halves of one sensor's data give the same answer - the reported
    effects and the ambiguous groups. Before the held-out check (the fold rule alone) both
    halves reported misalignment + the zero-phase band limit (the band limit in 4 of 5
    folds, at the 80 % rule's edge) and half A also "gravity_preload or gain", while all
    pairs reported misalignment + "band limit or gain"; the folds' held-out impacts cannot
    separate gain from band limit on any part (swap tied). Measured with the check, on all
    three parts: misalignment + "band limit or gain" (docs/results.md)."""
    def answer(r):
        return (sorted(r["selected"]["effects"]), sorted(g["effects"] for g in r["selected"]["ambiguous"]))
    answers = [answer(r) for r in mouthguard_halves]
    assert answers[0] == answers[1], [(a, r["stability"]["frequency"]) for a, r in zip(answers, mouthguard_halves)]
    for r in mouthguard_halves:
        hc = r["stability"]["heldout_check"]
        from brain_motion_node.identification.heldout import model_family
        assert hc["impacts"] == 50 and len(hc["models"]) == len(model_family(hc["pool"]))  # every impact held out once
        # the answer is the check's: its reported model needs every one of its effects on held-out impacts
        assert all(m["needed"] for m in hc["moves"] if m["move"] == "remove"), hc["moves"]
        assert sorted(r["selected"]["effects"]) == sorted(hc["effects"])


def test_mouthguard_halves_report_shows_their_ambiguous_groups(mouthguard_halves):
    """report.md names every ambiguous group of diagnosis.json (half A of the real pairs
    had one last session: gravity_preload or sensor_gain)."""
    from brain_motion_node.identification.report import report_markdown
    for r in mouthguard_halves:
        md = report_markdown(r, [])
        groups = r["stability"].get("ambiguous", [])
        assert r["selected"]["ambiguous"] == groups
        for g in groups:
            assert f"**Ambiguous: one of {' or '.join(g['effects'])}**" in md, md
        assert md.count("**Ambiguous:") == len(groups)


def test_ambiguous_groups_are_near_tied_pairs_the_folds_hold_one_of():
    """Two effects near-tied at a greedy step, each in fewer than 80 % of the folds, one of
    them in every fold: one ambiguous group. Not tied, or covering too few folds: none."""
    from brain_motion_node.identification.diagnose import ambiguous_groups, tie_pairs
    steps = [[{"added": "sensor_misalignment", "tied_with": []},
              {"added": "sensor_gain", "tied_with": [{"effect": "sensor_bandwidth_zero_phase"}]}]]
    ties = tie_pairs(steps)
    assert ties == {frozenset(("sensor_gain", "sensor_bandwidth_zero_phase"))}
    folds = [["sensor_misalignment", "sensor_gain"], ["sensor_misalignment", "sensor_bandwidth_zero_phase"],
             ["sensor_misalignment", "sensor_gain"], ["sensor_misalignment", "sensor_bandwidth_zero_phase"],
             ["sensor_misalignment", "sensor_bandwidth_zero_phase", "gravity_preload"]]
    freq = {"sensor_misalignment": 1.0, "sensor_gain": 0.4, "sensor_bandwidth_zero_phase": 0.6,
            "gravity_preload": 0.2}
    g = ambiguous_groups(folds, freq, ties)
    assert [x["effects"] for x in g] == [["sensor_bandwidth_zero_phase", "sensor_gain"]]
    assert g[0]["folds_with_one"] == 1.0
    assert ambiguous_groups(folds, freq, set()) == []  # never tied: not a group
    # one of the pair in only 3 of 5 folds: below the 80 % rule, no group
    few = [f for f in folds[:3]] + [["sensor_misalignment"], ["sensor_misalignment"]]
    few_freq = {"sensor_misalignment": 1.0, "sensor_gain": 0.4, "sensor_bandwidth_zero_phase": 0.2}
    assert ambiguous_groups(few, few_freq, ties) == []


# -- intervals that cover the truth --------------------------------------------------

def _coverage_study():
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "coverage_study", Path(__file__).resolve().parents[1] / "scripts" / "coverage_study.py")
    cs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cs)
    return cs


def _noise_free_impacts(cs, kin, theta, idx, tag="nf"):
    from brain_motion_node.identification.dataset import Impact
    from brain_motion_node.identification.truth_sim import _specific_force
    return [Impact(f"{tag}#{j}", kin[i]["t"].copy(), 0, 1e-3, kin[i]["omega"].copy(), _specific_force(kin[i]),
                   brain=theta[i].copy()) for j, i in enumerate(idx)]


def test_the_zeta_bias_of_the_old_study_was_the_truths_central_difference_input(measured_dir):
    """Where the bias came from, measured: noise-free IMU and brain, 24 of the measured
    impacts' skull kinematics (the study's; without them the synthetic stand-ins have other
    spectra and another sign of the small central-difference bias: skipped), fitted as
    ``fit`` does. Truth driven by theta_s'' from central differences of omega (truth_sim's
    form, the study before): zeta comes out +0.00016 high, 1.2 x the spread over replicates.
    Truth driven by the 5-point derivative (a head's d omega / dt to 1e-4): the same
    pipeline (RTS smoother, CG transfer, nonlinear model) is unbiased to 2e-5; neither the
    smoother nor the integrator made the bias."""
    from brain_motion_node.identification.fit import fit_brain_baseline
    cs = _coverage_study()
    truth = cs.truth_params()
    idx = np.random.default_rng(0).choice(40, 24, replace=False)
    err = {}
    for alpha in ("central", "five_point"):
        kin, theta = cs.make_truth_bank(truth, n_kin=40, alpha=alpha)
        d = fit_brain_baseline(_noise_free_impacts(cs, kin, theta, idx), truth, None, folds=0, bias_draws=0)[4]
        err[alpha] = d["zeta"]["value"] - cs.ZETA
    assert err["central"] > 1.0e-4 and abs(err["five_point"]) < 4.0e-5, err


def test_bootstrap_finds_the_bias_of_a_stiff_smoother():
    """Where the input pipeline does bias the fit, the bootstrap sees it: noise-free data
    (the fit's error is then its bias alone), the smoother's jerk PSD 1e5 rad^2/s^5 (corner
    near 40 Hz instead of 220 Hz): zeta is biased by about -0.002; the bootstrap's bias
    estimate agrees within a quarter of it and the corrected value is within 0.0005 of the
    truth. With the default smoother both are below 5e-5. A bootstrap that did not run the
    smoother again on its draws would estimate no bias and fail here."""
    from brain_motion_node.core.estimation import EstimatorConfig
    from brain_motion_node.identification.fit import fit_brain_baseline
    cs = _coverage_study()
    truth = cs.truth_params()
    kin, theta = cs.make_truth_bank(truth, n_kin=40)
    imps = _noise_free_impacts(cs, kin, theta, np.random.default_rng(1).choice(40, 24, replace=False))
    d = fit_brain_baseline(imps, truth, EstimatorConfig(smoother_jerk_psd_rad2_s5=1e5), folds=0,
                           bias_draws=8)[4]["zeta"]
    err = d["value"] - cs.ZETA
    assert err < -1.0e-3, d
    assert abs(d["bias_estimate"] - err) < 0.25 * abs(err), d
    assert abs(d["value_bias_corrected"] - cs.ZETA) < 5.0e-4, d
    d0 = fit_brain_baseline(imps, truth, None, folds=0, bias_draws=8)[4]["zeta"]
    assert abs(d0["value"] - cs.ZETA) < 5e-5 and abs(d0["bias_estimate"]) < 5e-5, d0


def test_bootstrap_one_gauss_newton_step_matches_full_refits():
    """The cheap form of the bootstrap (one Gauss-Newton step per draw with the draw's own
    Jacobian) against refitting every draw to convergence (same draws): every parameter's
    draw agrees to 5 % of its impact-level standard error."""
    from brain_motion_node.identification.bias import bootstrap_bias
    from brain_motion_node.identification.brain_layer import prepare_brain
    from brain_motion_node.identification.dataset import Impact
    from brain_motion_node.identification.diagnose import fit_baseline
    from brain_motion_node.identification.fitting import Problem
    from brain_motion_node.identification.truth_sim import (ACCEL_NOISE_M_S2, GYRO_NOISE_RAD_S,
                                                            _specific_force)
    cs = _coverage_study()
    truth = cs.truth_params()
    kin, theta = cs.make_truth_bank(truth, n_kin=24)
    rng = np.random.default_rng(2)
    imps = [Impact(f"gn#{j}", k["t"].copy(), 0, 1e-3, k["omega"] + rng.normal(0, GYRO_NOISE_RAD_S, (k["t"].size, 3)),
                   _specific_force(k) + rng.normal(0, ACCEL_NOISE_M_S2, (k["t"].size, 3)),
                   brain=th + rng.normal(0, BRAIN_NOISE_RAD, k["t"].size)) for j, (k, th) in enumerate(zip(kin, theta))]
    prob = Problem("brain", prepare_brain(imps), truth)
    base = fit_baseline(prob, truth)
    one = bootstrap_bias(prob, imps, base, draws=6, seed=3)
    full = bootstrap_bias(prob, imps, base, draws=6, seed=3, refit=True)
    se = np.array([base.stderr_robust[n] for n in one["names"]])
    assert np.all(np.abs(one["draws"] - full["draws"]) < 0.05 * se), (one["draws"] - full["draws"]) / se


MOUTHGUARD_REPLICATES = 12


@pytest.fixture(scope="module")
def mouthguard_study(measured_dir):
    """The brain truth (f_n 15.0 Hz, zeta 0.25) driven by the reference kinematics of the
    100 measured pairs, and the first 12 replicates (24 impacts each, seed 0, no folds, no
    bootstrap) of scripts/coverage_study.py --imu mouthguard: the IMU is the mouthguard of
    the same impacts (real sensor errors: the model is not right)."""
    cs = _coverage_study()
    truth = cs.truth_params()
    kin, theta = cs.make_truth_bank(truth, n_kin=100)
    imu = cs.mouthguard_imu(kin)
    reps = [cs.replicate(r, kin, theta, truth, 24, 0, seed=0, imu=imu, bias_draws=0)
            for r in range(MOUTHGUARD_REPLICATES)]
    return cs, truth, kin, theta, reps, measured_dir


def test_impact_level_intervals_hold_where_the_local_ones_fail(mouthguard_study):
    """The issue's failure, reproduced and measured on the first 12 replicates of the
    documented study (scripts/coverage_study.py --imu mouthguard, seed 0;
    docs/identification.md): the local intervals of f_n mostly exclude the truth, the
    impact-level ones mostly hold it. The shortfall from 95 % is a bias of the mouthguard's
    own (docs), which no interval built from these data removes."""
    cs, _truth, _kin, _theta, reps, _measured = mouthguard_study
    hits = {"ci95": 0, "ci95_robust": 0}
    for d in reps:
        for kind in hits:
            lo, hi = d["f_n_hz"][kind]
            hits[kind] += int(lo <= cs.F_N_HZ <= hi)
    assert hits["ci95"] <= 3, hits
    assert hits["ci95_robust"] >= hits["ci95"] + 6, hits


def test_the_sensing_correction_removes_the_mouthguards_zeta_bias_and_part_of_its_f_n_bias(mouthguard_study):
    """The loop the product promises: the sensing layer fitted on the pairs of one half
    (misalignment + zero-phase band limit, the effects the sensing diagnosis reports on the
    halves; a fixed set here, the diagnosis itself takes minutes) corrects the mouthguard of
    the other half (scripts/coverage_study.py --imu mouthguard_corrected --correction
    misalignment+bandwidth_zero_phase), on the same 12 replicates (same impacts, same
    noise) as the uncorrected ones. Measured on them: f_n bias -0.162 -> -0.100 Hz, closer
    to the truth in 11 of 12, zeta bias -0.0062 -> +0.0015, impact-level intervals holding
    the truth 9 -> 10 (f_n) and 10 -> 12 (zeta) times (40 replicates, docs/identification.md:
    -0.171 -> -0.118 Hz, -0.0055 -> -0.0004; 29 -> 35 and 34 -> 39 of 40). What is left of
    the f_n bias comes from the linear-acceleration channels, which the list does not
    correct (docs)."""
    cs, truth, kin, theta, reps, measured = mouthguard_study
    imu = cs.mouthguard_corrected_imu(kin, cs.half_corrections("misalignment+bandwidth_zero_phase", measured))
    corr = [cs.replicate(r, kin, theta, truth, 24, 0, seed=0, imu=imu, bias_draws=0)
            for r in range(MOUTHGUARD_REPLICATES)]
    truths = (("f_n_hz", cs.F_N_HZ), ("zeta", cs.ZETA))
    est = {name: {q: np.array([d[q]["value"] for d in ds]) for q, _tv in truths}
           for name, ds in (("plain", reps), ("corrected", corr))}
    bias = {name: {q: float(e[q].mean()) - tv for q, tv in truths} for name, e in est.items()}
    hits = {name: sum(int(d[q]["ci95_robust"][0] <= tv <= d[q]["ci95_robust"][1]) for d in ds for q, tv in truths)
            for name, ds in (("plain", reps), ("corrected", corr))}
    shift = est["corrected"]["f_n_hz"] - est["plain"]["f_n_hz"]
    closer = int(np.sum(np.abs(est["corrected"]["f_n_hz"] - cs.F_N_HZ) < np.abs(est["plain"]["f_n_hz"] - cs.F_N_HZ)))
    info = (bias, hits, closer)
    # the correction moves f_n towards the truth, replicate by replicate, by far more than its spread
    assert shift.mean() > 3.0 * shift.std(ddof=1) / math.sqrt(shift.size), (shift, info)
    assert closer >= 9, info
    assert abs(bias["corrected"]["f_n_hz"]) < 0.8 * abs(bias["plain"]["f_n_hz"]), info
    assert abs(bias["corrected"]["zeta"]) < 0.5 * abs(bias["plain"]["zeta"]), info
    # and its impact-level intervals hold the truth more often (f_n and zeta together)
    assert hits["corrected"] >= hits["plain"] + 2, info


def test_impact_level_intervals_cover_when_the_model_is_right(measured_dir):
    """20 replicates of 24 impacts (from 60 measured kinematics, new white noise each; the
    truth driven by d omega / dt): the impact-level 95 % intervals of f_n and zeta hold the
    truth in >= 17 of 20 (a 95 % procedure fails this with probability 1.6 %). With the old
    truth (central differences, zeta +1.2 sd) zeta was covered 70 % of the time (14 of 20
    expected: this test fails on it)."""
    cs = _coverage_study()
    truth = cs.truth_params()
    kin, theta = cs.make_truth_bank(truth, n_kin=60)
    hits = {"f_n_hz": 0, "zeta": 0}
    for r in range(20):
        d = cs.replicate(r, kin, theta, truth, 24, 0, seed=11, bias_draws=0)
        for q, tv in (("f_n_hz", cs.F_N_HZ), ("zeta", cs.ZETA)):
            lo, hi = d[q]["ci95_robust"]
            hits[q] += int(lo <= tv <= hi)
    assert hits["f_n_hz"] >= 17 and hits["zeta"] >= 17, hits


def test_robust_cov_is_the_delete_one_impact_jackknife():
    """On a linear least-squares problem with residuals correlated within impacts the
    linearised jackknife is exact: it equals refitting without each impact."""
    from brain_motion_node.identification.fitting import robust_cov
    rng = np.random.default_rng(0)
    G, m, p = 15, 40, 3
    idx = np.repeat(np.arange(G), m)
    J = rng.normal(size=(G * m, p))
    y = J @ np.array([1.0, -2.0, 0.5]) + rng.normal(size=G)[idx] * 0.5 + rng.normal(size=G * m)
    x = np.linalg.lstsq(J, y, rcond=None)[0]
    C = robust_cov(J, J @ x - y, idx, G)
    jk = np.array([np.linalg.lstsq(J[idx != g], y[idx != g], rcond=None)[0] for g in range(G)])
    Cj = (G - 1) / G * (jk - jk.mean(0)).T @ (jk - jk.mean(0))
    np.testing.assert_allclose(C, Cj, rtol=1e-10)
    # the rows in any order (they are grouped per impact inside)
    perm = rng.permutation(G * m)
    np.testing.assert_allclose(robust_cov(J[perm], (J @ x - y)[perm], idx[perm], G), Cj, rtol=1e-10)
