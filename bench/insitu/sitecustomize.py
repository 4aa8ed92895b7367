"""Where the node's main thread spends its CPU, measured inside the node over DDS (round 9).

Put this directory first on PYTHONPATH for a benchmark run; only a process whose
``sys.argv[0]`` names ``brain_motion_node`` is touched::

    PYTHONPATH=bench/insitu .venv/bin/python bench/bench_realtime.py --rates 4000 \\
        --duration 10 --kinds node_batch --work out/insitu
    grep insitu out/insitu/*_dut.log

Once ``ros/node.py`` and ``ros/burst_loop.py`` are imported, it wraps (per process) the
receive loop's ``BurstLoop.run_once``, ``SensorChannel.take_burst``, and inside each channel
the subscription's take and the batch publish, and adds up each one's main-thread CPU
(``time.thread_time_ns``); at exit one line on stderr gives each per sample taken. The
wrappers cost a little themselves (about 0.1-0.4 us a call), so compare runs made with it.

With ``INSITU_DETAIL=1`` the rest of ``take_burst`` is split further (round 10): the burst's
decode (``kernels.imu_burst_columns``), the pipeline (``Pipeline.process_common``, the compiled
kernel and its set-up), the sequence numbers, the stamp gaps and the batch's CDR encode, each
one's main-thread CPU per sample on a second line.

Since ``kernels.node_burst`` (round 10) a common burst makes those calls from compiled code,
where these wrappers do not see them: the split then shows only the bursts that fall back to
Python. (In round 10 ``kernels.wait_burst`` also went around ``take_burst``; since round 11
it calls it.)
"""

import atexit
import builtins
import os
import sys
import time

if "brain_motion_node" in (sys.argv[0] if sys.argv else ""):
    _acc = {"take": 0, "publish": 0, "burst": 0, "bursts": 0, "samples": 0, "loop": 0}
    _tt = time.thread_time_ns

    def _wrap_channel(c) -> None:
        raw_take = c._take

        def take(*a):
            t = _tt()
            r = raw_take(*a)
            _acc["take"] += _tt() - t
            return r
        c._take = take
        if getattr(c, "_burst_ctx", None) is not None:  # kernels.node_burst's takes
            c._burst_ctx = (take,) + c._burst_ctx[1:]
        send = getattr(c, "_send_batch", None)
        if send is not None:
            def timed_send(b):
                t = _tt()
                send(b)
                _acc["publish"] += _tt() - t
            c._send_batch = timed_send

    _detail = {}

    def _timed(owner, name, key):
        raw = getattr(owner, name)
        _detail[key] = 0

        def timed(*a, **kw):
            t = _tt()
            r = raw(*a, **kw)
            _detail[key] += _tt() - t
            return r
        setattr(owner, name, timed)

    def _patch_detail(node_mod) -> None:
        from brain_motion_node.core import diagnostics, kernels, pipeline
        from brain_motion_node.ros import sensors
        _timed(kernels, "imu_burst_columns", "decode")
        _timed(kernels, "brain_state_batch_cdr", "encode")
        _timed(pipeline.Pipeline, "process_common", "pipeline")
        _timed(sensors.SequenceLossCounter, "seen_all", "sequence")
        _timed(diagnostics.TransportGaps, "add_run", "gaps")
        _timed(node_mod.SensorChannel, "_load", "load")

    def _patch(node_mod, loop_mod) -> None:
        if os.environ.get("INSITU_DETAIL") == "1":
            _patch_detail(node_mod)
        take_burst = node_mod.SensorChannel.take_burst
        run_once = loop_mod.BurstLoop.run_once

        def timed_take_burst(self):
            if not getattr(self, "_insitu", False):
                self._insitu = True
                _wrap_channel(self)
            t = _tt()
            k = take_burst(self)
            _acc["burst"] += _tt() - t
            if k:
                _acc["bursts"] += 1
                _acc["samples"] += k
            return k

        _mono = time.monotonic_ns
        _gap = {"last": 0, "max": 0, "at": 0, "first": 0, "spans": []}

        def timed_run_once(self):
            t = _tt()
            w = _mono()
            run_once(self)
            _acc["loop"] += _tt() - t
            # the longest time the main thread spent in one pass (a wait, a take, a spin)
            d = _mono() - w
            if not _gap["first"]:
                _gap["first"] = w
            if d > 20_000_000:
                _gap["spans"].append((round((w - _gap["first"]) * 1e-9, 3), round(d * 1e-6, 1)))
            if d > _gap["max"]:
                _gap["max"], _gap["at"] = d, w - _gap["first"]
        node_mod.SensorChannel.take_burst = timed_take_burst
        loop_mod.BurstLoop.run_once = timed_run_once

        def report():
            s = max(_acc["samples"], 1)
            us = {k: _acc[k] / s * 1e-3 for k in ("loop", "burst", "take", "publish")}
            sys.stderr.write(
                f"insitu: main-thread CPU per sample over {_acc['samples']} samples in "
                f"{_acc['bursts']} bursts ({_acc['samples'] / max(_acc['bursts'], 1):.2f} per "
                f"burst): receive loop {us['loop']:.1f} us, of it take_burst {us['burst']:.1f} us "
                f"= takes {us['take']:.1f} + batch publish {us['publish']:.1f} + the rest "
                f"{us['burst'] - us['take'] - us['publish']:.1f}\n")
            sys.stderr.write(f"insitu: longest pass of the receive loop {_gap['max'] * 1e-6:.1f} ms at "
                             f"{_gap['at'] * 1e-9:.2f} s; passes over 20 ms (s, ms): {_gap['spans'][:8]}\n")
            if _detail:
                parts = ", ".join(f"{k} {v / s * 1e-3:.1f}" for k, v in _detail.items())
                sys.stderr.write(f"insitu detail, us per sample: {parts}\n")
        atexit.register(report)

    _import = builtins.__import__

    def _watching_import(name, *args, **kwargs):
        module = _import(name, *args, **kwargs)
        n = sys.modules.get("brain_motion_node.ros.node")
        b = sys.modules.get("brain_motion_node.ros.burst_loop")
        if hasattr(n, "run_node") and hasattr(b, "BurstLoop"):  # both fully imported
            builtins.__import__ = _import
            _patch(n, b)
        return module
    builtins.__import__ = _watching_import
