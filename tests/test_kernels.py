"""The compiled per-sample kernels (Cython build of brain_motion_node/core/kernels.py) against
their Python build: in use where they should be, the same numbers bit for bit kernel by
kernel and over whole bundled bags, and never used when stale."""

import importlib
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brain_motion_node.core import kernels, risk
from brain_motion_node.model.nonlinear import NonlinearBrainModel

from rosenv import BIN, REPO

try:
    import Cython  # noqa: F401
    HAVE_CYTHON = True
except ImportError:
    HAVE_CYTHON = False

PURE_REQUESTED = os.environ.get("BRAIN_MOTION_PURE_PYTHON", "") not in ("", "0")
needs_compiled = pytest.mark.skipif(not kernels.COMPILED, reason=f"kernels: {kernels.describe()}")


def bits(x):
    """Exact identity of nested tuples of floats/ints (-0.0 and NaN payloads included)."""
    if isinstance(x, tuple):
        return tuple(bits(v) for v in x)
    return float(x).hex() if isinstance(x, float) else x


@pytest.mark.skipif(not HAVE_CYTHON or PURE_REQUESTED, reason="no Cython, or pure Python asked for")
def test_the_compiled_build_is_in_use_where_cython_is():
    # scripts/setup.sh compiles it; a failed or stale build must show here, not as slowness
    assert kernels.COMPILED, kernels.describe()
    assert kernels.brain_rk4_foh is not kernels.PURE["brain_rk4_foh"]


finite = st.floats(-1e3, 1e3, allow_nan=False)


@needs_compiled
@settings(max_examples=300, deadline=None)
@given(th=st.floats(-1.0, 1.0), om=st.floats(-200.0, 200.0), n=st.integers(1, 4),
       h=st.floats(1e-5, 5e-4), w0=st.floats(-60.0, 60.0), a0=st.floats(-2e4, 2e4),
       fx0=st.floats(-2e3, 2e3), fz0=st.floats(-2e3, 2e3), dw=finite, da=st.floats(-1e4, 1e4),
       dfx=finite, dfz=finite, params=st.sampled_from(["default", "mri", "pmhs"]))
def test_brain_rk4_is_bit_identical(th, om, n, h, w0, a0, fx0, fz0, dw, da, dfx, dfz, params):
    try:
        const = NonlinearBrainModel(params)._step_const
    except Exception:
        const = NonlinearBrainModel("default")._step_const
    args = (th, om, n, h, w0, a0, fx0, fz0, dw, da, dfx, dfz, const)
    assert bits(kernels.brain_rk4_foh(*args)) == bits(kernels.PURE["brain_rk4_foh"](*args))


@settings(max_examples=200, deadline=None)
@given(s=st.tuples(*[st.floats(-1.0, 1.0), st.floats(-200.0, 200.0)] * 3), n=st.integers(1, 4),
       h=st.floats(1e-5, 5e-4), u0=st.tuples(*[st.floats(-2e3, 2e3)] * 12),
       du=st.tuples(*[finite] * 12))
def test_three_plane_rk4_is_each_plane_bit_for_bit(s, n, h, u0, du):
    # brain_rk4_foh3 (model/planes.py) = brain_rk4_foh per plane, in both builds
    from brain_motion_node.model.planes import plane_params
    from brain_motion_node.model import load_params
    pp = plane_params(load_params("default"))
    c = [NonlinearBrainModel(pp[p])._step_const for p in ("sagittal", "coronal", "axial")]
    want = ()
    for i in range(3):
        want += kernels.PURE["brain_rk4_foh"](s[2 * i], s[2 * i + 1], n, h, *u0[4 * i:4 * i + 4],
                                              *du[4 * i:4 * i + 4], c[i])
    for f in (kernels.brain_rk4_foh3, kernels.PURE["brain_rk4_foh3"]):
        assert bits(f(s, n, h, u0, du, c[0], c[1], c[2])) == bits(want)


@needs_compiled
@settings(max_examples=300, deadline=None)
@given(dt=st.floats(1e-5, 0.1), p=st.tuples(st.floats(1e-12, 1e6), st.floats(-1e3, 1e3),
                                             st.floats(1e-12, 1e9)),
       r=st.floats(1e-12, 1e2), x=st.tuples(*[finite] * 6), z=st.tuples(*[finite] * 3))
def test_kalman_shared_update_is_bit_identical(dt, p, r, x, z):
    q = (1e3 * dt ** 3 / 3.0, 1e3 * dt ** 2 / 2.0, 1e3 * dt)
    args = (dt, *q, r, *p, 1e-12, 1e12, x, *z)
    assert bits(kernels.kalman_shared_update(*args)) == \
        bits(kernels.PURE["kalman_shared_update"](*args))


@needs_compiled
@settings(max_examples=300, deadline=None)
@given(modes=st.tuples(*[st.tuples(st.floats(1.0, 500.0), st.floats(0.01, 0.95))] * 3),
       h=st.floats(1e-6, 0.05), q=st.tuples(*[finite] * 6), u0=st.tuples(*[finite] * 3),
       alpha=st.tuples(*[st.floats(-5e4, 5e4)] * 3))
def test_damage_kernels_are_bit_identical(modes, h, q, u0, alpha):
    flat = tuple(v for m in modes for v in m)
    c = kernels.damage_foh_coefficients(*flat, h)
    assert bits(c) == bits(kernels.PURE["damage_foh_coefficients"](*flat, h))
    V = tuple(np.linalg.qr(np.arange(1.0, 10.0).reshape(3, 3) + np.eye(3))[0].ravel())
    assert bits(kernels.damage_modal_step(c, q, u0, V, *alpha)) == \
        bits(kernels.PURE["damage_modal_step"](c, q, u0, V, *alpha))
    assert bits(kernels.damage_modal_input(V, *alpha)) == \
        bits(kernels.PURE["damage_modal_input"](V, *alpha)) == \
        bits(kernels.damage_modal_step(c, q, u0, V, *alpha)[1])


@needs_compiled
@settings(max_examples=100, deadline=None)
@given(n=st.integers(0, 300), seed=st.integers(0, 2**31), z=st.tuples(finite, finite),
       c=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2),
                   st.floats(-2, 2)))
def test_iir2_run_is_bit_identical(n, seed, z, c):
    x = np.random.default_rng(seed).standard_normal(n) * 1e3
    y1, y2 = np.empty(n), np.empty(n)
    z1 = kernels.iir2_run(memoryview(x), memoryview(y1), *c, *z)
    z2 = kernels.PURE["iir2_run"](memoryview(x), memoryview(y2), *c, *z)
    assert bits(z1) == bits(z2)
    assert [v.hex() for v in y1.tolist()] == [v.hex() for v in y2.tolist()]


@needs_compiled
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), S=st.integers(1, 3), M=st.integers(1, 3), N=st.integers(1, 60),
       has_nl=st.booleans())
def test_brain_pec_run_is_bit_identical(seed, S, M, N, has_nl):
    # identification's brain layer (brain_layer._nonlinear_compiled): compiled against the
    # kernel's own Python build, on a prior's parameters perturbed, their FOH steps and
    # impact-sized random inputs
    from brain_motion_node.identification.lti import discrete_step_floats
    from brain_motion_node.model import load_params
    pr = load_params("subject1")
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 300.0, (S, M, N))
    w, a, fx, fz = (rng.normal(0.0, sd, (M, N)) for sd in (5.0, 1000.0, 50.0, 50.0))
    th_eq = rng.normal(0.0, 0.02, (S, M))
    par = np.empty((S, 16))
    for s in range(S):
        k, c = pr.k * rng.uniform(0.5, 2.0), pr.c * rng.uniform(0.5, 2.0)
        icor = pr.I + pr.m * ((pr.alpha - pr.d_z) ** 2 + (pr.beta + pr.d_x) ** 2)
        ad, b0, b1 = discrete_step_floats(k / icor, c / icor, 1e-3)
        par[s] = (*ad, *b0, *b1, k / icor, c / icor, k, c, pr.d_x + rng.normal(0.0, 0.002),
                  pr.d_z + rng.normal(0.0, 0.002), rng.uniform(0.0, 50.0), rng.uniform(0.0, 0.05))
    const = (pr.m, pr.I, pr.alpha, pr.beta, has_nl)
    one, two = np.empty((S, M, N)), np.empty((S, M, N))
    kernels.brain_pec_run(one, v, w, a, fx, fz, th_eq, par, *const)
    kernels.PURE["brain_pec_run"](two, v, w, a, fx, fz, th_eq, par, *const)
    assert np.all(np.isfinite(one))
    assert [x.hex() for x in one.ravel().tolist()] == [x.hex() for x in two.ravel().tolist()]


@needs_compiled
@pytest.mark.parametrize("rate_hz", [1000.0, 4000.0, 20000.0])
def test_online_hic_builds_agree_bit_for_bit(monkeypatch, rate_hz):
    # OnlineHic15 with the compiled window scan against its numpy pass (the Python build)
    rng = np.random.default_rng(int(rate_hz))
    n = int(0.05 * rate_hz)
    t = 10.0 + np.arange(n) / rate_hz + rng.uniform(-1e-7, 1e-7, n)
    a = 9.80665 * 80.0 * np.exp(-((t - t[n // 2]) / 0.004) ** 2) + rng.normal(0.0, 5.0, n)
    a[: n // 5] = -3.0  # negative stretches (dS < 0) too

    def run(compiled, kernel=kernels.hic_update):
        monkeypatch.setattr(risk.hic_criterion, "_KERNELS_COMPILED", compiled)
        monkeypatch.setattr(risk.hic_criterion, "_hic_update", kernel)
        h = risk.OnlineHic15()
        out = [bits(h.update(float(ti), float(ai))) for ti, ai in zip(t, a)]
        return out, bits(h.window_s)

    ref = run(True)
    assert run(False) == ref
    assert run(True, kernels.PURE["hic_update"]) == ref  # the kernel's own Python build
    assert ref[0][-1] != bits(0.0)
    assert math.isclose(float.fromhex(ref[0][-1]), risk.hic(t, a), rel_tol=1e-12)


@pytest.mark.parametrize("compiled", [True, False])
def test_online_hic_refuses_bad_stamps_and_a_full_ring(monkeypatch, compiled):
    """A stamp that does not increase raises and changes nothing; a window holding more
    starts than the ring's capacity raises (both builds)."""
    if compiled and not kernels.COMPILED:
        pytest.skip(kernels.describe())
    monkeypatch.setattr(risk.hic_criterion, "_KERNELS_COMPILED", compiled)
    h = risk.OnlineHic15()
    for k in range(40):
        h.update(k * 1e-3, 500.0 * math.sin(0.2 * k) ** 2)
    before = (h.value, h.window_s, h.update.__self__._buf.copy())
    with pytest.raises(ValueError, match="stamps must increase"):
        h.update(39e-3, 100.0)
    assert (h.value, h.window_s) == before[:2] and (h._buf == before[2]).all()
    assert h.update(40e-3, 900.0) >= before[0] > 0.0
    small = risk.OnlineHic15(capacity=4)
    with pytest.raises(ValueError, match="capacity"):
        for k in range(10):
            small.update(k * 1e-3, 10.0)
    h.reset()
    assert h.value == 0.0 and h.window_s == (0.0, 0.0) and h.update(1.0, 50.0) == 0.0


@needs_compiled
@settings(max_examples=200, deadline=None)
@given(dt=st.floats(1e-5, 0.1), p=st.tuples(st.floats(1e-12, 1e6), st.floats(-1e3, 1e3),
                                             st.floats(1e-12, 1e9)),
       r=st.floats(1e-12, 1e2), wa=st.tuples(finite, finite), z=finite, update=st.booleans())
def test_kalman_axis_step_is_bit_identical_and_equals_the_shared_update(dt, p, r, wa, z, update):
    q = (1e3 * dt ** 3 / 3.0, 1e3 * dt ** 2 / 2.0, 1e3 * dt)
    args = (dt, *q, r, *p, 1e-12, 1e12, *wa, z, update)
    one = kernels.kalman_axis_step(*args)
    assert bits(one) == bits(kernels.PURE["kalman_axis_step"](*args))
    if update:
        # three equal axes through the shared update give each what one axis gives
        x, cov, innov = kernels.kalman_shared_update(dt, *q, r, *p, 1e-12, 1e12,
                                                     (wa[0],) * 3 + (wa[1],) * 3, z, z, z)
        assert bits((x[0], x[3], cov[0], cov[3], cov[6], innov[0])) == bits(one)


def _evaluate(bag: Path, out: Path, pure: bool) -> dict:
    env = dict(os.environ)
    env.pop("BRAIN_MOTION_PURE_PYTHON", None)
    if pure:
        env["BRAIN_MOTION_PURE_PYTHON"] = "1"
    r = subprocess.run([str(BIN / "brain-motion"), "evaluate", str(bag), "-o", str(out), "--no-report"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


@needs_compiled
@pytest.mark.parametrize("bag", ["demo.mcap", "sim_pmhs_pulse.mcap", "measured_zhan_impact1.mcap"])
def test_evaluate_gives_the_same_bytes_with_either_build(tmp_path, bag):
    pure = _evaluate(REPO / "bags" / bag, tmp_path / "pure", pure=True)
    comp = _evaluate(REPO / "bags" / bag, tmp_path / "compiled", pure=False)
    assert pure.pop("kernels").startswith("python (BRAIN_MOTION_PURE_PYTHON")
    assert comp.pop("kernels") == "compiled"
    for summary in (pure, comp):
        for b in summary["bags"]:
            b.pop("output")  # the only path that differs
    assert pure == comp
    outs = sorted(p.relative_to(tmp_path / "pure") for p in (tmp_path / "pure").rglob("*.mcap"))
    assert outs
    for rel in outs:
        assert (tmp_path / "pure" / rel).read_bytes() == (tmp_path / "compiled" / rel).read_bytes(), rel


@needs_compiled
def test_a_stale_compiled_build_is_not_used(tmp_path, monkeypatch):
    # an editable install whose kernels.py changed after the build: the Python build runs
    pkg = tmp_path / "bm_stale_copy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    src = Path(kernels.__file__).parent
    shutil.copy(src / "kernels.py", pkg / "kernels.py")
    shutil.copy(src / "_ckernels.sha256", pkg / "_ckernels.sha256")
    for so in src.glob("_ckernels*.so"):
        shutil.copy(so, pkg / so.name)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("BRAIN_MOTION_PURE_PYTHON", raising=False)
    fresh = importlib.import_module("bm_stale_copy.kernels")
    assert fresh.COMPILED, fresh.describe()                 # the copy, unchanged: used
    with open(pkg / "kernels.py", "a") as f:
        f.write("\n# edited after the build\n")
    for name in [m for m in sys.modules if m.startswith("bm_stale_copy.kernels")]:
        del sys.modules[name]
    stale = importlib.import_module("bm_stale_copy.kernels")
    assert not stale.COMPILED and "stale" in stale.WHY_PURE
    assert stale.brain_rk4_foh is stale.PURE["brain_rk4_foh"]


# -- the node's bursts: CDR in and out (kernels.imu_burst_columns, brain_state_batch_cdr) --

any_float = st.floats(allow_nan=True, allow_infinity=True)
frame_ids = st.sampled_from(["", "a", "ab", "abc", "imu", "head", "mouthguard", "imu_link_0", "ü-frame"])


def _imu(stamp_ns, frame, vals):
    from brain_motion_node.io import cdr
    return cdr.encode_imu(stamp_ns, frame, vals[0:3], vals[3:6], vals[6:15], vals[15:24])


@needs_compiled
@settings(max_examples=300, deadline=None)
@given(frame=frame_ids, n=st.integers(1, 6), stamp=st.integers(-2**31 * 10**9, 2**31 * 10**9 - 10**7),
       vals=st.lists(any_float, min_size=24, max_size=24), now=st.integers(0, 2**62),
       lag0=st.integers(-2**62, 2**62))
def test_imu_burst_columns_decodes_as_cdr_does(frame, n, stamp, vals, now, lag0):
    """A well-formed burst: the compiled decoder takes every message (once the frame_id is
    known) and gives the bits decode_imu_fields gives each, with the Python build's lag floor."""
    from brain_motion_node.io import cdr
    datas = [_imu(stamp + 250_000 * i, frame, vals) for i in range(n)]
    ref = [cdr.decode_imu_fields(d) for d in datas]  # also puts the frame_id in the cache
    out = {}
    for build in ("compiled", "python"):
        f = kernels.imu_burst_columns if build == "compiled" else kernels.PURE["imu_burst_columns"]
        cols = [[], [], [], [], [], []]
        k, lag = f(datas, cdr.FRAME_IDS, cols, now, lag0)
        assert k == n, build
        out[build] = (bits(tuple(tuple(c) for c in cols)), lag)
    assert out["compiled"] == out["python"]
    assert out["compiled"][0] == bits(tuple(tuple(r[j] for r in ref) for j in range(6)))


covariance_rows = st.lists(any_float, min_size=9, max_size=9)


@needs_compiled
@settings(max_examples=200, deadline=None)
@given(pool=st.lists(covariance_rows, min_size=1, max_size=3),
       picks=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2)), min_size=1, max_size=12),
       split=st.integers(0, 12))
def test_imu_burst_columns_shares_only_bit_equal_covariances(pool, picks, split):
    """With a covariance cache kept over two calls (the node's bursts), every message's
    covariances are the bits of its own message; a tuple is shared only between messages
    whose 72 bytes are equal, and a changed covariance gets new values at once."""
    from brain_motion_node.io import cdr
    rows = [(pool[g % len(pool)], pool[a % len(pool)]) for g, a in picks]
    datas = [_imu(10**18 + 250_000 * i, "head", [0.1, 0.2, 0.3, 1.0, 2.0, 3.0] + g[:] + a[:])
             for i, (g, a) in enumerate(rows)]
    ref = [cdr.decode_imu_fields(d) for d in datas]
    cache = [None, None, None, None]
    cols = [[], [], [], [], [], []]
    cut = min(split, len(datas))
    k1, _ = kernels.imu_burst_columns(datas[:cut], cdr.FRAME_IDS, cols, 10**18, 1 << 62, cache)
    k2, _ = kernels.imu_burst_columns(datas[cut:], cdr.FRAME_IDS, cols, 10**18, 1 << 62, cache)
    assert k1 + k2 == len(datas)
    assert bits(tuple(tuple(c) for c in cols)) == bits(tuple(tuple(r[j] for r in ref) for j in range(6)))
    for j in (4, 5):  # the gyro and the acceleration covariances
        raw = [d[-(296 - 128 if j == 4 else 296 - 224):][:72] for d in datas]
        for i in range(1, len(datas)):
            if cols[j][i] is cols[j][i - 1]:
                assert raw[i] == raw[i - 1]
            elif raw[i] == raw[i - 1]:
                pytest.fail(f"message {i}: an equal covariance was not shared (column {j})")


@needs_compiled
@pytest.mark.parametrize("damage", ["truncated", "short", "big_endian", "zero_length_frame",
                                    "frame_longer_than_message", "not_bytes", "unknown_frame"])
def test_imu_burst_columns_stops_where_a_message_is_not_the_common_case(damage):
    """A damaged message in a burst: the compiled decoder stops before it, never later than
    the Python build (which stops where decode_imu_fields raises), and what it decoded
    before it is the same."""
    from brain_motion_node.io import cdr
    good = [_imu(10**18 + i, "head", [0.5] * 24) for i in range(4)]
    cdr.decode_imu_fields(good[0])
    bad = bytearray(good[2])
    if damage == "truncated":
        bad = bad[:-8]
    elif damage == "short":
        bad = bad[:10]
    elif damage == "big_endian":
        bad[1] = 0
    elif damage == "zero_length_frame":
        bad[12:16] = (0).to_bytes(4, "little")
    elif damage == "frame_longer_than_message":
        bad[12:16] = (10**6).to_bytes(4, "little")
    elif damage == "unknown_frame":
        bad = bytearray(_imu(10**18 + 2, "never-seen-%d" % id(bad), [0.5] * 24))
    datas = good[:2] + [bytearray(bad) if damage == "not_bytes" else bytes(bad)] + good[3:]
    if damage == "not_bytes":
        datas[2] = bytearray(good[2])
    cols_c, cols_p = [[] for _ in range(6)], [[] for _ in range(6)]
    k_c, _ = kernels.imu_burst_columns(datas, cdr.FRAME_IDS, cols_c, 10**18, 1 << 62)
    k_p, _ = kernels.PURE["imu_burst_columns"](datas, cdr.FRAME_IDS, cols_p, 10**18, 1 << 62)
    assert k_c == 2
    assert k_p >= k_c
    assert bits(tuple(tuple(c) for c in cols_c)) == bits(tuple(tuple(c[:k_c]) for c in cols_p))


state_floats = st.floats(allow_nan=True, allow_infinity=True)


@needs_compiled
@settings(max_examples=300, deadline=None)
@given(frame=frame_ids, model=st.sampled_from(["", "m", "laksari2015-1dof-nonlinear/subject1", "ü"]),
       stamps=st.lists(st.integers(-2**31 * 10**9, 2**31 * 10**9 - 1), min_size=0, max_size=6),
       body=st.lists(state_floats, min_size=13, max_size=13), iid=st.integers(0, 2**32 - 1))
def test_brain_state_batch_cdr_gives_the_bytes_of_cdr(frame, model, stamps, body, iid):
    from brain_motion_node.io import cdr
    states = [(s, *body[:7], iid, *body[7:]) for s in stamps]
    head = stamps[-1] if stamps else 0
    mine = kernels.brain_state_batch_cdr(head, frame, states, model)
    assert mine is not None
    assert mine == cdr.encode_brain_state_batch(head, frame, states, model)


@needs_compiled
def test_brain_state_batch_cdr_leaves_other_states_to_cdr():
    """States the compiled writer does not take go to cdr: the same bytes where cdr takes
    them (a float stamp, a numpy impact_id, a list), the same error where it does not (a
    float impact_id, a short tuple, an impact_id out of uint32, seconds out of int32)."""
    import struct
    from brain_motion_node.io import cdr
    st0 = (10**18,) + (0.0,) * 7 + (1,) + (0.0,) * 6
    taken = [[st0], [st0, st0[:8] + (np.uint32(1),) + st0[9:]], [st0, list(st0)]]
    for states in taken:
        assert kernels.brain_state_batch_cdr(10**18, "f", states, "m") == \
            cdr.encode_brain_state_batch(10**18, "f", states, "m")
    assert kernels.brain_state_batch_cdr(1e18, "f", [st0], "m") == \
        cdr.encode_brain_state_batch(1e18, "f", [st0], "m")
    for bad in (st0[:8] + (1.0,) + st0[9:], st0[:14], st0[:8] + (-1,) + st0[9:],
                st0[:8] + (2**32,) + st0[9:], (2**31 * 10**9,) + st0[1:]):
        with pytest.raises(struct.error):
            cdr.encode_brain_state_batch(10**18, "f", [st0, bad], "m")
        with pytest.raises(struct.error):
            kernels.brain_state_batch_cdr(10**18, "f", [st0, bad], "m")
