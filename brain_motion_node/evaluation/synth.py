"""Simulated head impacts written as contract bags (the bundled bags in ``bags/``).

Sagittal-dominant impacts with a haversine angular-acceleration pulse and its rebound,
a haversine linear-acceleration pulse at the head CG, gravity in the specific force
(head upright, world -z, rotating with the head), and white sensor noise of a
mouthguard-class IMU. Everything is seeded: the same call writes the same bytes.

``scripts/make_bags.py`` writes every bundled simulated bag with these functions; the
parameters of each bag are listed in ``bags/README.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io import cdr
from ..io.bags import IMU_TOPIC, IMU_TYPE, BagWriter

G0 = 9.80665


@dataclass
class ImpactSpec:
    """One simulated impact (head frame: x anterior, y left, z up; SI units).

    t0_s: pulse start in the stream, s. peak_alpha_rad_s2: peak sagittal (about +y)
    angular acceleration of the main pulse; duration_s its duration. The rebound pulse
    (by default half the amplitude, twice as long, opposite sign) brings omega back near
    zero; ``rebound_scale``, ``rebound_duration_s`` and ``rebound_delay_s`` shape it (a
    second contact, e.g. the ground after a tackle, is a full-size rebound after a delay).
    peak_lin_g: peak linear acceleration at the CG, g, along ``lin_direction`` (unit).
    off_axis: fractions of the sagittal angular acceleration on x and z.
    """

    t0_s: float
    peak_alpha_rad_s2: float
    duration_s: float
    peak_lin_g: float
    lin_direction: tuple = (-1.0, 0.0, 0.0)
    off_axis: tuple = (0.1, 0.05)
    rebound_scale: float = 0.5
    rebound_duration_s: float | None = None
    rebound_delay_s: float = 0.0


@dataclass
class StreamSpec:
    rate_hz: float = 2000.0
    duration_s: float = 6.0
    impacts: list = field(default_factory=list)
    gyro_noise_rad_s: float = 0.05
    accel_noise_m_s2: float = 0.3
    frame_id: str = "mouthguard"
    start_stamp_s: float = 1_700_000_000.0
    seed: int = 1


def _haversine(t, t0, T):
    x = (t - t0) / T
    out = np.sin(np.pi * x) ** 2
    out[(x < 0) | (x > 1)] = 0.0
    return out


def kinematics(spec: StreamSpec):
    """Noise-free head kinematics: t (s), omega (N,3) rad/s, alpha (N,3), specific force (N,3)."""
    n = int(round(spec.duration_s * spec.rate_hz))
    t = np.arange(n) / spec.rate_hz
    alpha = np.zeros((n, 3))
    lin = np.zeros((n, 3))
    for imp in spec.impacts:
        T = imp.duration_s
        Tr = 2 * T if imp.rebound_duration_s is None else imp.rebound_duration_s
        t_reb = imp.t0_s + T + imp.rebound_delay_s
        a = imp.peak_alpha_rad_s2 * (_haversine(t, imp.t0_s, T)
                                     - imp.rebound_scale * _haversine(t, t_reb, Tr))
        # whatever angular velocity is left is taken out by the neck over 40 ms
        net = imp.peak_alpha_rad_s2 * 0.5 * (T - imp.rebound_scale * Tr)
        if abs(net) > 1e-9:
            a = a - net / 0.02 * _haversine(t, t_reb + Tr, 0.04)
        alpha[:, 1] += a
        alpha[:, 0] += imp.off_axis[0] * a
        alpha[:, 2] += imp.off_axis[1] * a
        d = np.asarray(imp.lin_direction, float)
        d = d / np.linalg.norm(d)
        lin += np.outer(imp.peak_lin_g * G0 * _haversine(t, imp.t0_s, T * 1.2), d)
    dt = 1.0 / spec.rate_hz
    # trapezoid integration: omega and the sagittal head angle (for gravity's direction)
    omega = np.vstack([np.zeros(3), np.cumsum(0.5 * (alpha[1:] + alpha[:-1]) * dt, axis=0)])
    pitch = np.concatenate([[0.0], np.cumsum(0.5 * (omega[1:, 1] + omega[:-1, 1]) * dt)])
    # specific force = a - g. g_world = (0, 0, -g0); the head x axis is (cos p, 0, -sin p)
    # and z is (sin p, 0, cos p) in the world after a pitch p about +y
    g_head = np.stack([G0 * np.sin(pitch), np.zeros(n), -G0 * np.cos(pitch)], axis=1)
    f = lin - g_head
    return t, omega, alpha, f


def write_stream_bag(path, spec: StreamSpec) -> int:
    """Write ``/head/imu`` of ``spec`` (with noise) to the MCAP ``path``; returns samples."""
    t, omega, _alpha, f = kinematics(spec)
    rng = np.random.default_rng(spec.seed)
    gyro = omega + rng.normal(0.0, spec.gyro_noise_rad_s, omega.shape)
    acc = f + rng.normal(0.0, spec.accel_noise_m_s2, f.shape)
    gv = spec.gyro_noise_rad_s ** 2
    av = spec.accel_noise_m_s2 ** 2
    gcov = (gv, 0.0, 0.0, 0.0, gv, 0.0, 0.0, 0.0, gv)
    acov = (av, 0.0, 0.0, 0.0, av, 0.0, 0.0, 0.0, av)
    t0 = int(round(spec.start_stamp_s * 1e9))
    step = 1e9 / spec.rate_hz
    with BagWriter(path) as w:
        for i in range(len(t)):
            stamp = t0 + int(round(i * step))
            w.write(IMU_TOPIC, IMU_TYPE, stamp,
                    cdr.encode_imu(stamp, spec.frame_id, gyro[i], acc[i], gcov, acov))
    return len(t)


def demo_spec() -> StreamSpec:
    """bags/demo.mcap: three sagittal impacts of rising severity at 2 kHz over 6 s
    (mild, a moderate hit, a tackle with a whip-back that the model flags)."""
    return StreamSpec(rate_hz=2000.0, duration_s=6.0, seed=2015, impacts=[
        ImpactSpec(t0_s=1.0, peak_alpha_rad_s2=800.0, duration_s=0.012, peak_lin_g=12.0),
        ImpactSpec(t0_s=2.8, peak_alpha_rad_s2=3000.0, duration_s=0.010, peak_lin_g=35.0),
        # a tackle, then the head whips back (second contact): the brain is pumped near resonance
        ImpactSpec(t0_s=4.6, peak_alpha_rad_s2=6500.0, duration_s=0.009, peak_lin_g=80.0,
                   rebound_scale=1.8, rebound_duration_s=0.009, rebound_delay_s=0.015),
    ])


def bundled_specs() -> dict:
    """Every simulated bag in ``bags/`` by name."""
    return {
        "demo": demo_spec(),
        "sim_mri_mild": StreamSpec(
            rate_hz=1000.0, duration_s=3.0, seed=11, gyro_noise_rad_s=0.02, accel_noise_m_s2=0.1,
            frame_id="headband",
            # tagged-MRI protocols drop the head by ~2 cm: ~250-300 rad/s^2, ~2-3 g
            impacts=[ImpactSpec(1.0, 280.0, 0.030, 2.5, (0.0, 0.0, 1.0), (0.0, 0.0))]),
        "sim_pmhs_pulse": StreamSpec(
            rate_hz=10000.0, duration_s=1.5, seed=12, gyro_noise_rad_s=0.02, accel_noise_m_s2=0.5,
            frame_id="headform",
            # Hardy et al. 2007 C755-T2-like: about 20 g and 2000 rad/s^2, sagittal
            impacts=[ImpactSpec(0.5, 2000.0, 0.015, 20.0, (-1.0, 0.0, 0.0), (0.0, 0.0))]),
        "sim_sports_impact": StreamSpec(
            rate_hz=3200.0, duration_s=2.5, seed=13, frame_id="mouthguard",
            impacts=[ImpactSpec(1.0, 5500.0, 0.008, 60.0, (-0.8, 0.3, 0.5), (0.25, 0.15))]),
    }


def impact_truth(spec: StreamSpec) -> dict:
    """Noise-free peaks of a spec (for tests): peak |omega_y| and |alpha_y|."""
    _t, omega, alpha, _f = kinematics(spec)
    return {"peak_omega_y": float(np.max(np.abs(omega[:, 1]))),
            "peak_alpha_y": float(np.max(np.abs(alpha[:, 1])))}


__all__ = ["ImpactSpec", "StreamSpec", "kinematics", "write_stream_bag", "demo_spec",
           "bundled_specs", "impact_truth"]
