"""The brain model in the three anatomical planes: sagittal, coronal, axial.

The seed's constrained 1-DOF model (Laksari 2015) is a rotation about head +y (sagittal
plane). The coronal (about +x) and axial (about +z) planes get the same kind of model, a
rigid brain on a torsional spring-damper with a translating centre of rotation, each in
its own plane, with parameters derived from the sagittal set (docs/model.md, section 10,
says where every number comes from and how uncertain it is):

- **plane axes.** Each plane's model runs in a right-handed (x_m, y_m, z_m) frame that is a
  cyclic permutation of the head axes, so a rotation about +y_m is the plane's rotation:

      sagittal  (x_m, y_m, z_m) = (x, y, z)    rotation about +y
      coronal   (x_m, y_m, z_m) = (z, x, y)    rotation about +x
      axial     (x_m, y_m, z_m) = (y, z, x)    rotation about +z

  so the coronal model takes omega_x, alpha_x and the specific force (f_z, f_y) as its
  (f_x, f_z), the axial model omega_z, alpha_z and (f_y, f_x).
- **inertia** about the plane's axis: the sagittal I times the ratio of the moments of a
  uniform ellipsoid with the brain's semi-axes (AP 82.5, LR 70, SI 62.5 mm).
- **CoR offset**: the 3-D CoR-to-CoM offset (d_x, 0, d_z) of the sagittal fit seen in
  each plane (left-right symmetry puts its y component at 0).
- **natural frequency**: the sagittal f_n times DAMAGE's ratio of modal frequencies
  (Gabler 2019 stiffness matrix: x-mode 29.33 Hz, y-mode 24.39 Hz, z-mode 21.59 Hz).
- **damping**: DAMAGE's damping is stiffness-proportional (C = a1 K), so its damping ratio
  grows with the modal frequency; the same ratio is applied to the sagittal zeta.
- CoR translation slopes alpha, beta: the sagittal values (no information per plane).

Pure module (no ROS).
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np

from .params import BrainParams, load_params

__all__ = ["PLANES", "PLANE_AXIS", "BRAIN_SEMI_AXES_M", "plane_params", "plane_frequency_ratios",
           "critical_theta_rad", "plane_weights", "REFERENCE_PULSE_S"]

#: The planes, in the order used everywhere (messages, summaries, weights).
PLANES = ("sagittal", "coronal", "axial")
#: Head axis of each plane's rotation (0 = x, 1 = y, 2 = z).
PLANE_AXIS = {"sagittal": 1, "coronal": 0, "axial": 2}

#: Brain semi-axes (x anterior-posterior, y left-right, z superior-inferior) [m]: length
#: 160-170 mm, width about 140 mm, height up to 125 mm (the anatomy sources of docs/model.md).
BRAIN_SEMI_AXES_M = (0.0825, 0.070, 0.0625)


def _ellipsoid_moment(axis: int) -> float:
    """Moment of inertia per unit mass of the ellipsoid about a head axis, (b^2 + c^2)/5."""
    s = BRAIN_SEMI_AXES_M
    return sum(s[i] ** 2 for i in range(3) if i != axis) / 5.0


@functools.lru_cache(maxsize=4)
def plane_frequency_ratios() -> dict:
    """{plane: f_n(plane) / f_n(sagittal)} from the DAMAGE stiffness matrix (mode per axis).

    The mode of K dominated by head axis i (largest |eigenvector component|) gives the
    frequency of rotation about i; ratios to the y mode.
    """
    from ..core.risk import damage_stiffness_matrix

    lam, V = np.linalg.eigh(damage_stiffness_matrix())
    w_axis = {}
    for j in range(3):
        w_axis[int(np.argmax(np.abs(V[:, j])))] = math.sqrt(lam[j])
    return {p: w_axis[PLANE_AXIS[p]] / w_axis[1] for p in PLANES}


@functools.lru_cache(maxsize=16)
def plane_params(sagittal: BrainParams) -> dict:
    """{plane: BrainParams} of the three planes derived from a sagittal set (see module doc)."""
    p = load_params(sagittal)
    ratios = plane_frequency_ratios()
    out = {"sagittal": p}
    wn_s, zeta_s = p.omega_n, p.zeta
    for plane, (dx, dz) in (("coronal", (p.d_z, 0.0)), ("axial", (0.0, p.d_x))):
        axis = PLANE_AXIS[plane]
        inertia = p.I * _ellipsoid_moment(axis) / _ellipsoid_moment(1)
        base = replace(p, I=inertia, d_x=dx, d_z=dz, name=f"{p.name}-{plane}", C=None,
                       description=f"{plane} plane derived from {p.name} (docs/model.md, section 10)")
        i_cor = base.I_cor
        wn = wn_s * ratios[plane]
        zeta = zeta_s * ratios[plane]
        k = i_cor * wn * wn
        c = 2.0 * zeta * math.sqrt(k * i_cor)
        out[plane] = replace(base, k=k, c=c)
    return out


#: Reference pulse of the per-plane critical rotation: a velocity haversine (accelerates
#: and stops) of this duration [s] whose peak is the BrIC critical angular velocity.
REFERENCE_PULSE_S = 0.030


@functools.lru_cache(maxsize=16)
def critical_theta_rad(sagittal: BrainParams, model: str = "nonlinear") -> tuple:
    """Peak |theta_b| [rad] of each plane's model (PLANES order) for the reference pulse at
    that axis' BrIC critical angular velocity (Takhounts 2013: 66.25, 56.45, 42.87 rad/s
    about x, y, z): the rotation each plane's model reaches at the same injury level."""
    from ..core.risk import BRIC_CRITICAL_RAD_S
    from .linear import LinearBrainModel
    from .nonlinear import NonlinearBrainModel

    cls = NonlinearBrainModel if model == "nonlinear" else LinearBrainModel
    pp = plane_params(sagittal)
    fs = 10000.0
    T = REFERENCE_PULSE_S
    t = np.arange(0.0, T + 0.25, 1.0 / fs)
    shape = np.where(t <= T, np.sin(np.pi * t / T) ** 2, 0.0)
    dshape = np.where(t <= T, (np.pi / T) * np.sin(2.0 * np.pi * t / T), 0.0)
    out = []
    for plane in PLANES:
        wc = BRIC_CRITICAL_RAD_S[PLANE_AXIS[plane]]
        m = cls(pp[plane])
        m.prime(0.0, 0.0, 0.0, 0.0)
        peak = 0.0
        for w, a in zip(wc * shape[1:], wc * dshape[1:]):
            th, _ = m.step(1.0 / fs, float(w), float(a), 0.0, 0.0)
            if abs(th) > peak:
                peak = abs(th)
        out.append(peak)
    return tuple(out)


def plane_weights(sagittal: BrainParams, model: str = "nonlinear") -> tuple:
    """Weights (PLANES order) that turn each plane's rotation into a sagittal equivalent:
    w_i = theta_c(sagittal) / theta_c(i); w_sagittal = 1. The flag's combined rotation is
    sqrt(sum_i (w_i peak |theta_i|)^2) (docs/risk.md, section 3)."""
    c = critical_theta_rad(sagittal, model)
    return tuple(c[0] / ci for ci in c)


class PlaneModels:
    """The three planes' models stepped together (the pipeline's hot path).

    ``model``: "nonlinear" (the constrained 1-DOF model of each plane, RK4 substeps as
    :class:`NonlinearBrainModel`, the three planes in one kernel call,
    ``kernels.brain_rk4_foh3``: each plane bit for bit what its own NonlinearBrainModel
    gives) or "linear" (three :class:`LinearBrainModel`).

    :meth:`step` takes the head-frame skull rate (omega x, y, z), acceleration (alpha x, y,
    z) and specific force at the CG (f x, y, z), each plane's inputs taken as in the module
    docstring, and returns ``(theta, theta_dot)`` of the sagittal, coronal and axial planes.
    """

    def __init__(self, sagittal: BrainParams, model: str = "nonlinear"):
        from ..core import kernels
        from .linear import LinearBrainModel
        from .nonlinear import NonlinearBrainModel

        pp = plane_params(sagittal)
        cls = NonlinearBrainModel if model == "nonlinear" else LinearBrainModel
        self.models = tuple(cls(pp[p]) for p in PLANES)
        self._nonlinear = model == "nonlinear"
        if self._nonlinear:
            self._c = tuple(m._step_const for m in self.models)
            self._hmax = self.models[0].max_substep_s
            self._rk4 = kernels.brain_rk4_foh3
        self.reset()

    def reset(self) -> None:
        for m in self.models:
            m.reset()
        self._s = (0.0,) * 6
        self._prev = None

    @property
    def state(self) -> tuple:
        """(theta, theta_dot) of the three planes, 6 floats [rad, rad/s]."""
        if self._nonlinear:
            return self._s
        a, b, c = self.models
        return (a.theta_b, a.theta_b_dot, b.theta_b, b.theta_b_dot, c.theta_b, c.theta_b_dot)

    def prime(self, ox, oy, oz, ax, ay, az, fx, fy, fz) -> None:
        """The inputs at the current time (no step)."""
        u = (oy, ay, fx, fz, ox, ax, fz, fy, oz, az, fy, fx)
        if self._nonlinear:
            self._prev = u
        else:
            for i, m in enumerate(self.models):
                m.prime(*u[4 * i:4 * i + 4])

    def step(self, dt, ox, oy, oz, ax, ay, az, fx, fy, fz) -> tuple:
        """Advance by dt [s] to these inputs (values at the end of the interval)."""
        if not self._nonlinear:
            a, b, c = self.models
            ta, ra = a.step(dt, oy, ay, fx, fz)
            tb, rb = b.step(dt, ox, ax, fz, fy)
            tc, rc = c.step(dt, oz, az, fy, fx)
            return ta, ra, tb, rb, tc, rc
        if not 0.0 < dt < math.inf:
            raise ValueError(f"dt must be finite and > 0 s, got {dt!r}")
        u = (oy, ay, fx, fz, ox, ax, fz, fy, oz, az, fy, fx)
        p = self._prev
        if p is None:
            p = u
        self._prev = u
        # the same operations as NonlinearBrainModel.step, plane by plane
        if dt <= self._hmax:
            n = 1
            h = dt
            du = (u[0] - p[0], u[1] - p[1], u[2] - p[2], u[3] - p[3],
                  u[4] - p[4], u[5] - p[5], u[6] - p[6], u[7] - p[7],
                  u[8] - p[8], u[9] - p[9], u[10] - p[10], u[11] - p[11])
        else:
            n = int(math.ceil(dt / self._hmax))
            h = dt / n
            du = tuple((u[i] - p[i]) / n for i in range(12))
        c0, c1, c2 = self._c
        s = self._s = self._rk4(self._s, n, h, p, du, c0, c1, c2)
        return s
