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

Beside it, the share of the probe's CPU time that the hypervisor gave to something else
(``/proc/stat`` steal over the time wanted): a busy host, which no load average inside
this machine shows. ``steal_probe`` asks the same with every CPU spinning for a second;
on the development machine (round 14) a spinning load lost 0 % while a wake-up load lost
15-45 %: the host is slow to run a virtual CPU again after it halted. ``bench_realtime.py
--quiet-steal`` waits before each round until the wake-up probe's steal is low.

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
    ``{"n", "p50_us", "p99_us", "p999_us", "max_us"}``, how late the parent's
    ``time.sleep`` pacing woke (``timer_late_p50_us``, ``timer_late_p99_us``: a timer
    wake-up, what the benchmark publisher's 1 ms FIFO tick pays), and ``steal_pct``: the
    share of the CPU time this load wanted that the hypervisor gave to others (few clock
    ticks in a second: coarse)."""
    ticks0 = host_cpu_ticks()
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
    ticks1 = host_cpu_ticks()
    lat_us = np.frombuffer(raw, dtype=np.int64) * 1e-3
    late_us = np.asarray(late[1:]) * 1e6
    out = {"n": int(lat_us.size), "p50_us": None, "p99_us": None, "p999_us": None, "max_us": None,
           "timer_late_p50_us": None, "timer_late_p99_us": None,
           # the host's share of what this wake-up load wanted
           "steal_pct": steal_pct(ticks0, ticks1)}
    if lat_us.size:
        p50, p99, p999 = np.percentile(lat_us, [50, 99, 99.9])
        out.update(p50_us=float(p50), p99_us=float(p99), p999_us=float(p999), max_us=float(lat_us.max()))
    if late_us.size:
        out.update(timer_late_p50_us=float(np.percentile(late_us, 50)),
                   timer_late_p99_us=float(np.percentile(late_us, 99)))
    return out


def host_cpu_ticks() -> tuple[int, int]:
    """(steal, wanted) clock ticks of all CPUs since boot (``/proc/stat``): steal is the
    time the hypervisor ran something else while one of our virtual CPUs wanted to run;
    wanted is that plus the time they did run (user, nice, system, irq, softirq)."""
    with open("/proc/stat") as fh:
        f = [int(x) for x in fh.readline().split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = f[:8]
    return steal, user + nice + system + irq + softirq + steal


def steal_pct(t0: tuple[int, int], t1: tuple[int, int]) -> float | None:
    """Percent of the CPU time the machine wanted between two :func:`host_cpu_ticks`
    readings that the hypervisor gave to something else (0: every runnable moment ran)."""
    wanted = t1[1] - t0[1]
    return 100.0 * (t1[0] - t0[0]) / wanted if wanted > 0 else None


def steal_probe(seconds: float = 1.0) -> float | None:
    """How much of the CPU time this machine wants the hypervisor gives to others now: every
    CPU is kept busy for ``seconds`` (one spinning process each) and the share of that time
    stolen (``/proc/stat`` steal over wanted) is returned in percent. An idle machine shows
    no steal because it wants nothing; this asks for all of it."""
    n = os.cpu_count() or 1
    t0 = host_cpu_ticks()
    end = time.monotonic() + seconds
    pids = []
    for _ in range(n):
        pid = os.fork()
        if pid == 0:
            while time.monotonic() < end:
                pass
            os._exit(0)
        pids.append(pid)
    for pid in pids:
        os.waitpid(pid, 0)
    return steal_pct(t0, host_cpu_ticks())


def wait_for_quiet(max_steal_pct: float, max_wait_s: float, probe_s: float = 2.0,
                   pause_s: float = 3.0) -> dict:
    """Run the wake-up probe (:func:`probe`) until the steal during it is under
    ``max_steal_pct`` or ``max_wait_s`` has passed: ``{"steal_pct": last probe, "waited_s",
    "quiet": bool}``. (A spinning load, :func:`steal_probe`, is not stolen from on this
    host: the steal comes with wake-ups, so a wake-up load is what is probed.)"""
    t0 = time.monotonic()
    while True:
        st = probe(probe_s)["steal_pct"]
        waited = time.monotonic() - t0
        if st is not None and st < max_steal_pct:
            return {"steal_pct": st, "waited_s": waited, "quiet": True}
        if waited >= max_wait_s:
            return {"steal_pct": st, "waited_s": waited, "quiet": False}
        time.sleep(pause_s)


def _pct(x) -> str:
    return "-" if x is None else f"{x:.1f} %"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--period-us", type=float, default=250.0)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    res = probe(a.seconds, a.period_us)
    res["spin_steal_pct"] = steal_probe(1.0)
    print(f"wake-up of a blocked process, {res['n']} wakes: p50 {res['p50_us']:.0f} us, "
          f"p99 {res['p99_us']:.0f} us, p99.9 {res['p999_us']:.0f} us, max {res['max_us']:.0f} us; "
          f"timer wake-up late p50 {res['timer_late_p50_us']:.0f} us, p99 {res['timer_late_p99_us']:.0f} us; "
          f"stolen by the hypervisor: {_pct(res['steal_pct'])} of this probe's CPU time, "
          f"{_pct(res['spin_steal_pct'])} with every CPU spinning for 1 s; "
          f"load {open('/proc/loadavg').read().split()[0]}")
    if a.json:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _timing import write_result
        write_result(a.json, **res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
