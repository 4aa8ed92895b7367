"""Unit checks of the identification building blocks against analytic cases."""

import math

import numpy as np
import pytest

from brain_motion_node.core import kernels
from brain_motion_node.core.estimation import EstimatorConfig, smooth_offline
from brain_motion_node.identification.brain_layer import (BrainData, _nonlinear, predict_brain,
                                                          shift)
from brain_motion_node.identification.dataset import (DatasetError, detect_layer, load_impacts,
                                                      split_impacts, Impact)
from brain_motion_node.identification.fitting import Problem, fit_model
from brain_motion_node.identification.kinematics import rts_smooth_uniform
from brain_motion_node.identification.lti import filter_section
from brain_motion_node.identification.residual import ljung_box
from brain_motion_node.identification.sensing_layer import (SensingData, _rodrigues,
                                                            predict_sensing)
from brain_motion_node.model import LinearBrainModel, NonlinearBrainModel, load_params
from brain_motion_node.io import cdr
from brain_motion_node.io.bags import BagWriter, IMU_TOPIC, IMU_TYPE, REFERENCE_TOPIC


def test_filter_section_matches_analytic_ramp_response():
    # y'' + a1 y' + a0 y = t from rest: y = t/a0 - a1/a0^2 + e^{-s t}(A cos wd t + B sin wd t)
    a0, a1, h = (2 * math.pi * 15) ** 2, 2 * 0.25 * 2 * math.pi * 15, 1e-3
    t = np.arange(300) * h
    y = filter_section(t, a0, a1, h)
    s, wd = a1 / 2, math.sqrt(a0 - a1 * a1 / 4)
    A = a1 / a0 ** 2
    B = (s * A - 1 / a0) / wd
    exact = t / a0 - a1 / a0 ** 2 + np.exp(-s * t) * (A * np.cos(wd * t) + B * np.sin(wd * t))
    assert np.max(np.abs(y - exact)) < 1e-9 * np.max(np.abs(exact)) + 1e-15


def test_filter_section_matches_product_linear_model():
    p = load_params("subject1")
    h, n = 1e-3, 250
    t = np.arange(n) * h
    u = 900 * np.sin(2 * np.pi * 12 * t) * np.exp(-t / 0.04) * (t > 0)
    m = LinearBrainModel(p)
    m.reset()
    m.prime(0.0, u[0], 0.0, 0.0)
    th = [0.0] + [m.step(h, 0.0, u[i], 0.0, 0.0)[0] for i in range(1, n)]
    y = filter_section(u * p.b_theta / p.I_cor, p.k / p.I_cor, p.c / p.I_cor, h)
    assert np.max(np.abs(np.array(th) - y)) < 1e-9


def test_shift_is_exact_on_linear_signals():
    y = np.arange(20.0)[None]
    out = shift(y, 2.5e-3, 1e-3)[0]
    assert np.allclose(out[5:], y[0, 5:] - 2.5)
    assert np.all(out[:2] == 0.0)  # at rest before the record
    out = shift(y, -3e-3, 1e-3)[0]
    assert np.allclose(out[:17], y[0, :17] + 3.0) and out[-1] == y[0, -1]


def test_nonlinear_stepper_against_fine_ode_solution():
    from scipy.integrate import solve_ivp
    h, n = 1e-3, 250
    t = np.arange(n) * h
    u = np.where(t < 0.02, np.sin(np.pi * t / 0.02) ** 2, 0.0) * 900.0
    a0, a1, g3, g2 = (2 * math.pi * 15) ** 2, 2 * 0.25 * 2 * math.pi * 15, 3e5, 20.0
    y = _nonlinear(u[None], a0, a1, h, g3, g2)[0]
    f = lambda s, x: [x[1], np.interp(s, t, u) - a1 * x[1] - a0 * x[0] - g3 * x[0] ** 3 - g2 * abs(x[1]) * x[1]]
    sol = solve_ivp(f, [0, t[-1]], [0, 0], t_eval=t, rtol=1e-10, atol=1e-13, max_step=h / 4)
    lin = filter_section(u, a0, a1, h)
    err = np.max(np.abs(y - sol.y[0]))
    assert err < 2e-3 * np.max(np.abs(y))
    assert np.max(np.abs(lin - y)) > 50 * err  # the nonlinear terms matter in this case


def _pulse_brain_data(scale=1.0, n=220, dt=1e-3, M=2, g=9.81):
    t = np.arange(n) * dt
    a = np.zeros((M, n))
    for j in range(M):
        a[j] = scale * (1 + j) * 1500 * np.where((t > 0.02) & (t < 0.035), np.sin(np.pi * (t - 0.02) / 0.015) ** 2, 0)
    w = np.cumsum(a, axis=1) * dt
    fx = np.zeros((M, n)) + 0.0
    fz = np.zeros((M, n)) + g
    return BrainData(dt, [f"i{j}" for j in range(M)], np.full(M, n), w, a, fx - fx[:, :1], fz - fz[:, :1],
                     fx, fz, np.zeros((M, n)))


def test_predict_brain_nonlinear_matches_product_model_and_linear_limit():
    p = load_params("subject1")
    d = _pulse_brain_data()
    nl = predict_brain(d, p, [{}], "nonlinear")[0]
    # the product's nonlinear model, started at its equilibrium under gravity
    from brain_motion_node.identification.brain_layer import _equilibrium
    th_eq = _equilibrium(p, 0.0, 9.81)
    for j in range(2):
        m = NonlinearBrainModel(p)
        m.reset(th_eq, 0.0)
        m.prime(0.0, 0.0, 0.0, 9.81)
        ref = np.array([m.step(d.dt_s, d.w[j, i], d.a[j, i], 0.0, 9.81)[0] - th_eq for i in range(d.a.shape[1])])
        assert np.max(np.abs(nl[j] - ref)) < 0.01 * np.max(np.abs(ref))
    # small signals without gravity (whose stiffness the linearisation leaves out)
    small = _pulse_brain_data(scale=1e-3, g=0.0)
    nl_s = predict_brain(small, p, [{}], "nonlinear")[0]
    li_s = predict_brain(small, p, [{}], "linear")[0]
    assert np.max(np.abs(nl_s - li_s)) < 2e-3 * np.max(np.abs(li_s))


def test_rts_smoother_matches_filterpy_reference():
    rng = np.random.default_rng(3)
    n, dt = 300, 1e-3
    t = np.arange(n) * dt
    w = np.sin(2 * np.pi * 8 * t)[:, None] * np.array([1.0, 3.0, 0.5]) + rng.normal(0, 0.1, (n, 3))
    c = EstimatorConfig()
    o, a = smooth_offline(t, w, c)
    for ax in range(3):
        o2, a2 = rts_smooth_uniform(w[:, ax], dt, c.smoother_jerk_psd_rad2_s5, c.gyro_noise_rad_s ** 2,
                                    c.initial_alpha_std_rad_s2 ** 2)
        assert np.max(np.abs(o2 - o[:, ax])) < 1e-8
        assert np.max(np.abs(a2 - a[:, ax])) < 1e-6 * np.max(np.abs(a[:, ax]))


def test_rodrigues_is_a_rotation_and_small_angle_limit():
    R = _rodrigues(np.array([0.1, -0.2, 0.3]))
    assert np.allclose(R @ R.T, np.eye(3)) and abs(np.linalg.det(R) - 1) < 1e-12
    phi = np.array([1e-5, 2e-5, -1e-5])
    assert np.allclose(_rodrigues(phi) @ np.array([1.0, 0, 0]), [1, phi[2], -phi[1]], atol=1e-9)


def _sensing_data(est, ref, dt=1e-3):
    M, N, _ = est.shape
    return SensingData(dt, [f"i{j}" for j in range(M)], np.full(M, N), est, ref)


def test_mount_inverse_undoes_the_mount():
    from brain_motion_node.identification.truth_sim import _mount
    dt, n = 1e-3, 400
    t = np.arange(n) * dt
    x = np.where((t > 0.05) & (t < 0.07), np.sin(np.pi * (t - 0.05) / 0.02) ** 2, 0.0)[:, None] * np.array([10.0, 5, 2])
    xd = np.gradient(x, dt, axis=0)
    y = _mount(x, xd, 70.0, 0.25, dt)
    est = np.zeros((1, n, 12))
    est[0, :, 0:3] = y
    est[0, :, 3:6] = np.gradient(y, dt, axis=0)
    ref = np.zeros((1, n, 6))
    ref[0, :, :3] = x
    data = _sensing_data(est, ref)
    pred = predict_sensing(data, [{"fm_hz": 70.0, "zeta_m": 0.25}, {}])
    err_inv = np.max(np.abs(pred[0, 0, :, :3] - x))
    err_none = np.max(np.abs(pred[1, 0, :, :3] - x))
    assert err_none > 0.1 * np.max(np.abs(x))  # the mount distorts clearly
    assert err_inv < 0.15 * err_none


def test_fit_recovers_offsets_with_covering_ci():
    rng = np.random.default_rng(5)
    M, N = 6, 150
    est = rng.normal(0, 1.0, (M, N, 12))
    truth = np.array([0.2, -0.1, 0.05, 1.0, -2.0, 0.5])
    # the candidate zeroes each impact's IMU channels over the first 20 ms, then adds b
    six = np.concatenate([est[..., 0:3], est[..., 6:9]], axis=-1)
    est[:, :, 6:9] += rng.normal(0, 5.0, (M, 1, 3))  # a different static offset per impact
    ref = six - six[:, :20].mean(axis=1, keepdims=True) + truth + rng.normal(0, 0.05, (M, N, 6))
    prob = Problem("sensing", [_sensing_data(est, ref)])
    names = ("bwx", "bwy", "bwz", "bfx", "bfy", "bfz")
    r = fit_model(prob, [(n, -10, 10) for n in names], {}, [{}])
    for n, v in zip(names, truth):
        lo, hi = r.ci95[n]
        assert lo < v < hi
        assert abs(r.params[n] - v) < 0.01


def test_ljung_box_passes_white_noise_and_fails_ar1():
    rng = np.random.default_rng(11)
    white = [rng.normal(size=400) for _ in range(10)]
    assert ljung_box(white, q=1)["p_value"] > 0.01
    ar = []
    for _ in range(10):
        e = rng.normal(size=400)
        x = np.zeros(400)
        for i in range(1, 400):
            x[i] = 0.5 * x[i - 1] + e[i]
        ar.append(x)
    assert ljung_box(ar, q=1)["p_value"] < 1e-6


def _write_bag(path, bursts, with_ref=True):
    with BagWriter(path) as w:
        for start_ns, n in bursts:
            for i in range(n):
                st = start_ns + i * 1_000_000
                w.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mg", (0.0, 1.0 * i, 0.0), (0.0, 0.0, 9.8)))
                if with_ref:
                    w.write(REFERENCE_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "head", (0.0, 1.0 * i, 0.0), (0, 0, 0)))


def test_dataset_segments_on_the_contract_gap(tmp_path):
    p = tmp_path / "b.mcap"
    t0 = 1_700_000_000_000_000_000
    _write_bag(p, [(t0, 50), (t0 + 50_000_000 + 400_000_000, 30), (t0 + 2_000_000_000, 40)])
    imps = load_impacts(p)
    # 0.4 s gap joins, >= 0.5 s splits
    assert [i.n for i in imps] == [480, 40]  # first two bursts joined on one grid (0 .. 479 ms)
    assert detect_layer(imps) == "sensing"
    assert np.allclose(imps[1].gyro[:, 1], np.arange(40))
    with pytest.raises(DatasetError):
        detect_layer(imps, "brain")


def test_dataset_without_reference_is_an_error(tmp_path):
    p = tmp_path / "b.mcap"
    _write_bag(p, [(1_700_000_000_000_000_000, 50)], with_ref=False)
    with pytest.raises(DatasetError, match="nothing to compare"):
        detect_layer(load_impacts(p))


def test_split_is_by_impact_deterministic_and_disjoint():
    imps = [Impact(f"bag{i}#0", np.zeros(3), 0, 1e-3, np.zeros((3, 3)), np.zeros((3, 3))) for i in range(30)]
    tr, te = split_impacts(imps)
    tr2, te2 = split_impacts(list(reversed(imps)))
    assert {i.name for i in te} == {i.name for i in te2}
    assert len(te) == 10 and not ({i.name for i in tr} & {i.name for i in te})
    with pytest.raises(DatasetError):
        split_impacts(imps[:1])


def test_per_channel_forms_match_shared_forms_and_the_butterworth_magnitude():
    # the per-channel forms of scripts/per_channel_probe.py (not candidates: docs/results.md)
    from brain_motion_node.identification.sensing_layer import BAND_KEYS, GAIN_KEYS
    rng = np.random.default_rng(3)
    dt, n = 1e-3, 2000
    est = rng.normal(0, 1.0, (2, n, 12))
    data = _sensing_data(est, np.zeros((2, n, 6)))
    shared = {"fcw0_hz": 55.0, "fcf0_hz": 38.0, "gain_w": -0.05, "gain_f": -0.25}
    per = {**{k: (55.0 if c < 3 else 38.0) for c, k in enumerate(BAND_KEYS)},
           **{k: (-0.05 if c < 3 else -0.25) for c, k in enumerate(GAIN_KEYS)}}
    a, b = predict_sensing(data, [shared, per])
    assert np.allclose(a, b, rtol=1e-12, atol=1e-12)
    # forward-backward 2nd-order Butterworth: |H(fc)| = 1/sqrt(2) squared = 1/2 at each
    # channel's own corner (a sinusoid at the corner, amplitude read in the middle)
    fcs = (20.0, 35.0, 50.0, 70.0, 90.0, 120.0)
    t = np.arange(n) * dt
    est = np.zeros((1, n, 12))
    for c, fc in enumerate(fcs):
        est[0, :, (0, 1, 2, 6, 7, 8)[c]] = np.sin(2 * np.pi * fc * t)
    out = predict_sensing(_sensing_data(est, np.zeros((1, n, 6))), [dict(zip(BAND_KEYS, fcs))])[0, 0]
    mid = slice(n // 4, 3 * n // 4)
    for c in range(6):
        assert abs(np.max(np.abs(out[mid, c])) - 0.5) < 0.01, (c, np.max(np.abs(out[mid, c])))


def test_pair_impacts_imports_once_and_reads_the_pairs_by_name(measured_dir, tmp_path):
    """The real-pair scripts' reader: a missing set is FileNotFoundError (their one-line
    error); the set is imported once into OUT/mouthguard_bags and read back sorted."""
    from pathlib import Path
    from brain_motion_node.identification.dataset import pair_impacts
    with pytest.raises(FileNotFoundError):
        pair_impacts(tmp_path / "none.npz", tmp_path)
    npz = Path(measured_dir) / "mouthguard_pairs.npz"
    if not npz.is_file():
        pytest.skip("mouthguard_pairs.npz not in the measured-data folder")
    imps = pair_impacts(npz, tmp_path)
    names = [i.name for i in imps]
    assert len(imps) == 100 and names == sorted(names)
    stamp = (tmp_path / "mouthguard_bags").stat().st_mtime_ns
    assert [i.name for i in pair_impacts(npz, tmp_path)] == names
    assert (tmp_path / "mouthguard_bags").stat().st_mtime_ns == stamp  # not imported again


def test_tauf_shifts_only_the_accelerometer_channels():
    """``tauf_s`` of the sensing forward model: an accelerometer late by k samples is the
    prediction of an estimate whose f and df channels are k samples later (0 before), the
    rate channels untouched."""
    from brain_motion_node.identification.sensing_layer import SensingData, predict_one
    rng = np.random.default_rng(5)
    M, N, dt, k = 2, 60, 1e-3, 3
    est = rng.normal(size=(M, N, 12))
    ref = np.zeros((M, N, 6))
    data = SensingData(dt, ["a", "b"], np.array([N, N]), est, ref)
    late = est.copy()
    late[:, k:, 6:12] = est[:, :-k, 6:12]
    late[:, :k, 6:12] = 0.0
    want = predict_one(SensingData(dt, ["a", "b"], np.array([N, N]), late, ref), {})
    got = predict_one(data, {"tauf_s": k * dt})
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_array_equal(got[..., :3], predict_one(data, {})[..., :3])


@pytest.mark.skipif(not kernels.COMPILED, reason=f"kernels: {kernels.describe()}")
def test_the_compiled_brain_layer_gives_the_numpy_loops_numbers(monkeypatch):
    """predict_brain's nonlinear model in one compiled call (kernels.brain_pec_run) against
    the numpy loop over steps it replaces: the same operations per element; with the
    cubic and quadratic moments, several parameter sets, gravity and impacts of
    different lengths (padded)."""
    p = load_params("subject1")
    d = _pulse_brain_data(M=3, n=260)
    d.n[:] = (260, 200, 130)
    sets = [{}, {"k": 1.3 * p.k, "c": 0.7 * p.c, "d_x": p.d_x + 0.002},
            {"k3": 40.0, "c2": 0.02, "d_z": p.d_z - 0.003}]
    from brain_motion_node.identification import brain_layer
    got = predict_brain(d, p, sets)
    monkeypatch.setattr(brain_layer.kernels, "COMPILED", False)
    want = predict_brain(d, p, sets)
    assert np.max(np.abs(want)) > 0.05 and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("shape, fc_hz, dt", [((5, 200, 3), 100.0, 1e-3), ((3, 10, 1), 300.0, 1e-4),
                                              ((2, 400), 1000.0, 1e-3)])
def test_zero_phase_lowpass_is_scipys_filtfilt_bit_for_bit(shape, fc_hz, dt):
    from scipy import signal

    from brain_motion_node.identification.terms import butter2, zero_phase_lowpass2
    x = np.random.default_rng(len(shape)).standard_normal(shape + (2,))[..., 0]  # a strided view
    want = signal.filtfilt(*butter2(fc_hz, dt), x, axis=1, padtype="constant")
    assert np.array_equal(zero_phase_lowpass2(x, fc_hz, dt), want)


@pytest.mark.parametrize("layer", ["brain", "sensing"])
def test_residual_batch_is_the_scaled_error_at_the_measured_samples(layer):
    """Problem.residual_batch gathers the measured elements before the arithmetic: the
    same values as the whole padded arrays' (pred - meas) / scale masked after."""
    rng = np.random.default_rng(7)
    if layer == "brain":
        d = _pulse_brain_data(M=3)
        d.meas[:] = rng.normal(0.0, 0.01, d.meas.shape)
        d.meas[1, 150:] = np.nan
        d.meas[2, ::7] = np.nan
        prob = Problem("brain", [d], load_params("subject1"))
        sets = [{}, {"k3": 10.0}]
        meas, scale = d.meas, prob.scale[0]
    else:
        est = rng.normal(0, 1.0, (3, 300, 12))
        ref = rng.normal(0, 2.0, (3, 300, 6))
        ref[0, 250:] = np.nan
        ref[1, 100:120, 4] = np.nan
        d = _sensing_data(est, ref)
        prob = Problem("sensing", [d])
        sets = [{}, {"gain_w": 0.01, "gain_f": -0.02}, {"tau_s": 3e-4}]
        meas, scale = d.ref, prob.scale
    pred = prob.predict(sets)[0]
    want = ((pred - meas[None]) / scale)[:, np.isfinite(meas)]
    got = prob.residual_batch(sets)
    assert got.shape == (len(sets), int(np.isfinite(meas).sum())) and np.array_equal(got, want)
