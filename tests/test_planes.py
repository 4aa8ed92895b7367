"""The brain model in three planes (issue 13): coronal and axial impacts are flagged when
strong enough, a sagittal impact gives today's numbers, the per-plane parameters follow
their stated derivation (docs/model.md, section 10)."""

import math
from pathlib import Path

import numpy as np
import pytest

from brain_motion_node.model import NonlinearBrainModel, load_params
from brain_motion_node.model.planes import (PLANES, critical_theta_rad, plane_frequency_ratios,
                                            plane_params, plane_weights)
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.core.risk import THETA_THRESHOLD_RAD, RiskFlag

REPO = Path(__file__).resolve().parent.parent
T0 = 10**18
FS = 2000.0


def _impact_stream(axis, W, A, fs=FS, quiet_s=0.1, tail_s=0.35):
    """A velocity haversine of peak W [rad/s] (peak alpha A) about one head axis, after a
    quiet baseline, with gravity along +z (sensor = head frame)."""
    T = math.pi * W / A
    t = np.arange(0.0, quiet_s + T + tail_s, 1.0 / fs)
    tt = t - quiet_s
    on = (tt >= 0.0) & (tt <= T)
    w = np.where(on, W * np.sin(np.pi * tt / T) ** 2, 0.0)
    out = []
    for k in range(len(t)):
        g = [0.0, 0.0, 0.0]
        g[axis] = float(w[k])
        out.append((T0 + int(round(t[k] * 1e9)), tuple(g), (0.0, 0.0, 9.80665)))
    return out


def _run(stream, config=None):
    p = Pipeline(config or PipelineConfig())
    states = []
    for stamp, g, a in stream:
        s, _r = p.process(stamp, "imu", g, a)
        states.extend(s)
    p.finish()
    return p, states


@pytest.mark.parametrize("axis,plane,strong,weak", [(0, "coronal", 70.0, 20.0),
                                                     (2, "axial", 50.0, 15.0)])
def test_pure_coronal_and_axial_impacts_flagged_when_strong(axis, plane, strong, weak):
    p, states = _run(_impact_stream(axis, strong, 100.0 * strong))
    (imp,) = p.impacts
    assert imp.at_risk and imp.dominant_plane == plane
    key = "peak_theta_coronal_rad" if plane == "coronal" else "peak_theta_axial_rad"
    assert getattr(imp, key) > 0.2
    assert imp.peak_theta_rad < 0.01   # nothing sagittal in it (a static 1 g offset only)
    assert imp.peak_theta_combined_rad > THETA_THRESHOLD_RAD
    # the sagittal-only flag of before would have missed it
    assert not RiskFlag(plane_weights=(1.0, 0.0, 0.0)).update(imp.peak_theta_rad)
    # the published per-plane state carries it
    th = np.array([s.theta_coronal if plane == "coronal" else s.theta_axial for s in states])
    assert np.max(np.abs(th)) == pytest.approx(getattr(imp, key))
    var = np.array([s.theta_variance_coronal if plane == "coronal" else s.theta_variance_axial
                    for s in states])
    assert np.all(var[1:] > 0.0) and np.all(np.isfinite(var))  # the first sample only primes
    # and a weak one is not flagged
    p, _ = _run(_impact_stream(axis, weak, 100.0 * weak))
    (imp,) = p.impacts
    assert not imp.at_risk and imp.risk < 0.2


def test_sagittal_impact_unchanged_against_main():
    # bags/demo.mcap through the pipeline: the sagittal theta of each impact as main
    # (0812608, before the three planes) gave it, to the last bit
    from brain_motion_node.io import bags, fastread
    from brain_motion_node.evaluation import evaluate as ev

    bag = REPO / "bags" / "demo.mcap"
    cols = fastread.read_imu(bag, bags.ReadReport(str(bag)))
    p, states, _lt, _r = ev.run_columns(cols, PipelineConfig())
    main_peaks = [0.03360650397637087, 0.10462757226354352, 0.38222961360495017]
    main_bric = [0.08756606839680353, 0.2687212073701042, 0.5231379542471368]
    assert [s.peak_theta_rad for s in p.impacts] == main_peaks
    assert [s.bric for s in p.impacts] == main_bric
    # a pure sagittal pulse: the sagittal state is the seed model on the filtered inputs,
    # and the combined rotation is the sagittal peak (the criterion of before)
    p, states = _run(_impact_stream(1, 60.0, 6000.0))
    (imp,) = p.impacts
    # (the coronal model sees the static 1 g along z as in-plane force: a mrad offset)
    assert imp.peak_theta_combined_rad == pytest.approx(imp.peak_theta_rad, rel=1e-4)
    assert imp.dominant_plane == "sagittal" and imp.at_risk
    assert max(abs(s.theta_coronal) for s in states) < 0.01
    assert max(abs(s.theta_axial) for s in states) < 1e-9


def test_plane_parameters_follow_their_derivation():
    sag = load_params("default")
    pp = plane_params(sag)
    assert pp["sagittal"] == sag
    r = plane_frequency_ratios()
    # DAMAGE modes 29.33 (x), 24.39 (y), 21.59 (z) Hz (docs/risk.md)
    assert r["coronal"] == pytest.approx(29.33 / 24.39, rel=2e-3)
    assert r["axial"] == pytest.approx(21.59 / 24.39, rel=2e-3)
    for plane in ("coronal", "axial"):
        q = pp[plane]
        assert q.omega_n == pytest.approx(sag.omega_n * r[plane], rel=1e-12)
        assert q.zeta == pytest.approx(sag.zeta * r[plane], rel=1e-12)   # C = a1 K
        assert (q.m, q.alpha, q.beta) == (sag.m, sag.alpha, sag.beta)
    # ellipsoid 82.5 / 70 / 62.5 mm: I_x / I_y = (b^2 + c^2) / (a^2 + c^2)
    a, b, c = 0.0825, 0.070, 0.0625
    assert pp["coronal"].I / sag.I == pytest.approx((b * b + c * c) / (a * a + c * c))
    assert pp["axial"].I / sag.I == pytest.approx((a * a + b * b) / (a * a + c * c))
    # the CoR offset (d_x, 0, d_z) seen in each plane
    assert (pp["coronal"].d_x, pp["coronal"].d_z) == (sag.d_z, 0.0)
    assert (pp["axial"].d_x, pp["axial"].d_z) == (0.0, sag.d_x)
    # weights: the sagittal equivalent of each plane's critical rotation
    w = plane_weights(sag)
    crit = critical_theta_rad(sag)
    assert w[0] == 1.0
    for i in range(3):
        assert w[i] * crit[i] == pytest.approx(crit[0], rel=1e-12)


def test_coronal_model_is_the_seed_model_in_permuted_axes():
    # the coronal state is NonlinearBrainModel(coronal params) driven by omega_x, alpha_x
    # and the specific force (f_z, f_y): check against a direct run on the filter's outputs
    stream = _impact_stream(0, 30.0, 3000.0)
    p = Pipeline(PipelineConfig())
    m = NonlinearBrainModel(p.plane_params["coronal"])
    first = True
    prev_ns = None
    for stamp, g, a in stream:
        (s,), _ = p.process(stamp, "imu", g, a)
        est = p.estimator
        ox, ax = est.filter._x[0], est.filter._x[3]
        if first:
            m.prime(ox, ax, a[2], a[1])
            first = False
        else:
            th, _ = m.step((stamp - prev_ns) * 1e-9, ox, ax, a[2], a[1])
            assert s.theta_coronal == th
        prev_ns = stamp


def test_planes_in_order():
    assert PLANES == ("sagittal", "coronal", "axial")
