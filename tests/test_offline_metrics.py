"""Offline metrics on the filter classes of their definitions (issue 13): HIC15 from CFC
1000 acceleration (lower classes only when the sample rate forces it, named), BrIC and
DAMAGE from CFC 60 angular velocity; evaluate's summary.json says which class it used."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from brain_motion_node.evaluation import evaluate as ev
from brain_motion_node.core.offline_metrics import FILTER_CLASSES, offline_impact_metrics
from brain_motion_node.core.risk import G0_M_S2, bric, hic
from brain_motion_node.core.signal import cfc_filter

REPO = Path(__file__).resolve().parent.parent


def _record(fs, ripple_hz=0.0):
    t = np.arange(0.0, 0.15, 1.0 / fs)
    T = 0.03
    on = (t >= 0.02) & (t <= 0.02 + T)
    wy = np.where(on, 30.0 * np.sin(np.pi * (t - 0.02) / T) ** 2, 0.0)
    if ripple_hz:
        wy = wy + 3.0 * np.sin(2 * np.pi * ripple_hz * t)
    w = np.stack([0.0 * t, wy, 0.0 * t], axis=1)
    # a 6 ms half-sine of 80 g along x
    Ta = 0.006
    ona = (t >= 0.03) & (t <= 0.03 + Ta)
    ax = np.where(ona, 80.0 * G0_M_S2 * np.sin(np.pi * (t - 0.03) / Ta), 0.0)
    a = np.stack([ax, 0.0 * t, 0.0 * t], axis=1)
    return t, w, a


def test_hic_on_cfc1000_and_the_class_named():
    t, w, a = _record(20000.0)
    m = offline_impact_metrics(t, w, a)
    assert m["offline_filter_classes"] == {k: v for k, v in FILTER_CLASSES.items()}
    want = hic(t, np.abs(cfc_filter(a[:, 0], 20000.0, 1000.0)), 0.015)
    assert m["offline_hic15"] == pytest.approx(want, rel=1e-9)
    # CFC 1000 barely touches a 6 ms pulse: within 1 % of the unfiltered HIC
    assert m["offline_hic15"] == pytest.approx(hic(t, np.abs(a[:, 0]), 0.015), rel=0.01)
    # 2 kHz cannot carry CFC 1000 (needs > 4.16 kHz) nor CFC 600: CFC 180, and it says so
    t2, w2, a2 = _record(2000.0)
    m2 = offline_impact_metrics(t2, w2, a2)
    assert m2["offline_filter_classes"]["hic15"] == "CFC 180 linear acceleration"
    assert m2["offline_filter_classes"]["bric"] == "CFC 60 angular velocity"


def test_bric_on_cfc60_removes_what_cfc60_removes():
    # a 400 Hz ripple of 3 rad/s on a 30 rad/s lobe: CFC 60 (-3 dB near 100 Hz) removes it
    t, w, a = _record(20000.0, ripple_hz=400.0)
    m = offline_impact_metrics(t, w, a)
    clean = offline_impact_metrics(*_record(20000.0))
    assert m["offline_bric"] == pytest.approx(clean["offline_bric"], rel=2e-3)
    assert bric(np.max(np.abs(w), axis=0)) > 1.08 * clean["offline_bric"]  # unfiltered sees it
    assert clean["offline_bric"] == pytest.approx(30.0 / 56.45, rel=0.01)
    assert 0.0 < m["offline_damage"] < 1.0


def test_jittered_stamps_are_resampled():
    t, w, a = _record(10000.0)
    rng = np.random.default_rng(1)
    tj = t + rng.uniform(-2e-5, 2e-5, len(t))
    tj.sort()
    m = offline_impact_metrics(tj, w, a)
    ref = offline_impact_metrics(t, w, a)
    assert m["offline_bric"] == pytest.approx(ref["offline_bric"], rel=0.01)
    assert m["offline_hic15"] == pytest.approx(ref["offline_hic15"], rel=0.05)


def test_evaluate_summary_says_which_class(tmp_path):
    bag = REPO / "bags" / "sim_pmhs_pulse.mcap"
    if not bag.exists():
        pytest.skip("bundled bag missing")
    ev.evaluate(str(bag), str(tmp_path), report=False)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["metric_filter_classes"]["offline"] == FILTER_CLASSES
    (imp,) = s["impacts"]
    assert imp["offline_filter_classes"]["bric"] == "CFC 60 angular velocity"
    assert imp["offline_filter_classes"]["hic15"].startswith("CFC ")
    # the online (causal) values stay, and are close to the offline ones (docs/risk.md s. 7)
    for k in ("bric", "damage", "hic15"):
        assert math.isfinite(imp[f"offline_{k}"])
        assert imp[f"offline_{k}"] == pytest.approx(imp[k], rel=0.05)


def test_median_1d_is_numpys_median():
    import warnings
    from brain_motion_node.core.offline_metrics import median_1d
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 5, 16, 17, 1000, 1001):
        x = rng.normal(size=n) * 10.0 ** rng.integers(-9, 3)
        assert median_1d(x) == float(np.median(x))
        d = np.diff(1.7e9 + np.cumsum(np.full(n + 1, 2.5e-4) + rng.normal(0, 1e-7, n + 1)))
        assert median_1d(d) == float(np.median(d))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isnan(median_1d(np.array([1.0, np.nan, 2.0]))) and np.isnan(median_1d(np.array([])))
