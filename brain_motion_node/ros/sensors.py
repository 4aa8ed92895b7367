"""Several sensors per node: topic names, a team list, and loss counting (no rclpy here).

A team's mouthguards reach one sideline computer; one ``brain_motion_node`` serves them
all (node parameter ``imu_topics``), with one pipeline, one impact numbering and one state
file per sensor. For an input topic ``/<ns>/head/imu`` the outputs are
``/<ns>/brain/state``, ``/<ns>/brain/state_batch`` and ``/<ns>/brain/injury_risk``; the
default ``/head/imu`` keeps the single-sensor names (``/brain/state`` ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..io.bags import IMU_TOPIC, RISK_TOPIC, STATE_TOPIC
from ..core.kernels import sequence_run

STATE_BATCH_TOPIC = "/brain/state_batch"


@dataclass(frozen=True)
class SensorTopics:
    """The topics of one sensor. ``ns``: the namespace ('' for the default sensor)."""

    imu: str
    ns: str
    state: str
    state_batch: str
    risk: str


def sensor_topics(imu_topic: str) -> SensorTopics:
    """Output topics for an input topic: ``/<ns>/head/imu`` -> ``/<ns>/brain/...``; any
    other ``/<ns>/<name>`` -> ``/<ns>/brain/...`` too (its parent namespace). Raises
    ValueError for a name that is not an absolute ROS topic name."""
    t = str(imu_topic).strip()
    if not t.startswith("/") or t.endswith("/") or "//" in t or any(c.isspace() for c in t):
        raise ValueError(f"imu_topics: {imu_topic!r} is not an absolute topic name "
                         "(like /athlete7/head/imu)")
    suffix = IMU_TOPIC  # "/head/imu"
    if t == suffix:
        ns = ""
    elif t.endswith(suffix):
        ns = t[: -len(suffix)]
    else:
        ns = t.rpartition("/")[0]
    return SensorTopics(imu=t, ns=ns, state=ns + STATE_TOPIC, state_batch=ns + STATE_BATCH_TOPIC,
                        risk=ns + RISK_TOPIC)


def plan_sensors(imu_topics) -> list[SensorTopics]:
    """The sensors of a node: one per topic, no two sharing an output namespace."""
    if isinstance(imu_topics, str):
        imu_topics = [imu_topics]
    topics = [sensor_topics(t) for t in imu_topics]
    if not topics:
        raise ValueError("imu_topics: empty (give at least one sensor_msgs/Imu topic)")
    seen: dict[str, str] = {}
    for s in topics:
        if s.ns in seen:
            raise ValueError(f"imu_topics: {seen[s.ns]} and {s.imu} would publish on the same "
                             f"{s.state}")
        seen[s.ns] = s.imu
    return topics


def state_file_suffix(ns: str) -> str:
    """'' for the default sensor, else the namespace as a file-name part ('.team_a7')."""
    return "" if not ns else "." + ns.strip("/").replace("/", "_")


def load_team(path) -> list[dict]:
    """A team file (YAML): ``athletes: [{name: a7, imu_topic: /a7/head/imu}, ...]``, or a
    plain list of such entries. ``imu_topic`` defaults to ``/<name>/head/imu``. Returns
    ``[{name, imu_topic}]``; raises ValueError naming the problem."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    if isinstance(data, dict):
        data = data.get("athletes")
    if not isinstance(data, list) or not data:
        raise ValueError(f"{path}: expected a list 'athletes:' of {{name: ..., imu_topic: ...}}")
    out = []
    for i, a in enumerate(data):
        if isinstance(a, str):
            a = {"name": a}
        if not isinstance(a, dict) or not str(a.get("name", "")).strip():
            raise ValueError(f"{path}: athlete {i + 1} has no name")
        name = str(a["name"]).strip()
        unknown = set(a) - {"name", "imu_topic"}
        if unknown:
            raise ValueError(f"{path}: athlete {name}: unknown key(s) {', '.join(sorted(unknown))}")
        out.append({"name": name, "imu_topic": str(a.get("imu_topic") or f"/{name}{IMU_TOPIC}")})
    plan_sensors([a["imu_topic"] for a in out])  # same checks as the node
    return out


class SequenceLossCounter:
    """Samples lost before the node, counted exactly from the DDS writer's publication
    sequence numbers where they are known.

    ``seen(seq)`` for a sample whose sequence number is known, ``seen(None)`` for one
    taken without it (the executor's own take gives no message info in this rclpy build).
    Between two known numbers ``a < b`` every sample in between was either received
    (counted, with or without its number) or lost: ``lost += b - a - 1 - received``.
    A number that does not increase is a new writer (a restarted publisher): the count
    starts again from it. Exact for one writer per topic; with several writers on one
    topic the numbers interleave and count as restarts (nothing is counted as lost then).
    """

    __slots__ = ("lost", "last", "between", "known", "restarts")

    def __init__(self):
        self.lost = 0
        self.last = None
        self.between = 0  # received without a number since the last known one
        self.known = 0    # samples with a known number
        self.restarts = 0

    def seen(self, seq) -> None:
        if seq is None:
            self.between += 1
            return
        self.known += 1
        last = self.last
        if last is not None:
            if seq > last:
                gap = seq - last - 1 - self.between
                if gap > 0:
                    self.lost += gap
            else:
                self.restarts += 1
        self.last = seq
        self.between = 0

    def seen_all(self, seqs: list) -> None:
        """:meth:`seen` of each of ``seqs`` in order; a run that follows on from the last
        number one by one (a burst of one writer, the common case) in one step."""
        if not self.between and sequence_run(seqs, self.last):
            n = len(seqs)
            self.known += n
            self.last += n
            return
        for seq in seqs:
            self.seen(seq)


class BatchHold:
    """The states a sensor's batch topic holds back (``state_batch_period_s``): states
    wait up to ``hold_s`` [s] after the first of them arrived, then go out together in one
    message of at most ``max_states``; a batch that would grow beyond that goes out first.

    ``add(states, now)`` returns the batches to publish now (lists of states, in order),
    ``due_in(now)`` the seconds until the held states are due (``inf``: none held),
    ``flush()`` the held states as a batch (or None). No rclpy: the node publishes."""

    def __init__(self, hold_s: float, max_states: int):
        self.hold_s = hold_s
        self.max_states = max_states
        self.held: list = []
        self.since = 0.0

    def add(self, states, now: float) -> list:
        out = []
        if len(self.held) + len(states) > self.max_states:
            out.append(self.flush())
        for k in range(0, len(states), self.max_states):
            part = states[k:k + self.max_states]
            if not self.held:
                self.since = now
            self.held.extend(part)
            if len(self.held) >= self.max_states:
                out.append(self.flush())
        if self.held and now - self.since >= self.hold_s:
            out.append(self.flush())
        return [b for b in out if b]

    def due_in(self, now: float) -> float:
        return self.since + self.hold_s - now if self.held else float("inf")

    def flush(self):
        held, self.held = self.held, []
        return held or None
