"""Impact segmentation of a head-kinematics stream, as instrumented mouthguards do it.

Pure module (no ROS).  Units: s, m/s^2, rad/s^2.

A sample *triggers* when the norm of the linear acceleration reaches
``lin_threshold_m_s2`` or the norm of the angular acceleration reaches
``ang_threshold_rad_s2``.  The linear norm is that of the measured specific
force (gravity left in): at the default 10 g trigger (the usual mouthguard
setting) gravity moves the norm by at most 1 g, and no attitude estimate is
needed to remove it.  Pass a gravity-removed norm if you have one; the
segmenter does not care.

While idle the segmenter keeps a pre-trigger ring buffer of the last
``pre_trigger_s`` of samples (with any payload the caller attaches); when a
sample triggers, a new impact starts (ids 1, 2, ... per stream; 0 = no impact)
and the buffered samples are handed over with the start event so that the
metrics can be run over them first.  The impact ends when

* no sample has triggered for ``quiet_time_s`` (reason ``"quiet"``; the
  sample that completes the quiet time is the impact's last sample),
* the stamps jump by ``gap_s`` or more (bag contract: 0.5 s separates
  impacts; reason ``"gap"``, the impact ends at the sample before the gap),
* the impact has lasted ``max_duration_s`` (reason ``"max_duration"``,
  guards against a stuck sensor), or
* :meth:`ImpactSegmenter.finish` is called at the end of the stream
  (reason ``"end_of_stream"``).
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

G0_M_S2 = 9.80665


class ImpactStarted(NamedTuple):
    """An impact begins at the triggering sample.

    impact_id : int, 1, 2, ...
    start_t_s : float, stamp of the first pre-trigger sample (or of the
        trigger sample when the buffer is empty), s
    trigger_t_s : float, stamp of the triggering sample, s
    pre_trigger : tuple of (t_s, payload), the buffered samples before the
        trigger sample, oldest first (the trigger sample itself is not in it)
    """
    impact_id: int
    start_t_s: float
    trigger_t_s: float
    pre_trigger: tuple


class ImpactEnded(NamedTuple):
    """An impact ends.

    impact_id : int
    end_t_s : float, stamp of the impact's last sample, s
    reason : str, "quiet" | "gap" | "max_duration" | "end_of_stream"
    """
    impact_id: int
    end_t_s: float
    reason: str


_NO_EVENTS = ()
_EPS_S = 1e-9  # stamp rounding: 0.608 - 0.508 must count as 0.1 s


class ImpactSegmenter:
    """Threshold trigger with pre-trigger buffer and quiet-time end.

    Parameters
    ----------
    lin_threshold_m_s2 : float
        Trigger on |linear acceleration| >= this (m/s^2); default 10 g.
        ``math.inf`` disables the linear trigger.
    ang_threshold_rad_s2 : float
        Trigger on |angular acceleration| >= this (rad/s^2); default
        1000 rad/s^2.  ``math.inf`` disables the angular trigger.
    pre_trigger_s : float
        Length of the pre-trigger buffer (s), default 0.02.
    quiet_time_s : float
        The impact ends after this long without a triggering sample (s),
        default 0.1 (long enough for the ~15-25 Hz brain and DAMAGE
        responses to pass their peak).
    gap_s : float
        A stamp gap of at least this ends the impact (s), default 0.5.
    max_duration_s : float
        Longest impact (s), default 2.0.
    max_buffer : int
        Bound on the pre-trigger buffer length (samples).

    Use::

        seg = ImpactSegmenter()
        for t, lin, ang, sample in stream:
            for ev in seg.update(t, lin, ang, sample):
                ...            # ImpactStarted / ImpactEnded
            seg.impact_id      # 0 or the id of the impact this sample is in
        for ev in seg.finish():
            ...
    """

    def __init__(self, lin_threshold_m_s2: float = 10.0 * G0_M_S2,
                 ang_threshold_rad_s2: float = 1000.0, pre_trigger_s: float = 0.02,
                 quiet_time_s: float = 0.1, gap_s: float = 0.5,
                 max_duration_s: float = 2.0, max_buffer: int = 65536):
        if not lin_threshold_m_s2 > 0.0 or not ang_threshold_rad_s2 > 0.0:
            raise ValueError("trigger thresholds must be > 0 (use math.inf to disable one)")
        if not pre_trigger_s >= 0.0:
            raise ValueError("pre_trigger_s must be >= 0")
        if not quiet_time_s > 0.0:
            raise ValueError("quiet_time_s must be > 0")
        if not gap_s > 0.0:
            raise ValueError("gap_s must be > 0")
        if not max_duration_s > quiet_time_s:
            raise ValueError("max_duration_s must exceed quiet_time_s")
        self.lin_threshold_m_s2 = float(lin_threshold_m_s2)
        self.ang_threshold_rad_s2 = float(ang_threshold_rad_s2)
        self.pre_trigger_s = float(pre_trigger_s)
        self.quiet_time_s = float(quiet_time_s)
        self.gap_s = float(gap_s)
        self.max_duration_s = float(max_duration_s)
        self._max_buffer = int(max_buffer)
        self.reset()

    def reset(self) -> None:
        """New stream: no impact, empty buffer, ids restart at 1."""
        self._buf = deque(maxlen=self._max_buffer)
        self._last_t = None
        self._last_id = 0
        self.impact_id = 0
        """Id of the impact the last sample belongs to (0 = none)."""
        self._trigger_t = 0.0
        self._last_above_t = 0.0
        self.in_impact = False

    def restart(self, last_impact_id: int | None = None) -> None:
        """New timeline (sensor clock reset, node restart): no open impact, empty buffer,
        ids continue after ``last_impact_id`` (default: the last id given out)."""
        keep = self._last_id if last_impact_id is None else int(last_impact_id)
        self.reset()
        self._last_id = keep

    def update(self, t_s: float, lin_acc_norm_m_s2: float, ang_acc_norm_rad_s2: float,
               payload: Any = None):
        """Process one sample; return a tuple of events (usually empty).

        At most an :class:`ImpactEnded` (of the previous impact) followed by an
        :class:`ImpactStarted`.  After the call :attr:`impact_id` is the id of
        the impact this sample belongs to (an impact that ended *at* this
        sample still owns it), or 0.
        """
        events = _NO_EVENTS
        last_t = self._last_t
        if last_t is not None:
            if t_s < last_t:
                raise ValueError(f"stamps must not go back ({t_s!r} < {last_t!r} s)")
            if t_s - last_t >= self.gap_s - _EPS_S:
                if self.in_impact:
                    events = (ImpactEnded(self.impact_id, last_t, "gap"),)
                    self.in_impact = False
                self._buf.clear()
        self._last_t = t_s
        above = (lin_acc_norm_m_s2 >= self.lin_threshold_m_s2
                 or ang_acc_norm_rad_s2 >= self.ang_threshold_rad_s2)
        if self.in_impact:
            if above:
                self._last_above_t = t_s
            if t_s - self._last_above_t >= self.quiet_time_s - _EPS_S:
                self.in_impact = False
                return events + (ImpactEnded(self.impact_id, t_s, "quiet"),)
            if t_s - self._trigger_t >= self.max_duration_s - _EPS_S:
                self.in_impact = False
                return events + (ImpactEnded(self.impact_id, t_s, "max_duration"),)
            return events
        if above:
            buf = self._buf
            t_min = t_s - self.pre_trigger_s - _EPS_S
            while buf and buf[0][0] < t_min:
                buf.popleft()
            pre = tuple(buf)
            buf.clear()
            self._last_id += 1
            self.impact_id = self._last_id
            self.in_impact = True
            self._trigger_t = self._last_above_t = t_s
            start = pre[0][0] if pre else t_s
            return events + (ImpactStarted(self.impact_id, start, t_s, pre),)
        self.impact_id = 0
        buf = self._buf
        buf.append((t_s, payload))
        t_min = t_s - self.pre_trigger_s - _EPS_S
        while buf[0][0] < t_min:
            buf.popleft()
        return events

    def finish(self):
        """End of stream: end an open impact; return a tuple of events."""
        if self.in_impact:
            self.in_impact = False
            return (ImpactEnded(self.impact_id, self._last_t, "end_of_stream"),)
        return _NO_EVENTS
