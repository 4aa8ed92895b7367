"""How long this machine takes to wake a blocked process: the floor under every DDS hop.

Run (from the repository root)::

    .venv/bin/python bench/wakeup_probe.py                 # 2 s, one line
    .venv/bin/python bench/wakeup_probe.py --seconds 10 --json out/wakeup.json

A child process blocks in ``read()`` on a pipe; the parent writes its ``CLOCK_MONOTONIC``
time into the pipe every ``--period-us`` (default 250 us: one 4 kHz sample) and the child
records, per write, how long after it it was running again (a cross-process wake-up, the
same kernel path as a DDS subscriber woken by its publisher: futex or pipe, one process
waking another across the two cores). Each sample of ``bench_realtime.py`` goes through
two or three such wake-ups (publisher tick, node, receiver), so this number, measured
with nothing else of ours running, says how much of a p99 is the machine's and not the
code's. ``bench_realtime.py`` runs it for 1 s before every measurement and prints its p99
beside the load (issue 14, round 14: on a shared virtual machine the load average does
not show a busy host).

No ROS, no DDS. The parent's writes are paced with ``time.sleep``; each write carries the
time it was made, so the pacing's own lateness is not in the wake-up figure. It is reported
apart: how late each ``time.sleep`` returned (a timer wake-up, as the benchmark publisher's
1 ms FIFO tick has).
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time

import numpy as np


def probe(seconds: float = 1.0, period_us: float = 250.0) -> dict:
    """Wake-up latency of a child process blocked on a pipe, in microseconds:
    ``{"n", "p50_us", "p99_us", "p999_us", "max_us"}``, and how late the parent's
    ``time.sleep`` pacing woke (``timer_late_p50_us``, ``timer_late_p99_us``: a timer
    wake-up, what the benchmark publisher's 1 ms FIFO tick pays)."""
    r, w = os.pipe()
    back_r, back_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: read stamps until EOF, send the latencies back
        os.close(w)
        os.close(back_r)
        lat = []
        buf = b""
        while True:
            chunk = os.read(r, 4096)
            now = time.monotonic_ns()
            if not chunk:
                break
            buf += chunk
            while len(buf) >= 8:
                (t,) = struct.unpack_from("<q", buf)
                buf = buf[8:]
                lat.append(now - t)
        data = np.asarray(lat, dtype=np.int64).tobytes()
        view = memoryview(data)
        while view:
            view = view[os.write(back_w, view):]
        os._exit(0)
    os.close(r)
    os.close(back_w)
    end = time.monotonic() + seconds
    period = period_us * 1e-6
    next_t = time.monotonic()
    late = []
    while time.monotonic() < end:
        now = time.monotonic()
        late.append(now - next_t)
        os.write(w, struct.pack("<q", time.monotonic_ns()))
        next_t = max(next_t + period, now)  # a late tick is not made up with a burst
        pause = next_t - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    os.close(w)
    raw = b""
    while True:
        chunk = os.read(back_r, 1 << 16)
        if not chunk:
            break
        raw += chunk
    os.close(back_r)
    os.waitpid(pid, 0)
    lat_us = np.frombuffer(raw, dtype=np.int64) * 1e-3
    late_us = np.asarray(late[1:]) * 1e6
    out = {"n": int(lat_us.size), "p50_us": None, "p99_us": None, "p999_us": None, "max_us": None,
           "timer_late_p50_us": None, "timer_late_p99_us": None}
    if lat_us.size:
        p50, p99, p999 = np.percentile(lat_us, [50, 99, 99.9])
        out.update(p50_us=float(p50), p99_us=float(p99), p999_us=float(p999), max_us=float(lat_us.max()))
    if late_us.size:
        out.update(timer_late_p50_us=float(np.percentile(late_us, 50)),
                   timer_late_p99_us=float(np.percentile(late_us, 99)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--period-us", type=float, default=250.0)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    res = probe(a.seconds, a.period_us)
    print(f"wake-up of a blocked process, {res['n']} wakes: p50 {res['p50_us']:.0f} us, "
          f"p99 {res['p99_us']:.0f} us, p99.9 {res['p999_us']:.0f} us, max {res['max_us']:.0f} us; "
          f"timer wake-up late p50 {res['timer_late_p50_us']:.0f} us, p99 {res['timer_late_p99_us']:.0f} us; "
          f"load {open('/proc/loadavg').read().split()[0]}")
    if a.json:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _timing import write_result
        write_result(a.json, **res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
