"""The candidate effects: physical effects with few parameters, per layer.

Each candidate names its parameters (units, bounds, start values) and the physics it
stands for; the forward models are in :mod:`.brain_layer` and :mod:`.sensing_layer`.
Which apply where:

============================  =====  =======
effect                        brain  sensing
============================  =====  =======
``stiffness_cubic``           yes    -
``damping_quadratic``         yes    -
``second_mode``               yes    -
``input_delay``               yes    yes
``gravity_preload``           yes    yes
``sensor_lever_arm``          -      yes
``sensor_mount_dynamics``     -      yes
``sensor_misalignment``       -      yes
``sensor_gain``               -      yes
============================  =====  =======

The sensing effects do not apply to the brain layer: there the skull kinematics are
taken as validated (run the sensing layer first), and their traces in theta_b are
second order.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Param", "Candidate", "CANDIDATES", "candidates_for", "BRAIN_BASE", "not_applicable"]


@dataclass(frozen=True)
class Param:
    """A free parameter: name, unit, bounds (lo, hi) and start values to try."""

    name: str
    unit: str
    lo: float
    hi: float
    starts: tuple


@dataclass(frozen=True)
class Candidate:
    name: str
    layers: tuple
    params: tuple
    physics: str


CANDIDATES = (
    Candidate("stiffness_cubic", ("brain",),
              (Param("k3", "N m/rad^3", -2.0e3, 1.0e6, (10.0, 3.0e3, 3.0e4)),),
              "stiffening meninges / brain-skull interface: restoring moment k theta + k3 theta^3"),
    Candidate("damping_quadratic", ("brain",),
              (Param("c2", "N m s^2/rad^2", -0.02, 20.0, (1e-4, 0.02, 0.2)),),
              "velocity-squared (flow-type) damping of the CSF layer: c theta' + c2 |theta'| theta'"),
    Candidate("second_mode", ("brain",),
              (Param("g2", "-", -5.0, 5.0, (0.3, -0.3)),
               Param("f2_hz", "Hz", 4.0, 150.0, (8.0, 25.0, 45.0, 80.0)),
               Param("zeta2", "-", 0.02, 1.5, (0.2,))),
              "a further brain mode (FE modal analyses: 20-40 Hz; MRE: ~10 Hz) summed into the output"),
    Candidate("input_delay", ("brain", "sensing"),
              (Param("tau_s", "s", -0.03, 0.03, (-0.01, 0.002, 0.01)),),
              "clock offset between the IMU and the compared measurement"),
    Candidate("gravity_preload", ("brain",),
              (Param("theta0_rad", "rad", -0.3, 0.3, (0.0,)),),
              "a constant moment M0 = k theta0 (posture, gravity at an unmodelled CoM offset) "
              "preloads the spring: theta is offset from the measurement's zero"),
    Candidate("sensor_lever_arm", ("sensing",),
              (Param("rx_m", "m", -0.25, 0.25, (0.0,)), Param("ry_m", "m", -0.25, 0.25, (0.0,)),
               Param("rz_m", "m", -0.25, 0.25, (0.0,))),
              "the sensor is not where its placement says: tangential alpha x r and "
              "centripetal omega x (omega x r) terms uncompensated"),
    Candidate("sensor_mount_dynamics", ("sensing",),
              (Param("fm_hz", "Hz", 15.0, 400.0, (40.0, 90.0, 200.0)),
               Param("zeta_m", "-", 0.05, 2.0, (0.3,))),
              "the sensor (mouthguard on teeth and jaw) is coupled to the skull by a "
              "spring-damper: over-read and ringing near its natural frequency"),
    Candidate("sensor_misalignment", ("sensing",),
              (Param("phix_rad", "rad", -0.6, 0.6, (0.0,)), Param("phiy_rad", "rad", -0.6, 0.6, (0.0,)),
               Param("phiz_rad", "rad", -0.6, 0.6, (0.0,))),
              "the sensor axes are rotated from their declared orientation"),
    Candidate("sensor_bandwidth", ("sensing",),
              (Param("fcw_hz", "Hz", 20.0, 450.0, (60.0, 150.0, 400.0)),
               Param("fcf_hz", "Hz", 20.0, 450.0, (60.0, 150.0, 400.0))),
              "the reference is band-limited relative to the IMU (the two sensors filtered "
              "differently, or the reference's own bandwidth): a 2nd-order Butterworth low-pass "
              "of the rate (fcw) and acceleration (fcf) channels, causal"),
    Candidate("sensor_bandwidth_zero_phase", ("sensing",),
              (Param("fcw0_hz", "Hz", 20.0, 450.0, (60.0, 150.0, 400.0)),
               Param("fcf0_hz", "Hz", 20.0, 450.0, (60.0, 150.0, 400.0))),
              "as sensor_bandwidth but zero-phase (forward-backward, as SAE J211 CFC filtering "
              "of crash-test channels); equally: the IMU carries content above that band (noise, "
              "mount vibration) that the reference does not"),
    Candidate("sensor_gain", ("sensing",),
              (Param("gain_w", "-", -0.6, 2.0, (0.0,)), Param("gain_f", "-", -0.6, 2.0, (0.0,))),
              "sensitivity (scale-factor) errors of the gyro and the accelerometer"),
    Candidate("gravity_preload_sensing", ("sensing",),
              tuple(Param(n, u, -lim, lim, (0.0,)) for n, u, lim in (
                  ("bwx", "rad/s", 20.0), ("bwy", "rad/s", 20.0), ("bwz", "rad/s", 20.0),
                  ("bfx", "m/s^2", 200.0), ("bfy", "m/s^2", 200.0), ("bfz", "m/s^2", 200.0))),
              "static offsets the two sensors do not share, different at each impact: gravity in "
              "the IMU's frame at that impact's head posture and bias, not zeroed before the impact "
              "(b: the reference's own static level)"),
)

#: The brain baseline's free parameters: (name, unit, lo, hi); starts come from the prior.
BRAIN_BASE = (("k", "N m/rad", 0.5, 2000.0), ("c", "N m s/rad", 1e-4, 50.0),
              ("d_x", "m", -0.06, 0.06), ("d_z", "m", -0.12, 0.06))


def public_name(c: Candidate) -> str:
    """The effect name reported (``gravity_preload`` on both layers)."""
    return "gravity_preload" if c.name == "gravity_preload_sensing" else c.name


def candidates_for(layer: str) -> list[Candidate]:
    return [c for c in CANDIDATES if layer in c.layers]


def not_applicable(layer: str) -> list[str]:
    names = {public_name(c) for c in CANDIDATES}
    here = {public_name(c) for c in candidates_for(layer)}
    return sorted(names - here)
