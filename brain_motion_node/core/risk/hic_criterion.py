"""HIC15 of the resultant linear acceleration, online (one window scan per sample) and offline."""

from __future__ import annotations

import math
from collections import deque
import numpy as np
from ..kernels import hic_best_start as _hic_best_start
from ..kernels import COMPILED as _KERNELS_COMPILED
from .bric_criterion import G0_M_S2


class OnlineHic15:
    """HIC of the resultant linear acceleration, updated at each sample.

    HIC = max_{t1 < t2, t2 - t1 <= T}  (t2 - t1) * [ 1/(t2 - t1) * int_t1^t2 a dt ]^2.5
        = max  S(t1, t2)^2.5 / (t2 - t1)^1.5,

    a in g (input in m/s^2, divided by 9.80665), T = 15 ms.  Window ends are
    sample instants; the integral is the trapezoid rule on the samples.  A
    ring buffer holds (t, cumulative integral) for the last T; each new
    sample is paired with every buffered start, so the result is exact over
    all sample-aligned windows.  Cost O(T fs) per sample, over a contiguous
    view of a doubled ring array: with the compiled kernels
    (:mod:`brain_motion_node.core.kernels`) one C loop (~1.5 us for 300 samples,
    20 kHz); in the Python build one vectorised numpy pass (~5-10 us).

    Parameters
    ----------
    max_window_s : float
        T, the longest window (s), 0.015 for HIC15, 0.036 for HIC36.
    capacity : int
        Most samples a window may hold (sample rate * T); more raises.
    """

    def __init__(self, max_window_s: float = 0.015, capacity: int = 8192):
        if not max_window_s > 0.0:
            raise ValueError("max_window_s must be positive")
        self.max_window_s = float(max_window_s)
        self._win = self.max_window_s + 1e-9  # stamps carry rounding
        self._cap = int(capacity)
        self._tb = np.zeros(2 * self._cap)
        self._Sb = np.zeros(2 * self._cap)
        self.reset()

    def reset(self) -> None:
        """Forget all samples; HIC = 0."""
        self._buf = deque()
        self._n = 0          # samples written
        self._t_last = None
        self._a_last = 0.0
        self._S = 0.0
        self.value = 0.0
        """Running HIC (g^2.5 s)."""
        self.window_s = (0.0, 0.0)
        """(t1, t2) of the maximising window (s)."""

    def update(self, t_s: float, a_resultant_m_s2: float) -> float:
        """Add a sample (time s, resultant acceleration m/s^2); return HIC so far."""
        a = a_resultant_m_s2 / G0_M_S2
        if self._t_last is not None:
            dt = t_s - self._t_last
            if not dt > 0.0:
                raise ValueError(f"stamps must increase (dt = {dt!r} s)")
            self._S += 0.5 * (a + self._a_last) * dt
        self._t_last = t_s
        self._a_last = a
        buf = self._buf
        t_min = t_s - self._win
        while buf and buf[0][0] < t_min:
            buf.popleft()
        S2 = self._S
        best = self.value
        best_t1 = None
        m = len(buf)
        if m:
            # the buffered samples are the m written before this one
            s0 = (self._n - m) % self._cap
            if _KERNELS_COMPILED:
                h, i = _hic_best_start(self._tb, self._Sb, s0, m, t_s, S2)
            else:
                # the same operations on arrays: HIC^2 = dS^5 / w^3 (no powers or roots),
                # one sqrt for the best, so both builds agree bit for bit
                dS = S2 - self._Sb[s0:s0 + m]
                np.maximum(dS, 0.0, out=dS)
                w = t_s - self._tb[s0:s0 + m]
                h2 = dS * dS
                h2 *= h2
                h2 *= dS
                h2 /= w * w * w
                i = int(h2.argmax())
                h = math.sqrt(float(h2[i]))
            if h > best:
                best = h
                best_t1 = float(self._tb[s0 + i])
        if best_t1 is not None:
            self.value = best
            self.window_s = (best_t1, t_s)
        if m + 1 > self._cap:
            raise ValueError("HIC window exceeds the buffer capacity; raise `capacity`")
        buf.append((t_s, S2))
        p = self._n % self._cap
        self._tb[p] = self._tb[p + self._cap] = t_s
        self._Sb[p] = self._Sb[p + self._cap] = S2
        self._n += 1
        return self.value


def hic(t_s, a_res_m_s2, max_window_s: float = 0.015) -> float:
    """HIC (offline, brute force over all sample-aligned windows <= max_window_s).

    Same definition as :class:`OnlineHic15`; vectorised over window starts for
    each lag.  a_res_m_s2: (N,) resultant linear acceleration (m/s^2); t_s: (N,) s.
    Returns HIC in g^2.5 s.
    """
    t = np.asarray(t_s, float)
    a = np.asarray(a_res_m_s2, float) / G0_M_S2
    S = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t))])
    best = 0.0
    n = len(t)
    for lag in range(1, n):
        w = t[lag:] - t[:-lag]
        ok = w <= max_window_s + 1e-9
        if not ok.any():
            break
        dS = np.clip(S[lag:] - S[:-lag], 0.0, None)[ok]
        h = dS ** 2.5 / w[ok] ** 1.5
        best = max(best, float(h.max()))
    return best
