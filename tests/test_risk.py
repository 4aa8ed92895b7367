"""Injury metrics (BrIC, DAMAGE, HIC15) against reference values, and the risk flag."""

import math
import sys

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from brain_motion_node.core import risk
from brain_motion_node.core.risk import (ImpactMetrics, OnlineDamage, OnlineHic15, RiskFlag, bric,
                                         bric_risk, damage_modes, damage_offline, damage_risk,
                                         damage_stiffness_matrix, hic)

G = 9.80665


# ---------------------------------------------------------------- BrIC

def test_bric_worked_values():
    # one axis at its critical velocity gives 1 (Takhounts 2013 definition)
    assert bric((0.0, 56.45, 0.0)) == pytest.approx(1.0, abs=1e-12)
    assert bric((66.25, 0.0, 0.0)) == pytest.approx(1.0, abs=1e-12)
    assert bric((0.0, 0.0, -42.87)) == pytest.approx(1.0, abs=1e-12)
    assert bric((66.25, 56.45, 42.87)) == pytest.approx(math.sqrt(3.0), abs=1e-12)
    # hand arithmetic: (20/66.25)^2 + (30/56.45)^2 + (10/42.87)^2
    expected = math.sqrt(0.0911356 + 0.2824290 + 0.0544130)
    assert bric((20.0, -30.0, 10.0)) == pytest.approx(expected, rel=1e-5)


def test_bric_risk_curve():
    # 50% points of the MPS-based Weibull curves: s * ln2^(1/2.84)
    for level, s in (("AIS1+", 0.120), ("AIS2+", 0.602), ("AIS4+", 1.204)):
        b50 = s * math.log(2.0) ** (1.0 / 2.84)
        assert bric_risk(b50, level) == pytest.approx(0.5, abs=1e-12)
    assert bric_risk(0.529, "AIS2+") == pytest.approx(0.5, abs=2e-3)
    assert bric_risk(1.058, "AIS4+") == pytest.approx(0.5, abs=2e-3)
    assert bric_risk(0.0) == 0.0
    assert bric_risk(0.3) < bric_risk(0.6) < bric_risk(1.0) < 1.0
    with pytest.raises(ValueError):
        bric_risk(0.5, "AIS3+")


# ---------------------------------------------------------------- DAMAGE

def test_damage_modes_match_reference():
    f_hz, zeta = damage_modes()
    np.testing.assert_allclose(np.round(f_hz, 1), [21.6, 24.4, 29.3])
    np.testing.assert_allclose(np.round(zeta, 2), [0.40, 0.45, 0.54])


def test_damage_stiffness_frame_conversion():
    K_sae = damage_stiffness_matrix("SAE")
    K_rep = damage_stiffness_matrix("REP103")
    assert K_sae[0, 0] == pytest.approx(32142 + 1636.3)
    assert K_sae[2, 2] == pytest.approx(16935 + 1636.3)
    # the authors' code (UVA-CAB/DAMAGE damage.py v2.0) negates the SAE z column before
    # the printed K: +kxz for SAE input, -kxz (K as printed) in REP-103
    assert K_sae[0, 2] == pytest.approx(+1636.3)
    assert K_rep[0, 2] == pytest.approx(-1636.3)
    np.testing.assert_allclose(np.diag(K_rep), np.diag(K_sae))


# Values printed by the DAMAGE authors' own code, UVA-CAB/DAMAGE damage.py version 2.0
# (April 2025, git commit 85654aa; Newmark-beta average acceleration), run on these
# inputs: 10 kHz, 0.1 s, SAE J211 axes, alpha_x = haversine 4000 rad/s^2 over 10 ms,
# alpha_z = haversine +-3000 rad/s^2 over 12 ms (docs/risk.md, section 2).
UVA_DAMAGE_V2 = {"x": 0.161967, "z": 0.227954, "x+z": 0.254228, "x-z": 0.283335}


@pytest.mark.parametrize("case", sorted(UVA_DAMAGE_V2))
def test_damage_matches_the_authors_code(case):
    fs = 10000.0
    t = np.arange(0.0, 0.1, 1.0 / fs)
    ax = _haversine(t, 4000.0, 0.010) if "x" in case else 0.0 * t
    sz = {"x": 0.0, "z": 1.0, "x+z": 1.0, "x-z": -1.0}[case]
    az = sz * _haversine(t, 3000.0, 0.012)
    a_sae = np.stack([ax, 0.0 * t, az], axis=1)
    a_rep = a_sae * np.array([1.0, -1.0, -1.0])
    d = _run_online(t, a_rep).value
    # exact FOH against their Newmark step at 10 kHz: 2e-5 on single-axis pulses
    assert d == pytest.approx(UVA_DAMAGE_V2[case], rel=2e-4)
    # and with the SAE-frame matrix on SAE input
    d_sae = _run_online(t, a_sae, OnlineDamage(K=damage_stiffness_matrix("SAE"))).value
    assert d_sae == pytest.approx(UVA_DAMAGE_V2[case], rel=2e-4)


def _haversine(t, amp, dur):
    out = np.zeros_like(t)
    m = (t >= 0.0) & (t <= dur)
    out[m] = amp * np.sin(np.pi * t[m] / dur) ** 2
    return out


def _run_online(t, alpha, dmg=None):
    dmg = OnlineDamage() if dmg is None else dmg
    dmg.reset()
    tp = t[0]
    for ti, (ax, ay, az) in zip(t, alpha):
        dmg.step(ti - tp, float(ax), float(ay), float(az))
        tp = ti
    return dmg


def test_damage_step_response_analytic():
    # y axis alone is a 1-DOF oscillator; a step U from rest peaks at
    # U/k (1 + exp(-pi zeta / sqrt(1 - zeta^2))) (classical overshoot).
    U, k = 3000.0, 23493.0
    zeta = 0.5 * risk.DAMAGE_A1_S * math.sqrt(k)
    fs = 20000.0
    t = np.arange(0.0, 0.1, 1.0 / fs)
    alpha = np.zeros((len(t), 3))
    alpha[:, 1] = U
    dmg = _run_online(t, alpha)
    peak = U / k * (1.0 + math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2)))
    # sample-time max misses the true peak by O((w dt)^2)
    assert dmg.peak_displacement_m == pytest.approx(peak, rel=2e-5)
    assert dmg.value == pytest.approx(2.9903 * peak, rel=2e-5)
    # settles to the static deflection U/k
    assert dmg.displacement_m[1] == pytest.approx(U / k, rel=1e-3)
    assert abs(dmg.displacement_m[0]) < 1e-9 * U / k and abs(dmg.displacement_m[2]) < 1e-9 * U / k


@pytest.mark.parametrize("fs", [1000.0, 10000.0])
def test_damage_online_matches_solve_ivp(fs):
    # three-axis haversine/triangular pulse, exercising the x-z coupling
    t = np.arange(0.0, 0.08, 1.0 / fs)
    alpha = np.stack([
        _haversine(t - 0.005, 2500.0, 0.012),
        _haversine(t - 0.002, -6000.0, 0.015),
        np.interp(t, [0.0, 0.004, 0.014, 0.08], [0.0, 0.0, -3000.0, 0.0]),
    ], axis=1)
    online = _run_online(t, alpha).value
    offline = damage_offline(t, alpha)
    assert 0.2 < offline < 2.0
    assert online == pytest.approx(offline, rel=1e-7)


@pytest.mark.parametrize("h", [1e-5, 5e-5, 1e-3, 1e-2])
def test_damage_closed_form_step_matches_expm(h):
    # modal closed form vs the matrix exponential of the full 6-state system
    K = damage_stiffness_matrix()
    A, B = risk._damage_state_matrices(K, risk.DAMAGE_A1_S)
    Phi, G0, G1 = risk.foh_discretize(A, B, h)
    lam, V = np.linalg.eigh(K)
    T = np.zeros((6, 6))                   # x = T [q1, q1', q2, q2', q3, q3']
    for i in range(3):
        T[:3, 2 * i] = V[:, i]
        T[3:, 2 * i + 1] = V[:, i]
    P = np.zeros((6, 6)); H0 = np.zeros((6, 3)); H1 = np.zeros((6, 3))
    for i, w in enumerate(np.sqrt(lam)):
        c = risk.sdof_foh_coefficients(w, 0.5 * risk.DAMAGE_A1_S * w, h)
        P[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[c[0], c[1]], [c[2], c[3]]]
        H0[2 * i:2 * i + 2, i] = c[4:6]
        H1[2 * i:2 * i + 2, i] = c[6:8]
    np.testing.assert_allclose(T @ P @ T.T, Phi, atol=1e-12)
    scale = np.abs(G1).max()
    np.testing.assert_allclose(T @ H0 @ V.T, G0, atol=1e-8 * scale)
    np.testing.assert_allclose(T @ H1 @ V.T, G1, atol=1e-8 * scale)


def test_damage_online_jittered_stamps():
    rng = np.random.default_rng(3)
    dt = 1e-3 * (1.0 + 0.05 * rng.standard_normal(120))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    alpha = np.stack([_haversine(t, 1000.0, 0.02), _haversine(t, 4000.0, 0.02),
                      _haversine(t, -2000.0, 0.02)], axis=1)
    dmg = OnlineDamage(cache_size=16)
    assert _run_online(t, alpha, dmg).value == pytest.approx(damage_offline(t, alpha), rel=1e-7)
    assert len(dmg._cache) <= 16


def test_damage_frame_invariance():
    # SAE axes with SAE K give the same DAMAGE as REP-103 axes with REP-103 K
    fs = 5000.0
    t = np.arange(0.0, 0.06, 1.0 / fs)
    a_sae = np.stack([_haversine(t, 2000.0, 0.01), _haversine(t, 3000.0, 0.012),
                      _haversine(t, 1500.0, 0.008)], axis=1)
    a_rep = a_sae * np.array([1.0, -1.0, -1.0])
    d_sae = _run_online(t, a_sae, OnlineDamage(K=damage_stiffness_matrix("SAE"))).value
    d_rep = _run_online(t, a_rep).value
    assert d_rep == pytest.approx(d_sae, rel=1e-12)
    # ... while the wrong K for the frame gives a different value (the test can fail)
    d_wrong = _run_online(t, a_sae).value
    assert abs(d_wrong - d_sae) > 1e-3 * d_sae


def test_damage_risk_curve():
    assert damage_risk(0.42) == pytest.approx(0.5, abs=1e-12)
    assert damage_risk(0.36, "AIS1+") == pytest.approx(0.5, abs=1e-12)
    assert damage_risk(0.62, "AIS4+") == pytest.approx(0.5, abs=1e-12)
    assert damage_risk(0.0) == 0.0
    assert damage_risk(0.2) < damage_risk(0.42) < damage_risk(0.8) < 1.0


def test_online_damage_rejects_bad_input():
    dmg = OnlineDamage()
    dmg.step(0.001, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        dmg.step(0.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        OnlineDamage(K=-damage_stiffness_matrix())          # not positive definite
    with pytest.raises(ValueError):
        OnlineDamage(a1_s=0.02)                             # over-damped modes
    K = damage_stiffness_matrix()
    K[0, 1] = 5.0
    with pytest.raises(ValueError):
        OnlineDamage(K=K)                                   # not symmetric


# ---------------------------------------------------------------- HIC

def _hic_online(t, a):
    h = OnlineHic15()
    for ti, ai in zip(t, a):
        h.update(float(ti), float(ai))
    return h


def test_hic_constant_acceleration():
    a_g = 60.0
    t = np.arange(0.0, 0.040 + 1e-12, 1e-4)
    a = np.full_like(t, a_g * G)
    expected = 0.015 * a_g ** 2.5
    assert hic(t, a) == pytest.approx(expected, rel=1e-9)
    h = _hic_online(t, a)
    assert h.value == pytest.approx(expected, rel=1e-9)
    assert h.window_s[1] - h.window_s[0] == pytest.approx(0.015, abs=1e-9)


def _half_sine_hic(A_g, T_s, max_w=0.015):
    """Independent reference: for a half-sine the best window of width w is
    centred on the peak, with integral (2 A T / pi) sin(pi w / 2T); maximise
    w^-1.5 * integral^2.5 over w numerically."""
    f = lambda w: -((2 * A_g * T_s / math.pi) * math.sin(math.pi * w / (2 * T_s))) ** 2.5 / w ** 1.5
    res = minimize_scalar(f, bounds=(1e-6, min(T_s, max_w)), method="bounded",
                          options={"xatol": 1e-12})
    grid = np.linspace(1e-5, min(T_s, max_w), 200001)
    brute = np.max(-np.vectorize(f)(grid))
    assert -res.fun == pytest.approx(brute, rel=1e-6)
    return -res.fun


@pytest.mark.parametrize("T_s", [0.006, 0.012, 0.030])
def test_hic_half_sine(T_s):
    A = 80.0
    fs = 50000.0
    t = np.arange(-0.005, T_s + 0.005, 1.0 / fs)
    a = np.where((t >= 0) & (t <= T_s), A * np.sin(np.pi * np.clip(t, 0, T_s) / T_s), 0.0) * G
    ref = _half_sine_hic(A, T_s)
    h = _hic_online(t, a)
    assert h.value == pytest.approx(ref, rel=2e-3)
    if T_s <= 0.015:
        # the optimum window of a short half-sine is narrower than the pulse
        assert h.window_s[1] - h.window_s[0] < T_s
    else:
        assert h.window_s[1] - h.window_s[0] == pytest.approx(0.015, abs=2.0 / fs)


def test_hic_online_equals_offline_on_noise():
    rng = np.random.default_rng(7)
    t = np.cumsum(np.full(300, 1e-3) + 1e-5 * rng.random(300))
    a = np.abs(rng.normal(20.0, 15.0, 300)) * G
    assert _hic_online(t, a).value == pytest.approx(hic(t, a), rel=1e-12)


# ---------------------------------------------------------------- the flag

def test_flag_latches_one_event_per_impact():
    flag = RiskFlag(theta_threshold_rad=0.02)
    trace = 0.03 * np.sin(np.linspace(0, 6 * np.pi, 300))  # crosses the threshold 6 times
    flag.begin_impact(1)
    events = [flag.update(float(x)) for x in trace]
    assert sum(events) == 1
    first = int(np.argmax(np.abs(trace) > 0.02))
    assert events[first] and flag.at_risk
    assert flag.peak_theta_rad == pytest.approx(np.max(np.abs(trace)))
    flag.end_impact()
    assert not flag.at_risk
    flag.begin_impact(2)
    assert sum(flag.update(float(x)) for x in 0.5 * trace) == 0   # 0.015 < 0.02
    assert flag.events == 1


def test_flag_hysteresis_without_impacts():
    flag = RiskFlag(theta_threshold_rad=0.02, release_ratio=0.5)
    seq = [0.0, 0.021, 0.015, 0.022, 0.011, 0.009, 0.021]
    ev = [flag.update(x) for x in seq]
    # rise at 0.021, no new event at 0.022 (still above 0.01), release at 0.009
    assert ev == [False, True, False, False, False, False, True]


def test_flag_risk_mapping():
    flag = RiskFlag(theta_threshold_rad=0.03, risk_shape=3.0)
    assert flag.risk(0.03) == pytest.approx(0.5)
    assert flag.risk(0.0) == 0.0
    assert 0.0 < flag.risk(0.01) < flag.risk(0.05) < 1.0
    with pytest.raises(ValueError):
        RiskFlag(theta_threshold_rad=float("nan"))


def _sagittal_pulse(omega_peak, alpha_peak, fs=2000.0, t_end=0.3):
    """Haversine angular velocity about +y: w = W sin^2(pi t/T), T = pi W / alpha_peak."""
    T = math.pi * omega_peak / alpha_peak
    t = np.arange(0.0, t_end, 1.0 / fs)
    m = t <= T
    w = np.where(m, omega_peak * np.sin(np.pi * t / T) ** 2, 0.0)
    al = np.where(m, alpha_peak * np.sin(2 * np.pi * t / T), 0.0)
    return t, w, al


def test_reference_labels_low_and_high_impact():
    # the flag test impacts against the peer metrics (sagittal haversine
    # velocity pulses): low 5 rad/s, 500 rad/s^2 -> both peers < 10% AIS2+;
    # high 60 rad/s, 6000 rad/s^2 -> both > 50%.  The brief's 40 rad/s,
    # 6000 rad/s^2 example is a split case: BrIC 0.71 (80%) but DAMAGE about
    # 0.405 (< 0.42, 47%), so it is not used as the "high" case.
    def peers(omega, alpha):
        t, w, al = _sagittal_pulse(omega, alpha)
        d = _run_online(t, np.stack([0 * al, al, 0 * al], axis=1)).value
        return d, bric((0.0, float(np.max(w)), 0.0))
    d, b = peers(5.0, 500.0)
    assert damage_risk(d) < 0.1 and bric_risk(b) < 0.1
    d, b = peers(60.0, 6000.0)
    assert damage_risk(d) > 0.5 and bric_risk(b) > 0.5
    d, b = peers(40.0, 6000.0)
    assert bric_risk(b) > 0.75 and 0.35 < d < 0.42


@pytest.mark.parametrize("omega, alpha, expect", [(5.0, 500.0, False), (60.0, 6000.0, True)])
def test_flag_on_model_low_and_high_impact(omega, alpha, expect):
    # the shipped model and the calibrated default threshold, end to end
    nonlinear = pytest.importorskip("brain_motion_node.model.nonlinear")
    params = pytest.importorskip("brain_motion_node.model.params")
    model = nonlinear.NonlinearBrainModel(params.load_params("default"))
    t, w, al = _sagittal_pulse(omega, alpha)
    flag = RiskFlag()
    flag.begin_impact(1)
    n_events = 0
    dt = t[1] - t[0]
    states = []
    for wi, ai in zip(w, al):
        theta, _ = model.step(dt, float(wi), float(ai), 0.0, 0.0)
        n_events += flag.update(float(theta))
        states.append(flag.at_risk)
    assert flag.at_risk is expect
    assert n_events == (1 if expect else 0)
    if expect:
        first = states.index(True)
        assert all(states[first:])       # latched till the impact ends
    flag.end_impact()
    assert not flag.at_risk


def test_online_hic_matches_brute_force_at_10_khz():
    rng = np.random.default_rng(11)
    t = np.cumsum(np.full(2000, 1e-4) * (1.0 + 0.01 * rng.random(2000)))   # ~10 kHz, 150/window
    a = np.abs(rng.normal(30.0, 20.0, 2000)) * G
    h = OnlineHic15()
    for ti, ai in zip(t, a):
        h.update(float(ti), float(ai))
    assert h.value == pytest.approx(hic(t, a), rel=1e-12)
    t1, t2 = h.window_s
    assert 0.0 < t2 - t1 <= 0.015 + 1e-9


def test_impact_metrics_matches_components():
    fs = 5000.0
    t = np.arange(0.0, 0.1, 1.0 / fs)
    alpha = np.stack([_haversine(t, 1500.0, 0.01), _haversine(t, -4000.0, 0.012),
                      _haversine(t, 800.0, 0.008)], axis=1)
    omega = np.cumsum(alpha, axis=0) / fs
    a = 9.80665 * _haversine(t, 50.0, 0.01)
    theta = 0.4 * np.sin(2 * np.pi * 15 * t) * np.exp(-20 * t)
    im = ImpactMetrics(RiskFlag(theta_threshold_rad=0.2))
    im.begin(7)
    events = [im.update(float(ti), *map(float, w), *map(float, al), float(ai), float(th))
              for ti, w, al, ai, th in zip(t, omega, alpha, a, theta)]
    s = im.end()
    assert s.impact_id == 7 and s.n_samples == len(t) and sum(events) == 1 and s.at_risk
    assert not im.flag.at_risk
    assert s.start_t_s == t[0] and s.end_t_s == t[-1]
    np.testing.assert_allclose(s.peak_omega_xyz_rad_s, np.max(np.abs(omega), axis=0), rtol=1e-12)
    assert s.peak_omega_rad_s == pytest.approx(np.max(np.linalg.norm(omega, axis=1)))
    assert s.peak_alpha_rad_s2 == pytest.approx(np.max(np.linalg.norm(alpha, axis=1)))
    assert s.peak_lin_acc_m_s2 == pytest.approx(np.max(a))
    assert s.bric == pytest.approx(bric(np.max(np.abs(omega), axis=0)))
    assert s.damage == pytest.approx(damage_offline(t, alpha), rel=1e-7)
    assert s.hic15 == pytest.approx(hic(t, a), rel=1e-12)
    assert s.peak_theta_rad == pytest.approx(np.max(np.abs(theta)))
    assert s.damage_risk == damage_risk(s.damage) and s.bric_risk == bric_risk(s.bric)


def test_default_threshold_is_the_calibration_output(measured_dir, tmp_path, capsys, monkeypatch):
    # the shipped THETA_THRESHOLD_RAD / THETA_RISK_SHAPE must be what the script gives
    import importlib.util
    from pathlib import Path

    pytest.importorskip("brain_motion_node.model.nonlinear")
    script = Path(__file__).resolve().parent.parent / "scripts" / "calibrate_risk.py"
    spec = importlib.util.spec_from_file_location("calibrate_risk", script)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "calibrate_risk", mod)   # dataclasses need it
    spec.loader.exec_module(mod)
    rc = mod.main(["--measured", str(measured_dir), "--figure", str(tmp_path / "c.png")])
    assert rc == 0
    out = capsys.readouterr().out
    vals = dict(line.split(" = ") for line in out.splitlines() if line.startswith("THETA_"))
    assert risk.THETA_THRESHOLD_RAD == pytest.approx(float(vals["THETA_THRESHOLD_RAD"]), rel=5e-4)
    assert risk.THETA_RISK_SHAPE == pytest.approx(float(vals["THETA_RISK_SHAPE"]), rel=5e-4)
    assert (tmp_path / "c.png").stat().st_size > 10000
