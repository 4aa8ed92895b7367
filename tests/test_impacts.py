"""Impact segmentation: trigger, pre-trigger buffer, ids, and the ways an impact ends."""

import math

import numpy as np
import pytest

from brain_motion_node.core.impacts import ImpactEnded, ImpactSegmenter, ImpactStarted

G = 9.80665


def _pulse(t, t0, peak, dur):
    m = (t >= t0) & (t <= t0 + dur)
    out = np.zeros_like(t)
    out[m] = peak * np.sin(np.pi * (t[m] - t0) / dur) ** 2
    return out


def _run(seg, t, lin, ang):
    events, ids = [], []
    for i, (ti, li, ai) in enumerate(zip(t, lin, ang)):
        events += list(seg.update(float(ti), float(li), float(ai), payload=i))
        ids.append(seg.impact_id)
    events += list(seg.finish())
    return events, np.array(ids)


def test_two_impacts_one_second_apart():
    fs = 1000.0
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 3.0, 1.0 / fs)
    lin = G + 0.3 * G * np.abs(rng.standard_normal(len(t)))          # 1 g + noise
    lin += _pulse(t, 0.5, 40 * G, 0.010) + _pulse(t, 1.5, 25 * G, 0.012)
    ang = 50.0 * np.abs(rng.standard_normal(len(t)))
    ang += _pulse(t, 0.5, 3000.0, 0.010) + _pulse(t, 1.5, 2000.0, 0.012)
    seg = ImpactSegmenter(pre_trigger_s=0.02, quiet_time_s=0.1)
    events, ids = _run(seg, t, lin, ang)
    starts = [e for e in events if isinstance(e, ImpactStarted)]
    ends = [e for e in events if isinstance(e, ImpactEnded)]
    assert [e.impact_id for e in starts] == [1, 2]
    assert [e.impact_id for e in ends] == [1, 2]
    assert all(e.reason == "quiet" for e in ends)
    above = (lin >= 10 * G) | (ang >= 1000.0)
    for s, e, t0 in zip(starts, ends, (0.5, 1.5)):
        trig = s.trigger_t_s
        # first sample over threshold triggers
        k = int(np.argmax(above & (t >= t0)))
        assert trig == pytest.approx(t[k])
        # pre-trigger: the 20 ms before the trigger sample, with their payloads
        pre_idx = [p for _, p in s.pre_trigger]
        assert pre_idx == list(range(k - 20, k))
        assert s.start_t_s == pytest.approx(t[k - 20])
        # end: quiet_time after the last sample over threshold
        last = int(np.max(np.nonzero(above & (t < t0 + 0.5))[0]))
        assert e.end_t_s == pytest.approx(t[last] + 0.1, abs=0.5 / fs)
        # impact_id labels exactly the trigger..end samples
        inside = (t >= trig - 1e-9) & (t <= e.end_t_s + 1e-9)
        assert np.all(ids[inside] == s.impact_id)
    assert np.all(ids[(t < 0.45) | ((t > 0.75) & (t < 1.45)) | (t > 1.75)] == 0)


def test_noisy_subthreshold_stream_gives_no_impact():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 5.0, 1e-3)
    lin = np.abs(G + 3.0 * G * rng.standard_normal(len(t)))    # up to ~10 g tails clipped below
    lin = np.minimum(lin, 9.9 * G)
    ang = np.minimum(np.abs(300.0 * rng.standard_normal(len(t))), 990.0)
    seg = ImpactSegmenter()
    events, ids = _run(seg, t, lin, ang)
    assert events == []
    assert not ids.any()


def test_angular_trigger_alone():
    t = np.arange(0.0, 1.0, 1e-3)
    ang = _pulse(t, 0.3, 2500.0, 0.02)
    seg = ImpactSegmenter(lin_threshold_m_s2=math.inf)
    events, _ = _run(seg, t, np.zeros_like(t), ang)
    assert [type(e) for e in events] == [ImpactStarted, ImpactEnded]


def test_gap_ends_impact_and_end_of_stream():
    # burst 1 still active when the stamps jump by 0.6 s; burst 2 runs to the end
    t1 = np.arange(0.0, 0.05, 1e-3)
    t2 = t1[-1] + 0.6 + np.arange(0.0, 0.03, 1e-3)
    t = np.concatenate([t1, t2])
    lin = np.full(len(t), 20 * G)
    seg = ImpactSegmenter()
    events, ids = _run(seg, t, lin, np.zeros_like(t))
    kinds = [(type(e).__name__, e.impact_id, getattr(e, "reason", None)) for e in events]
    assert kinds == [("ImpactStarted", 1, None), ("ImpactEnded", 1, "gap"),
                     ("ImpactStarted", 2, None), ("ImpactEnded", 2, "end_of_stream")]
    assert events[1].end_t_s == pytest.approx(t1[-1])
    assert events[2].pre_trigger == ()        # nothing before the gap is carried over
    assert events[3].end_t_s == pytest.approx(t2[-1])
    assert np.all(ids[: len(t1)] == 1) and np.all(ids[len(t1):] == 2)


def test_max_duration_and_reset():
    t = np.arange(0.0, 0.5, 1e-3)
    seg = ImpactSegmenter(max_duration_s=0.2, quiet_time_s=0.05)
    events, _ = _run(seg, t, np.full(len(t), 15 * G), np.zeros_like(t))
    assert events[1].reason == "max_duration"
    assert events[1].end_t_s == pytest.approx(0.2)
    assert [e.impact_id for e in events if isinstance(e, ImpactStarted)] == [1, 2, 3]
    seg.reset()
    ev = seg.update(0.0, 15 * G, 0.0)
    assert ev[0].impact_id == 1


def test_rejects_bad_parameters_and_time_reversal():
    with pytest.raises(ValueError):
        ImpactSegmenter(quiet_time_s=0.0)
    with pytest.raises(ValueError):
        ImpactSegmenter(lin_threshold_m_s2=-1.0)
    seg = ImpactSegmenter()
    seg.update(1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        seg.update(0.5, 0.0, 0.0)
