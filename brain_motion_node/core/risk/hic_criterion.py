"""HIC15 of the resultant linear acceleration, online (one window scan per sample) and offline."""

from __future__ import annotations

import math
import numpy as np
from ..kernels import hic_update as _hic_update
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
        # the state and the doubled rings of window starts in one array, as the compiled
        # update (kernels.hic_update) takes it: [t_last, a_last, S, HIC, t1, t2, window,
        # samples written, starts buffered (the last ones written), cap, has_last], the
        # starts' stamps (2 cap), their cumulative integrals (2 cap)
        self._buf = np.zeros(11 + 4 * self._cap)
        self._tb = self._buf[11:11 + 2 * self._cap]
        self._Sb = self._buf[11 + 2 * self._cap:]
        self.reset()

    def reset(self) -> None:
        """Forget all samples; HIC = 0."""
        self._buf[:11] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._win, 0.0, 0.0, self._cap, 0.0)

    @property
    def value(self) -> float:
        """Running HIC (g^2.5 s)."""
        return float(self._buf[3])

    @property
    def window_s(self) -> tuple:
        """(t1, t2) of the maximising window (s)."""
        return float(self._buf[4]), float(self._buf[5])

    def update(self, t_s: float, a_resultant_m_s2: float) -> float:
        """Add a sample (time s, resultant acceleration m/s^2); return HIC so far."""
        a = a_resultant_m_s2 / G0_M_S2
        r = _hic_update(self._buf, t_s, a) if _KERNELS_COMPILED else self._update_numpy(t_s, a)
        if r == 1:
            raise ValueError(f"stamps must increase (dt = {t_s - float(self._buf[0])!r} s)")
        if r == 2:
            raise ValueError("HIC window exceeds the buffer capacity; raise `capacity`")
        return float(self._buf[3])

    def _update_numpy(self, t_s: float, a: float) -> int:
        """``kernels.hic_update`` with the window scan as one numpy pass (the Python build):
        the same operations, HIC^2 = dS^5 / w^3 (no powers or roots) and one sqrt for the
        best, so both builds agree bit for bit."""
        st, tb, Sb = self._buf, self._tb, self._Sb
        t_last, a_last, S, best, _t1, _t2, win, n, m, cap, has_last = st[:11].tolist()
        n, m, cap = int(n), int(m), int(cap)
        if has_last:
            dt = t_s - t_last
            if not dt > 0.0:
                return 1
            S = S + 0.5 * (a + a_last) * dt
        st[0] = t_s
        st[1] = a
        st[2] = S
        st[10] = 1.0
        t_min = t_s - win
        while m > 0 and float(tb[(n - m) % cap]) < t_min:
            m -= 1
        if m > 0:
            s0 = (n - m) % cap
            dS = S - Sb[s0:s0 + m]
            np.maximum(dS, 0.0, out=dS)
            w = t_s - tb[s0:s0 + m]
            h2 = dS * dS
            h2 *= h2
            h2 *= dS
            h2 /= w * w * w
            i = int(h2.argmax())  # the first maximum, as the compiled scan keeps it
            h = math.sqrt(float(h2[i]))
            if h > best:
                st[3] = h
                st[4] = tb[s0 + i]
                st[5] = t_s
        if m + 1 > cap:
            st[8] = m
            return 2
        p = n % cap
        tb[p] = tb[p + cap] = t_s
        Sb[p] = Sb[p + cap] = S
        st[7] = n + 1
        st[8] = m + 1
        return 0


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
