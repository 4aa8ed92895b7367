"""Bad input is normal input: property-based tests of the per-sample pipeline (hypothesis).

For arbitrary Imu values (NaN, inf, huge, subnormal, saturated) and arbitrary stamps (out of
order, duplicated, jumping forward and back, wrapping) the pipeline never raises, every
sample is accounted for, outputs stay finite, and a clean stretch after rejected garbage is
processed exactly as if the garbage had not come.
"""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics

G_FS = math.radians(2000.0)
A_FS = 200 * 9.80665
weird = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 0.0,
                     G_FS, -G_FS, A_FS, -A_FS, 0.99 * G_FS, 1e6]),
    st.floats(min_value=-50, max_value=50),
)
vec3 = st.tuples(weird, weird, weird)
cov = st.one_of(st.none(), st.tuples(*[weird] * 9))
T0 = 1_700_000_000_000_000_000


@st.composite
def stamps(draw, n):
    """Stamps that go forward, repeat, go back, jump far both ways and wrap a 32-bit ns counter."""
    out = []
    t = T0
    for _ in range(n):
        step = draw(st.sampled_from(["next", "next", "next", "dup", "back", "far_back",
                                     "jump", "far_jump", "wrap", "zero"]))
        if step == "next":
            t += draw(st.integers(50_000, 2_000_000))
        elif step == "back":
            t -= draw(st.integers(1, 200_000_000))
        elif step == "far_back":
            t -= draw(st.integers(1_000_000_000, 10**12))
        elif step == "jump":
            t += draw(st.integers(500_000_000, 3_000_000_000))
        elif step == "far_jump":
            t += draw(st.integers(10**12, 10**15))
        elif step == "wrap":
            t = t % (2**32)
        elif step == "zero":
            t = 0
        out.append(max(t, 0))
    return out


def _all_finite(states, risks):
    for s in states:
        assert all(math.isfinite(v) for v in s[1:8]), s
    for r in risks:
        assert all(math.isfinite(v) for v in r[2:10]), r
        assert 0.0 <= r.risk <= 1.0


def _accounted(p: Pipeline):
    c = p.counters()
    assert c["samples_in"] == c["processed"] + sum(c["rejected"].values()) + c["pending"]


# long streams of four vectors and two covariances per sample are big inputs on purpose:
# an oversized draw is discarded by hypothesis, it must not fail the health check
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data(), n=st.integers(1, 100))
def test_arbitrary_input_never_raises_is_accounted_and_finite(data, n):
    p = Pipeline(PipelineConfig())
    ts = data.draw(stamps(n))
    for t in ts:
        gyro = data.draw(vec3)
        acc = data.draw(vec3)
        states, risks = p.process(t, "imu", gyro, acc, data.draw(cov), data.draw(cov))
        _all_finite(states, risks)
        _accounted(p)
    states, risks = p.finish()
    _all_finite(states, risks)
    c = p.counters()
    assert c["pending"] == 0
    assert c["samples_in"] == n == c["processed"] + sum(c["rejected"].values())


def _clean_stream(n=400, rate=1000.0):
    spec = StreamSpec(rate_hz=rate, duration_s=n / rate, impacts=[ImpactSpec(0.1, 4000.0, 0.01, 40.0)])
    t, omega, _a, f = kinematics(spec)
    rng = np.random.default_rng(5)
    omega = omega + rng.normal(0, 0.05, omega.shape)
    f = f + rng.normal(0, 0.2, f.shape)
    return [(T0 + int(round(ti * 1e9)), tuple(omega[i]), tuple(f[i])) for i, ti in enumerate(t)]


def _run(samples):
    p = Pipeline(PipelineConfig())
    out = []
    for t, g, a in samples:
        states, _r = p.process(t, "imu", g, a)
        out.extend(states)
    states, risks = p.finish()
    out.extend(states)
    return out, p


nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])


@settings(max_examples=40, deadline=None)
@given(data=st.data(), cut=st.integers(5, 395), k=st.integers(1, 30))
def test_clean_stretch_after_garbage_is_processed_as_if_it_had_not_come(data, cut, k):
    clean = _clean_stream()
    ref, _ = _run(clean)
    last_stamp = clean[cut - 1][0]
    garbage = []
    for _ in range(k):
        kind = data.draw(st.sampled_from(["nan_value", "duplicate", "late"]))
        if kind == "nan_value":
            t = data.draw(st.integers(0, 2**63 - 1))
            g = (data.draw(nonfinite), 0.0, 0.0)
            garbage.append((t, g, (0.0, 0.0, 9.8)))
        elif kind == "duplicate":
            garbage.append((last_stamp, (1.0, 1.0, 1.0), (50.0, 0.0, 0.0)))
        else:  # late: behind the last processed stamp, by less than clock_reset_s
            back = data.draw(st.integers(1, 900_000_000))
            garbage.append((last_stamp - back, (9.0, -9.0, 9.0), (500.0, 0.0, 0.0)))
    got, p = _run(clean[:cut] + garbage + clean[cut:])
    assert got == ref
    c = p.counters()
    assert c["processed"] == len(clean) and sum(c["rejected"].values()) == k


def test_an_isolated_forward_glitch_is_rejected_and_changes_nothing():
    clean = _clean_stream()
    ref, _ = _run(clean)
    glitch = (clean[150][0] + 3_600 * 10**9, (30.0, 30.0, 30.0), (1000.0, 0.0, 0.0))
    got, p = _run(clean[:150] + [glitch] + clean[150:])
    assert got == ref
    assert p.counters()["rejected"]["stamp_jump"] == 1


def test_a_confirmed_clock_reset_starts_a_new_timeline_and_loses_nothing():
    clean = _clean_stream()
    shifted = [(t - 10**13, g, a) for t, g, a in clean[200:]]  # the sensor clock restarted
    got, p = _run(clean[:200] + shifted)
    c = p.counters()
    assert c["processed"] == len(clean) and sum(c["rejected"].values()) == 0
    assert c["events"]["clock_reset"] == 1
    assert len(got) == len(clean)


def test_a_gap_between_impacts_is_not_a_glitch():
    clean = _clean_stream()
    later = [(t + 60 * 10**9, g, a) for t, g, a in clean]  # the next impact, a minute later
    got, p = _run(clean + later)
    c = p.counters()
    assert c["processed"] == 2 * len(clean) and sum(c["rejected"].values()) == 0
    assert c["events"]["stamp_gap"] == 1
    assert len(p.impacts) == 2
