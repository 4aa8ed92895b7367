"""The pipeline's common case in one kernel (``Pipeline.process_run`` over
``kernels.quiet_run``) against the per-sample code (``Pipeline.process``): the demo bag and a
stressful bag (rejects of every kind, jittered stamps, a held and confirmed forward step, a
stamp gap, a clock reset, a second frame and a second clock, impacts, gyro and accelerometer
saturation, covariances of every kind) give the same states, risk records, /diagnostics,
counters, impact summaries and internal state of every per-sample class, bit for bit, in
pieces of any size, with the compiled kernel and with its Python build."""

import dataclasses
import os

import numpy as np
import pytest

from brain_motion_node.core import kernels
from brain_motion_node.core.estimation import EstimatorConfig
from brain_motion_node.core.pipeline import Pipeline, PipelineConfig
from brain_motion_node.evaluation import evaluate as ev
from brain_motion_node.evaluation.synth import ImpactSpec, StreamSpec, kinematics
from brain_motion_node.io import cdr, fastread
from brain_motion_node.io.bags import IMU_TOPIC, IMU_TYPE, BagWriter, ReadReport

from rosenv import REPO

RATE = 4000.0
STEP_NS = 250_000


def bits(x):
    """Exact identity of nested containers of floats (-0.0 and NaN payloads included)."""
    if isinstance(x, (tuple, list)):
        return tuple(bits(v) for v in x)
    if isinstance(x, dict):
        return tuple((k, bits(v)) for k, v in sorted(x.items(), key=lambda kv: str(kv[0])))
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, np.ndarray):
        return bits(x.tolist())
    return x


def stress_samples(seed: int = 7):
    """(log_ns, stamp_ns, frame, gyro, accel, gyro_cov, accel_cov) of a 5 s, 4 kHz stream
    with everything the pipeline treats apart from the common case."""
    spec = StreamSpec(rate_hz=RATE, duration_s=5.0, seed=seed, impacts=[
        ImpactSpec(t0_s=0.6, peak_alpha_rad_s2=1800.0, duration_s=0.012, peak_lin_g=30.0),
        ImpactSpec(t0_s=1.6, peak_alpha_rad_s2=9000.0, duration_s=0.012, peak_lin_g=90.0),
        ImpactSpec(t0_s=3.6, peak_alpha_rad_s2=4000.0, duration_s=0.01, peak_lin_g=60.0)])
    _t, omega, _alpha, f = kinematics(spec)
    rng = np.random.default_rng(seed)
    # a gyro of 30 rad/s full scale: the big impact clips (the "mounted" config declares it)
    gyro = np.clip(omega + rng.normal(0.0, 0.05, omega.shape), -30.0, 30.0)
    acc = f + rng.normal(0.0, 0.3, f.shape)
    n = len(gyro)
    t0 = 1_700_000_000_000_000_000
    stamps = [t0 + i * STEP_NS for i in range(n)]
    for i in range(2000, 6000):  # a jittering sensor clock (+-2 us)
        stamps[i] += int(rng.integers(-2000, 2001))
    gv = 0.05 ** 2
    gcov = [(gv, 0.0, 0.0, 0.0, gv, 0.0, 0.0, 0.0, gv)] * n
    acov = (0.09, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.0, 0.09)
    frames = ["mouthguard"] * n
    g = gyro.tolist()
    a = acc.tolist()
    g[1000][1] = float("nan")
    a[1100][2] = float("inf")
    g[1200][0] = 1.0e7                       # implausible
    stamps[1300] = stamps[1299]              # duplicate
    stamps[1400] = stamps[1399] - 1_000_000  # out of order
    stamps[1500] += 3_000_000_000            # a forward glitch (stamp_jump)
    for i in range(1600, n):                 # a forward step of 6 intervals, confirmed
        stamps[i] += 5 * STEP_NS
    for i in range(2500, 2510):              # accelerometer saturated (200 g full scale)
        a[i][0] = 2000.0
    for i in range(2600, 2620):              # one gyro channel implausible for a while
        g[i][2] = 2.0e6
    for i in range(3000, 3200):
        gcov[i] = (0.0,) * 9                 # "unknown"
    for i in range(3200, 3300):
        gcov[i] = (-1.0,) + (0.0,) * 8       # "no estimate"
    for i in range(3300, 3400):
        gcov[i] = (1e-3, 0.0, 0.0, 0.0, 2e-3, 0.0, 0.0, 0.0, 3e-3)  # per axis
    for i in range(3400, 3410):
        gcov[i] = (-2e-3, 0.0, 0.0, 0.0, 2e-3, 0.0, 0.0, 0.0, 3e-3)  # bad
    for i in range(3500, 3520):
        frames[i] = "other_sensor"           # a second frame_id
    for i in range(8000, n):                 # a stamp gap of 0.6 s
        stamps[i] += 600_000_000
    for i in range(8500, 8540, 2):           # a second clock interleaved (0.3 s behind)
        stamps[i] -= 300_000_000
    for i in range(12000, n):                # a sensor clock reset (5 s back)
        stamps[i] -= 5_000_000_000
    for i in range(12500, 12504):            # a short stretch without gyro covariance
        gcov[i] = None
    logs = [t0 + i * STEP_NS for i in range(n)]
    return [(logs[i], stamps[i], frames[i], g[i], a[i], gcov[i], acov) for i in range(n)]


@pytest.fixture(scope="module")
def stress_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("stress") / "stress.mcap"
    with BagWriter(path) as w:
        for log, stamp, frame, g, a, gc, ac in stress_samples():
            if gc is None:
                gc = (0.0,) * 9
            w.write(IMU_TOPIC, IMU_TYPE, log, cdr.encode_imu(stamp, frame, g, a, gc, ac))
    return path


def _pieces(cols, size):
    n = len(cols)
    for s in range(0, n, size):
        e = min(s + size, n)
        yield fastread.ImuColumns(
            log_time_ns=cols.log_time_ns[s:e], stamp_ns=cols.stamp_ns[s:e],
            frame_id=cols.frame_id[s:e], angular_velocity=cols.angular_velocity[s:e],
            linear_acceleration=cols.linear_acceleration[s:e],
            angular_velocity_covariance=cols.angular_velocity_covariance[s:e],
            linear_acceleration_covariance=cols.linear_acceleration_covariance[s:e],
            fast=cols.fast), e == n


def internal_state(p: Pipeline):
    """Everything the per-sample classes carry from one sample to the next."""
    p.sync_state()
    est, flt, pl, dm, sg = p.estimator, p.estimator.filter, p.planes, p.damage, p.segmenter
    clips = est.clips
    return bits((
        p._last_ns, p._hold_ns, p._p00, p._p00_c, p._p00_a, p._var_memo, p._have_prev,
        p.samples_in, p.processed, p.rejected, p.events, p.timeline_rejects, p._pending,
        est.gyro_head, est._last_accel, est._accel_flag, est._missing, est._t, est.counters,
        est._baseline, est._baseline_ready,
        flt._x, flt._p, flt._innov, flt._q_last_dt, flt._q_last, flt.initialized,
        flt.n_gap_resets,
        pl._s, pl._prev, dm._q, dm._u0, dm.displacement_norm2, dm._peak2, dm._last_dt,
        dm._last_c, dm._started,
        sg._last_t, sg.impact_id, sg.in_impact, sg._last_id, list(sg._buf),
        None if p._series is None else list(p._series),
        None if clips is None else (list(clips._hist), clips.active),
        p.flag.at_risk, p.flag.peak_theta_combined_rad))


def _count_kernel(p: Pipeline, build: str) -> list:
    """Run ``p``'s fast path through the kernel of ``build`` ("compiled": the one in use,
    "python": its Python build); returns a one-item list that counts the samples it takes."""
    taken = [0]
    if build == "compiled":
        kern, state = kernels.quiet_run, kernels.QuietState
    else:
        kern, state = kernels.PURE["quiet_run"], kernels.PURE["QuietState"]

    def counting(*args):
        k = kern(*args)
        taken[0] += k
        return k
    p._use_kernel(counting, state)
    return taken


def run(cols, config, mode, piece, period_s=0.25, snap=True):
    """mode: "process" (per sample), "fast" (the kernel in use), "fast-python" (the Python
    build of the kernel). Returns everything evaluate writes and the state after each piece."""
    p = Pipeline(config, record_series=True, fast=mode != "process")
    taken = [0]
    if mode != "process":
        taken = _count_kernel(p, "compiled" if mode == "fast" else "python")
    diag = ev._offline_diagnostics(p, config, period_s)
    states, risks, dl, snaps = [], [], [], []
    every = max(1, len(cols) // piece // 40)  # about 40 snapshots of the internal state
    for k, (part, last) in enumerate(_pieces(cols, piece)):
        s, _log, r = ev.run_piece(p, part, finish=last, diag=diag, diagnostics=dl)
        states += s
        risks += [(rr[1], rr[2]) for rr in r]
        if snap and (k % every == 0 or last):
            snaps.append(internal_state(p))
    impacts = [dataclasses.asdict(s) for s in p.impacts]
    return dict(states=bits(states), risks=bits(risks), diagnostics=dl,
                counters=bits(p.counters()), impacts=bits(impacts), snaps=snaps,
                taken=taken[0], gaps=(diag.gaps.last, diag.gaps.period, diag.gaps.lost))


CONFIGS = {
    "default": PipelineConfig(),
    # a declared gyro full scale (clip tracker), a rotated mount with a lever arm, the gyro
    # bias from the baseline
    "mounted": PipelineConfig(estimator=EstimatorConfig(
        gyro_full_scale_rad_s=30.0,
        sensor_to_head_rotation=((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        lever_arm_m=(0.004, -0.002, 0.006), gyro_bias_from_baseline=True)),
}


def _check_equal(want, got):
    for key in ("states", "risks", "diagnostics", "counters", "impacts", "gaps"):
        assert got[key] == want[key], key
    for i, (a, b) in enumerate(zip(want["snaps"], got["snaps"])):
        assert a == b, f"internal state after piece {i}"


@pytest.mark.parametrize("config_name", sorted(CONFIGS))
@pytest.mark.parametrize("piece", [997, 6000, 100000])
def test_stress_bag_fast_path_equals_the_per_sample_code(stress_bag, config_name, piece):
    config = CONFIGS[config_name]
    cols = fastread.read_imu(stress_bag, ReadReport(str(stress_bag)))
    want = run(cols, config, "process", piece)
    got = run(cols, config, "fast", piece)
    _check_equal(want, got)
    c = want["counters"]
    counted = dict(c)
    # the bag does reach every branch it is there for
    rej = dict(counted["rejected"])
    for reason in ("non_finite", "implausible", "duplicate_stamp", "out_of_order",
                   "stamp_jump", "second_source"):
        assert rej[reason] > 0, reason
    ev_ = dict(counted["events"])
    assert ev_["stamp_gap"] == 1 and ev_["clock_reset"] == 1
    est = dict(counted["estimator"])
    assert est["saturated_accel"] > 0 and est["bad_covariance"] > 0
    if config_name == "mounted":
        assert est["saturated_gyro"] > 0
    assert len(want["impacts"]) >= 3
    # and the kernel took most samples (else this compares the per-sample code with itself)
    assert got["taken"] > 0.8 * len(cols), got["taken"]


@pytest.mark.parametrize("config_name", sorted(CONFIGS))
def test_the_python_build_of_the_kernel_gives_the_same(stress_bag, config_name):
    config = CONFIGS[config_name]
    cols = fastread.read_imu(stress_bag, ReadReport(str(stress_bag)))
    want = run(cols, config, "process", 5000)
    got = run(cols, config, "fast-python", 5000)
    _check_equal(want, got)
    assert got["taken"] > 0.8 * len(cols)


def test_demo_bag_fast_path_equals_the_per_sample_code():
    bag = REPO / "bags" / "demo.mcap"
    cols = fastread.read_imu(bag, ReadReport(str(bag)))
    want = run(cols, PipelineConfig(), "process", 4096, period_s=1.0)
    got = run(cols, PipelineConfig(), "fast", 4096, period_s=1.0)
    _check_equal(want, got)
    assert len(want["impacts"]) > 0 and len(want["risks"]) > 0
    assert got["taken"] > 0.9 * len(cols)


def test_the_linear_model_has_no_fast_path_and_the_same_numbers(stress_bag):
    config = PipelineConfig(model="linear")
    cols = fastread.read_imu(stress_bag, ReadReport(str(stress_bag)))
    want = run(cols, config, "process", 5000)
    got = run(cols, config, "fast", 5000)
    _check_equal(want, got)
    assert got["taken"] == 0


def test_the_fast_path_is_on_where_the_kernels_are_compiled():
    p = Pipeline(PipelineConfig())
    assert p.fast == (kernels.COMPILED and os.environ.get("BRAIN_MOTION_FAST_PATH", "") != "0")
    assert Pipeline(PipelineConfig(), fast=True).fast


def test_pieces_of_one_sample_at_a_time(stress_bag):
    # the node's bursts are a few samples long: runs that start and stop anywhere
    cols = fastread.read_imu(stress_bag, ReadReport(str(stress_bag)))
    n = 4000
    short = fastread.ImuColumns(
        log_time_ns=cols.log_time_ns[:n], stamp_ns=cols.stamp_ns[:n], frame_id=cols.frame_id[:n],
        angular_velocity=cols.angular_velocity[:n],
        linear_acceleration=cols.linear_acceleration[:n],
        angular_velocity_covariance=cols.angular_velocity_covariance[:n],
        linear_acceleration_covariance=cols.linear_acceleration_covariance[:n], fast=cols.fast)
    want = run(short, PipelineConfig(), "process", 3)
    got = run(short, PipelineConfig(), "fast", 3)
    _check_equal(want, got)
    assert got["taken"] > 0.5 * n


def test_the_kernel_uses_the_segmenters_stamp_rounding():
    from brain_motion_node.core import impacts
    assert kernels._SEG_EPS == impacts._EPS_S


def _random_columns(seed: int, n: int = 6000):
    """A random stream (rate, jitter, pulses, and every kind of bad sample at random
    places) as columns, without a bag (values as decode gives them: lists of floats)."""
    rng = np.random.default_rng(seed)
    rate = float(rng.choice([1000.0, 2000.0, 4000.0, 8000.0]))
    step = int(1e9 / rate)
    stamps, g, a, gc = [], [], [], []
    t = 1_700_000_000_000_000_000 + int(rng.integers(0, 1 << 30))
    pulse = 0
    for i in range(n):
        t += step + int(rng.integers(-step // 50, step // 50 + 1))
        if rng.random() < 0.0005:
            pulse = int(rng.integers(5, 60))  # an impact-sized pulse for a while
        amp = rng.uniform(20.0, 60.0) if pulse else 0.0
        pulse = max(pulse - 1, 0)
        gyro = (rng.normal(0, 0.05, 3) + amp * np.array([0.3, 1.0, 0.1])).tolist()
        acc = (rng.normal(0, 0.3, 3) + np.array([0.0, 0.0, 9.81]) + amp * 30.0).tolist()
        cov = (0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.0025)
        r = rng.random()
        if r < 0.002:
            gyro[int(rng.integers(3))] = float("nan")
        elif r < 0.0025:
            acc[int(rng.integers(3))] = 5000.0
        elif r < 0.0045:
            gyro[int(rng.integers(3))] = 3.0e6
        elif r < 0.01:
            cov = (0.0,) * 9
        elif r < 0.015:
            cov = (1e-3, 0.0, 0.0, 0.0, 2e-3, 0.0, 0.0, 0.0, 3e-3)
        elif r < 0.017:
            cov = (-1e-3,) + (0.0,) * 8
        s = t
        r = rng.random()
        if r < 0.002:
            s = stamps[-1] if stamps else t             # duplicate
        elif r < 0.004:
            s = t - 3 * step                            # out of order
        elif r < 0.005:
            t += int(rng.integers(5, 20)) * step        # a step held, then confirmed
            s = t
        elif r < 0.0055:
            t += 600_000_000                            # a gap
            s = t
        elif r < 0.0058:
            t -= 2_000_000_000                          # a clock reset
            s = t
        elif r < 0.0065:
            s = t + 3_000_000_000                       # a glitch
        stamps.append(s)
        g.append(gyro)
        a.append(acc)
        gc.append(cov)
    frames = ["imu"] * n
    for i in rng.integers(0, n, 5):
        frames[int(i)] = "other"
    acov = [(0.09, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.0, 0.09)] * n
    for i in rng.integers(0, n, 4):  # malformed messages (fastread gives None everywhere)
        i = int(i)
        stamps[i] = frames[i] = g[i] = a[i] = gc[i] = acov[i] = None
    logs = np.arange(n, dtype=np.int64) * step + 1_700_000_000_000_000_000
    return fastread.ImuColumns(log_time_ns=logs, stamp_ns=stamps, frame_id=frames,
                               angular_velocity=g, linear_acceleration=a,
                               angular_velocity_covariance=gc,
                               linear_acceleration_covariance=acov, fast=True)


@pytest.mark.parametrize("seed", range(24))
def test_random_streams_fast_path_equals_the_per_sample_code(seed):
    cols = _random_columns(seed)
    config = CONFIGS["mounted" if seed % 3 == 0 else "default"]
    piece = [7, 64, 333, 5000][seed % 4]
    want = run(cols, config, "process", piece, period_s=0.05)
    got = run(cols, config, "fast", piece, period_s=0.05)
    _check_equal(want, got)
    assert dict(dict(want["counters"])["rejected"])["malformed"] > 0
    # dense with events (every ~50 samples): the kernel gets the runs between them
    assert got["taken"] > 100, got["taken"]


@pytest.mark.parametrize("build", ["compiled", "python"])
def test_flat_runs_in_bursts_give_the_per_sample_states(stress_bag, build):
    """The node's way (ros/node.py ``_run_decoded``): bursts of 4, ``process_common`` with
    ``flat`` appending the states themselves, every sample it declines through
    ``process``: the states and the internal state of the per-sample code, bit for bit."""
    if build == "compiled" and not kernels.COMPILED:
        pytest.skip(kernels.describe())
    cols = fastread.read_imu(stress_bag, ReadReport(str(stress_bag)))
    n = 8000
    c = (cols.stamp_ns[:n], cols.frame_id[:n], cols.angular_velocity[:n],
         cols.linear_acceleration[:n], cols.angular_velocity_covariance[:n],
         cols.linear_acceleration_covariance[:n])
    ref = Pipeline(PipelineConfig(), fast=False)
    want = []
    for i in range(n):
        if c[0][i] is not None:
            want += ref.process(*(col[i] for col in c))[0]
    p = Pipeline(PipelineConfig(), fast=True)
    taken = _count_kernel(p, build)
    got = []
    for i0 in range(0, n, 4):
        i1 = min(i0 + 4, n)
        i = i0
        while i < i1:
            j = p.process_common(c[0], c[1], c[2], c[3], c[4], i, i1, got, flat=True)
            if j > i:
                i = j
                continue
            if c[0][i] is not None:
                got += p.process(*(col[i] for col in c))[0]
            i += 1
    assert all(type(s).__name__ == "StateRecord" for s in got[:50])
    assert bits(got) == bits(want)
    assert internal_state(p) == internal_state(ref)
    assert taken[0] > 0.5 * n, taken[0]
