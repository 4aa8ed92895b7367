"""Keeping one ``brain-motion live`` run to itself, and its children to its lifetime.

``live`` starts a player, the node and a recorder that talk over DDS. With the
defaults of ROS (domain 0, discovery over the subnet) two runs at once, or any other ROS
graph on the host, would exchange samples. :func:`claim_free_domain` gives the run a
ROS domain nobody uses:

- a domain is taken when any UDP socket on the host is bound in its port block (Fast DDS,
  the RTPS port mapping: ``7400 + 250 * domain`` and up, every participant binds its
  discovery ports there), read from ``/proc/net/udp`` and ``/proc/net/udp6``;
- between choosing a domain and the children binding it, an exclusive ``flock`` on
  ``<tmp>/brain_motion_live/domain_<d>.lock``, held for the whole run, keeps a second
  ``live`` off it (the lock dies with the process, so a killed run leaves none behind);
- the children run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and no static peers,
  so nothing on another machine joins either.

Domains are searched in 120..231 (above the 0..101 that ROS documents for users and that
the tests use); every port of the block is checked, so one that an ephemeral socket
happens to hold is skipped.

:func:`die_with_parent` is the ``preexec_fn`` of every child: ``prctl(PR_SET_PDEATHSIG,
SIGTERM)`` makes the kernel send the child SIGTERM when ``live`` dies, even by SIGKILL;
the node then closes an open impact and the recorder finalises its bag.
"""

from __future__ import annotations

import ctypes
import os
import signal
import tempfile
from pathlib import Path

DOMAIN_RANGE = range(120, 232)
PORT_BASE, DOMAIN_GAIN = 7400, 250
_PR_SET_PDEATHSIG = 1


def domain_ports(domain: int) -> range:
    lo = PORT_BASE + DOMAIN_GAIN * domain
    return range(lo, min(lo + DOMAIN_GAIN, 65536))


def bound_udp_ports() -> set[int]:
    """Local ports of every UDP socket on the host (IPv4 and IPv6)."""
    ports = set()
    for name in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) > 1 and ":" in parts[1]:
                ports.add(int(parts[1].rsplit(":", 1)[1], 16))
    return ports


def domain_in_use(domain: int, ports: set[int] | None = None) -> bool:
    ports = bound_udp_ports() if ports is None else ports
    return any(p in ports for p in domain_ports(domain))


def lock_dir() -> Path:
    d = Path(tempfile.gettempdir()) / "brain_motion_live"
    if not d.is_dir():
        d.mkdir(exist_ok=True)
        try:
            os.chmod(d, 0o1777)  # shared by every user's runs, like /tmp (umask aside)
        except OSError:
            pass
    return d


def claim_free_domain(exclude: tuple[int, ...] = ()) -> tuple[int, object, Path]:
    """``(domain, lock file object, lock path)``: a domain no socket on the host uses,
    locked for as long as the returned file object stays open. RuntimeError if none."""
    import fcntl
    d0 = os.getpid() % len(DOMAIN_RANGE)
    order = list(DOMAIN_RANGE)[d0:] + list(DOMAIN_RANGE)[:d0]
    ports = bound_udp_ports()
    for d in order:
        if d in exclude or domain_in_use(d, ports):
            continue
        path = lock_dir() / f"domain_{d}.lock"
        fh = open(path, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        if domain_in_use(d):  # bound since the scan: someone else's
            fh.close()
            continue
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        return d, fh, path
    raise RuntimeError(f"no free ROS domain in {DOMAIN_RANGE.start}..{DOMAIN_RANGE.stop - 1}")


def isolated_env(env: dict, domain: int) -> dict:
    env = dict(env)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def die_with_parent() -> None:
    """``preexec_fn``: the kernel sends this child SIGTERM when its parent dies."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    # the parent may have died between fork and prctl: then we were re-parented already
    if os.getppid() == 1:
        os.kill(os.getpid(), signal.SIGTERM)
