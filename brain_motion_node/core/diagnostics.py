"""The ``/diagnostics`` statuses, built once for the live node and the offline evaluation.

``build_statuses`` turns the pipeline's accounting (``Pipeline.counters()``), its
impacts and a rate into the two ``diagnostic_msgs/DiagnosticStatus`` entries the node
publishes every ``diagnostics_period_s`` (``brain_motion: input`` and ``brain_motion:
impacts``; per sensor ``brain_motion /<ns>: input`` ... when a node serves several); ``node.py`` converts them to rclpy messages, ``evaluate`` encodes them with
:func:`encode_diagnostic_array` into its output bags. No rclpy import: the offline tools
use it without ROS.

``TransportGaps`` is the stamp-gap estimate of samples lost before the node (the
best-effort queue overflowed, the network lost them); the node runs it on every decoded
sample, ``evaluate`` on the decoded samples of a bag (gaps there are what the recorder
never got).

Keys that describe the live process only -- ``imu_topic``, ``lost_in_transport`` (exact,
from DDS publication sequence numbers), ``sequence_numbers_known``, ``samples_per_burst``,
``load`` (the callback's share of wall time), ``gc_max_pause_ms``, ``gc_full_collections``
and ``kernels`` (which build of the per-sample kernels runs: the numbers do not depend on
it) -- are given by the node as
``live_values``; offline they are absent, so that an output bag is the same bytes with
either build (summary.json says which build ran). The rate is samples in per second of wall time
(node) or of bag log time (evaluate).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from ..io import cdr
from . import kernels

OK, WARN, ERROR, STALE = 0, 1, 2, 3
INPUT_STATUS = "brain_motion: input"
IMPACTS_STATUS = "brain_motion: impacts"


def status_names(namespace: str = "") -> tuple[str, str]:
    """The two status names of a sensor: ``brain_motion: input`` / ``... impacts`` for the
    default sensor (``/head/imu``, and every offline run), ``brain_motion /<ns>: input``
    for a sensor ``/<ns>/head/imu`` of a node serving several (``imu_topics``)."""
    if not namespace:
        return INPUT_STATUS, IMPACTS_STATUS
    return f"brain_motion {namespace}: input", f"brain_motion {namespace}: impacts"


@dataclass
class Status:
    """One ``diagnostic_msgs/msg/DiagnosticStatus``: values are (key, str) pairs."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: list = field(default_factory=list)


def build_statuses(counters: dict, impacts, model_name: str, hardware_id: str,
                   rate_hz: float, has_data: bool, lost_in_transport: int,
                   live_values=(), publishers: int = 0, namespace: str = "",
                   lost_before_node: int = 0) -> list[Status]:
    """The two statuses of one sensor.

    counters: ``Pipeline.counters()``. impacts: the pipeline's ImpactSummary list
    (``at_risk`` attribute). rate_hz: samples in per second since the previous status.
    has_data: a sample has arrived. lost_in_transport: the stamp-gap estimate
    (:class:`TransportGaps`). live_values: (key, value) pairs of the live process,
    inserted after ``lost_in_transport_estimated`` (the node's key order). publishers:
    publishers on the IMU topic seen in the ROS graph (live only; 0 offline).
    namespace: the sensor's (:func:`status_names`; '' offline). lost_before_node: samples
    lost in DDS counted exactly from publication sequence numbers (live only; a count
    above 0 makes the input status WARN).
    """
    c = counters
    rejected = sum(c["rejected"].values())
    est = c["estimator"]
    second = c["rejected"].get("second_source", 0)
    if not has_data:
        level, message = WARN, "no data"
    elif second or publishers > 1:
        level = WARN
        message = (f"second source: {publishers} publisher(s), " if publishers else "second source: ") + \
            f"{second} sample(s) rejected as second_source"
    elif rejected or any(est.get(k, 0) for k in ("saturated_gyro", "saturated_accel",
                                                 "above_full_scale")):
        above = est.get("above_full_scale", 0)
        level, message = WARN, f"{rejected} sample(s) rejected" + (
            f", {above} above the gyro full scale" if above else "")
    else:
        level, message = OK, "ok"
    if lost_before_node > 0:
        lost = f"{lost_before_node} lost before the node"
        level, message = WARN, lost if level == OK else f"{message}, {lost}"
    kv = [("rate_hz", f"{rate_hz:.1f}"), ("samples_in", c["samples_in"]),
          ("processed", c["processed"])]
    kv += [(f"rejected.{k}", v) for k, v in c["rejected"].items()]
    kv += [(f"events.{k}", v) for k, v in c["events"].items()]
    if publishers:
        kv += [("publishers", publishers)]  # live only: the ROS graph
    src = c.get("sources")
    if src is not None:
        kv += [("locked_frame_id", src["locked_frame_id"] or "")]
        kv += [(f"second_source.{o['kind']}.{o['frame_id']}", o["samples"])
               for o in src["second_sources"]]
    kv += [("lost_in_transport_estimated", lost_in_transport)]
    kv += list(live_values)
    kv += [(f"estimator.{k}", v) for k, v in est.items()]
    input_name, impacts_name = status_names(namespace)
    inp = Status(level, input_name, message, hardware_id, [(k, str(v)) for k, v in kv])
    n_imp = len(impacts)
    n_risk = sum(1 for s in impacts if s.at_risk)
    imp = Status(OK, impacts_name, f"{n_imp} impact(s), {n_risk} at risk", hardware_id,
                 [("impacts", str(n_imp)), ("at_risk", str(n_risk)), ("model", model_name)])
    return [inp, imp]


class TransportGaps:
    """Samples that never arrived, estimated from stamp gaps of a steady stream.

    A gap of n nominal periods (n >= 2, shorter than the impact gap ``gap_ns``) counts
    n - 1 lost; the nominal period follows the stream (EWMA of steps under 1.5 periods).
    """

    __slots__ = ("gap_ns", "last", "period", "lost")

    def __init__(self, gap_ns: int):
        self.gap_ns = gap_ns
        self.last = None
        self.period = None
        self.lost = 0

    def add(self, stamp_ns: int) -> None:
        last = self.last
        self.last = stamp_ns
        if last is None or stamp_ns <= last:
            return
        d = stamp_ns - last
        p = self.period
        if p is None:
            self.period = float(d)
            return
        if d < 1.5 * p:
            self.period = p + 0.01 * (d - p)
        elif d < self.gap_ns:
            self.lost += int(round(d / p)) - 1

    def add_run(self, stamps, start: int, stop: int) -> None:
        """:meth:`add` of ``stamps[start:stop]`` (ints), the steady steps in a kernel."""
        i = start
        while i < stop:
            if self.last is None or self.period is None:
                self.add(stamps[i])
                i += 1
                continue
            i, self.last, self.period = kernels.gaps_steady_run(stamps, i, stop, self.last,
                                                                self.period)
            if i < stop:
                self.add(stamps[i])
                i += 1


# -- CDR of diagnostic_msgs/msg/DiagnosticArray ------------------------------------------
_U32 = struct.Struct("<I")


def encode_diagnostic_array(stamp_ns: int, statuses, frame_id: str = "") -> bytes:
    """CDR bytes of a DiagnosticArray (header, status[]): those of rosbags' serializer;
    rclpy's differ only in padding bytes it leaves uninitialised (tests/test_diagnostics.py)."""
    buf = cdr._header(stamp_ns, frame_id)
    cdr._pad_to(buf, 4)
    buf += _U32.pack(len(statuses))
    for s in statuses:
        buf += struct.pack("<b", int(s.level))  # byte level: 1-byte, no alignment
        cdr._string(buf, s.name)
        cdr._string(buf, s.message)
        cdr._string(buf, s.hardware_id)
        cdr._pad_to(buf, 4)
        buf += _U32.pack(len(s.values))
        for k, v in s.values:
            cdr._string(buf, k)
            cdr._string(buf, v)
    return bytes(buf)


def decode_diagnostic_array(data) -> tuple[int, list[Status]]:
    """(stamp_ns, statuses) of DiagnosticArray CDR bytes; raises cdr.CdrError."""
    mv = memoryview(data)
    pos = [4]

    def align(n):
        body = pos[0] - 4
        pos[0] = 4 + (body + n - 1) // n * n

    def u32():
        align(4)
        (v,) = _U32.unpack_from(mv, pos[0])
        pos[0] += 4
        return v

    def string():
        n = u32()
        if n < 1 or pos[0] + n > len(mv):
            raise cdr.CdrError("bad string length")
        s = bytes(mv[pos[0]:pos[0] + n - 1]).decode("utf-8")
        pos[0] += n
        return s

    try:
        if bytes(mv[0:2]) != b"\x00\x01":
            raise cdr.CdrError("not little-endian CDR")
        sec, nsec = struct.unpack_from("<iI", mv, 4)
        pos[0] = 12
        string()  # frame_id
        out = []
        for _ in range(u32()):
            (level,) = struct.unpack_from("<b", mv, pos[0])
            pos[0] += 1
            name, message, hw = string(), string(), string()
            values = [(string(), string()) for _ in range(u32())]
            out.append(Status(level, name, message, hw, values))
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise cdr.CdrError(f"not a DiagnosticArray: {exc}") from None
    return sec * 1_000_000_000 + nsec, out


class OfflineDiagnostics:
    """``/diagnostics`` of an offline run, at the node's period in bag (log) time.

    The node's timer fires every ``period_s`` of wall time from its start; offline, the
    periods are counted from the first sample's log time: before the first sample whose
    log time reaches the next boundary, one DiagnosticArray (stamp and log time = that
    sample's log time) is written with the counters so far (as the node's timer fires
    between two callbacks), and one more at the end (the node's shutdown publishes one).
    A stretch of bag time without samples gives no status (the bag has no time there).
    The rate is samples in per second of log time since the previous status.
    """

    def __init__(self, period_s: float, model_name: str, hardware_id: str, gap_s: float):
        if not period_s > 0:
            raise ValueError(f"diagnostics_period_s must be > 0, got {period_s}")
        self.period_ns = int(round(period_s * 1e9))
        self.model_name = model_name
        self.hardware_id = hardware_id
        self.gaps = TransportGaps(int(gap_s * 1e9))
        self.next_ns = None  # the next boundary (log time, ns)
        self._t0 = None
        self._prev = None  # (log ns, samples_in) of the previous status

    def due(self, log_ns: int) -> bool:
        """True if a status is to be written before the sample of log time ``log_ns``."""
        if self.next_ns is None:
            self._t0 = log_ns
            self._prev = (log_ns, 0)
            self.next_ns = log_ns + self.period_ns
            return False
        return log_ns >= self.next_ns

    def emit(self, log_ns: int, pipeline) -> bytes:
        """The DiagnosticArray bytes at ``log_ns``; moves the next boundary past it."""
        c = pipeline.counters()
        t_prev, n_prev = self._prev if self._prev is not None else (log_ns, 0)
        dt = (log_ns - t_prev) * 1e-9
        rate = (c["samples_in"] - n_prev) / dt if dt > 0 else 0.0
        self._prev = (log_ns, c["samples_in"])
        if self._t0 is not None:
            k = (log_ns - self._t0) // self.period_ns + 1
            self.next_ns = self._t0 + k * self.period_ns
        st = build_statuses(c, pipeline.impacts, self.model_name, self.hardware_id, rate,
                            c["samples_in"] > 0, self.gaps.lost)
        return encode_diagnostic_array(log_ns, st)
