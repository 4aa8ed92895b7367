"""The node's compiled burst path (``kernels.node_burst``, ``channel_burst``, the pipeline's
state kept in ``kernels.QuietState`` between bursts) against the per-sample code, with
both builds of the kernels (issue 14, round 10).

A real ``BrainMotionNode`` (on a domain of its own, nobody listening) takes the stress
stream of ``test_fast_path`` (impacts, a clipping gyro, NaN, duplicated, out-of-order and
jumping stamps, a second frame and clock, covariances of every kind) plus malformed
messages, in bursts of 1 to 8 messages with DDS sequence numbers (some lost), through
``SensorChannel.take_burst`` with its subscription's take served from a queue. The
states it publishes (every batch decoded), its risk records and its counters must equal
those of a ``Pipeline(fast=False)`` fed the same messages one by one, bit for bit.
"""

from __future__ import annotations

import collections
import contextlib
import struct

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from brain_motion_node.core import kernels  # noqa: E402
from brain_motion_node.core.pipeline import Pipeline  # noqa: E402
from brain_motion_node.io import cdr  # noqa: E402
from rosenv import fresh_domain  # noqa: E402
from test_fast_path import stress_samples  # noqa: E402


@contextlib.contextmanager
def kernels_of(build: str):
    """Every kernel of ``build`` ("compiled": the ones in use, "python": their Python
    build), also where one kernel calls another (the module's own globals)."""
    if build == "compiled":
        if not kernels.COMPILED:
            pytest.skip(kernels.describe())
        yield
        return
    saved = {name: getattr(kernels, name) for name in kernels.__all__}
    saved["COMPILED"] = kernels.COMPILED
    for name in kernels.__all__:
        setattr(kernels, name, kernels.PURE[name])
    kernels.COMPILED = True  # the node's pipeline takes its fast path (Pipeline(fast=None))
    try:
        yield
    finally:
        for name, f in saved.items():
            setattr(kernels, name, f)


def _messages(n: int = 9000) -> list:
    out = []
    for k, (_log, stamp, frame, g, a, gc, ac) in enumerate(stress_samples()[:n]):
        data = cdr.encode_imu(stamp, frame, g, a, (0.0,) * 9 if gc is None else gc, ac)
        if k % 997 == 500:
            data = data[:23]  # truncated: malformed
        out.append(data)
    return out


def _bits(x):
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, dict):
        return {k: _bits(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_bits(v) for v in x]
    return x


class _Sink:
    def __init__(self):
        self.sent = []

    def publish(self, data):
        self.sent.append(bytes(data))


@contextlib.contextmanager
def _queued_channel(params: dict):
    """A real ``BrainMotionNode`` with ``params`` (name -> value) on a domain of its own,
    receiving in its loop; its first channel's take served from the deque it yields with
    the channel: ``(channel, queue)``."""
    from brain_motion_node.ros.node import BrainMotionNode
    rclpy.init(domain_id=fresh_domain())
    try:
        node = BrainMotionNode(parameter_overrides=[rclpy.parameter.Parameter(k, value=v)
                                                    for k, v in params.items()])
        node.receive_in_loop = True
        try:
            c = node.channels[0]
            q = collections.deque()
            c._take = lambda _t, _raw: q.popleft() if q else None
            c._burst_ctx = (c._take,) + c._burst_ctx[1:]
            yield c, q
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def _run_node(msgs: list, build: str, busy: float, tmp_path, fast: bool = True,
              split: bool = False) -> dict:
    """The node's states, risks and counters for ``msgs`` in bursts of 1 to 8. With
    ``split`` a burst of two or more arrives in two parts: the take finds nothing (None)
    after the first part, as when the rest of a sensor's FIFO read is still on its way."""
    params = {"publish_state": False, "state_batch": True,
              "state_file": str(tmp_path / f"{build}-{fast}-{split}-{busy}.json")}
    with kernels_of(build), _queued_channel(params) as (c, q):
        c.pipeline.fast = fast  # False: every sample through _sample (per sample)
        batches = []
        c._send_batch = batches.append
        risks = _Sink()
        c.pub_risk = risks
        rng = np.random.default_rng(3)
        cuts = np.random.default_rng(5)  # apart: the bursts and losses stay the same
        seq, i, taken, calls, bursts, splits = 0, 0, 0, 0, 0, 0
        while i < len(msgs):
            b = int(rng.integers(1, 9))
            cut = int(cuts.integers(1, b)) if split and b > 1 else -1
            for k, data in enumerate(msgs[i:i + b]):
                if k == cut:
                    q.append(None)  # the take finds nothing here
                    splits += 1
                seq += 1 + (rng.random() < 0.01)  # now and then one lost before us
                q.append((data, {"publication_sequence_number": seq}))
            while q:  # the next wake-up takes what the last one left
                c._busy = busy  # the load guard's reading (back to back it saturates)
                taken += c.take_burst()
                calls += 1
            i += b
            bursts += 1
        assert taken == len(msgs)
        states = [_bits(s) for b in batches for s in cdr.decode_brain_state_batch(b)[2]]
        return {"states": states, "risks": [_bits(cdr.decode_injury_risk(r))
                                            for r in risks.sent],
                "counters": _bits(c.pipeline.counters()), "lost": c.seq.lost,
                "gaps": (c.gaps.last, _bits(c.gaps.period), c.gaps.lost),
                "calls": (calls, bursts, splits, len(batches))}


def _reference(msgs: list, config) -> dict:
    p = Pipeline(config, fast=False)
    states, risks = [], []
    out_frame = config.output_frame_id
    for data in msgs:
        try:
            fields = cdr.decode_imu_fields(data)
        except cdr.CdrError:
            p.reject("malformed")
            continue
        st, rk = p.process(*fields)
        for s in st:
            b = cdr.encode_brain_state_batch(s[0], out_frame, [s], p.model_name)
            states += [_bits(x) for x in cdr.decode_brain_state_batch(b)[2]]
        risks += [_bits(cdr.decode_injury_risk(cdr.encode_injury_risk(r.stamp_ns, out_frame, *r[1:])))
                  for r in rk]
    return {"states": states, "risks": risks, "counters": _bits(p.counters())}


@pytest.mark.parametrize("build", ["compiled", "python"])
def test_node_bursts_equal_the_per_sample_pipeline(build, tmp_path):
    """Load guard not saturated: every burst the compiled path can take goes through it in
    one call; what it publishes and counts is what the per-sample pipeline gives."""
    from brain_motion_node.ros.node import BrainMotionNode  # noqa: F401  (the import works)
    msgs = _messages()
    got = _run_node(msgs, build, 0.0, tmp_path)
    rclpy.init(domain_id=fresh_domain())
    try:
        from brain_motion_node.ros.node import BrainMotionNode as N
        node = N(parameter_overrides=[rclpy.parameter.Parameter(
            "state_file", value=str(tmp_path / "ref.json"))])
        config = node.channels[0].config
        node.destroy_node()
    finally:
        rclpy.shutdown()
    want = _reference(msgs, config)
    assert len(got["states"]) > 8000
    assert got["states"] == want["states"]
    assert got["risks"] == want["risks"] and len(want["risks"]) >= 3
    assert got["counters"] == want["counters"]
    assert got["lost"] > 0  # the numbers skipped above were counted as lost


@pytest.mark.parametrize("build", ["compiled", "python"])
def test_saturated_bursts_are_judged_as_sample_by_sample(build, tmp_path):
    """Load guard saturated (busy 0.5 before every burst): a burst goes through the compiled
    path unless one of its samples is further behind the sensor than the shedding limit
    (the stream's stamp jumps), then each sample is judged (shed or processed) in Python.
    The node gives the same states, risks and counters as the node without its compiled
    path (every sample through ``_sample`` and its load guard), and every sample is
    accounted for."""
    msgs = _messages()
    got = _run_node(msgs, build, 0.5, tmp_path)
    want = _run_node(msgs, "python", 0.5, tmp_path, fast=False)
    assert got.pop("calls") == want.pop("calls")
    assert got == want
    c = got["counters"]
    assert c["rejected"]["overload"] > 0  # shedding started (the stream's forward glitch)
    assert c["samples_in"] == len(msgs)
    assert c["processed"] + sum(c["rejected"].values()) + c["pending"] == len(msgs)


@pytest.mark.parametrize("build", ["compiled", "python"])
def test_the_rest_of_a_fifo_read_goes_into_the_same_batch(build, tmp_path):
    """Bursts that arrive in two parts (the take finds nothing in between): the compiled
    path takes the second part before it publishes, so most bursts need one wake-up and
    one batch, not two; what it publishes and counts is what it gives unsplit and what the
    per-sample node gives (which needs a wake-up per part)."""
    msgs = _messages()
    got = _run_node(msgs, build, 0.0, tmp_path, split=True)
    whole = _run_node(msgs, build, 0.0, tmp_path)
    per_sample = _run_node(msgs, "python", 0.0, tmp_path, fast=False, split=True)
    calls, bursts, splits, batches = got.pop("calls")
    whole.pop("calls")
    p_calls, _, p_splits, _ = per_sample.pop("calls")
    assert got == whole == per_sample
    assert p_splits == splits > 0.8 * bursts and p_calls == bursts + splits
    # the stress stream's impacts, gaps, rejects and second clock send a fifth of its
    # bursts to the per-sample code, which stops at the gap: those take a second wake-up
    assert calls - bursts < 0.3 * splits
    assert batches <= calls


def _shed_under_clocks(monkeypatch, tmp_path, fast: bool, wall_rate: float, node_ms_per_ms: float) -> dict:
    """A saturated node (load guard at 0.5) fed a quiet 1 kHz stream in bursts of 4, on
    fake clocks: CLOCK_MONOTONIC advances ``node_ms_per_ms`` ms per ms of stream (1: the
    node keeps up exactly, more: it falls behind), the wall clock ``wall_rate`` times as
    fast as CLOCK_MONOTONIC (1.05: the 50 ms per second slew of round 14). The sensor's
    stamps run on true time from the wall clock's start. Returns the node's counters."""
    import time

    t = {"mono": 5_000_000_000}
    mono0 = t["mono"]
    wall0 = 1_790_000_000_000_000_000
    # before the node is made: its burst context keeps the clock function it finds
    monkeypatch.setattr(time, "monotonic_ns", lambda: t["mono"])
    monkeypatch.setattr(time, "time_ns", lambda: wall0 + int((t["mono"] - mono0) * wall_rate))
    params = {"publish_state": False, "state_batch": True, "overload_max_lag_s": 0.05,
              "state_file": str(tmp_path / f"clock-{fast}-{wall_rate}.json")}
    with _queued_channel(params) as (c, q):
        c.pipeline.fast = fast
        c._send_batch = lambda _b: None
        c.pub_risk = _Sink()
        seq = 0
        for burst in range(750):  # 3 s
            t["mono"] += int(4 * 1_000_000 * node_ms_per_ms)
            for k in range(4):
                i = burst * 4 + k
                seq += 1
                data = cdr.encode_imu(wall0 + i * 1_000_000, "mouthguard", (0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
                q.append((data, {"publication_sequence_number": seq}))
            while q:
                c._busy = 0.5
                c.take_burst()
        return c.pipeline.counters()


@pytest.mark.parametrize("fast", [True, False], ids=["burst_kernel", "per_sample"])
def test_a_slewing_wall_clock_is_not_falling_behind(monkeypatch, tmp_path, fast):
    """Round 14: this host's wall clock gained 50 ms per second on CLOCK_MONOTONIC for
    minutes. A saturated node that keeps up with its sensor must not take that for falling
    behind (with the wall clock as the load guard's clock it shed from 1 s on, 50 ms
    behind); one that really falls behind (5 ms of work per 4 ms of stream) still sheds.
    Every sample is accounted for in both."""
    if fast and not kernels.COMPILED:
        pytest.skip(kernels.describe())
    slewed = _shed_under_clocks(monkeypatch, tmp_path, fast, wall_rate=1.05, node_ms_per_ms=1.0)
    assert slewed["rejected"]["overload"] == 0, slewed
    assert slewed["samples_in"] == 3000 and slewed["processed"] + slewed["pending"] == 3000, slewed
    behind = _shed_under_clocks(monkeypatch, tmp_path, fast, wall_rate=1.0, node_ms_per_ms=1.25)
    assert behind["rejected"]["overload"] > 0, behind
    assert behind["samples_in"] == 3000
    assert behind["processed"] + sum(behind["rejected"].values()) + behind["pending"] == 3000, behind
