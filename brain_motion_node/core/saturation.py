"""Gyro channels at full scale: the clipped lobe reconstructed from its flanks.

A gyro that clips reads its full scale L for the span [t0, t1] while the true rate goes
above it and comes back. Near its peak a lobe is locally a parabola, so the samples just
before the clip (rising flank) and just after it (falling flank) fix it: a least-squares
quadratic ``v(tau) = c0 + c1 tau + c2 tau^2`` through the flank samples (tau from the middle
of the clip, the lobe's sign folded out) gives the reconstructed peak, its vertex value
``c0 - c1^2 / (4 c2)``, and, from the least-squares covariance (delta method), its standard
deviation, to which a shape term of half the reconstructed excess over L is added (the
lobe is a parabola only near its peak). The estimate is never extrapolated without limit:
it is kept inside

    lower = L                       (the sensor read L, the truth was at least that)
    upper = L + s0 s1 D / (s0 + s1) (the triangle of the flank slopes s0, s1 at the clip
                                     edges, D = t1 - t0: a lobe that decelerates through
                                     the clip, as every lobe near its peak does, stays below it)

A fit that is not a lobe (not concave, vertex outside the clip, too few flank samples) gives
the middle of [lower, upper] with the standard deviation of a uniform on it.
Flanks: the samples within ``max(D / 2, 3 samples)`` of each edge (at most ``max_flank``).

Pure module (numpy only at the end of a clip); per sample one deque append when a full
scale is declared (``EstimatorConfig.gyro_full_scale_rad_s > 0``), nothing otherwise.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

__all__ = ["ClipReconstruction", "ClipTracker", "reconstruct_clip"]


class ClipReconstruction(NamedTuple):
    """One clipped span of one sensor channel, reconstructed (rad/s, s)."""

    channel: int            # sensor channel 0, 1, 2 (x, y, z)
    t_start_s: float        # first clipped sample
    t_end_s: float          # last clipped sample
    samples: int            # clipped samples
    level_rad_s: float      # |reading| during the clip (the full scale)
    peak_rad_s: float       # reconstructed peak |omega| of the channel
    sigma_rad_s: float      # its standard deviation
    lower_rad_s: float      # bounds of the reconstruction
    upper_rad_s: float
    method: str             # "flank_fit" or "bounds_mid"


def reconstruct_clip(t_pre, v_pre, t_post, v_post, t0, t1, level, channel=0, samples=0):
    """Reconstruct one clipped lobe from its flanks (see the module docstring).

    t_pre, v_pre: flank samples before the clip (s, rad/s, any sign); t_post, v_post: after.
    t0, t1: first and last clipped sample (s); level: |reading| during the clip (rad/s).
    Returns a :class:`ClipReconstruction`.
    """
    sign = 1.0
    vals = list(v_pre) + list(v_post)
    if vals and sum(vals) < 0.0:
        sign = -1.0
    D = max(t1 - t0, 0.0)
    tm = 0.5 * (t0 + t1)
    tau = np.array(list(t_pre) + list(t_post), float) - tm
    v = sign * np.array(vals, float)
    lower = level
    # flank slopes at the edges (least-squares line on each flank; >= 0 for a lobe)
    s0 = _slope(t_pre, sign * np.asarray(v_pre, float))
    s1 = -_slope(t_post, sign * np.asarray(v_post, float))
    s0 = max(s0, 0.0)
    s1 = max(s1, 0.0)
    # the triangle bound: the rising flank's tangent and the falling flank's meet; the
    # true crossings of L lie between the last flank sample and the first clipped one
    # (and the last clipped one and the first flank sample), so take the widest span
    t_pre_l, t_post_l = list(t_pre), list(t_post)
    span = (t_post_l[0] if t_post_l else t1) - (t_pre_l[-1] if t_pre_l else t0)
    upper = level + (s0 * s1 * span / (s0 + s1) if s0 + s1 > 0.0 else 0.0)
    if not t_post_l:
        # no falling flank (the stream ended clipped): only the rising slope over the span
        upper = level + s0 * span
    method = "bounds_mid"
    peak = 0.5 * (lower + upper)
    sigma = (upper - lower) / math.sqrt(12.0)
    if len(tau) >= 4 and len(v_pre) >= 2 and len(v_post) >= 2:
        A = np.stack([np.ones_like(tau), tau, tau * tau], axis=1)
        coef, res, rank, _ = np.linalg.lstsq(A, v, rcond=None)
        c0, c1, c2 = (float(x) for x in coef)
        if rank == 3 and c2 < 0.0:
            tv = -c1 / (2.0 * c2)
            if abs(tv) <= 0.5 * D + 1e-12 or D == 0.0:
                est = c0 - c1 * c1 / (4.0 * c2)
                dof = max(len(tau) - 3, 1)
                r = v - A @ coef
                s2 = float(r @ r) / dof
                cov = s2 * np.linalg.inv(A.T @ A)
                # gradient of the vertex value c0 - c1^2 / (4 c2)
                g = np.array([1.0, -c1 / (2.0 * c2), c1 * c1 / (4.0 * c2 * c2)])
                sfit = math.sqrt(max(float(g @ cov @ g), 0.0))
                # the lobe is a parabola only near its peak: a shape term of half the
                # reconstructed excess (on haversine lobes at 1-8 kHz the error was 25-50 %
                # of the excess, tests/test_saturation.py)
                sfit = math.sqrt(sfit * sfit + (0.5 * max(est - lower, 0.0)) ** 2)
                if lower <= est <= upper:
                    peak, sigma, method = est, sfit, "flank_fit"
                else:
                    peak = min(max(est, lower), upper)
                    sigma = max(sfit, abs(est - peak))
                    method = "flank_fit_bounded"
    return ClipReconstruction(int(channel), float(t0), float(t1), int(samples), float(level),
                              float(peak), float(sigma), float(lower), float(upper), method)


def _slope(t, v) -> float:
    t = np.asarray(t, float)
    if len(t) < 2:
        return 0.0
    tc = t - t.mean()
    d = float(tc @ tc)
    return float(tc @ (v - v.mean())) / d if d > 0.0 else 0.0


class ClipTracker:
    """Follows the three sensor channels sample by sample and reconstructs each clip.

    ``push(t, g0, g1, g2, clipped)`` per sample (raw sensor-frame rad/s; ``clipped`` a
    3-tuple of bools or None for none); finished reconstructions accumulate in ``done``
    (the caller takes them). ``finish()`` closes open clips at the end of a stream.
    """

    def __init__(self, max_flank: int = 32):
        self.max_flank = int(max_flank)
        self._hist = deque(maxlen=self.max_flank)   # last unclipped (t, g0, g1, g2)
        self._open = [None, None, None]  # per channel: [t0, t_last, n, level, pre_t, pre_v]
        self._post = [None, None, None]  # per channel: (rec-in-progress, post_t, post_v, need)
        self.done: list = []
        self.active = False              # a clip is open or waits for its falling flank

    def reset(self) -> None:
        self._hist.clear()
        self._open = [None, None, None]
        self._post = [None, None, None]
        self.active = False

    def push(self, t, g0, g1, g2, clipped) -> None:
        if clipped is None and not self.active:
            self._hist.append((t, g0, g1, g2))
            return
        g = (g0, g1, g2)
        for i in range(3):
            c = clipped is not None and clipped[i]
            o = self._open[i]
            if c:
                if o is None:
                    pre = list(self._hist)
                    self._open[i] = [t, t, 1, abs(g[i]), [h[0] for h in pre],
                                     [h[1 + i] for h in pre]]
                    if self._post[i] is not None:   # a new clip before the last one's flank
                        self._finish_post(i)
                else:
                    o[1] = t
                    o[2] += 1
                    if abs(g[i]) > o[3]:
                        o[3] = abs(g[i])
            elif o is not None:
                # the clip ended: collect the falling flank
                D = o[1] - o[0]
                dt = (o[1] - o[0]) / max(o[2] - 1, 1) if o[2] > 1 else None
                self._open[i] = None
                need = self._flank_count(D, dt)
                self._post[i] = [o, [t], [g[i]], need]
            elif self._post[i] is not None:
                p = self._post[i]
                p[1].append(t)
                p[2].append(g[i])
                if len(p[1]) >= p[3]:
                    self._finish_post(i)
            else:
                pass
        if clipped is None or not any(clipped):
            self._hist.append((t, g0, g1, g2))
        self.active = any(x is not None for x in self._open) or any(
            x is not None for x in self._post)

    def _flank_count(self, D, dt) -> int:
        if dt is None or dt <= 0.0:
            return 3
        return int(min(max(3, math.ceil(0.5 * D / dt)), self.max_flank))

    def _finish_post(self, i) -> None:
        o, pt, pv, need = self._post[i]
        self._post[i] = None
        t0, t1, n, level, pre_t, pre_v = o
        k = min(need, len(pre_t))
        self.done.append(reconstruct_clip(pre_t[len(pre_t) - k:], pre_v[len(pre_v) - k:],
                                          pt[:need], pv[:need], t0, t1, level, i, n))

    def finish(self) -> None:
        """End of stream: reconstruct clips still waiting for (part of) their falling flank;
        a clip still open at the end has no falling flank: its bounds only."""
        for i in range(3):
            if self._post[i] is not None:
                self._finish_post(i)
            o = self._open[i]
            if o is not None:
                t0, t1, n, level, pre_t, pre_v = o
                self.done.append(reconstruct_clip(pre_t[-3:], pre_v[-3:], [], [], t0, t1,
                                                  level, i, n))
                self._open[i] = None
        self.active = False
