"""Offline signal conditioning: SAE J211-1 channel frequency class filters and differentiation.

These functions act on whole arrays (offline evaluation, reference signals, the
"usual practice" baseline of filtered central differences). They are not for the
per-sample hot path.

References
----------
SAE J211-1 (Rev. 2014), "Instrumentation for Impact Test - Part 1: Electronic
Instrumentation", Appendix C: the digital CFC filter is a 2nd-order Butterworth
low-pass run forward and then backward over the data (phaseless, 4th-order
magnitude), with the coefficients

    w_d = 2 pi CFC 2.0775
    w_a = tan(w_d T / 2)                      (T = 1 / fs)
    a0 = w_a^2 / (1 + sqrt(2) w_a + w_a^2),  a1 = 2 a0,  a2 = a0
    b1 = -2 (w_a^2 - 1) / (1 + sqrt(2) w_a + w_a^2)
    b2 = (-1 + sqrt(2) w_a - w_a^2) / (1 + sqrt(2) w_a + w_a^2)
    y[n] = a0 x[n] + a1 x[n-1] + a2 x[n-2] + b1 y[n-1] + b2 y[n-2]

The factor 2.0775 places the forward-backward -3 dB point at about 1.667 CFC
(CFC 60 -> 100 Hz, CFC 180 -> 300 Hz, CFC 600 -> 1000 Hz, CFC 1000 -> 1650 Hz).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import iir2_run

__all__ = ["cfc_coefficients", "cfc_filter", "central_difference", "CFC_CLASSES"]

#: The channel frequency classes named by SAE J211-1 (any positive value is accepted).
CFC_CLASSES = (60, 180, 600, 1000)


def cfc_coefficients(fs_hz: float, cfc: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-pass J211 CFC filter coefficients in scipy ``(b, a)`` form.

    Parameters
    ----------
    fs_hz : float
        Sample rate, Hz.
    cfc : float
        Channel frequency class (60, 180, 600, 1000 in J211; any positive value).

    Returns
    -------
    b, a : ndarray, shape (3,)
        Numerator and denominator for ``scipy.signal.lfilter`` (``a[0] == 1``;
        J211's b1, b2 appear with the opposite sign in ``a``).

    Raises
    ------
    ValueError
        If ``fs_hz`` or ``cfc`` is not positive, or the design frequency
        ``2.0775 * cfc`` is not below the Nyquist frequency.
    """
    fs_hz = float(fs_hz)
    cfc = float(cfc)
    if not (fs_hz > 0.0 and math.isfinite(fs_hz)):
        raise ValueError(f"fs_hz must be positive and finite, got {fs_hz}")
    if not (cfc > 0.0 and math.isfinite(cfc)):
        raise ValueError(f"cfc must be positive and finite, got {cfc}")
    w_d = 2.0 * math.pi * cfc * 2.0775
    if w_d / (2.0 * math.pi) >= 0.5 * fs_hz:
        raise ValueError(
            f"CFC {cfc:g} needs a sample rate above {2 * 2.0775 * cfc:g} Hz, got {fs_hz:g} Hz"
        )
    w_a = math.tan(w_d / (2.0 * fs_hz))
    den = 1.0 + math.sqrt(2.0) * w_a + w_a * w_a
    a0 = w_a * w_a / den
    b1 = -2.0 * (w_a * w_a - 1.0) / den
    b2 = (-1.0 + math.sqrt(2.0) * w_a - w_a * w_a) / den
    return np.array([a0, 2.0 * a0, a0]), np.array([1.0, -b1, -b2])


def cfc_filter(x, fs_hz: float, cfc: float, axis: int = 0) -> np.ndarray:
    """Phaseless SAE J211-1 CFC low-pass filter (offline).

    The 2nd-order Butterworth section of :func:`cfc_coefficients` is run forward
    and backward (:func:`filtfilt2`: ``scipy.signal.filtfilt`` bit for bit, without
    importing scipy, ~0.5 s of start-up), so the magnitude response is the
    square of the single pass one,

        |H(f)| = 1 / (1 + (f / (2.0775 CFC))^4)        (analog prototype)

    with zero phase; gain 1 at DC, about -0.45 dB at f = CFC (J211 corridor
    +0.5/-1 dB), -3 dB near 1.665 CFC. The ends are padded by odd reflection (scipy's default, the
    J211 recommendation of pre-/post-data in spirit) to limit start-up transients.

    Parameters
    ----------
    x : array_like
        Signal in any unit; filtered along ``axis``.
    fs_hz : float
        Sample rate, Hz.
    cfc : float
        Channel frequency class.
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Filtered signal, same shape and unit as ``x``.
    """
    x = np.asarray(x, dtype=float)
    b, a = cfc_coefficients(fs_hz, cfc)
    n = x.shape[axis]
    padlen = min(3 * max(len(a), len(b)) * 10, n - 1)
    return filtfilt2(b, a, x, axis=axis, padlen=max(padlen, 0))


def _lfilter2(b, a, x, zi):
    """``scipy.signal.lfilter(b, a, x, axis=0, zi=zi)[0]`` for one second-order section
    (``a[0] == 1``), x of shape (N, ...) and zi of shape (2, ...)."""
    x2 = x.reshape(x.shape[0], -1)
    z2 = zi.reshape(2, -1)
    y = np.empty(x2.shape)
    b0, b1, b2 = (float(v) for v in b)
    a1, a2 = float(a[1]), float(a[2])
    yc = np.empty(x2.shape[0])
    for j in range(x2.shape[1]):
        iir2_run(memoryview(np.ascontiguousarray(x2[:, j])), memoryview(yc), b0, b1, b2, a1, a2,
                 float(z2[0, j]), float(z2[1, j]))
        y[:, j] = yc
    return y.reshape(x.shape)


def filtfilt2(b, a, x, axis: int = 0, padlen: int = 0) -> np.ndarray:
    """``scipy.signal.filtfilt(b, a, x, axis, padtype="odd", padlen=padlen)`` for a
    second-order section (``len(b) == len(a) == 3``, ``a[0] == 1``), the same operations in
    the same order (odd extension, the step response's steady state from the same
    ``numpy.linalg.solve``, forward and backward passes of :func:`kernels.iir2_run`): the
    same values bit for bit (tests/test_signal.py compares them with scipy's)."""
    b = np.atleast_1d(np.asarray(b, dtype=float))
    a = np.atleast_1d(np.asarray(a, dtype=float))
    if b.shape != (3,) or a.shape != (3,) or a[0] != 1.0:
        raise ValueError("filtfilt2 takes one second-order section with a[0] == 1")
    x = np.moveaxis(np.asarray(x, dtype=float), axis, 0)
    n = int(padlen)
    if x.shape[0] <= n:
        raise ValueError(f"The length of the input vector x must be greater than padlen, "
                         f"which is {n}.")
    if n > 0:  # scipy.signal._arraytools.odd_ext
        ext = np.concatenate((2 * x[0:1] - x[n:0:-1], x, 2 * x[-1:] - x[-2:-(n + 2):-1]), axis=0)
    else:
        ext = x
    # scipy.signal.lfilter_zi: zi = (I - companion(a)^T)^-1 (b[1:] - a[1:] b[0])
    i_minus_a = np.eye(2) - np.array([[-a[1], -a[2]], [1.0, 0.0]]).T
    zi = np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])
    zi = zi.reshape((2,) + (1,) * (x.ndim - 1))
    y = _lfilter2(b, a, ext, zi * ext[0:1])
    y = _lfilter2(b, a, y[::-1], zi * y[-1:])[::-1]
    if n > 0:
        y = y[n:-n]
    return np.moveaxis(y, 0, axis)


def central_difference(x, fs_hz: float, axis: int = 0) -> np.ndarray:
    """Time derivative by second-order central differences.

        dx/dt[n] = (x[n+1] - x[n-1]) * fs / 2        (interior)
        dx/dt[0] = (x[1] - x[0]) * fs,  dx/dt[N-1] = (x[N-1] - x[N-2]) * fs

    Parameters
    ----------
    x : array_like
        Uniformly sampled signal (unit U), at least 2 samples along ``axis``.
    fs_hz : float
        Sample rate, Hz.
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Derivative, unit U/s, same shape as ``x``. Exact for polynomials of
        degree <= 2 in the interior.
    """
    x = np.asarray(x, dtype=float)
    fs_hz = float(fs_hz)
    if not fs_hz > 0.0:
        raise ValueError(f"fs_hz must be positive, got {fs_hz}")
    if x.shape[axis] < 2:
        raise ValueError("central_difference needs at least 2 samples")
    return np.gradient(x, 1.0 / fs_hz, axis=axis, edge_order=1)
