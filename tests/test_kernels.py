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
@pytest.mark.parametrize("rate_hz", [1000.0, 4000.0, 20000.0])
def test_online_hic_builds_agree_bit_for_bit(monkeypatch, rate_hz):
    # OnlineHic15 with the compiled window scan against its numpy pass (the Python build)
    rng = np.random.default_rng(int(rate_hz))
    n = int(0.05 * rate_hz)
    t = 10.0 + np.arange(n) / rate_hz + rng.uniform(-1e-7, 1e-7, n)
    a = 9.80665 * 80.0 * np.exp(-((t - t[n // 2]) / 0.004) ** 2) + rng.normal(0.0, 5.0, n)
    a[: n // 5] = -3.0  # negative stretches (dS < 0) too

    def run(compiled):
        monkeypatch.setattr(risk.hic_criterion, "_KERNELS_COMPILED", compiled)
        h = risk.OnlineHic15()
        out = [bits(h.update(float(ti), float(ai))) for ti, ai in zip(t, a)]
        return out, bits(h.window_s)

    ref = run(True)
    assert run(False) == ref
    assert ref[0][-1] != bits(0.0)
    assert math.isclose(float.fromhex(ref[0][-1]), risk.hic(t, a), rel_tol=1e-12)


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
