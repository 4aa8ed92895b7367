"""Online integrator of the nonlinear constrained 1-DOF brain model.

The equation of motion is the one of :mod:`brain_motion_node.model.dynamics`.
Each call of :meth:`NonlinearBrainModel.step` advances the state over one
sample interval ``dt`` with the inputs interpolated linearly (first-order
hold) between the previous sample and this one, using ``n = ceil(dt / h_max)``
classical RK4 substeps of equal length ``h = dt / n <= h_max``. Substeps
never straddle a sample, so the stages see the held input exactly (no kink
inside a substep) and the error is the O((omega h)^4) truncation of the
dynamics: with ``h_max = 0.5 ms`` and ``omega_n = 2 pi 15 Hz`` (omega h ~ 0.05)
it is far below the model's own error, and the step stays stable for any dt
(long gaps are substepped). The cost grows with dt (3-5 us per substep: a 0.5 s
gap costs a few ms); after gaps of seconds the caller should rather
``reset`` (the response decays as exp(-zeta omega_n t), e^-24 after 1 s with
the default parameters).
"""

from __future__ import annotations

import math

from ..core import kernels
from .params import BrainParams, load_params

__all__ = ["NonlinearBrainModel", "DEFAULT_MAX_SUBSTEP_S"]

_INF = math.inf
_rk4 = kernels.brain_rk4_foh

#: Default largest RK4 substep [s].
DEFAULT_MAX_SUBSTEP_S = 5.0e-4


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (dt > 0.0) or dt == math.inf:
        raise ValueError(f"dt must be finite and > 0 s, got {dt!r}")
    return dt


class NonlinearBrainModel:
    """Constrained nonlinear brain-in-skull model, one sample at a time.

    Parameters
    ----------
    params : BrainParams or anything :func:`load_params` accepts
    max_substep_s : float
        Largest RK4 substep [s] (default 0.5 ms).

    Attributes
    ----------
    theta_b : float
        Relative brain rotation about +y [rad].
    theta_b_dot : float
        Its rate [rad/s].

    Notes
    -----
    Inputs of :meth:`step` are the values at the END of the interval; the
    values of the previous call (or of :meth:`prime`) are the start. The
    first step after :meth:`reset` without :meth:`prime` holds its inputs
    constant over the interval.
    """

    def __init__(self, params: BrainParams, max_substep_s: float = DEFAULT_MAX_SUBSTEP_S):
        self.params = load_params(params)
        max_substep_s = float(max_substep_s)
        if not (max_substep_s > 0.0) or not math.isfinite(max_substep_s):
            raise ValueError(f"max_substep_s must be finite and > 0 s, got {max_substep_s!r}")
        self.max_substep_s = max_substep_s
        p = self.params
        self._const = (p.m, p.I, p.d_x, p.d_z, p.k, p.c, p.alpha, p.beta)
        d2 = p.d_x * p.d_x + p.d_z * p.d_z
        ab2 = p.alpha * p.alpha + p.beta * p.beta
        self._step_const = self._const + (d2, ab2, p.I + p.m * (ab2 + d2), 2.0 * p.m)
        self.reset()

    def reset(self, theta_b: float = 0.0, theta_b_dot: float = 0.0) -> None:
        """Set the state (default: rest) and forget the previous inputs."""
        self.theta_b = float(theta_b)
        self.theta_b_dot = float(theta_b_dot)
        self._prev = None

    def prime(self, theta_s_dot: float, theta_s_ddot: float, f_x: float, f_z: float) -> None:
        """Set the inputs at the current time without advancing the state."""
        self._prev = (float(theta_s_dot), float(theta_s_ddot), float(f_x), float(f_z))

    @property
    def x_b(self) -> float:
        """CoR translation along the skull x axis, ``alpha * theta_b`` [m]."""
        return self.params.alpha * self.theta_b

    @property
    def z_b(self) -> float:
        """CoR translation along the skull z axis, ``beta * theta_b`` [m]."""
        return self.params.beta * self.theta_b

    def accel(self, theta, theta_dot, theta_s_dot, theta_s_ddot, f_x, f_z) -> float:
        """theta_b'' [rad/s^2] at the given state and inputs (same math as the step)."""
        m, I, dx, dz, k, c, al, be = self._const
        s = math.sin(theta)
        co = math.cos(theta)
        jx = al + dx * s - dz * co
        jz = be + dx * co + dz * s
        rx = al * theta - dx * co - dz * s
        rz = be * theta + dx * s - dz * co
        return (
            -k * theta
            - c * theta_dot
            - I * theta_s_ddot
            - m
            * (
                (jx * (dx * co + dz * s) + jz * (dz * co - dx * s)) * theta_dot * theta_dot
                + theta_s_ddot * (jx * rz - jz * rx)
                - theta_s_dot * theta_s_dot * (jx * rx + jz * rz)
                + jx * f_x
                + jz * f_z
            )
        ) / (I + m * (jx * jx + jz * jz))

    def step(self, dt: float, theta_s_dot: float, theta_s_ddot: float, f_x: float, f_z: float) -> tuple[float, float]:
        """Advance by ``dt`` [s]; return ``(theta_b [rad], theta_b_dot [rad/s])`` at the end.

        Inputs (values at the end of the interval): ``theta_s_dot`` [rad/s],
        ``theta_s_ddot`` [rad/s^2], ``f_x``, ``f_z`` [m/s^2] skull-frame
        specific force. Raises ValueError if dt is not finite and > 0.
        """
        if not 0.0 < dt < _INF:
            _check_dt(dt)
        prev = self._prev
        if prev is None:
            w0, a0, fx0, fz0 = theta_s_dot, theta_s_ddot, f_x, f_z
        else:
            w0, a0, fx0, fz0 = prev
        self._prev = (theta_s_dot, theta_s_ddot, f_x, f_z)
        if dt <= self.max_substep_s:
            # one substep (n = ceil(dt / h_max) = 1: the same numbers as below, fewer operations)
            n = 1
            h = dt
            dw = theta_s_dot - w0
            da = theta_s_ddot - a0
            dfx = f_x - fx0
            dfz = f_z - fz0
        else:
            n = int(math.ceil(dt / self.max_substep_s))
            h = dt / n
            # Input increments per substep (first-order hold).
            dw = (theta_s_dot - w0) / n
            da = (theta_s_ddot - a0) / n
            dfx = (f_x - fx0) / n
            dfz = (f_z - fz0) / n
        # n RK4 substeps (the stage derivative is :meth:`accel` rewritten in fewer
        # operations, equal up to float rounding: see kernels.brain_rk4_foh)
        th, om = _rk4(self.theta_b, self.theta_b_dot, n, h, w0, a0, fx0, fz0, dw, da, dfx, dfz,
                      self._step_const)
        self.theta_b = th
        self.theta_b_dot = om
        return th, om
