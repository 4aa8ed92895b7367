"""SAE J211 CFC filter and central difference against analytic cases."""

import math

import numpy as np
import pytest

from brain_motion_node.core.signal import central_difference, cfc_coefficients, cfc_filter


def _gain_db(fs, cfc, f, seconds=1.0):
    """Steady-state gain of cfc_filter for a sine at f Hz (middle half of the record)."""
    t = np.arange(int(seconds * fs)) / fs
    x = np.sin(2 * math.pi * f * t)
    y = cfc_filter(x, fs, cfc)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    return 20 * math.log10(np.std(y[mid]) / np.std(x[mid]))


def test_dc_gain_is_one():
    x = np.full(2000, 3.5)
    y = cfc_filter(x, 20000.0, 180)
    np.testing.assert_allclose(y, 3.5, rtol=0, atol=1e-9)
    b, a = cfc_coefficients(20000.0, 180)
    assert b.sum() / a.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("cfc,f3db", [(60, 100.0), (180, 300.0), (600, 1000.0), (1000, 1650.0)])
def test_minus_3db_frequency(cfc, f3db):
    # J211-1: CFC 60/180/600/1000 -> F_H 100/300/1000/1650 Hz (-3 dB)
    fs = 20000.0
    assert _gain_db(fs, cfc, f3db) == pytest.approx(-3.0, abs=0.3)


def test_sweep_inside_j211_corridor():
    # passband (0.1 Hz .. CFC): within +0.5 / -1 dB; phaseless filter never amplifies
    fs = 10000.0
    cfc = 180
    for f in (10.0, 50.0, 100.0, 150.0, 180.0):
        g = _gain_db(fs, cfc, f)
        assert -1.0 <= g <= 0.5, (f, g)
    # stop band: 5 * CFC is attenuated by more than 24 dB (4th-order roll-off)
    assert _gain_db(fs, cfc, 900.0) < -24.0
    # monotone magnitude over a sweep
    gains = [_gain_db(fs, cfc, f) for f in np.linspace(20, 1500, 25)]
    assert np.all(np.diff(gains) < 1e-6)


def test_zero_phase():
    fs, f = 10000.0, 80.0
    t = np.arange(10000) / fs
    x = np.sin(2 * math.pi * f * t)
    y = cfc_filter(x, fs, 180)
    mid = slice(2000, 8000)
    lag = np.argmax(np.correlate(y[mid], x[mid], "full")) - (len(x[mid]) - 1)
    assert lag == 0


def test_rejects_too_low_sample_rate():
    with pytest.raises(ValueError):
        cfc_filter(np.zeros(100), 500.0, 180)


def test_central_difference_exact_for_quadratic():
    fs = 1000.0
    t = np.arange(50) / fs
    x = np.stack([3.0 * t**2 - 2.0 * t + 1.0, np.sin(0 * t)], axis=1)
    d = central_difference(x, fs)
    np.testing.assert_allclose(d[1:-1, 0], 6.0 * t[1:-1] - 2.0, atol=1e-9)
    np.testing.assert_allclose(d[:, 1], 0.0, atol=1e-12)


def test_central_difference_of_sine():
    fs = 20000.0
    t = np.arange(2000) / fs
    w = 2 * math.pi * 50.0
    d = central_difference(np.sin(w * t), fs)
    # truncation error of the central difference: w^3 dt^2 / 6
    np.testing.assert_allclose(d[1:-1], w * np.cos(w * t[1:-1]), atol=w**3 / fs**2 / 6 * 1.01)


@pytest.mark.parametrize("n", [2, 3, 10, 91, 92, 500, 4001])
@pytest.mark.parametrize("fs,cfc", [(4000.0, 60), (4000.0, 600), (20000.0, 1000), (1000.0, 180)])
def test_cfc_filter_is_scipy_filtfilt_bit_for_bit(n, fs, cfc):
    # the scipy-free forward-backward pass (signal.filtfilt2 over kernels.iir2_run) against
    # scipy.signal.filtfilt with the same padding: the same numbers exactly, 1-D and (N, 3),
    # whichever build of the kernels is in use
    from scipy import signal as sps

    from brain_motion_node.core.signal import filtfilt2

    rng = np.random.default_rng(n)
    b, a = cfc_coefficients(fs, cfc)
    padlen = min(90, n - 1)
    for x in (100.0 * rng.standard_normal(n), 1e3 * rng.standard_normal((n, 3)) + 7.0):
        want = sps.filtfilt(b, a, x, axis=0, padtype="odd", padlen=padlen)
        assert np.array_equal(cfc_filter(x, fs, cfc), want)
        assert np.array_equal(filtfilt2(b, a, x, axis=0, padlen=padlen), want)
    x = rng.standard_normal((3, n))
    assert np.array_equal(filtfilt2(b, a, x, axis=1, padlen=padlen),
                          sps.filtfilt(b, a, x, axis=1, padtype="odd", padlen=padlen))


def test_cfc_filter_does_not_import_scipy():
    # scipy.signal costs ~0.5 s of start-up; evaluate filters every impact
    import subprocess
    import sys
    code = ("import sys, numpy as np; from brain_motion_node.core.signal import cfc_filter; "
            "cfc_filter(np.arange(200.0), 4000.0, 60); "
            "import brain_motion_node.evaluation.evaluate; print('scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
