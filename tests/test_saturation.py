"""A gyro at or beyond its declared full scale (issue 13): values beyond it are data,
counted; a span really at full scale is reconstructed from its flanks with bounded error;
by default no full scale is assumed."""

import math

import numpy as np
import pytest

from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.core.saturation import ClipTracker, reconstruct_clip

T0 = 10**18
FS_2000_DPS = math.radians(2000.0)


def _lobe(fs, W=38.0, clip_ms=4.0, level=FS_2000_DPS):
    """Velocity haversine about y of peak W whose span above ``level`` lasts clip_ms."""
    x = math.asin(math.sqrt(level / W))
    T = clip_ms * 1e-3 / (1.0 - 2.0 * x / math.pi)
    t = np.arange(0.0, 0.1 + T + 0.3, 1.0 / fs)
    tt = t - 0.1
    w = np.where((tt >= 0) & (tt <= T), W * np.sin(np.pi * tt / T) ** 2, 0.0)
    return t, w


def _run(t, wy, full_scale=0.0):
    cfg = PipelineConfig()
    cfg.estimator.gyro_full_scale_rad_s = full_scale
    p = Pipeline(cfg)
    for ti, wi in zip(t, wy):
        p.process(T0 + int(round(ti * 1e9)), "imu", (0.0, float(wi), 0.0), (0.0, 0.0, 9.80665))
    p.finish()
    (imp,) = p.impacts
    return p, imp


@pytest.mark.parametrize("fs", [1000.0, 2000.0, 4000.0])
def test_4ms_clip_of_a_38_rad_s_peak_gives_bric_within_15_percent(fs):
    t, w = _lobe(fs)
    _p, ref = _run(t, w)                                   # the unclipped truth
    p, imp = _run(t, np.minimum(w, FS_2000_DPS), FS_2000_DPS)  # a 2000 deg/s gyro clipping
    err = imp.bric / ref.bric - 1.0
    print(f"{fs:.0f} Hz: BrIC {imp.bric:.4f} vs unclipped {ref.bric:.4f} ({100 * err:+.1f} %)")
    assert abs(err) < 0.15       # the target; measured -2.7 ... -5.0 %
    assert abs(err) < 0.06       # what it does here (docs/estimation.md)
    (span,) = imp.clipped_spans
    assert span["channel"] == "y" and span["samples"] == imp.gyro_clipped_samples > 0
    peak, sigma = imp.reconstructed_peak_omega_xyz_rad_s[1], imp.reconstructed_peak_sigma_xyz_rad_s[1]
    assert span["lower_rad_s"] <= peak <= span["upper_rad_s"]
    assert span["lower_rad_s"] <= 38.0 <= span["upper_rad_s"]   # the bounds hold the truth
    assert abs(peak - 38.0) <= 2.0 * sigma                     # and the sigma covers the error
    assert p.counters()["estimator"]["saturated_gyro"] == span["samples"]
    # DAMAGE (on the causal alpha, which saw the clipped span as data) stays bounded too
    assert abs(imp.damage / ref.damage - 1.0) < 0.1


def test_beyond_full_scale_is_data_not_a_clip():
    # a 4000 deg/s part reading 38 rad/s, declared as 2000 deg/s: the values cannot come from
    # a 2000 deg/s sensor, so they are data (counted), not a clip to extrapolate
    t, w = _lobe(2000.0)
    p, imp = _run(t, w, FS_2000_DPS)
    _q, ref = _run(t, w)  # full scale not declared
    assert p.counters()["estimator"]["above_full_scale"] > 0
    assert imp.bric == ref.bric and imp.damage == ref.damage
    assert imp.peak_theta_rad == ref.peak_theta_rad


def test_default_full_scale_invents_nothing():
    t, w = _lobe(2000.0, W=60.0)
    p, imp = _run(t, w)
    c = p.counters()["estimator"]
    assert c["saturated_gyro"] == c["above_full_scale"] == 0
    # nothing clipped, nothing reconstructed: BrIC is that of the data (the causal filter
    # overshoots a 9 ms pulse by a few per cent; docs/estimation.md)
    assert imp.clipped_spans == [] and imp.reconstructed_peak_omega_xyz_rad_s == [0.0] * 3
    assert 0.99 * 60.0 / 56.45 < imp.bric < 1.1 * 60.0 / 56.45


def test_reconstruct_clip_exact_on_a_parabola():
    # v = 40 - 2e5 tau^2 (rad/s, s), clipped at 38: edges at tau = -+3.16 ms
    level = 38.0
    tau = np.arange(-0.008, 0.008 + 1e-12, 2.5e-4)
    v = 40.0 - 2.0e5 * tau * tau
    inside = v >= level
    i0, i1 = np.flatnonzero(inside)[[0, -1]]
    pre, post = slice(i0 - 8, i0), slice(i1 + 1, i1 + 9)
    rc = reconstruct_clip(tau[pre], v[pre], tau[post], v[post], tau[i0], tau[i1], level)
    assert rc.method == "flank_fit"
    assert rc.peak_rad_s == pytest.approx(40.0, rel=1e-9)   # exact for a parabola
    assert rc.lower_rad_s == level and rc.upper_rad_s > 40.0
    # the same lobe upside down (negative rates) and through the tracker
    tr = ClipTracker()
    for ti, vi, c in zip(tau, -v, inside):
        tr.push(float(ti), 0.0, 0.0, float(vi), (False, False, bool(c)) if c else None)
    tr.finish()
    (rc2,) = tr.done
    assert rc2.channel == 2 and rc2.peak_rad_s == pytest.approx(40.0, rel=1e-9)


def test_reconstruct_clip_is_bounded_without_a_lobe():
    # flanks that do not describe a concave lobe: never extrapolated, the middle of the bounds
    rc = reconstruct_clip([0.0, 0.001, 0.002], [30.0, 32.0, 34.0], [0.006, 0.007, 0.008],
                          [34.5, 36.0, 37.5], 0.003, 0.005, 34.9)
    assert rc.lower_rad_s <= rc.peak_rad_s <= rc.upper_rad_s
    assert rc.upper_rad_s < 34.9 + 2000.0 * 0.006  # the triangle of the flank slopes
