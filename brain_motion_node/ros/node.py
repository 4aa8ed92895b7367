"""``brain_motion_node``: the live ROS 2 node (thin shell around ``pipeline.Pipeline``).

Subscribes every topic of ``imu_topics`` (sensor_msgs/Imu, best effort, deep queue; default
``/head/imu``) and, per sensor ``/<ns>/head/imu`` (``brain_motion_node.ros.sensors``),
publishes ``/<ns>/brain/state`` (brain_motion_msgs/BrainState, one per processed sample),
``/<ns>/brain/state_batch`` (BrainStateBatch, the states of one burst; with
``state_batch``), ``/<ns>/brain/injury_risk`` (brain_motion_msgs/InjuryRisk, during and at
the end of each impact); and ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, two
statuses per sensor, every ``diagnostics_period_s``). The default sensor ``/head/imu``
keeps the names ``/brain/state`` ... (``imu_topic: X`` in a params file, the name of
earlier versions, means ``imu_topics: [X]``).

Messages are taken and given as serialized CDR (``raw=True`` subscription, publishing
bytes) and converted with ``brain_motion_node.io.cdr``: the same decoder the offline
evaluation uses, and several times cheaper than rclpy message objects at 4-8 kHz.

Run::

    brain_motion_node --ros-args --params-file config/brain_motion.yaml
    ros2 run brain_motion_node brain_motion_node --ros-args --params-file config/brain_motion.yaml
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: tiny matrices, no BLAS threads

import gc
import json
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.publisher import Publisher
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from brain_motion_msgs.msg import BrainState, BrainStateBatch, InjuryRisk
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import Imu

from ..io import cdr
from ..io.atomic import LatestTextWriter
from ..core import kernels
from . import param_check
from ..io.bags import DIAGNOSTICS_TOPIC
from ..core.diagnostics import TransportGaps, build_statuses
from .node_params import NODE_PARAMS
from ..core.pipeline import Pipeline, PipelineConfig
from .sensors import BatchHold, SequenceLossCounter, plan_sensors, state_file_suffix


def parameter_overrides(node: Node) -> dict:
    """Every value rcl holds for ``node`` from --params-file and -p (its section rules,
    ``/**`` included), as plain Python values: the input of ``param_check.validate``."""
    out = {}
    for name, param in getattr(node, "_parameter_overrides", {}).items():
        v = param.value
        out[name] = list(v) if not isinstance(v, (str, bytes, bool, int, float, list)) \
            and v is not None else v
    return out


def _ros_value(v):
    return list(v) if isinstance(v, tuple) else v


def raw_publish(pub):
    """The call that publishes CDR ``bytes`` on ``pub``: for a plain rclpy ``Publisher`` its
    handle's ``publish_raw`` itself, without ``Publisher.publish``'s type checks and
    handle context (the handle's use count, which guards against a destruction from
    another thread: the node's publishers are made, used and destroyed on its one
    thread). That was 7-8 % of a burst's CPU after a 0.8 ms sleep, without DDS
    (docs/realtime.md, round 9). A lifecycle publisher keeps its ``publish``, which drops
    messages while inactive."""
    if type(pub) is Publisher:
        return pub.handle.publish_raw
    return pub.publish


def _descriptor(desc: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=desc, read_only=True)


def log_info_now(logger, message: str) -> None:
    """``logger.info(message)`` without rclpy's look-up of its caller: that runs
    ``inspect.getframeinfo`` and ``os.path.realpath`` on every call (0.2 ms warm, about 1 ms
    in the receive loop at the end of an impact: docs/realtime.md, round 11). The same
    rcutils call with this function's caller: the same line on the console and /rosout."""
    if logger.is_enabled_for(LoggingSeverity.INFO):
        f = sys._getframe(1)
        _rclpy.rclpy_logging_rcutils_log(LoggingSeverity.INFO, logger.name, message,
                                         f.f_code.co_name, f.f_code.co_filename, f.f_lineno)


class SensorChannel:
    """One sensor's live processing: its input subscription, pipeline, impact numbering,
    state file, load guard, loss counting, warnings and output publishers. The node (or
    its lifecycle variant) owns one per entry of ``imu_topics``; every per-sample decision
    is the pipeline's.

    The node's receive loop (``burst_loop.BurstLoop``, under ``run_node``) calls
    :meth:`take_burst` once per wake-up; under any other executor the subscription
    callback :meth:`_on_imu` takes the rest of the burst after its sample. Either way what
    is already queued is taken together (``take_message``, at most ``MAX_DRAIN`` samples):
    a sensor FIFO read out at once is processed in one go,
    its states published together on ``state_batch`` (one BrainStateBatch), and the
    samples taken that way carry their DDS publication sequence numbers, from which losses
    before the node are counted exactly (``lost_in_transport``; the stamp-gap estimate of
    ``diagnostics.TransportGaps`` stays beside it as ``lost_in_transport_estimated``).
    """

    MAX_DRAIN = 256  # samples per callback at most: the timers and other sensors get a turn
    #: decoded samples left in a burst for the compiled kernel to take them (below that,
    #: its call costs more than it saves: bench/bench_realtime.py, docs/performance.md)
    FAST_MIN_RUN = 2

    def __init__(self, node, topics, config: PipelineConfig, *, depth: int, out_qos, batch_qos,
                 publish_state: bool, state_every: int, state_batch: bool, max_lag_s: float,
                 state_path: Path, batch_hold_s: float = 0.0):
        self.node = node
        self.log = node.get_logger()
        self.topics = topics
        self.config = config
        self.pipeline = Pipeline(config)
        self.model_name = self.pipeline.model_name
        self.out_frame = config.output_frame_id
        self._put_state = cdr.brain_state_packer(self.out_frame, self.model_name)
        self.publish_state = publish_state
        self._state_every = state_every
        self._state_count = state_every - 1  # the first state is published
        make = node._make_publisher  # plain or lifecycle publishers (the node says)
        self.pub_state = make(BrainState, topics.state, out_qos) if publish_state else None
        self.pub_batch = make(BrainStateBatch, topics.state_batch, batch_qos) \
            if state_batch else None
        self.pub_risk = make(InjuryRisk, topics.risk, out_qos)
        self._send_state = raw_publish(self.pub_state) if self.pub_state is not None else None
        self._send_batch = raw_publish(self.pub_batch) if self.pub_batch is not None else None
        # state_batch_period_s: in the node's own loop the batch's states wait up to this
        # long to go out together (a publish costs about the same CPU whatever its
        # size: docs/realtime.md, rounds 6-7); the loop flushes them when it is due (BurstLoop)
        self._hold = BatchHold(batch_hold_s, self.MAX_DRAIN)
        #: this sensor's batch states are held (the receive loop must wake for them)
        self.holds_batches = self.pub_batch is not None and batch_hold_s > 0.0
        # the states go out as one batch per burst and nowhere else (the common output)
        self._batch_only = self._send_batch is not None and self._send_state is None \
            and not self.holds_batches
        self._depth = depth
        self.sub = None
        self._take = None
        self._burst_ctx = None
        self._pending_resume = ()
        self._state_warned = False
        self._max_lag = max_lag_s
        self._lag0 = 1 << 62
        self._cov_cache = [None, None, None, None]  # kernels.imu_burst_columns: shared covariances
        self._busy = 0.0
        self._cb_start = 0.0
        self._shedding = False
        self.gaps = TransportGaps(int(config.segmenter.gap_s * 1e9))
        self.seq = SequenceLossCounter()
        self.bursts = 0
        self.last_rx = None
        self._diag_prev = (time.monotonic(), 0)
        self._warned_above_full_scale = False
        self._warned_publishers = False
        self._warned_source = ""
        self.state_path = state_path
        self._state_writer = LatestTextWriter(state_path)
        self._resume()

    def publishers(self) -> list:
        return [p for p in (self.pub_state, self.pub_batch, self.pub_risk) if p is not None]

    def start_input(self) -> None:
        in_qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                            history=HistoryPolicy.KEEP_LAST, depth=self._depth,
                            durability=DurabilityPolicy.VOLATILE)
        self.sub = self.node.create_subscription(Imu, self.topics.imu, self._on_imu, in_qos,
                                                 raw=True)
        self._take = self.sub.handle.take_message
        # what kernels.node_burst needs of this channel, every burst; the load guard's clock
        # is CLOCK_MONOTONIC: a slewed or stepped wall clock is not the node falling behind
        self._burst_ctx = (self._take, Imu, self.MAX_DRAIN, self.seq, cdr.FRAME_IDS, time.monotonic_ns,
                           self._cov_cache, self.pipeline, self.gaps, self.out_frame,
                           self.model_name)
        self.node.inputs_epoch += 1

    def stop_input(self) -> None:
        self.flush_batch()
        if self.sub is not None:
            self.node.destroy_subscription(self.sub)
            self.sub = None
            self._take = None
            self._burst_ctx = None
            self.node.inputs_epoch += 1

    @property
    def lost_in_transport(self) -> int:
        return self.seq.lost

    # -- restart state ------------------------------------------------------------
    def _resume(self) -> None:
        try:
            snap = json.loads(self.state_path.read_text())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.log.warn(f"ignoring unreadable state file {self.state_path}: {exc}")
            return
        if not isinstance(snap, dict):
            self.log.warn(f"ignoring state file {self.state_path}: not a JSON object")
            return
        try:
            risks = self.pipeline.resume(snap)
        except (TypeError, ValueError) as exc:
            self.log.warn(f"ignoring state file {self.state_path}: {exc}")
            return
        self._pending_resume = risks
        who = f"{self.topics.imu}: " if self.topics.ns else ""
        for r in risks:
            self.log.warn(f"{who}impact {r.impact_id} was open when the previous run stopped: "
                          "closed as incomplete")

    def save_state(self, wait: bool = False) -> None:
        """Hand the restart state to the state file's writer thread (the receive loop does
        not wait for the disk); ``wait``: return once it is on disk (end of stream,
        clean-up)."""
        w = self._state_writer
        w.write(json.dumps(self.pipeline.snapshot(), default=float))
        if wait and not w.flush():
            self.log.warn(f"state file {self.state_path}: still not written after 10 s")
        if w.error is not None and not self._state_warned:
            self._state_warned = True
            self.log.warn(f"cannot write state file {self.state_path}: {w.error}")

    # -- per burst / per sample -----------------------------------------------------
    def _on_imu(self, data: bytes) -> None:
        """Subscription callback (any executor): this sample and the rest of its burst."""
        self._burst(data, None)

    def take_burst(self) -> int:
        """The node's own receive loop (``burst_loop.BurstLoop``): take what is queued (at
        most ``MAX_DRAIN``, every sample with its sequence number), process it, publish it
        once. Returns the number of samples taken (0: nothing was queued)."""
        if self._burst_ctx is not None and self.pipeline.fast:
            return self._burst_fast([], [], time.monotonic())
        take = self._take
        got = take(Imu, True) if take is not None else None
        if got is None:
            return 0
        return self._burst(got[0], got[1].get("publication_sequence_number"))

    def _burst(self, data, seq) -> int:
        """One burst: the sample ``data`` (DDS sequence number ``seq`` or None), then what
        is already queued behind it, up to ``MAX_DRAIN`` in all; its states published
        together. Returns the number of samples."""
        now = time.monotonic()
        if self._burst_ctx is not None and self.pipeline.fast:
            return self._burst_fast([data], [seq], now)
        self.last_rx = now
        self.bursts += 1
        states = []
        risks = []
        take = self._take
        sample = self._sample
        sample(data, seq, states, risks)
        n = 1
        if take is not None:
            while n < self.MAX_DRAIN:
                got = take(Imu, True)  # the rest of the burst, if it is already queued
                if got is None:
                    break
                sample(got[0], got[1].get("publication_sequence_number"), states, risks)
                n += 1
        self._publish(states, risks)
        self._load(now)
        return n

    def _burst_fast(self, datas: list, seqs: list, now: float) -> int:
        """:meth:`_sample` of a burst's samples (``datas``, ``seqs``: the messages taken
        already, if any, and their sequence numbers; then what is queued behind them) with
        the pipeline's common case in its compiled kernel (``Pipeline.process_run``: the
        same numbers): the burst is taken and decoded first, each run of decoded samples is
        then processed in order, a malformed or shed sample counted where it is. The
        common case, a whole burst in the kernel and its batch published, is
        ``kernels.node_burst``'s in one call. Returns the number of samples (0: none was
        queued)."""
        return kernels.channel_burst(self, datas, seqs, now)

    def _burst_rest(self, taken: tuple, datas: list, seqs: list, states: list, now: float) -> int:
        """The rest of a burst that ``kernels.node_burst`` did not finish (``taken``: what it
        returned, ``states``: the states it made), in Python. Returns the number of
        samples."""
        status, j, lag0, cols = taken
        self.last_rx = now
        self.bursts += 1
        risks = []
        if status >= 2:
            self._lag0 = lag0
            if status == 2:
                self._run_decoded(*cols, states, risks, start=None if j < 0 else j)
        else:  # shedding, or a sample that may start it, or a message not of the common kind
            self._decode_each(datas, states, risks)
        self._publish(states, risks)
        self._load(now)
        return len(datas)

    def _decode_each(self, datas: list, states: list, risks: list) -> None:
        """The burst's messages decoded one by one, each malformed or shed sample counted
        where it is, the others run through the pipeline in order."""
        stamps, frames, gyros, accels, gcovs, acovs = [], [], [], [], [], []
        decode = cdr.decode_imu_fields
        for data in datas:
            try:
                stamp_ns, frame_id, gyro, accel, gyro_cov, accel_cov = decode(data)
            except cdr.CdrError:
                stamp_ns = None
            if stamp_ns is None or self._overloaded(stamp_ns):
                # the samples before it are processed first (the per-sample order)
                if stamps:
                    self._run_decoded(stamps, frames, gyros, accels, gcovs, acovs, states,
                                      risks)
                    stamps, frames, gyros, accels, gcovs, acovs = [], [], [], [], [], []
                self._reject(stamp_ns, None if stamp_ns is None else frame_id)
            else:
                stamps.append(stamp_ns)
                frames.append(frame_id)
                gyros.append(gyro)
                accels.append(accel)
                gcovs.append(gyro_cov)
                acovs.append(accel_cov)
        if stamps:
            self._run_decoded(stamps, frames, gyros, accels, gcovs, acovs, states, risks)

    def _run_decoded(self, stamps, frames, gyros, accels, gcovs, acovs, states: list,
                     risks: list, start: int | None = None) -> None:
        """Decoded samples in order through the pipeline: runs of the common case in the
        kernel, every other sample through ``process``; stamp gaps counted as in
        :meth:`_sample`. ``start``: the caller already offered the kernel the samples and
        it took those before ``start`` (their gaps are counted here)."""
        p = self.pipeline
        n = len(stamps)
        i = 0
        while i < n:
            if start is None:
                j = p.process_common(stamps, frames, gyros, accels, gcovs, i, n, states,
                                     eligible=n - i >= self.FAST_MIN_RUN, flat=True)
            else:
                j, start = start, None
            if j > i:
                self.gaps.add_run(stamps, i, j)
                i = j
                if i >= n:
                    break
            self._process(stamps[i], frames[i], gyros[i], accels[i], gcovs[i], acovs[i], states,
                          risks)
            i += 1

    def _sample(self, data, seq, states: list, risks: list) -> None:
        self.seq.seen(seq)
        try:
            fields = cdr.decode_imu_fields(data)
        except cdr.CdrError:
            self._reject(None, None)
            return
        if self._overloaded(fields[0]):
            self._reject(fields[0], fields[1])
            return
        self._process(*fields, states, risks)

    def _reject(self, stamp_ns, frame_id) -> None:
        """A sample not given to the pipeline, counted: malformed (``stamp_ns`` None) or
        shed under overload (its stamp still counts for the transport gaps of the locked
        source)."""
        p = self.pipeline
        if stamp_ns is None:
            p.reject("malformed")
            return
        p.reject("overload")
        locked = p._locked_frame
        if locked is None or frame_id == locked:
            self.gaps.add(stamp_ns)

    def _process(self, stamp_ns, frame_id, gyro, accel, gyro_cov, accel_cov, states: list,
                 risks: list) -> None:
        """One decoded sample through ``Pipeline.process``; its states and risks appended."""
        p = self.pipeline
        n0 = p.timeline_rejects
        st, rk = p.process(stamp_ns, frame_id, gyro, accel, gyro_cov, accel_cov)
        # gaps of the locked source's timeline only: a second source's interleaved stamps
        # must not read as samples lost in transport
        if p.timeline_rejects == n0:
            self.gaps.add(stamp_ns)
        if st:
            states += st
        if rk:
            # a risk record goes out after the states up to its sample (the offline order)
            risks.append((len(states), rk))

    def _load(self, start: float) -> None:
        """Utilization: the share of wall time spent in this callback (EWMA). Back-to-back
        callbacks (a queue behind us) drive it up; a slow replay leaves it low."""
        end = time.monotonic()
        interval = start - self._cb_start if self._cb_start else 1.0
        self._cb_start = start
        if interval > 0.0:
            u = (end - start) / interval
            self._busy += 0.02 * ((u if u < 1.0 else 1.0) - self._busy)

    def _shed_limit_s(self) -> float:
        """How far behind the sensor [s] a saturated node starts shedding: ``max_lag_s``,
        capped at half of what the input queue holds at the stream's rate."""
        limit = self._max_lag
        p = self.gaps.period
        if p is not None:
            limit = min(limit, 0.5 * self._depth * p * 1e-9)
        return limit

    def _overloaded(self, stamp_ns: int) -> bool:
        """Load shedding: lag = CLOCK_MONOTONIC - stamp, relative to the smallest lag seen
        (the clocks' offset and the transport delay); shed while saturated and behind
        (hysteresis). Not the wall clock: this host's was seen slewing by 50 ms per second
        (docs/realtime.md, round 14), which a saturated node would have taken for falling
        behind, and shed samples it was keeping up with.
        The threshold is capped at half of what the input queue holds at the stream's rate:
        beyond that the queue itself would drop, silently."""
        lag = time.monotonic_ns() - stamp_ns
        if lag < self._lag0 or abs(lag - self._lag0) > kernels.LAG_RESTART_NS:
            self._lag0 = lag  # first sample, faster clock, or a new timeline
        behind = (lag - self._lag0) * 1e-9
        limit = self._shed_limit_s()
        who = f"{self.topics.imu}: " if self.topics.ns else ""
        if self._shedding:
            if behind < 0.5 * limit:
                self._shedding = False
                self.log.warn(f"{who}overload over: "
                              f"{self.pipeline.rejected['overload']} sample(s) dropped so far")
        elif behind > limit and self._busy > 0.25:
            self._shedding = True
            self.log.warn(
                f"{who}overload: {behind * 1e3:.0f} ms behind the sensor and "
                "saturated; dropping samples until caught up (counted as rejected.overload)")
        return self._shedding

    def _publish(self, states, risks) -> None:
        """``states``: StateRecords in order; ``risks``: (number of states before it,
        RiskRecords) in order."""
        if self._pending_resume:
            # published once the outputs exist and a first sample proves someone listens
            pend, self._pending_resume = self._pending_resume, ()
            for r in pend:
                self._publish_risk(r)
        if not risks:
            self._publish_states(states)
            return
        done = 0
        for upto, rk in risks:  # the offline order: a sample's states, then its risks
            if upto > done:
                self._publish_states(states[done:upto])
                done = upto
            self.flush_batch()  # a risk goes out after the states before it
            for r in rk:
                self._publish_risk(r)
        if done < len(states):
            self._publish_states(states[done:])
        self.save_state()

    def _publish_states(self, states) -> None:
        if not states:
            return
        if self.pub_batch is not None:
            if self.holds_batches and self.node.receive_in_loop:
                for batch in self._hold.add(states, time.monotonic()):
                    self._publish_batch(batch)
            else:
                self._publish_batch(states)
        send = self._send_state
        if send is None:
            return
        every = self._state_every
        put, head = self._put_state, cdr.CDR_LE_HEADER
        for st in states:
            self._state_count += 1
            # every Nth state (the model still runs on every sample; risk is unaffected)
            if self._state_count >= every:
                self._state_count = 0
                buf = bytearray(head)
                put(buf, st)
                send(bytes(buf))

    def _publish_batch(self, states) -> None:
        self._send_batch(kernels.brain_state_batch_cdr(
            states[-1][0], self.out_frame, states, self.model_name))

    def flush_batch(self) -> None:
        """Publish the states held for the batch topic (``state_batch_period_s``), if any."""
        held = self._hold.flush()
        if held:
            self._publish_batch(held)

    def batch_due_in(self, now: float) -> float:
        """Seconds until the held batch is due (negative: overdue); inf: nothing held."""
        return self._hold.due_in(now)

    def _publish_risk(self, r) -> None:
        self.pub_risk.publish(cdr.encode_injury_risk(r.stamp_ns, self.out_frame, *r[1:]))
        if r.impact_complete:
            s = self.pipeline.impacts[-1] if self.pipeline.impacts else None
            how = "incomplete" if r.impact_incomplete else "complete"
            who = f"{self.topics.imu}: " if self.topics.ns else ""
            log_info_now(
                self.log, f"{who}impact {r.impact_id} {how}: peak theta {r.peak_theta:.4f} rad, "
                f"at_risk={r.at_risk}, risk {r.risk:.2f}, BrIC {r.bric:.3f}, "
                f"DAMAGE {r.damage:.3f}, HIC15 {r.hic15:.1f}"
                + (f" ({s.end_reason})" if s is not None else ""))

    # -- diagnostics -------------------------------------------------------------
    def accounting(self) -> dict:
        c = self.pipeline.counters()
        c["lost_in_transport"] = self.seq.lost
        c["lost_in_transport_estimated"] = self.gaps.lost
        c["sequence_numbers_known"] = self.seq.known
        c["bursts"] = self.bursts
        return c

    def statuses(self, now: float, extra: list) -> list:
        """This sensor's two statuses (``diagnostics.build_statuses``, as evaluate writes
        them, with the live process's keys); warns once about values above the gyro full
        scale and about second sources."""
        c = self.pipeline.counters()
        t0, n0 = self._diag_prev
        rate = (c["samples_in"] - n0) / max(now - t0, 1e-9)
        self._diag_prev = (now, c["samples_in"])
        who = f"{self.topics.imu}: " if self.topics.ns else ""
        above = c["estimator"].get("above_full_scale", 0)
        if above and not self._warned_above_full_scale:
            # said once: the values are used as data (docs/estimation.md, "Saturation")
            self._warned_above_full_scale = True
            self.log.warn(
                f"{who}gyro values beyond the declared full scale "
                f"(estimator.gyro_full_scale_rad_s = {self.config.estimator.gyro_full_scale_rad_s:g} "
                f"rad/s): a sensor of that range cannot read them, so they are used as data "
                f"and counted (estimator.above_full_scale on /diagnostics); declare the "
                f"sensor's real range")
        publishers = self.check_sources()
        ns = self.topics.ns
        live = [("imu_topic", self.topics.imu),
                ("lost_in_transport", self.seq.lost),
                ("sequence_numbers_known", self.seq.known),
                ("samples_per_burst", f"{c['samples_in'] / max(self.bursts, 1):.2f}"),
                ("load", f"{self._busy:.2f}")] + list(extra)
        return build_statuses(c, self.pipeline.impacts, self.model_name,
                              self.config.sensor_frame_id or (ns.strip("/") if ns else "imu"),
                              rate, self.last_rx is not None, self.gaps.lost, live,
                              publishers=publishers, namespace=ns,
                              lost_before_node=self.seq.lost)

    def check_sources(self) -> int:
        """Publishers on this sensor's IMU topic (graph) and second sources seen (pipeline):
        warn once each, in one clear line. Returns the number of publishers."""
        try:
            publishers = self.node.count_publishers(self.sub.topic_name) if self.sub else 0
        except Exception:  # noqa: BLE001 - the graph query is advisory
            publishers = 0
        if publishers > 1 and not self._warned_publishers:
            self._warned_publishers = True
            self.log.warn(
                f"second source: {publishers} publishers on {self.sub.topic_name}; this node "
                "locks onto the first sensor (frame_id, clock) and rejects the others as "
                "second_source; give each sensor its own topic")
        note = self.pipeline.second_source_note()
        if note and note != self._warned_source:
            if not self._warned_source:
                who = f"{self.topics.imu}: " if self.topics.ns else ""
                self.log.warn(who + note)
            self._warned_source = note
        return publishers

    def close(self) -> None:
        """The channel is dropped: its state file's last text written, its thread ended."""
        self._state_writer.close()

    def finish(self) -> None:
        """End of stream: close an open impact (incomplete), publish it, keep the state."""
        states, risks = self.pipeline.finish()
        self._publish(list(states), [(len(states), risks)] if risks else [])
        self.flush_batch()
        self.save_state(wait=True)


class BrainMotionShell:
    """The node's building blocks over any rclpy node class (``Node`` or ``LifecycleNode``):
    parameters, one :class:`SensorChannel` per entry of ``imu_topics`` (pipeline and
    outputs), the input subscriptions, diagnostics."""

    #: a bad parameter: refused at construction (plain node), or at configure (managed node)
    DEFER_PARAM_ERRORS = False

    def destroy_node(self):
        for c in getattr(self, "channels", ()):
            c.close()
        return super().destroy_node()

    def _declare_parameters(self) -> None:
        # one reader and validator for the node and evaluate (param_check): the values rcl
        # read from --params-file / -p are checked there (types from the defaults, ranges,
        # unknown names refused; imu_topic, the old name, read as imu_topics) and declared
        # as checked, read-only
        try:
            pipe, nodep = param_check.validate(parameter_overrides(self))
            self._param_error = None
        except param_check.ParamError as exc:
            if not self.DEFER_PARAM_ERRORS:
                raise
            # a managed node reports a bad parameter as a failed configure and stays up
            self._param_error = exc
            pipe, nodep = param_check.defaults()
        for name, (_value, desc) in NODE_PARAMS.items():
            self.declare_parameter(name, _ros_value(nodep[name]), _descriptor(desc),
                                   ignore_override=True)
        for name, value in pipe.items():
            self.declare_parameter(name, _ros_value(value), _descriptor(
                "Pipeline parameter (meaning and units: config/brain_motion.yaml)."),
                ignore_override=True)
        self.add_on_set_parameters_callback(self._refuse_changes)
        self.gc_pauses = GcPauses()
        self.channels = []
        self.pub_diag = None

    def _make_publisher(self, msg_type, topic, qos):
        return self.create_publisher(msg_type, topic, qos)

    #: set by ``run_node`` before the executor sees the node: the IMU subscriptions are
    #: then waited on by ``burst_loop.BurstLoop``, not dispatched by the executor
    receive_in_loop = False
    #: changes whenever a channel subscribes or unsubscribes (the receive loop's wait set)
    inputs_epoch = 0

    @property
    def subscriptions(self):
        """The subscriptions an executor serves (rclpy's ``Node.subscriptions``): without
        the IMU inputs while the node's own receive loop takes them."""
        if not self.receive_in_loop:
            yield from self._subscriptions
            return
        for s in self._subscriptions:
            if getattr(s.callback, "__func__", None) is not SensorChannel._on_imu:
                yield s

    def _configure(self) -> None:
        """Per sensor: pipeline, counters, outputs and the restart state (no input yet)."""
        if self._param_error is not None:
            raise self._param_error
        defaults = PipelineConfig().flat()
        p = {n: self.get_parameter(n).value for n in defaults}
        self.config = PipelineConfig.from_flat(p)
        plan = plan_sensors(list(self.get_parameter("imu_topics").value or []))
        self._depth = int(self.get_parameter("qos_depth").value)
        out_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST,
                             depth=int(self.get_parameter("output_depth").value))
        # a batch holds up to MAX_DRAIN states: its own (shorter) queue bounds the memory
        batch_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                               history=HistoryPolicy.KEEP_LAST,
                               depth=int(self.get_parameter("state_batch_depth").value))
        self.pub_diag = self._make_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        state_file = str(self.get_parameter("state_file").value)
        self.channels = []
        for t in plan:
            self.channels.append(SensorChannel(
                self, t, self.config, depth=self._depth, out_qos=out_qos, batch_qos=batch_qos,
                publish_state=bool(self.get_parameter("publish_state").value),
                state_every=int(self.get_parameter("state_decimation").value),
                state_batch=bool(self.get_parameter("state_batch").value),
                batch_hold_s=float(self.get_parameter("state_batch_period_s").value),
                max_lag_s=float(self.get_parameter("overload_max_lag_s").value),
                state_path=self._state_path(state_file, state_file_suffix(t.ns))))
        self.model_name = self.channels[0].model_name
        self.out_frame = self.config.output_frame_id
        self._diag_timer = None
        self._start = time.monotonic()
        self._warned_no_data = False

    def _start_input(self) -> None:
        """Subscribe to the IMU topics and start the diagnostics timer."""
        for c in self.channels:
            c.start_input()
        self._diag_timer = self.create_timer(
            float(self.get_parameter("diagnostics_period_s").value), self._publish_diagnostics)
        names = ", ".join(c.topics.imu for c in self.channels)
        self.get_logger().info(
            f"listening on {names} (best effort, depth {self._depth}); model {self.model_name}; "
            f"flag at peak |theta| > {self.config.theta_threshold_rad:.4g} rad; "
            f"kernels {kernels.describe()}")

    def _stop_input(self) -> None:
        for c in self.channels:
            c.stop_input()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None

    # single-sensor view (the first sensor), as before (tests and tools read these)
    @property
    def pipeline(self) -> Pipeline:
        return self.channels[0].pipeline

    @property
    def state_path(self) -> Path:
        return self.channels[0].state_path

    @property
    def lost_in_transport(self) -> int:
        return self.channels[0].lost_in_transport

    # -- restart state ------------------------------------------------------------
    def _state_path(self, configured: str, suffix: str) -> Path:
        if configured:
            p = Path(configured).expanduser()
            return p.with_name(p.stem + suffix + p.suffix) if suffix else p
        home = Path(os.environ.get("ROS_HOME", "~/.ros")).expanduser()
        return home / "brain_motion" / f"{self.get_name()}{suffix}.state.json"

    def _save_state(self) -> None:
        for c in self.channels:
            c.save_state(wait=True)

    def _refuse_changes(self, params):
        names = ", ".join(p.name for p in params)
        return SetParametersResult(
            successful=False,
            reason=f"{names}: brain_motion parameters fix the set-up and are read-only; "
                   "restart the node with a new params file")

    # -- diagnostics -------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        if not self._warned_no_data and now - self._start > \
                float(self.get_parameter("no_data_warning_s").value):
            silent = [c.topics.imu for c in self.channels if c.last_rx is None]
            if silent:
                self._warned_no_data = True
                self.get_logger().warn(f"still waiting for data on {', '.join(silent)}")
        extra = [("gc_max_pause_ms", f"{self.gc_pauses.max_pause_s * 1e3:.2f}"),
                 ("gc_full_collections", self.gc_pauses.full_collections),
                 ("kernels", kernels.describe())]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=bytes([st.level]), name=st.name, message=st.message,
                                       hardware_id=st.hardware_id,
                                       values=[KeyValue(key=k, value=v) for k, v in st.values])
                      for c in self.channels for st in c.statuses(now, extra)]
        self.pub_diag.publish(msg)

    def shutdown(self) -> None:
        """End of stream: close open impacts (incomplete) and report the accounting."""
        for c in self.channels:
            c.finish()
        self._publish_diagnostics()
        for c in self.channels:
            who = f" {c.topics.imu}" if len(self.channels) > 1 else ""
            note = c.pipeline.second_source_note()
            if note:
                self.get_logger().warn(f"{c.topics.imu}: {note}" if who else note)
            self.get_logger().info(f"accounting{who}: " + json.dumps(c.accounting()))
        self.get_logger().info(f"longest garbage-collector pause {self.gc_pauses.max_pause_s * 1e3:.1f} ms, "
                               f"{self.gc_pauses.full_collections} full collection(s)")
        self.gc_pauses.close()


class BrainMotionNode(BrainMotionShell, Node):
    """The node: one :class:`SensorChannel` per entry of ``imu_topics``; every per-sample
    decision is the pipeline's."""

    def __init__(self, **kwargs):
        super().__init__("brain_motion", **kwargs)
        self._declare_parameters()
        self._configure()
        self._start_input()


def _use_fastdds_profile() -> None:
    """A short DDS participant lease, so that peers forget a killed node in about 2 s and a
    restarted node gets its input at once (config/fastdds_brain_motion.xml says why)."""
    if "FASTRTPS_DEFAULT_PROFILES_FILE" in os.environ or "FASTDDS_DEFAULT_PROFILES_FILE" in os.environ:
        return
    from importlib import resources
    path = resources.files("brain_motion_node").joinpath("config", "fastdds_brain_motion.xml")
    if path.is_file():
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)


class GcPauses:
    """The garbage collector's longest pause [s] and number of full collections.

    A full collection walks every tracked object of the process (rclpy, numpy, scipy:
    ~80k objects, 35 ms here on a quiet machine); at 8 kHz that is 280 samples queued.
    ``main`` freezes the start-up objects (:func:`gc.freeze`) so that collections only
    walk what the run allocates; this shows what is left, on ``/diagnostics``.
    """

    def __init__(self):
        self.max_pause_s = 0.0
        self.full_collections = 0
        self._t0 = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        d = time.perf_counter() - self._t0
        if d > self.max_pause_s:
            self.max_pause_s = d
        if info.get("generation") == 2:
            self.full_collections += 1

    def reset(self) -> None:
        self.max_pause_s = 0.0
        self.full_collections = 0

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


def run_node(make_node, program: str, args=None, done=lambda node: False,
             finish=lambda node: node.shutdown()) -> int:
    """Run the node ``make_node()`` until SIGINT/SIGTERM, rclpy shutdown or ``done(node)``,
    then ``finish(node)`` (publish the end of an open impact) and give its last messages a
    moment to leave. Shared by the plain and the managed node; returns the exit status."""
    _use_fastdds_profile()
    # Our own SIGINT/SIGTERM handling: rclpy's handler would invalidate the context before
    # the node has published the end of an open impact and its last diagnostics.
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - bad --ros-args etc.: one line, no traceback
        print(f"{program}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    stop = {"flag": False}

    def _on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        try:
            node = make_node()
        except (ValueError, TypeError, ParameterException) as exc:
            # ParamError (param_check) is a ValueError naming the parameter
            # a bad params file or -p value: one line, no traceback
            print(f"{program}: error: {exc}", file=sys.stderr)
            return 2
        # EventsExecutor.spin() never dispatches in this rclpy build; spin_once does (it
        # serves the lifecycle services too). The IMU inputs are not the executor's: one
        # wait per burst (burst_loop.py says why)
        from rclpy.experimental import EventsExecutor
        from .burst_loop import BurstLoop
        node.receive_in_loop = True
        executor = EventsExecutor()
        executor.add_node(node)
        # the executor (services, lifecycle, the diagnostics timer) is served at least as
        # often as /diagnostics is due, and at most every 50 ms while samples flow
        loop = BurstLoop(node, executor, receive_period_s=float(
            node.get_parameter("receive_period_s").value), executor_period_s=min(
            0.05, float(node.get_parameter("diagnostics_period_s").value)))
        # everything made so far lives as long as the process: keep it out of the
        # collector's walks (a full collection of it stalls the callback for tens of ms)
        gc.collect()
        gc.freeze()
        node.gc_pauses.reset()
        # rclpy.ok() only every 64 wake-ups: it showed at 4 % of the node's time in py-spy
        # when called per DDS event
        run_once, ok, n = loop.run_once, rclpy.ok, 0
        while not stop["flag"] and not done(node):
            run_once()
            n += 1
            if not n & 63 and not ok():
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                finish(node)
                _wait_for_acks(node, 0.3)
            finally:
                node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def _wait_for_acks(node, timeout_s: float) -> bool:
    """Wait until every reliable subscriber has acknowledged what ``node`` published (the
    end of an open impact, the last diagnostics), at most ``timeout_s`` in all; True when
    all did. (A fixed 0.3 s sleep before: every stop took it, with or without subscribers.)"""
    from rclpy.duration import Duration
    t_end = time.monotonic() + timeout_s
    for pub in list(node.publishers):
        left = t_end - time.monotonic()
        if left <= 0.0 or not rclpy.ok():
            return False
        try:
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                return False
        except Exception:  # noqa: BLE001 - a publisher already destroyed: nothing to wait for
            continue
    return True


def main(args=None) -> int:
    return run_node(BrainMotionNode, "brain_motion_node", args)


if __name__ == "__main__":
    sys.exit(main())
