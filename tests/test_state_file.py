"""The node's restart state file: written whole, off the caller's thread, newest text wins
(``io.atomic.LatestTextWriter``), and the pipeline's snapshot it holds."""

import json
import threading
from dataclasses import asdict

from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics
from brain_motion_node.io.atomic import LatestTextWriter


def _gated(w: LatestTextWriter):
    """Make ``w``'s thread wait at ``gate`` before each write; record who wrote what."""
    gate = threading.Event()
    log = []
    real = w._write_now

    def write_now(text):
        assert gate.wait(10), "the test never opened the gate"
        log.append((threading.current_thread(), text))
        real(text)

    w._write_now = write_now
    return gate, log


def test_write_returns_before_the_disk_and_the_newest_text_wins(tmp_path):
    w = LatestTextWriter(tmp_path / "sub" / "s.json")
    gate, log = _gated(w)
    w.write("a")        # taken by the writer thread, which now waits at the gate
    assert not w.flush(timeout=0.2)  # still pending: the caller did not write it
    w.write("b")
    w.write("c")        # replaces "b" before it was written
    gate.set()
    assert w.flush()
    assert [t for _th, t in log] == ["a", "c"]
    assert all(th is not threading.current_thread() for th, _t in log)
    assert (w.written, w.superseded) == (2, 1)
    assert (tmp_path / "sub" / "s.json").read_text() == "c"
    assert not list((tmp_path / "sub").glob("*.partial"))
    assert w.error is None


def test_a_reader_only_ever_sees_a_whole_text(tmp_path):
    path = tmp_path / "s.json"
    w = LatestTextWriter(path)
    seen, bad = [], []
    done = threading.Event()

    def reader():
        while not done.is_set():
            try:
                text = path.read_text()
            except FileNotFoundError:
                continue
            try:
                seen.append(json.loads(text)["k"])
            except ValueError:
                bad.append(text)

    th = threading.Thread(target=reader)
    th.start()
    try:
        for k in range(300):
            w.write(json.dumps({"k": k, "pad": "x" * 5000}))
            if k % 50 == 0:
                w.flush()
        assert w.flush()
    finally:
        done.set()
        th.join()
    assert not bad
    assert json.loads(path.read_text())["k"] == 299
    assert seen == sorted(seen)  # never an older text after a newer one
    assert w.written + w.superseded == 300


def test_an_unwritable_path_is_reported_not_raised(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    w = LatestTextWriter(tmp_path / "file" / "s.json")
    w.write("a")
    assert w.flush()
    assert isinstance(w.error, OSError) and w.written == 0
    w.write("b")        # writing goes on (a disk that comes back is used again)
    assert w.flush()


def test_close_writes_what_is_queued_and_ends_the_thread(tmp_path):
    path = tmp_path / "s.json"
    w = LatestTextWriter(path)
    gate, log = _gated(w)
    w.write("a")
    w.write("b")
    gate.set()
    w.close()
    assert not w._thread.is_alive()
    assert path.read_text() == "b" and log[-1][1] == "b"
    w.write("c")        # after close: written at once, by the caller
    assert w.flush(timeout=0) and path.read_text() == "c"
    assert log[-1] == (threading.current_thread(), "c")


def _impact_samples():
    spec = StreamSpec(rate_hz=1000.0, duration_s=0.4, impacts=[ImpactSpec(0.1, 4000.0, 0.012, 50.0)])
    t, omega, _a, f = kinematics(spec)
    return [(1_000_000_000_000 + int(round(ti * 1e9)), tuple(omega[i]), tuple(f[i]))
            for i, ti in enumerate(t)]


def test_snapshot_is_the_summary_and_does_not_follow_it():
    p = Pipeline(PipelineConfig())
    for t, g, a in _impact_samples()[:140]:  # into the impact
        p.process(t, "imu", g, a)
    snap = p.snapshot()
    s = p._impact.summary
    assert snap["open_impact"] == {**asdict(s), "last_stamp_ns": p._last_ns}
    before = json.dumps(snap, default=float)
    s.reconstructed_peak_omega_xyz_rad_s[0] = 123.0  # the live summary goes on changing
    s.clipped_spans.append({"start_s": 1.0})
    assert json.dumps(snap, default=float) == before
