"""The node's receive loop: one wake-up per burst of IMU samples, not one per sample.

Under the EventsExecutor every DDS sample is one event and every event one ``spin_once``,
and a ``spin_once`` costs about 35 us of CPU even when it finds nothing to do (measured
here: 10k empty ``spin_once(timeout_sec=0)`` per second use 0.35 of a core); the samples a
callback had already taken with the rest of its burst still cost one each. So the IMU
subscriptions are waited on in an rcl wait set of their own instead (``WaitSet``, the
primitive the rclpy executors are built on): once woken, each ready sensor takes what is
queued (``SensorChannel.take_burst``: every sample with its DDS sequence number), runs it
through its pipeline and publishes once. Everything else of the node (parameter and
lifecycle services, the diagnostics timer, the managed node's transitions) stays with
the EventsExecutor, spun with timeout 0 at most every ``executor_period_s`` while samples
flow and whenever the wait set times out (``idle_wait_s``), so a service waits at most
about that long for its answer. ``executor_period_s`` is 50 ms: a spin that finds nothing
costs about 70 us of the main thread, 1.9-2.3 us per sample at 4 kHz with a spin every
10 ms (``bench/insitu``, round 9), and a parameter or lifecycle service answered within
50 ms while samples flow is still prompt. With ``state_batch_period_s`` > 0 a sensor's
batch states are held for up to that long and published together: the wait then ends when
the oldest held batch is due, and a due batch is published after the wait. With
``receive_period_s`` > 0 the loop wakes at most once per that period while samples flow:
after a wake-up that took samples it sleeps out the rest of the period, then takes
everything that arrived meanwhile as one burst (one wake-up, one pass of the kernel, one
publish for several samples; a stream that pauses is still served at its next sample).
With one sensor and no receive period, the wait and the burst that follows it are one
compiled call (``kernels.wait_burst``: the Python of a wake-up cost more than its kernels,
docs/realtime.md round 10); the wait set is made anew only when a channel subscribes or
unsubscribes (``node.inputs_epoch``).

The node hides its IMU subscriptions from the executor while this loop runs
(``BrainMotionShell.subscriptions``); any other executor spinning the node gets them as
ordinary subscriptions (``SensorChannel._on_imu``).
"""

from __future__ import annotations

import time

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from ..core import kernels


class BurstLoop:
    """Waits on the IMU subscriptions of ``node.channels`` and serves ``executor``."""

    def __init__(self, node, executor, *, idle_wait_s: float = 0.01,
                 executor_period_s: float = 0.05, receive_period_s: float = 0.0):
        self.node = node
        self.receive_period_s = receive_period_s
        self._took_at = None  # when the last wake-up that took samples began (monotonic s)
        self.executor = executor
        self.idle_wait_ns = int(idle_wait_s * 1e9)
        self.executor_period_s = executor_period_s
        self._seen = None  # (node.channels, node.inputs_epoch) the wait set was made for
        self._chans = ()
        self._ws = None
        self._handles = ()  # the subscriptions' handles, in the wait set's order
        self._ready_chans = ()  # (pointer, channel) of the wait set
        self._single = None  # the channel, when the wait set has just one
        self._holding = False  # some sensor holds its batch's states (state_batch_period_s)
        self._last_spin = 0.0
        self.wakeups = 0  # wait-set returns with at least one burst taken

    def _rebuild(self) -> None:
        node = self.node
        self._seen = (node.channels, node.inputs_epoch)
        chans = self._chans = tuple(c for c in node.channels if c.sub is not None)
        if not chans:
            self._ws = None
            return
        self._ws = _rclpy.WaitSet(len(chans), 0, 0, 0, 0, 0, node.context.handle)
        self._handles = tuple(c.sub.handle for c in chans)
        self._ready_chans = tuple((c.sub.handle.pointer, c) for c in chans)
        self._single = chans[0] if len(chans) == 1 else None
        self._holding = any(c.holds_batches for c in chans)

    def run_once(self) -> None:
        """One wait (or one executor spin when no input is subscribed)."""
        node = self.node
        seen = self._seen
        if seen is None or seen[0] is not node.channels or seen[1] != node.inputs_epoch:
            self._rebuild()  # subscribed or unsubscribed (lifecycle): a new wait set
        ws = self._ws
        if ws is None:  # a managed node not active: only its services and transitions
            self.executor.spin_once(timeout_sec=self.idle_wait_ns * 1e-9)
            return
        if self._took_at is not None:  # receive_period_s: wake at most once per period
            rest = self._took_at + self.receive_period_s - time.monotonic()
            if rest > 0.0:
                time.sleep(rest)
        timeout = self.idle_wait_ns
        if self._holding:  # a held batch (state_batch_period_s) wakes the loop when it is due
            now = time.monotonic()
            due = min(c.batch_due_in(now) for c in self._chans)
            if due < self.idle_wait_ns * 1e-9:
                timeout = max(int(due * 1e9), 0)
        one = self._single
        if one is not None and self.receive_period_s <= 0.0:
            # one sensor, no period: the wait and its burst in one compiled call
            n = kernels.wait_burst(ws, self._handles, timeout, one)
            ready = n >= 0
            self.wakeups += n > 0
        else:
            ready = self._wait_and_take(ws, timeout)
        now = time.monotonic()
        if self._holding:
            for c in self._chans:
                if c.batch_due_in(now) <= 0.0:
                    c.flush_batch()
        if not ready or now - self._last_spin >= self.executor_period_s:
            self._last_spin = now
            self.executor.spin_once(timeout_sec=0.0)

    def _wait_and_take(self, ws, timeout: int) -> bool:
        """One wait on every subscription, each ready sensor's burst taken (the receive
        period's clock kept). Returns whether any was ready."""
        ws.clear_entities()
        for handle in self._handles:
            ws.add_subscription(handle)
        ws.wait(timeout)
        ready = ws.get_ready_entities("subscription")
        if ready:
            woke = time.monotonic() if self.receive_period_s > 0.0 else None
            took = False
            for ptr, c in self._ready_chans:
                if ptr in ready and c.take_burst():
                    took = True
            self.wakeups += took
            self._took_at = woke if took else None
        else:
            self._took_at = None
        return bool(ready)
