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
