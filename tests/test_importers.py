"""Importers -> contract bags: values against the source files (units, axes, stamps), the CLI's
one-line errors, and the measured sets (skipped without ../shared/data/measured)."""

import argparse
import csv
import glob
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio
from mcap.reader import make_reader

from brain_motion_node.io import bags, cdr
from brain_motion_node.importers import cli
from brain_motion_node.importers.csv_layout import read_plain_csv
from brain_motion_node.importers.kinematics_mat import read_kinematics_mat
from brain_motion_node.importers.mouthguard import read_mouthguard_pairs
from brain_motion_node.importers.to_bag import (METADATA_NAME, ImporterError, ImuSeries,
                                                stamps_ns, write_series_bag)

REPO = Path(__file__).resolve().parents[1]
G0 = 9.80665
D2R = math.pi / 180.0
DTS_SAMPLE = os.path.join("dts_headform", "2024-05-23-c-fh1_UNFILTERED.csv")


# -- helpers ---------------------------------------------------------------------------
def read_bag(path):
    """{topic: [ImuSample]} in file order, plus the raw messages."""
    out, raw = {}, []
    for m in bags.read_messages(path):
        raw.append(m)
        out.setdefault(m.topic, []).append(cdr.decode_imu(m.data))
    return out, raw


def bag_metadata(path):
    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def orientation_covariance0(data: bytes) -> float:
    """covariance[0] of the Imu orientation, read from the CDR bytes."""
    (n,) = struct.unpack_from("<I", data, 12)
    off = 4 + (12 + n + 7) // 8 * 8
    return struct.unpack_from("<d", data, off + 4 * 8)[0]


def run_cli(argv, capsys):
    """Run ``brain-motion import ...`` through add_subcommand on a fresh parser."""
    ap = argparse.ArgumentParser(prog="brain-motion")
    sub = ap.add_subparsers(dest="cmd", required=True)
    cli.add_subcommand(sub)
    a = ap.parse_args(["import"] + [str(x) for x in argv])
    rc = a.func(a)
    cap = capsys.readouterr()
    return rc, cap.out, [ln for ln in cap.err.splitlines() if ln.strip()]


def arrays(samples, attr):
    return np.array([getattr(s, attr) for s in samples])


# -- common writer -----------------------------------------------------------------------
def test_stamps_rule_exact_ns():
    assert stamps_ns([-0.04005, -0.04, 0.0, 1e-9], 1.0) == [959_950_000, 960_000_000,
                                                            1_000_000_000, 1_000_000_001]
    assert stamps_ns([0.0, 0.5], 0.0) == [0, 500_000_000]


def test_writer_topics_frames_covariances_and_metadata(tmp_path):
    t = np.array([0.0, 0.001, 0.002])
    w = np.array([[1.0, 2.0, 3.0]] * 3)
    a = np.array([[0.1, 0.2, 9.8]] * 3)
    s = ImuSeries("x", t, w, a, "mouthguard", reference_gyro_rad_s=-w, reference_accel_m_s2=-a,
                  metadata={"format": "test"})
    p = write_series_bag(tmp_path / "x.mcap", s, 2.0)
    got, raw = read_bag(p)
    imu, ref = got[bags.IMU_TOPIC], got[bags.REFERENCE_TOPIC]
    assert [x.stamp_ns for x in imu] == [2_000_000_000, 2_001_000_000, 2_002_000_000]
    assert [x.stamp_ns for x in ref] == [x.stamp_ns for x in imu]
    assert all(m.log_time_ns == cdr.decode_imu(m.data).stamp_ns for m in raw)
    assert {x.frame_id for x in imu} == {"mouthguard"} and {x.frame_id for x in ref} == {"head"}
    np.testing.assert_array_equal(arrays(ref, "angular_velocity"), -w)
    assert all(orientation_covariance0(m.data) == -1.0 for m in raw)
    assert all(x.angular_velocity_covariance == (0.0,) * 9 for x in imu)
    assert all(x.linear_acceleration_covariance == (0.0,) * 9 for x in imu)
    meta = bag_metadata(p)[METADATA_NAME]
    assert meta["format"] == "test" and meta["time_offset_s"] == "2.0" and meta["samples"] == "3"
    # the imported bag opens in an independent reader (rosbags)
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(p)]) as r:
        msgs = [r.deserialize(d, c.msgtype) for c, _t, d in r.messages()]
    assert msgs[0].angular_velocity.y == 2.0 and msgs[1].header.frame_id == "head"


def test_writer_refuses_negative_stamp_and_bad_series(tmp_path):
    s = ImuSeries("x", np.array([-2.0, -1.9]), np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ImporterError, match="negative stamp"):
        write_series_bag(tmp_path / "x.mcap", s, 1.0)
    s = ImuSeries("x", np.array([0.0, 0.0]), np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ImporterError, match="strictly increasing"):
        write_series_bag(tmp_path / "x.mcap", s)
    assert not (tmp_path / "x.mcap").exists()


# -- DTS -----------------------------------------------------------------------------------
DTS_HEADER = """\ufeffHeaders,,,,,,,
Test ID,T1,T1,T1,T1,T1,T1,
Sample Rate (Hz),20000,20000,20000,20000,20000,20000,
ISO Channel Code,D0HEADCG0000ACXA,D0HEADCG0000AVZC,D0HEADCG0000AVYC,D0HEADCG0000AVXC,D0HEADCG0000ACZA,D0HEADCG0000ACYA,
Engineering Unit,g ,deg/sec ,deg/sec ,rad/sec ,m/s^2 ,g ,
Data Starts Here,,,,,,,
Time,c0,c1,c2,c3,c4,c5,
"""


def _dts_text(rows=None):
    rows = rows or ["-0.000050,1.0,90.0,-180.0,2.0,9.80665,-0.5",
                    "0.000000,0.0,0.0,0.0,0.0,0.0,0.0",
                    "0.000050,1.5,0.0,0.0,0.0,0.0,0.0"]
    return DTS_HEADER + "\n".join(rows) + "\n"


def test_dts_synthetic_units_axes_stamps(tmp_path, capsys):
    src = tmp_path / "ok.csv"
    src.write_text(_dts_text(), encoding="utf-8")
    rc, out, err = run_cli(["dts", src, "-o", tmp_path / "one.mcap"], capsys)
    assert rc == 0 and err == [] and "one.mcap" in out
    got, _ = read_bag(tmp_path / "one.mcap")
    imu = got[bags.IMU_TOPIC]
    # stamps: source t + 1 s; t = 0 lands at exactly 1 s
    assert [s.stamp_ns for s in imu] == [999_950_000, 1_000_000_000, 1_000_050_000]
    # row 0: ACX 1 g, AVZ 90 deg/s, AVY -180 deg/s, AVX 2 rad/s, ACZ 9.80665 m/s^2, ACY -0.5 g;
    # J211 -> REP-103 negates y and z
    np.testing.assert_allclose(imu[0].angular_velocity, [2.0, math.pi, -math.pi / 2], rtol=1e-12)
    np.testing.assert_allclose(imu[0].linear_acceleration, [G0, 0.5 * G0, -G0], rtol=1e-12)
    assert imu[0].frame_id == "head"
    assert "gravity" in bag_metadata(tmp_path / "one.mcap")[METADATA_NAME]


def test_dts_measured_values_against_the_csv(tmp_path, measured_dir, capsys):
    src = os.path.join(measured_dir, DTS_SAMPLE)
    rc, _out, err = run_cli(["dts", src, "-o", tmp_path], capsys)
    assert rc == 0 and err == []
    bag = tmp_path / "2024-05-23-c-fh1_UNFILTERED.mcap"
    got, raw = read_bag(bag)
    imu = got[bags.IMU_TOPIC]
    # independent parse of the CSV: channel order from the ISO codes
    with open(src, encoding="utf-8-sig", newline="") as fh:
        rows = list(csv.reader(fh))
    codes = next(r for r in rows if r and r[0] == "ISO Channel Code")[1:7]
    start = next(i for i, r in enumerate(rows) if r and r[0] == "Time") + 1
    data = np.array([[float(c) for c in r[:7]] for r in rows[start:] if r and r[0].strip()])
    assert len(imu) == data.shape[0] == 2802
    col = {c[12:15]: j + 1 for j, c in enumerate(codes)}
    sign = {"X": 1.0, "Y": -1.0, "Z": -1.0}
    w = arrays(imu, "angular_velocity")
    a = arrays(imu, "linear_acceleration")
    for k, ax in enumerate("XYZ"):
        np.testing.assert_allclose(w[:, k], data[:, col["AV" + ax]] * D2R * sign[ax], rtol=1e-12)
        np.testing.assert_allclose(a[:, k], data[:, col["AC" + ax]] * G0 * sign[ax], rtol=1e-12)
    stamps = np.array([s.stamp_ns for s in imu])
    assert set(np.diff(stamps).tolist()) == {50_000}  # 20 kHz exactly
    assert stamps[0] == round((data[0, 0] + 1.0) * 1e9)
    assert 1_000_000_000 in stamps.tolist()  # the trigger t = 0 at stamp 1 s
    assert all(m.log_time_ns == s.stamp_ns for m, s in zip(raw, imu))
    assert all(orientation_covariance0(m.data) == -1.0 for m in raw)


def test_dts_all_measured_files_import(tmp_path, measured_dir, capsys):
    files = sorted(glob.glob(os.path.join(measured_dir, "dts_headform", "*.csv")))
    rc, out, err = run_cli(["dts", *files, "-o", tmp_path / "all"], capsys)
    assert rc == 0 and err == []
    assert len(list((tmp_path / "all").glob("*.mcap"))) == len(files) == 24


@pytest.mark.parametrize("text, needle", [
    ("", "data starts here"),
    ("hello, world\n", "data starts here"),
    (_dts_text().replace("D0HEADCG0000AVYC", "D0HEADCG0000XXYC"), "missing channel"),
    (_dts_text().replace("0.000050,1.5", "0.000050,abc"), "non-numeric"),
], ids=["empty", "text", "missing_channel", "non_numeric"])
def test_dts_bad_files_one_line_each_good_ones_kept(tmp_path, capsys, text, needle):
    good = tmp_path / "good.csv"
    good.write_text(_dts_text(), encoding="utf-8")
    bad = tmp_path / "bad.csv"
    bad.write_text(text, encoding="utf-8")
    rc, _out, err = run_cli(["dts", bad, good, "-o", tmp_path / "o"], capsys)
    assert rc == 2
    assert len(err) == 1
    assert err[0].startswith(f"brain-motion import dts: error: {bad}: ")
    assert needle in err[0].lower()
    assert (tmp_path / "o" / "good.mcap").exists() and not (tmp_path / "o" / "bad.mcap").exists()


def test_output_rules(tmp_path, capsys):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text(_dts_text(), encoding="utf-8")
    b.write_text(_dts_text(), encoding="utf-8")
    rc, _o, err = run_cli(["dts", a, b, "-o", tmp_path / "x.mcap"], capsys)
    assert rc == 2 and len(err) == 1 and "single .mcap" in err[0]
    # an input named .mcap is never overwritten by its own output
    m = tmp_path / "in.mcap"
    m.write_text(_dts_text(), encoding="utf-8")
    before = m.read_bytes()
    rc, _o, err = run_cli(["dts", m, "-o", m], capsys)
    assert rc == 2 and "overwrite an input" in err[0] and m.read_bytes() == before
    rc, _o, err = run_cli(["dts", m, "-o", tmp_path], capsys)
    assert rc == 2 and "overwrite an input" in err[0] and m.read_bytes() == before


# -- mouthguard pairs -------------------------------------------------------------------------
def _mg_npz(path, n_imp=3, n=20, seed=0, **override):
    rng = np.random.default_rng(seed)
    d = {f"{p}_{k}_{a}": rng.normal(size=(n_imp, n)) for p in "XY" for k in ("lin", "vel") for a in "xyz"}
    d["impact_id"] = np.array([5, 17, 3][:n_imp], dtype=np.int32)
    d.update(override)
    d = {k: v for k, v in d.items() if v is not None}
    np.savez(path, **d)
    return d


def test_mouthguard_synthetic_axes_units_stamps(tmp_path, capsys):
    src = tmp_path / "pairs.npz"
    d = _mg_npz(src)
    rc, out, err = run_cli(["mouthguard-pairs", src, "-o", tmp_path / "o"], capsys)
    assert rc == 0 and err == []
    names = sorted(p.name for p in (tmp_path / "o").glob("*.mcap"))
    assert names == ["impact_0003.mcap", "impact_0005.mcap", "impact_0017.mcap"]
    got, raw = read_bag(tmp_path / "o" / "impact_0017.mcap")
    imu, ref = got[bags.IMU_TOPIC], got[bags.REFERENCE_TOPIC]
    i = 1  # impact_id 17 is row 1
    sign = np.array([1.0, -1.0, -1.0])
    for p, msgs, frame in (("X", imu, "mouthguard"), ("Y", ref, "head")):
        w = np.stack([d[f"{p}_vel_{a}"][i] for a in "xyz"], 1) * sign
        acc = np.stack([d[f"{p}_lin_{a}"][i] for a in "xyz"], 1) * sign * G0
        np.testing.assert_allclose(arrays(msgs, "angular_velocity"), w, rtol=1e-12)
        np.testing.assert_allclose(arrays(msgs, "linear_acceleration"), acc, rtol=1e-12)
        assert {m.frame_id for m in msgs} == {frame}
        assert [m.stamp_ns for m in msgs] == [1_000_000_000 + k * 1_000_000 for k in range(20)]
    assert bag_metadata(tmp_path / "o" / "impact_0017.mcap")[METADATA_NAME]["impact_id"] == "17"


def test_mouthguard_reference_as_imu(tmp_path):
    src = tmp_path / "pairs.npz"
    d = _mg_npz(src)
    s = read_mouthguard_pairs(src, reference_as_imu=True)[0]
    assert s.frame_id == "head" and s.reference_gyro_rad_s is None
    np.testing.assert_allclose(s.gyro_rad_s[:, 2], -d["Y_vel_z"][0], rtol=1e-12)


@pytest.mark.parametrize("override, needle", [
    ({"X_vel_y": None}, "missing array(s) x_vel_y"),
    ({"Y_lin_x": np.zeros((3, 19))}, "shape"),
    ({"X_lin_z": np.array([["a"] * 20] * 3)}, "not numeric"),
    ({"X_lin_z": np.array([[object()] * 20] * 3, dtype=object)}, "cannot load"),
    ({"impact_id": np.array([1, 1, 2])}, "duplicate"),
], ids=["missing_key", "shape", "text_array", "pickled_object", "duplicate_id"])
def test_mouthguard_bad_files(tmp_path, capsys, override, needle):
    src = tmp_path / "bad.npz"
    _mg_npz(src, **override)
    rc, _o, err = run_cli(["mouthguard-pairs", src, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"brain-motion import mouthguard-pairs: error: {src}: ")
    assert needle in err[0].lower()


@pytest.mark.parametrize("content, needle", [(b"", "empty"), (b"t,x\n1,2\n", "zip")],
                         ids=["empty", "text"])
def test_mouthguard_not_an_npz(tmp_path, capsys, content, needle):
    src = tmp_path / "x.npz"
    src.write_bytes(content)
    rc, _o, err = run_cli(["mouthguard-pairs", src, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 1 and needle in err[0]


def test_mouthguard_measured_values(tmp_path, measured_dir):
    src = os.path.join(measured_dir, "mouthguard_pairs.npz")
    d = np.load(src, allow_pickle=False)
    series = read_mouthguard_pairs(src)
    assert len(series) == d["impact_id"].shape[0] == 100
    k = 7
    s = series[k]
    assert s.name == f"impact_{int(d['impact_id'][k]):04d}"
    p = write_series_bag(tmp_path / "m.mcap", s)
    got, _ = read_bag(p)
    imu, ref = got[bags.IMU_TOPIC], got[bags.REFERENCE_TOPIC]
    assert len(imu) == len(ref) == 195
    np.testing.assert_allclose(arrays(imu, "angular_velocity")[:, 1], -d["X_vel_y"][k], rtol=1e-12)
    np.testing.assert_allclose(arrays(imu, "linear_acceleration")[:, 2], -G0 * d["X_lin_z"][k], rtol=1e-12)
    np.testing.assert_allclose(arrays(ref, "angular_velocity")[:, 0], d["Y_vel_x"][k], rtol=1e-12)
    np.testing.assert_allclose(arrays(ref, "linear_acceleration")[:, 1], -G0 * d["Y_lin_y"][k], rtol=1e-12)
    assert np.diff([m.stamp_ns for m in imu]).tolist() == [1_000_000] * 194


# -- kinematics mat --------------------------------------------------------------------------
def _mat(path, impacts):
    arr = np.zeros((1, len(impacts)), dtype=[(k, object) for k in impacts[0]])
    for i, imp in enumerate(impacts):
        for k, v in imp.items():
            arr[0, i][k] = v
    sio.savemat(path, {"impact": arr})


def _analytic_impact(n=50, rate=10000.0, amp=10.0):
    t = (np.arange(n) / rate)[:, None]
    w = np.hstack([amp * np.sin(200 * t), 2 * amp * np.sin(300 * t), -amp * np.sin(100 * t)])
    alpha = np.hstack([amp * 200 * np.cos(200 * t), 2 * amp * 300 * np.cos(300 * t),
                       -amp * 100 * np.cos(100 * t)])
    return {"t": t, "ang_vel": w, "ang_acc": alpha, "lin_acc_CG": np.hstack([t, -t, 2 * t]) * 100}


def test_kinematics_mat_synthetic(tmp_path, capsys):
    src = tmp_path / "k.mat"
    imps = [_analytic_impact(), _analytic_impact(40, amp=3.0)]
    _mat(src, imps)
    rc, out, err = run_cli(["kinematics-mat", src, "-o", tmp_path / "o"], capsys)
    assert rc == 0 and err == []
    got, _ = read_bag(tmp_path / "o" / "k_impact2.mcap")
    imu, ref = got[bags.IMU_TOPIC], got[bags.REFERENCE_TOPIC]
    sign = np.array([1.0, -1.0, -1.0])  # default: the file is SAE J211
    np.testing.assert_allclose(arrays(imu, "angular_velocity"), imps[1]["ang_vel"] * sign, rtol=1e-12)
    np.testing.assert_allclose(arrays(imu, "linear_acceleration"), imps[1]["lin_acc_CG"] * sign * G0,
                               rtol=1e-12)
    assert [m.stamp_ns for m in imu] == [1_000_000_000 + 100_000 * k for k in range(40)]
    assert {m.frame_id for m in imu} == {m.frame_id for m in ref} == {"head"}
    # --axes rep103 keeps the signs; --no-reference drops the reference topic
    s = read_kinematics_mat(src, axes="rep103", reference=False)[0]
    np.testing.assert_allclose(s.gyro_rad_s, imps[0]["ang_vel"], rtol=1e-12)
    assert s.reference_gyro_rad_s is None


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.pop("lin_acc_CG"), "no field 'lin_acc_cg'"),
    (lambda d: d.update(ang_vel=np.zeros((49, 3))), "shape"),
    (lambda d: d.update(t=d["t"][::-1].copy()), "strictly increasing"),
], ids=["missing_field", "shape", "time_order"])
def test_kinematics_mat_bad_struct(tmp_path, capsys, mutate, needle):
    imp = _analytic_impact()
    mutate(imp)
    src = tmp_path / "bad.mat"
    _mat(src, [imp])
    rc, _o, err = run_cli(["kinematics-mat", src, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"brain-motion import kinematics-mat: error: {src}: ")
    assert needle in err[0].lower()


@pytest.mark.parametrize("content, needle", [(None, "no struct 'impact'"), (b"", "not a matlab"),
                                             (b"hello\n" * 30, "not a matlab")],
                         ids=["no_struct", "empty", "text"])
def test_kinematics_mat_not_readable(tmp_path, capsys, content, needle):
    src = tmp_path / "x.mat"
    if content is None:
        sio.savemat(src, {"other": np.zeros(3)})
    else:
        src.write_bytes(content)
    rc, _o, err = run_cli(["kinematics-mat", src, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 1 and needle in err[0].lower()


def test_kinematics_mat_measured(tmp_path, measured_dir):
    src = os.path.join(measured_dir, "zhan_example_kinematics.mat")
    m = sio.loadmat(src)["impact"]
    series = read_kinematics_mat(src, prefix="measured_zhan")
    assert [s.name for s in series] == ["measured_zhan_impact1", "measured_zhan_impact2"]
    sign = np.array([1.0, -1.0, -1.0])
    for i, s in enumerate(series):
        rec = m[0, i]
        p = write_series_bag(tmp_path / f"{s.name}.mcap", s)
        got, _ = read_bag(p)
        imu = got[bags.IMU_TOPIC]
        w = arrays(imu, "angular_velocity")
        np.testing.assert_allclose(w, rec["ang_vel"] * sign, rtol=1e-12)
        np.testing.assert_allclose(arrays(imu, "linear_acceleration"), rec["lin_acc_CG"] * sign * G0,
                                   rtol=1e-12)
        st = np.array([x.stamp_ns for x in imu])
        assert st[0] == 1_000_000_000 and set(np.diff(st).tolist()) <= {99_999, 100_000, 100_001}
        # the source's ang_acc is the derivative of its ang_vel (same axes, same units)
        t = rec["t"][:, 0]
        dw = np.gradient(rec["ang_vel"], t, axis=0)
        assert np.linalg.norm(dw - rec["ang_acc"]) / np.linalg.norm(rec["ang_acc"]) < 0.02


def test_bundled_zhan_bags_readable_and_licensed():
    lic = (REPO / "bags" / "LICENSE-zhan-example.txt").read_text()
    assert "Apache License" in lic and "Version 2.0" in lic
    assert "xzhan96-stf/Deep-learning-head-model" in lic and "X/Example_kinematics.mat" in lic
    for k, n in ((1, 3000), (2, 3001)):
        p = REPO / "bags" / f"measured_zhan_impact{k}.mcap"
        got, _ = read_bag(p)
        assert len(got[bags.IMU_TOPIC]) == len(got[bags.REFERENCE_TOPIC]) == n
        assert {s.frame_id for s in got[bags.IMU_TOPIC]} == {"head"}
        assert "assumed SAE J211" in bag_metadata(p)[METADATA_NAME]["axes"]


def test_bundled_zhan_bags_match_a_fresh_import(tmp_path, measured_dir):
    src = os.path.join(measured_dir, "zhan_example_kinematics.mat")
    for s in read_kinematics_mat(src, prefix="measured_zhan"):
        fresh, _ = read_bag(write_series_bag(tmp_path / f"{s.name}.mcap", s))
        bundled, _ = read_bag(REPO / "bags" / f"{s.name}.mcap")
        for topic in (bags.IMU_TOPIC, bags.REFERENCE_TOPIC):
            assert [(x.stamp_ns, x.angular_velocity, x.linear_acceleration) for x in fresh[topic]] == \
                   [(x.stamp_ns, x.angular_velocity, x.linear_acceleration) for x in bundled[topic]]


# -- plain CSV ---------------------------------------------------------------------------------
def test_plain_csv_si_default_and_units(tmp_path, capsys):
    src = tmp_path / "si.csv"
    src.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n"
                   "0.0,0.1,0.2,0.3,1.0,2.0,9.8\n0.001,0.0,0.0,0.0,0.0,0.0,0.0\n")
    rc, _o, err = run_cli(["csv", src, "-o", tmp_path / "si.mcap"], capsys)
    assert rc == 0 and err == []
    imu = read_bag(tmp_path / "si.mcap")[0][bags.IMU_TOPIC]
    assert imu[0].angular_velocity == (0.1, 0.2, 0.3) and imu[0].linear_acceleration == (1.0, 2.0, 9.8)
    assert imu[0].frame_id == "head" and [s.stamp_ns for s in imu] == [1_000_000_000, 1_001_000_000]
    # units in brackets, columns in another order, SAE J211 axes, frame_id and gravity comments
    src = tmp_path / "units.csv"
    src.write_text("# recorded by hand\n# frame: sae_j211\n# frame_id: headband\n# gravity: included\n"
                   "acc_z[g],t[ms],gyro_x[deg/s],gyro_y[deg/s],gyro_z[rad/s],acc_x[m/s^2],acc_y[g]\n"
                   "-1.0,0,180,90,1.5,3.0,0.5\n-1.0,2,0,0,0,0,0\n")
    s = read_plain_csv(src)
    np.testing.assert_allclose(s.t_s, [0.0, 0.002])
    np.testing.assert_allclose(s.gyro_rad_s[0], [math.pi, -math.pi / 2, -1.5], rtol=1e-12)
    np.testing.assert_allclose(s.accel_m_s2[0], [3.0, -0.5 * G0, G0], rtol=1e-12)
    assert s.frame_id == "headband" and "included" in s.metadata["gravity"]


def test_plain_csv_reference_columns(tmp_path):
    src = tmp_path / "ref.csv"
    src.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,ref_gyro_x,ref_gyro_y,ref_gyro_z,"
                   "ref_acc_x,ref_acc_y,ref_acc_z\n" + "\n".join(
                       f"{k * 0.01},{k},0,0,0,0,0,{-k},0,0,0,0,1" for k in range(3)) + "\n")
    got = read_bag(write_series_bag(tmp_path / "r.mcap", read_plain_csv(src)))[0]
    assert [x.angular_velocity[0] for x in got[bags.REFERENCE_TOPIC]] == [0.0, -1.0, -2.0]
    assert {x.frame_id for x in got[bags.REFERENCE_TOPIC]} == {"head"}


GOOD_HEADER = "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n"


@pytest.mark.parametrize("text, needle", [
    ("", "empty file"),
    ("this is not a table\n", "unknown column"),
    ("t,gyro_x,gyro_y,acc_x,acc_y,acc_z\n0,0,0,0,0,0\n1,0,0,0,0,0\n", "missing column(s) gyro_z"),
    (GOOD_HEADER.replace("acc_z", "acc_z,speed") + "0,0,0,0,0,0,0,0\n1,0,0,0,0,0,0,0\n", "unknown column 'speed'"),
    (GOOD_HEADER.replace("gyro_x", "gyro_x[rpm]") + "0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n", "unknown unit"),
    (GOOD_HEADER + "0,0,0,0,0,0,0\n1,0,x,0,0,0,0\n", "non-numeric"),
    (GOOD_HEADER + "0,0,0,0,0,0,0\n1,0,0\n", "fields"),
    (GOOD_HEADER + "0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n", "strictly increasing"),
    (GOOD_HEADER + "0,0,0,0,0,0,0\n", "need at least 2"),
    ("# frame: ned\n" + GOOD_HEADER + "0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n", "rep103 or sae_j211"),
    (GOOD_HEADER.replace("acc_z", "acc_z,t") + "0,0,0,0,0,0,0,0\n1,0,0,0,0,0,0,1\n", "twice"),
    (GOOD_HEADER + "0,0,0,0,0,0,0\n1,0,nan,0,0,0,0\n", "non-finite"),
], ids=["empty", "text", "missing_column", "unknown_column", "unknown_unit", "non_numeric",
        "short_row", "time_order", "one_row", "bad_frame", "duplicate", "nan"])
def test_plain_csv_bad_files(tmp_path, capsys, text, needle):
    src = tmp_path / "bad.csv"
    src.write_text(text)
    rc, _o, err = run_cli(["csv", src, "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(f"brain-motion import csv: error: {src}: ")
    assert needle in err[0]
    assert not (tmp_path / "o" / "bad.mcap").exists()


def test_plain_csv_binary_and_missing(tmp_path, capsys):
    b = tmp_path / "bin.csv"
    b.write_bytes(b"\xff\xfe\x00\x01" * 10)
    rc, _o, err = run_cli(["csv", b, tmp_path / "nope.csv", "-o", tmp_path / "o"], capsys)
    assert rc == 2 and len(err) == 2
    assert "not a text file" in err[0] and "no such file" in err[1]


def test_standalone_entry_point_errors_without_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("nothing\n")
    r = subprocess.run([sys.executable, "-m", "brain_motion_node.importers.cli", "csv", str(bad),
                        "-o", str(tmp_path / "o")], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"brain-motion import csv: error: {bad}: line 1: unknown column 'nothing' "
        "(expected t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z)"]


# -- the measured report -------------------------------------------------------------------------
def test_report_measured_small_run(tmp_path, measured_dir):
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import report_measured
    finally:
        sys.path.pop(0)
    report = report_measured.run(measured_dir, str(tmp_path / "rep"), limit=2, log=lambda s: None)
    text = report.read_text()
    assert "Mouthguard vs its reference sensor" in text and "impacts paired: 2" in text
    for name in report_measured.DOC_FIGURES:
        png = tmp_path / "rep" / "figures" / name
        assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for s in report_measured.SETS:
        assert (tmp_path / "rep" / "eval" / s / "summary.json").exists()
    # nothing of the unlicensed sets lands in the repo
    assert not list((REPO / "bags").glob("impact_*.mcap")) and not list((REPO / "bags").glob("*UNFILTERED*"))
