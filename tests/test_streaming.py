"""Streaming evaluation: a bag read, run and written piece by piece gives exactly what the
whole-bag path gives (the same output file, byte for byte, the same summary), for any
piece size; bags that cannot be streamed are read whole."""

import json

import numpy as np
import pytest

from brain_motion_node.io import bags, cdr, fastread
from brain_motion_node.evaluation.evaluate import evaluate_bag
from brain_motion_node.core.pipeline import PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, write_stream_bag

from rosenv import REPO


@pytest.fixture(scope="module")
def long_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("long")
    spec = StreamSpec(rate_hz=2000.0, duration_s=40.0, seed=3,
                      impacts=[ImpactSpec(t0_s=1.0 + 3.3 * i, peak_alpha_rad_s2=1500.0 + 900.0 * (i % 4),
                                          duration_s=0.01, peak_lin_g=25.0) for i in range(11)])
    path = d / "long.mcap"
    write_stream_bag(path, spec)
    return path


def _strip(entry):
    e = dict(entry)
    for k in ("output", "figures"):
        e.pop(k, None)
    return e


@pytest.mark.parametrize("piece", [777, 5000, 65536])
def test_pieces_equal_the_whole_bag(tmp_path, long_bag, piece):
    config = PipelineConfig()
    whole = evaluate_bag(long_bag, tmp_path / "whole", config, piece=0)
    part = evaluate_bag(long_bag, tmp_path / f"p{piece}", config, piece=piece)
    assert _strip(part) == _strip(whole)
    assert len(whole["impacts"]) >= 10
    assert (tmp_path / f"p{piece}" / "long.mcap").read_bytes() == (tmp_path / "whole" / "long.mcap").read_bytes()


def test_the_same_data_in_short_bags_gives_the_same_states(tmp_path, long_bag):
    """The long bag against its data cut into short bags evaluated one after the other by
    one pipeline... is what streaming does; here the pieces are bags: the states of the
    streamed long bag equal those of piece=0, and the short bags' states, concatenated,
    equal the long bag's up to the points where the pipeline starts again (each short bag
    starts a fresh pipeline, so only the first is compared whole)."""
    config = PipelineConfig()
    evaluate_bag(long_bag, tmp_path / "s", config, piece=3000)
    from brain_motion_node.evaluation.report import load_outputs
    full = load_outputs(tmp_path / "s" / "long.mcap")
    msgs = list(bags.read_messages(long_bag))
    first = tmp_path / "first.mcap"
    with bags.BagWriter(first) as w:
        for m in msgs[:9000]:
            w.write(m.topic, m.schema_name, m.log_time_ns, m.data)
    evaluate_bag(first, tmp_path / "f", config, piece=1000)
    short = load_outputs(tmp_path / "f" / "first.mcap")
    # the same samples give the same states until the short bag ends (its end closes an
    # open impact: only the states, not the risks, are compared)
    n = len(short["t"])
    assert n == 9000
    assert np.array_equal(short["stamp_ns"], full["stamp_ns"][:n])
    assert np.array_equal(short["theta"], full["theta"][:n])


def test_out_of_order_bag_is_read_whole(tmp_path):
    """Log times that go back across pieces: the streaming reader says so and the whole-bag
    path (arrival order) gives the result, the same as piece=0."""
    path = tmp_path / "shuffled.mcap"
    rng = np.random.default_rng(1)
    n = 6000
    lt = np.arange(n) * 1_000_000 + 10**12
    swap = rng.choice(n - 2000, 20, replace=False)
    lt[swap], lt[swap + 1500] = lt[swap + 1500].copy(), lt[swap].copy()
    with bags.BagWriter(path) as w:
        for i in range(n):
            w.write(bags.IMU_TOPIC, bags.IMU_TYPE, int(lt[i]),
                    cdr.encode_imu(10**12 + i * 1_000_000, "mg", (0.0, 0.01, 0.0), (0.0, 0.0, 9.81)))
    report = bags.ReadReport(str(path))
    with pytest.raises(fastread.NotStreamable):
        for _ in fastread.iter_imu(path, report, piece=500):
            pass
    config = PipelineConfig()
    a = evaluate_bag(path, tmp_path / "a", config, piece=500)
    b = evaluate_bag(path, tmp_path / "b", config, piece=0)
    assert _strip(a) == _strip(b)
    assert (tmp_path / "a" / "shuffled.mcap").read_bytes() == (tmp_path / "b" / "shuffled.mcap").read_bytes()


@pytest.mark.parametrize("name", ["demo", "measured_zhan_impact1", "sim_sports_impact"])
def test_bundled_bags_stream_equal(tmp_path, name):
    config = PipelineConfig()
    bag = REPO / "bags" / f"{name}.mcap"
    a = evaluate_bag(bag, tmp_path / "a", config, piece=1000, figures="all")
    b = evaluate_bag(bag, tmp_path / "b", config, piece=0, figures="all")
    assert _strip(a) == _strip(b)
    assert (tmp_path / "a" / f"{name}.mcap").read_bytes() == (tmp_path / "b" / f"{name}.mcap").read_bytes()
    # the figures of the streamed bag exist for the same impacts
    assert set(a["figures"]["impacts"]) == set(b["figures"]["impacts"])
    assert json.dumps(a["impacts"]) == json.dumps(b["impacts"])


def test_figure_data_keeps_each_impact_window_and_a_bounded_overview(long_bag):
    """FigureData fed in pieces holds exactly the samples of each impact's plot window
    (30 ms before to 50 ms after) and an overview whose min/max keep every trace's extremes."""
    from brain_motion_node.evaluation.evaluate import run_columns, run_piece
    from brain_motion_node.core.pipeline import Pipeline
    from brain_motion_node.evaluation.report import FigureData, impact_window, state_arrays
    config = PipelineConfig()
    cols = fastread.read_imu(long_bag, bags.ReadReport(str(long_bag)))
    _p, states, _lt, risks = run_columns(cols, config)
    full = state_arrays(states)
    fd = FigureData(max_bins=512)
    p = Pipeline(config)
    pieces = list(fastread.iter_imu(long_bag, bags.ReadReport(str(long_bag)), piece=1234))
    for i, c in enumerate(pieces):
        ss, _l, rr = run_piece(p, c, finish=i == len(pieces) - 1)
        fd.add(ss, rr)
    kept, rd = fd.arrays()
    assert len(rd) == len(risks)
    assert len(kept["t"]) < len(full["t"]) / 5
    for k in sorted(set(full["impact_id"].tolist()) - {0}):
        t0, t1 = impact_window(full["t"], full["impact_id"], k)
        sel_f = (full["t"] >= t0) & (full["t"] <= t1)
        sel_k = (kept["t"] >= t0) & (kept["t"] <= t1)
        assert np.array_equal(full["theta"][sel_f], kept["theta"][sel_k]), k
    ov = fd.overview()
    assert len(ov["t"]) <= 2 * 2 * 512 + 4
    for key in ("theta", "theta_coronal", "theta_axial", "skull_angular_acceleration"):
        assert ov[key].max() == full[key].max() and ov[key].min() == full[key].min()
    for key, var in (("theta", "theta_variance"), ("theta_coronal", "theta_variance_coronal"),
                     ("theta_axial", "theta_variance_axial")):
        # each plane's 2-sigma band: its outer edges survive the reduction
        sd = np.sqrt(np.maximum(full[var], 0.0))
        assert ov[key + "_lo"].min() == (full[key] - 2 * sd).min()
        assert ov[key + "_hi"].max() == (full[key] + 2 * sd).max()


# -- diagnose / fit: impacts read as they complete ------------------------------------

def _impact_rows(rng, n_impacts, n=200, dt_ns=1_000_000, gap_ns=2_000_000_000):
    """(topic, stamp_ns, payload) in a recorder's file order: the reference 3 ms behind
    the IMU, a few IMU messages swapped with their neighbour, duplicates and a NaN row."""
    out = []
    for k in range(n_impacts):
        t0 = 10_000_000_000 + k * (n * dt_ns + gap_ns)
        for i in range(n):
            t = t0 + i * dt_ns
            w, a = rng.normal(size=3), rng.normal(size=3) * 50.0
            if i == 50:
                w[1] = np.nan  # not a measurement: dropped
            out.append((t, "/head/imu", cdr.encode_imu(t, "head_imu", w, a)))
            if i == 60:  # a duplicate stamp: the first in file order wins
                out.append((t, "/head/imu", cdr.encode_imu(t, "head_imu", w + 1.0, a)))
            out.append((t + 3_000_000, "/head/kinematics_reference",
                        cdr.encode_imu(t, "head", 0.9 * w, 0.8 * a)))
            out.append((t + 1_000_000, "/head/brain_rotation_measured",
                        cdr.encode_vector3_stamped(t, "head", (0.0, 0.01 * i, 0.0))))
    out.sort(key=lambda r: r[0])  # file (log-time) order, the reference's stamps lag
    for j in range(100, len(out) - 10, 997):  # swap neighbours: stamps slightly out of order
        out[j], out[j + 4] = out[j + 4], out[j]
    return out


def _write(path, rows):
    schema = {"/head/imu": bags.IMU_TYPE, "/head/kinematics_reference": bags.IMU_TYPE,
              "/head/brain_rotation_measured": bags.VECTOR3_STAMPED_TYPE}
    with bags.BagWriter(path) as w:
        for log_ns, topic, data in rows:
            w.write(topic, schema[topic], log_ns, data)
    return path


def _whole_bag_impacts(path, gap_s=0.5):
    """The reference: every message of the bag in memory, sorted, cut at stamp gaps (what
    load_impacts did before it streamed)."""
    from brain_motion_node.identification import dataset as ds
    rows = {"/head/imu": [], "/head/kinematics_reference": [], "/head/brain_rotation_measured": []}
    for m in bags.read_messages(path):
        if m.topic == "/head/brain_rotation_measured":
            st, _f, v = cdr.decode_vector3_stamped(m.data)
            rows[m.topic].append((st, v[1]))
        else:
            s = cdr.decode_imu(m.data)
            rows[m.topic].append((s.stamp_ns, *s.angular_velocity, *s.linear_acceleration))
    (st, imu) = ds._clean(rows["/head/imu"], 6)
    (rst, ref) = ds._clean(rows["/head/kinematics_reference"], 6)
    (bst, br) = ds._clean(rows["/head/brain_rotation_measured"], 1)
    out = []
    for a, b in ds._bursts(st, gap_s):
        s = st[a:b]
        ts = (s - s[0]) * 1e-9
        dt = float(np.median(np.diff(ts)))
        grid = np.arange(int(np.floor(ts[-1] / dt + 1e-6)) + 1) * dt
        m = (rst >= s[0] - 250_000_000) & (rst <= s[-1] + 250_000_000)
        rv = ds._on_grid(grid, (rst[m] - s[0]) * 1e-9, ref[m])
        mb = (bst >= s[0] - 250_000_000) & (bst <= s[-1] + 250_000_000)
        out.append((int(s[0]), ds._on_grid(grid, ts, imu[a:b]), rv,
                    ds._on_grid(grid, (bst[mb] - s[0]) * 1e-9, br[mb][:, 0])))
    return out


def test_impacts_stream_equal_the_whole_bag_sorted_and_the_bag_in_pieces(tmp_path):
    from brain_motion_node.identification.dataset import iter_impacts, load_impacts
    rows = _impact_rows(np.random.default_rng(5), 12)
    long_bag = _write(tmp_path / "long.mcap", rows)
    streamed = list(iter_impacts(long_bag))
    ref = _whole_bag_impacts(long_bag)
    assert len(streamed) == len(ref) == 12
    for imp, (t0, imu, rv, br) in zip(streamed, ref):
        assert imp.t0_ns == t0 and imp.n == 200
        np.testing.assert_array_equal(np.hstack([imp.gyro, imp.accel]), imu)
        np.testing.assert_array_equal(np.hstack([imp.ref_gyro, imp.ref_accel]), rv)
        np.testing.assert_array_equal(imp.brain, br)
        assert np.isfinite(imp.ref_gyro).all() and np.isfinite(imp.brain).all()
    # the same data as one short bag per impact: the same impacts, values bit for bit
    per = [r for r in rows]
    starts = sorted({imp.t0_ns for imp in streamed})
    pieces = tmp_path / "pieces"
    pieces.mkdir()
    for k, t0 in enumerate(starts):
        lo, hi = t0 - 500_000_000, t0 + 1_000_000_000
        _write(pieces / f"p{k:02d}.mcap", [r for r in per if lo <= r[0] <= hi])
    short = load_impacts(pieces)
    assert [i.t0_ns for i in short] == [i.t0_ns for i in streamed]
    for a, b in zip(short, streamed):
        for x, y in ((a.gyro, b.gyro), (a.accel, b.accel), (a.ref_gyro, b.ref_gyro),
                     (a.ref_accel, b.ref_accel), (a.brain, b.brain), (a.t_s, b.t_s)):
            np.testing.assert_array_equal(x, y)


def test_impacts_stream_with_memory_bounded_by_the_impact_not_the_bag(tmp_path):
    """Peak Python allocation while the impacts of a bag are consumed one by one: a bag
    with 4x the impacts needs no more (the per-message rows of a closed impact are freed;
    before streaming, every message's row was held until the end of the bag). Both bags
    span several of the writer's 1 MB chunks (the reader holds one at a time)."""
    import tracemalloc
    from brain_motion_node.identification.dataset import iter_impacts
    peaks = []
    for n in (16, 64):
        bag = _write(tmp_path / f"b{n}.mcap", _impact_rows(np.random.default_rng(1), n))
        tracemalloc.start()
        count = sum(1 for _ in iter_impacts(bag))
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert count == n
    assert peaks[1] < 1.15 * peaks[0], peaks


def test_an_impact_sample_that_comes_too_late_is_counted_not_used(tmp_path):
    from brain_motion_node.identification.dataset import iter_impacts
    from brain_motion_node.io.bags import ReadReport
    rows = _impact_rows(np.random.default_rng(2), 3)
    late_t = rows[10][0]  # a stamp of the first impact, written after the last impact
    rows.append((rows[-1][0] + 1, "/head/imu", cdr.encode_imu(late_t + 1, "head_imu", (0, 0, 0), (0, 0, 0))))
    bag = _write(tmp_path / "late.mcap", rows)
    rep = ReadReport(str(bag))
    imps = list(iter_impacts(bag, report=rep))
    assert len(imps) == 3
    assert any("1 /head/imu sample(s) arrived" in p for p in rep.problems), rep.problems
