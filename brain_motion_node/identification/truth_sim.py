"""Contract bags whose truth holds an effect the analyser is not told (tests of ``diagnose``).

Skull kinematics: the measured reference-sensor channels of the mouthguard pairs
(``mouthguard_pairs.npz`` ``Y_*``, 1 kHz, SAE J211 -> head frame: y and z flip, g ->
m/s^2), read at run time from the measured-data folder (never copied into the repo);
without it, seeded haversine pulses (:func:`synthetic_kinematics`). The reference channels
are taken as the true skull motion at the CG (angular acceleration by central
differences), gravity is added to the specific force (head upright, pitched by the
integrated sagittal rotation).

Brain cases (``/head/imu`` + ``/head/brain_rotation_measured``): theta_b from the
nonlinear constrained model (``subject1``) started at its pre-impact equilibrium, RK4
with 4 substeps per sample, plus the case's effect; measurement noise white,
``BRAIN_NOISE_RAD`` (tagged MRI and x-ray target tracking: about 1e-3 rad).

Sensing cases (``/head/imu`` + ``/head/kinematics_reference``): the reference is the
true CG kinematics; the IMU reads them through the case's effect, plus mouthguard-class
white noise (``GYRO_NOISE_RAD_S``, ``ACCEL_NOISE_M_S2``).

Every case is one bag, its impacts separated by 1 s stamp gaps; ``cases.json`` beside
the bags records each case's effect and true parameters (for the tests; ``diagnose``
never reads it).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..io import cdr
from ..io.bags import (BRAIN_MEASURED_TOPIC, IMU_TOPIC, IMU_TYPE, REFERENCE_TOPIC,
                       VECTOR3_STAMPED_TYPE, BagWriter)
from ..model import load_params
from ..model.dynamics import theta_b_ddot
from .brain_layer import shift
from .lti import filter_section

__all__ = ["BRAIN_CASES", "SENSING_CASES", "load_skull_kinematics", "synthetic_kinematics",
           "brain_truth", "write_case", "write_cases", "G0"]

G0 = 9.80665
BRAIN_NOISE_RAD = 1.0e-3
GYRO_NOISE_RAD_S = 0.07
ACCEL_NOISE_M_S2 = 0.6
TRUTH_PARAMS = "subject1"

#: case -> (expected effect or None, truth parameters). "outside" is not a candidate.
BRAIN_CASES = {
    "null": (None, {}),
    "stiffness_cubic": ("stiffness_cubic", {"k3": 500.0}),
    "damping_quadratic": ("damping_quadratic", {"c2": 0.008}),
    "second_mode": ("second_mode", {"g2": -0.6, "f2_hz": 32.0, "zeta2": 0.12}),
    "input_delay": ("input_delay", {"tau_s": 0.006}),
    "gravity_preload": ("gravity_preload", {"theta0_rad": 0.006}),
    # outside the candidate list: a Maxwell (spring-dashpot in series) viscoelastic branch
    "outside": ("outside:maxwell_viscoelastic", {"k_v": 40.0, "tau_v_s": 0.012}),
    # outside, mimic-prone: a tether that engages beyond a knee angle (stiffness_cubic resembles it)
    "outside_piecewise": ("outside:stiffness_piecewise", {"k_p": 60.0, "theta_knee_rad": 0.12}),
    # outside: dry (Coulomb) friction, smoothed over 0.5 rad/s
    "outside_coulomb": ("outside:damping_coulomb", {"M_f_Nm": 0.6, "omega_eps_rad_s": 0.5}),
    # outside, mimic-prone: the brain feels the skull's rotational acceleration low-passed
    # (2nd-order Butterworth; input_delay resembles it)
    "outside_lowpass_input": ("outside:accel_lowpass", {"fc_hz": 30.0}),
    # outside the list AND the discovery library: the interface softens for good (damage) once
    # abs(theta_b) first exceeds a strain threshold (history-dependent stiffness)
    "outside_softening": ("outside:damage_softening", {"softening": 0.4, "theta_damage_rad": 0.15}),
}
SENSING_CASES = {
    "null": (None, {}),
    "sensor_lever_arm": ("sensor_lever_arm", {"r_m": [0.06, 0.015, -0.05]}),
    "sensor_mount_dynamics": ("sensor_mount_dynamics", {"fm_hz": 70.0, "zeta_m": 0.25}),
    "input_delay": ("input_delay", {"tau_s": 0.004}),
    # gravity in the IMU frame at a per-impact head posture (pitch, roll up to 30 deg) + gyro bias
    "gravity_preload": ("gravity_preload", {"b_w": [0.25, -0.15, 0.1], "max_tilt_rad": 0.52}),
    "sensor_misalignment": ("sensor_misalignment", {"phi_rad": [0.06, -0.12, 0.09]}),
    "sensor_gain": ("sensor_gain", {"gain_w": 0.15, "gain_f": 0.25}),
    # the reference is low-passed zero-phase (its channels filtered harder than the IMU's)
    "sensor_bandwidth_zero_phase": ("sensor_bandwidth_zero_phase", {"fcw0_hz": 60.0, "fcf0_hz": 45.0}),
    # outside: gyro g-sensitivity (linear acceleration leaks into the rate channels)
    "outside": ("outside:gyro_g_sensitivity", {"G_rad_s_per_m_s2": [[4e-3, 1e-3, 0.0],
                                                                     [1e-3, 4e-3, 1e-3],
                                                                     [0.0, 1e-3, 4e-3]]}),
}


def load_skull_kinematics(measured_dir=None, n_impacts: int = 36, stride: int = 2):
    """Measured skull kinematics: list of dicts ``t, omega (N,3), alpha (N,3), acc (N,3)``
    (head frame, SI, gravity-free acceleration), or None if the data are absent.

    Uses impacts 0, 2, 4, ... of ``mouthguard_pairs.npz`` (a fixed, evenly spread subset;
    ``stride=1``: 0, 1, 2, ... e.g. all 100 for a benchmark).
    """
    if measured_dir is None:
        measured_dir = os.environ.get("BRAIN_MOTION_MEASURED") or str(
            Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "measured")
    path = Path(measured_dir) / "mouthguard_pairs.npz"
    if not path.is_file():
        return None
    d = np.load(path, allow_pickle=False)
    flip = np.array([1.0, -1.0, -1.0])  # SAE J211 (x fwd, y right, z down) -> head frame
    out = []
    idx = list(range(0, d["Y_vel_x"].shape[0], stride))[:n_impacts]
    dt = 1e-3
    for i in idx:
        w = np.stack([d["Y_vel_x"][i], d["Y_vel_y"][i], d["Y_vel_z"][i]], axis=1) * flip
        a = np.stack([d["Y_lin_x"][i], d["Y_lin_y"][i], d["Y_lin_z"][i]], axis=1) * flip * G0
        out.append({"t": np.arange(w.shape[0]) * dt, "omega": w, "alpha": np.gradient(w, dt, axis=0),
                    "acc": a, "source": f"mouthguard_pairs Y impact_id {int(d['impact_id'][i])}"})
    return out


def synthetic_kinematics(n_impacts: int = 36, seed: int = 7, rate_hz: float = 1000.0):
    """Seeded haversine pulses (fallback when the measured data are absent)."""
    rng = np.random.default_rng(seed)
    out = []
    n = int(0.2 * rate_hz)
    t = np.arange(n) / rate_hz
    for _ in range(n_impacts):
        T = rng.uniform(0.008, 0.02)
        peak = rng.uniform(800.0, 3000.0) * rng.choice([-1.0, 1.0])
        t0 = 0.05
        x = (t - t0) / T
        pulse = np.where((x >= 0) & (x <= 1), np.sin(np.pi * x) ** 2, 0.0)
        x2 = (t - t0 - T) / (2 * T)
        reb = np.where((x2 >= 0) & (x2 <= 1), np.sin(np.pi * x2) ** 2, 0.0)
        alpha = np.zeros((n, 3))
        alpha[:, 1] = peak * (pulse - 0.5 * reb)
        alpha[:, 0] = rng.uniform(-0.2, 0.2) * alpha[:, 1]
        alpha[:, 2] = rng.uniform(-0.2, 0.2) * alpha[:, 1]
        omega = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (alpha[1:] + alpha[:-1]) / rate_hz, axis=0)])
        acc = np.zeros((n, 3))
        d = rng.normal(size=3)
        acc += np.outer(rng.uniform(10, 60) * G0 * pulse, d / np.linalg.norm(d))
        out.append({"t": t, "omega": omega, "alpha": alpha, "acc": acc, "source": "synthetic"})
    return out


def _specific_force(k):
    """Specific force at the CG, head frame: acceleration + gravity seen by the head."""
    dt = k["t"][1] - k["t"][0]
    pitch = np.concatenate([[0.0], np.cumsum(0.5 * (k["omega"][1:, 1] + k["omega"][:-1, 1]) * dt)])
    g_head = np.stack([G0 * np.sin(pitch), np.zeros_like(pitch), -G0 * np.cos(pitch)], axis=1)
    return k["acc"] - g_head


def brain_truth(k, effect: str | None, tp: dict, params=TRUTH_PARAMS, substeps: int = 4) -> np.ndarray:
    """True theta_b [rad] of one impact relative to its pre-impact equilibrium."""
    p = load_params(params)
    f = _specific_force(k)
    w, a = k["omega"][:, 1], k["alpha"][:, 1]
    fx, fz = f[:, 0], f[:, 2]
    dt = float(k["t"][1] - k["t"][0])
    k3 = tp.get("k3", 0.0) if effect == "stiffness_cubic" else 0.0
    c2 = tp.get("c2", 0.0) if effect == "damping_quadratic" else 0.0
    maxwell = effect == "outside:maxwell_viscoelastic"
    kv = tp.get("k_v", 0.0)
    tv = tp.get("tau_v_s", 1.0)
    kp = tp.get("k_p", 0.0) if effect == "outside:stiffness_piecewise" else 0.0
    knee = tp.get("theta_knee_rad", 0.0)
    mf = tp.get("M_f_Nm", 0.0) if effect == "outside:damping_coulomb" else 0.0
    eps = tp.get("omega_eps_rad_s", 1.0)
    soft = tp.get("softening", 0.0) if effect == "outside:damage_softening" else 0.0
    th_dmg = tp.get("theta_damage_rad", math.inf)
    damaged = [False]
    if effect == "outside:accel_lowpass":
        from .terms import lowpass2
        a = lowpass2(a, tp["fc_hz"], dt)

    def rhs(x, u):
        th, om, qv = x
        acc = theta_b_ddot(p, th, om, u[0], u[1], u[2], u[3])
        extra = k3 * th ** 3 + c2 * abs(om) * om
        if kp:
            dth = th - th_eq  # the tether is slack at the pre-impact rest
            extra += kp * math.copysign(max(abs(dth) - knee, 0.0), dth)
        if mf:
            extra += mf * math.tanh(om / eps)
        if soft and damaged[0]:
            extra -= soft * p.k * (th - th_eq)  # the spring has lost a fraction of its stiffness
        dq = 0.0
        if maxwell:
            extra += kv * (th - qv)
            dq = (th - qv) / tv
        mass = p.I + p.m * ((p.alpha + p.d_x * math.sin(th) - p.d_z * math.cos(th)) ** 2
                            + (p.beta + p.d_x * math.cos(th) + p.d_z * math.sin(th)) ** 2)
        return (om, acc - extra / mass, dq)

    # static equilibrium under the first sample's load (Newton on theta'' = 0)
    th = 0.0
    for _ in range(30):
        r = theta_b_ddot(p, th, 0.0, 0.0, 0.0, fx[0], fz[0]) - k3 * th ** 3 / p.I_cor
        d = (theta_b_ddot(p, th + 1e-7, 0.0, 0.0, 0.0, fx[0], fz[0]) - k3 * (th + 1e-7) ** 3 / p.I_cor - r) / 1e-7
        th -= r / d
    th_eq = th
    x = (th_eq, 0.0, th_eq)
    n = w.size
    out = np.empty(n)
    out[0] = 0.0
    h = dt / substeps
    U = np.stack([np.zeros(n), a, fx, fz], axis=1)
    U[:, 0] = w
    for i in range(1, n):
        u0, u1 = U[i - 1], U[i]
        for s in range(substeps):
            ua = u0 + (u1 - u0) * (s / substeps)
            um = u0 + (u1 - u0) * ((s + 0.5) / substeps)
            ub = u0 + (u1 - u0) * ((s + 1.0) / substeps)
            k1 = rhs(x, ua)
            k2 = rhs(tuple(x[j] + 0.5 * h * k1[j] for j in range(3)), um)
            k3_ = rhs(tuple(x[j] + 0.5 * h * k2[j] for j in range(3)), um)
            k4 = rhs(tuple(x[j] + h * k3_[j] for j in range(3)), ub)
            x = tuple(x[j] + h / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3_[j] + k4[j]) for j in range(3))
            if soft and abs(x[0] - th_eq) > th_dmg:
                damaged[0] = True
        out[i] = x[0] - th_eq
    if effect == "second_mode":
        w2 = 2.0 * math.pi * tp["f2_hz"]
        out = out + filter_section(tp["g2"] * a, w2 * w2, 2.0 * tp["zeta2"] * w2, dt)
    if effect == "input_delay":
        out = shift(out, tp["tau_s"], dt)
    if effect == "gravity_preload":
        out = out + tp["theta0_rad"]
    return out


def _mount(x, xdot, fm, zeta, dt):
    wm = 2.0 * math.pi * fm
    return filter_section((wm * wm * x + 2.0 * zeta * wm * xdot).T, wm * wm, 2.0 * zeta * wm, dt).T


def sensing_imu(k, effect: str | None, tp: dict, rng=None):
    """(gyro, accel) (N, 3) the IMU reads, noise-free, sensor frame = head frame."""
    dt = float(k["t"][1] - k["t"][0])
    w, al = k["omega"], k["alpha"]
    f = k["acc"].copy()  # the reference is gravity-free (zeroed), so is this IMU
    if effect == "sensor_lever_arm":
        r = np.array(tp["r_m"])
        f = f + np.cross(al, r) + np.cross(w, np.cross(w, r))
    if effect == "sensor_mount_dynamics":
        w_new = _mount(w, al, tp["fm_hz"], tp["zeta_m"], dt)
        f = _mount(f, np.gradient(f, dt, axis=0), tp["fm_hz"], tp["zeta_m"], dt)
        w = w_new
    if effect == "sensor_misalignment":
        from .sensing_layer import _rodrigues
        R = _rodrigues(np.array(tp["phi_rad"]))  # v_head = R v_sensor
        w = w @ R  # v_sensor = R^T v_head
        f = f @ R
    if effect == "sensor_gain":
        w = w / (1.0 + tp["gain_w"])
        f = f / (1.0 + tp["gain_f"])
    if effect == "gravity_preload":
        pitch, roll = rng.uniform(-tp["max_tilt_rad"], tp["max_tilt_rad"], 2)
        g_imu = G0 * np.array([math.sin(pitch), -math.sin(roll) * math.cos(pitch),
                               math.cos(pitch) * math.cos(roll)])
        w = w + np.array(tp["b_w"])
        f = f + g_imu
    if effect == "input_delay":
        w = shift(w.T, -tp["tau_s"], dt).T
        f = shift(f.T, -tp["tau_s"], dt).T
    if effect == "outside:gyro_g_sensitivity":
        w = w + f @ np.array(tp["G_rad_s_per_m_s2"]).T
    return w, f


def write_case(path, layer: str, case: str, kin: list, seed: int = 0) -> dict:
    """Write one case bag; returns its manifest entry."""
    cases = BRAIN_CASES if layer == "brain" else SENSING_CASES
    effect, tp = cases[case]
    rng = np.random.default_rng([seed, zlib_key(layer + case)])
    t0 = 1_700_000_000_000_000_000
    gvar = GYRO_NOISE_RAD_S ** 2
    avar = ACCEL_NOISE_M_S2 ** 2
    gcov = (gvar, 0, 0, 0, gvar, 0, 0, 0, gvar)
    acov = (avar, 0, 0, 0, avar, 0, 0, 0, avar)
    with BagWriter(path) as wr:
        start = t0
        for k in kin:
            n = k["t"].size
            dt_ns = int(round((k["t"][1] - k["t"][0]) * 1e9))
            if layer == "brain":
                gyro = k["omega"]
                acc = _specific_force(k)
                theta = brain_truth(k, effect, tp) + rng.normal(0.0, BRAIN_NOISE_RAD, n)
            else:
                gyro, acc = sensing_imu(k, effect, tp, rng)
                ref_w, ref_f = k["omega"], k["acc"]
                if effect == "sensor_bandwidth_zero_phase":
                    from .sensing_layer import _band_limit
                    dt = float(k["t"][1] - k["t"][0])
                    ref_w = _band_limit(ref_w[None], tp["fcw0_hz"], dt, True)[0]
                    ref_f = _band_limit(ref_f[None], tp["fcf0_hz"], dt, True)[0]
            gyro = gyro + rng.normal(0.0, GYRO_NOISE_RAD_S, gyro.shape)
            acc = acc + rng.normal(0.0, ACCEL_NOISE_M_S2, acc.shape)
            for i in range(n):
                st = start + i * dt_ns
                wr.write(IMU_TOPIC, IMU_TYPE, st, cdr.encode_imu(st, "mouthguard", gyro[i], acc[i], gcov, acov))
                if layer == "brain":
                    wr.write(BRAIN_MEASURED_TOPIC, VECTOR3_STAMPED_TYPE, st,
                             cdr.encode_vector3_stamped(st, "head", (0.0, theta[i], 0.0)))
                else:
                    wr.write(REFERENCE_TOPIC, IMU_TYPE, st,
                             cdr.encode_imu(st, "head", ref_w[i], ref_f[i]))
            start += n * dt_ns + 1_000_000_000
    return {"bag": str(Path(path).name), "layer": layer, "case": case, "effect": effect,
            "truth": tp, "impacts": len(kin), "source": kin[0]["source"].split(" ")[0]}


def zlib_key(s: str) -> int:
    import zlib
    return zlib.crc32(s.encode())


def write_cases(outdir, layers=("brain", "sensing"), cases=None, measured_dir=None,
                n_impacts: int = 36, seed: int = 0) -> list[dict]:
    """Write every case bag of ``layers`` (or only ``cases``) into ``outdir``; also
    ``outdir/cases.json``. Returns the manifest."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    kin = load_skull_kinematics(measured_dir, n_impacts) or synthetic_kinematics(n_impacts)
    manifest = []
    for layer in layers:
        table = BRAIN_CASES if layer == "brain" else SENSING_CASES
        for case in table:
            if cases is not None and case not in cases:
                continue
            manifest.append(write_case(out / f"{layer}_{case}.mcap", layer, case, kin, seed))
    (out / "cases.json").write_text(json.dumps(manifest, indent=1))
    return manifest
