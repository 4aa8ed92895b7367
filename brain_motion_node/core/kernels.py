"""The per-sample arithmetic of the pipeline's hottest steps, on plain floats.

One source, two builds: run as Python this is the reference; ``scripts/setup.sh``
(through ``setup.py``) also compiles this same file with Cython (pure-Python mode,
the annotations below are C types there) into ``brain_motion_node.core._ckernels``. At
import, the end of this module rebinds its functions to the compiled build when that
exists and was made from this exact file (else the Python build stays). The node and
``evaluate`` import the same choice, so they stay identical sample for sample in any
installation.

The compiled build gives the same numbers as this module bit for bit (tested):
every expression keeps Python's evaluation order; doubles are IEEE binary64 in
both; ``sin``, ``cos``, ``exp`` and ``sqrt`` are the same libm calls CPython's
``math`` makes;
the C compiler is told not to fuse multiply-adds (``-ffp-contract=off``); division
keeps Python's check for zero (Cython's default ``cdivision=False``). Where they can
differ is on non-finite intermediates: ``math.sin(inf)`` raises in Python, C gives
NaN. The inputs are finite here (the pipeline rejects non-finite samples and clips
saturated ones) and the pipeline resets a model whose state went non-finite.

Functions (units of the callers: rad, rad/s, rad/s^2, m/s^2, s):

- :func:`brain_rk4_foh`: ``n`` RK4 substeps of the constrained 1-DOF brain model
  (:class:`~brain_motion_node.model.nonlinear.NonlinearBrainModel`);
  :func:`brain_rk4_foh3` the same for the three planes' models in one call
  (:class:`~brain_motion_node.model.planes.PlaneModels`).
- :func:`kalman_shared_update`, :func:`kalman_axis_step`: predict + Joseph update of
  the three per-axis [omega, alpha] filters, sharing one covariance or axis by axis
  (:class:`~brain_motion_node.core.estimation.SkullKinematicsFilter`).
- :func:`sdof_foh_coefficients`, :func:`damage_foh_coefficients`: the exact
  first-order-hold step of a damped mode for a new dt, and
  :func:`damage_modal_input`, :func:`damage_modal_step`: the modal input and one
  step of the three DAMAGE modes
  (:class:`~brain_motion_node.core.risk.OnlineDamage`).
- :func:`hic_best_start`: the best window start for one window end over a ring buffer
  (:class:`~brain_motion_node.core.risk.OnlineHic15`).
- :func:`iir2_run`: one pass of a second-order IIR section over a record (the offline CFC
  filters of :mod:`~brain_motion_node.core.signal`, in ``scipy.signal.lfilter``'s order of
  operations, so without importing scipy).
"""

from __future__ import annotations

# BEGIN python-imports (setup.py puts `import cython` and libc.math's cos, exp, sin, sqrt here
# for the compiled build: the same libm functions, called from C)
try:
    import cython
except ImportError:  # no Cython here: the Python build needs nothing from it
    class cython:  # noqa: N801  (stands in for the module where the code asks)
        compiled = False

        @staticmethod
        def boundscheck(_flag):
            return lambda f: f

        wraparound = boundscheck

        @staticmethod
        def cfunc(f):
            return f

        inline = cfunc
from math import cos, exp, sin, sqrt
# END python-imports

__all__ = ["brain_rk4_foh", "brain_rk4_foh3", "kalman_shared_update", "kalman_axis_step", "sdof_foh_coefficients",
           "damage_foh_coefficients", "damage_modal_input", "damage_modal_step",
           "hic_best_start", "iir2_run"]


@cython.cfunc
@cython.inline
def _brain_accel(t: cython.double, v: cython.double, w: cython.double, a: cython.double,
                 ww: cython.double, fx: cython.double, fz: cython.double, m: cython.double,
                 I: cython.double, dx: cython.double, dz: cython.double, k: cython.double,
                 c: cython.double, al: cython.double, be: cython.double, d2: cython.double,
                 ab2: cython.double, den0: cython.double, m2: cython.double) -> cython.double:
    """theta_b'' [rad/s^2] at theta_b = t, theta_b' = v; skull rate w (ww = w * w),
    acceleration a, specific force fx, fz. Constants as in :func:`brain_rk4_foh`.

    The model's theta_b'' rewritten with P = dx cos + dz sin, Q = dz cos - dx sin (so
    P^2 + Q^2 = dx^2 + dz^2): jx = al - Q, jz = be + P, rx = al t - P, rz = be t - Q,
    jx P + jz Q = A, jx rz - jz rx = d2 + B - t A, jx rx + jz rz = ab2 t - A + t B,
    jx^2 + jz^2 = ab2 + d2 + 2 B, with A = al P + be Q, B = be P - al Q: the same math as
    ``NonlinearBrainModel.accel`` in fewer operations (docs/model.md has the derivation).
    """
    s: cython.double = sin(t)
    co: cython.double = cos(t)
    P: cython.double = dx * co + dz * s
    Q: cython.double = dz * co - dx * s
    A: cython.double = al * P + be * Q
    B: cython.double = be * P - al * Q
    return (-k * t - c * v - I * a - m * (A * v * v + a * (d2 + B - t * A)
            - ww * (ab2 * t - A + t * B) + (al - Q) * fx + (be + P) * fz)) / (den0 + m2 * B)


@cython.cfunc
@cython.inline
def _rk4_plane(th: cython.double, om: cython.double, n: cython.Py_ssize_t, h: cython.double,
               w0: cython.double, a0: cython.double, fx0: cython.double, fz0: cython.double,
               dw: cython.double, da: cython.double, dfx: cython.double, dfz: cython.double,
               const: tuple) -> tuple[cython.double, cython.double]:
    """The substep loop of :func:`brain_rk4_foh` (shared with :func:`brain_rk4_foh3`)."""
    m: cython.double
    I: cython.double
    dx: cython.double
    dz: cython.double
    k: cython.double
    c: cython.double
    al: cython.double
    be: cython.double
    d2: cython.double
    ab2: cython.double
    den0: cython.double
    m2: cython.double
    m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2 = const
    i: cython.Py_ssize_t
    hh: cython.double = 0.5 * h
    h6: cython.double = h / 6.0
    wA: cython.double
    aA: cython.double
    xA: cython.double
    zA: cython.double
    wM: cython.double
    aM: cython.double
    xM: cython.double
    zM: cython.double
    wB: cython.double
    wwM: cython.double
    q1: cython.double
    q2: cython.double
    q3: cython.double
    q4: cython.double
    v2: cython.double
    v3: cython.double
    v4: cython.double
    for i in range(n):
        # inputs at the start (A), middle (M) and end (B) of the substep
        if i == 0:
            wA = w0
            aA = a0
            xA = fx0
            zA = fz0
        else:
            wA = w0 + dw * i
            aA = a0 + da * i
            xA = fx0 + dfx * i
            zA = fz0 + dfz * i
        wM = wA + 0.5 * dw
        aM = aA + 0.5 * da
        xM = xA + 0.5 * dfx
        zM = zA + 0.5 * dfz
        wwM = wM * wM
        wB = wA + dw
        q1 = _brain_accel(th, om, wA, aA, wA * wA, xA, zA,
                          m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2)
        v2 = om + hh * q1
        q2 = _brain_accel(th + hh * om, v2, wM, aM, wwM, xM, zM,
                          m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2)
        v3 = om + hh * q2
        q3 = _brain_accel(th + hh * v2, v3, wM, aM, wwM, xM, zM,
                          m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2)
        v4 = om + h * q3
        q4 = _brain_accel(th + h * v3, v4, wB, aA + da, wB * wB, xA + dfx, zA + dfz,
                          m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2)
        th, om = th + h6 * (om + 2.0 * v2 + 2.0 * v3 + v4), om + h6 * (q1 + 2.0 * q2 + 2.0 * q3 + q4)
    return th, om


def brain_rk4_foh(th: cython.double, om: cython.double, n: cython.Py_ssize_t, h: cython.double,
                  w0: cython.double, a0: cython.double, fx0: cython.double, fz0: cython.double,
                  dw: cython.double, da: cython.double, dfx: cython.double, dfz: cython.double,
                  const: tuple) -> tuple:
    """``n`` RK4 substeps of length ``h`` [s] from ``(th [rad], om [rad/s])``.

    Inputs held first-order: skull rate ``w``, skull acceleration ``a``, specific force
    ``fx``, ``fz`` start at ``w0, a0, fx0, fz0`` and grow by ``dw, da, dfx, dfz`` per
    substep. ``const = (m, I, dx, dz, k, c, al, be, d2, ab2, den0, m2)`` with
    ``d2 = dx^2 + dz^2``, ``ab2 = al^2 + be^2``, ``den0 = I + m (ab2 + d2)``, ``m2 = 2 m``.
    Returns ``(theta_b, theta_b_dot)`` at the end.
    """
    return _rk4_plane(th, om, n, h, w0, a0, fx0, fz0, dw, da, dfx, dfz, const)


def brain_rk4_foh3(s: tuple, n: cython.Py_ssize_t, h: cython.double, u0: tuple, du: tuple,
                   c0: tuple, c1: tuple, c2: tuple) -> tuple:
    """:func:`brain_rk4_foh` for the three planes' models in one call (model/planes.py).

    ``s = (theta, theta_dot)`` of plane 0, 1, 2 (6 floats); ``u0``, ``du``: per plane the
    start inputs ``(w0, a0, fx0, fz0)`` and their increments per substep (12 floats each);
    ``c0, c1, c2``: each plane's ``const``. Returns the 6 floats of the new states, each
    plane exactly (bit for bit) what :func:`brain_rk4_foh` gives it.
    """
    t0: cython.double
    o0: cython.double
    t1: cython.double
    o1: cython.double
    t2: cython.double
    o2: cython.double
    t0, o0 = _rk4_plane(s[0], s[1], n, h, u0[0], u0[1], u0[2], u0[3],
                        du[0], du[1], du[2], du[3], c0)
    t1, o1 = _rk4_plane(s[2], s[3], n, h, u0[4], u0[5], u0[6], u0[7],
                        du[4], du[5], du[6], du[7], c1)
    t2, o2 = _rk4_plane(s[4], s[5], n, h, u0[8], u0[9], u0[10], u0[11],
                        du[8], du[9], du[10], du[11], c2)
    return t0, o0, t1, o1, t2, o2


@cython.cfunc
@cython.inline
def _clamp_covariance(p00: cython.double, p01: cython.double, p11: cython.double,
                      floor: cython.double, ceil: cython.double
                      ) -> tuple[cython.double, cython.double, cython.double]:
    """Diagonal into [floor, ceil], off-diagonal into +-sqrt(p00 p11): P stays positive
    semi-definite and bounded (a predict-only run must not overflow)."""
    lim: cython.double
    if p00 < floor:
        p00 = floor
    elif p00 > ceil:
        p00 = ceil
    if p11 < floor:
        p11 = floor
    elif p11 > ceil:
        p11 = ceil
    lim = sqrt(p00 * p11)
    if p01 > lim:
        p01 = lim
    elif p01 < -lim:
        p01 = -lim
    return p00, p01, p11


@cython.cfunc
@cython.inline
def _predict_covariance(dt: cython.double, q00: cython.double, q01: cython.double,
                        q11: cython.double, p00: cython.double, p01: cython.double,
                        p11: cython.double
                        ) -> tuple[cython.double, cython.double, cython.double]:
    """P = F P F' + Q(dt) for F = [[1, dt], [0, 1]]."""
    return (p00 + 2.0 * dt * p01 + dt * dt * p11 + q00, p01 + dt * p11 + q01, p11 + q11)


@cython.cfunc
@cython.inline
def _kalman_covariance(dt: cython.double, q00: cython.double, q01: cython.double,
                       q11: cython.double, r: cython.double, p00: cython.double,
                       p01: cython.double, p11: cython.double, floor: cython.double,
                       ceil: cython.double
                       ) -> tuple[cython.double, cython.double, cython.double, cython.double,
                                  cython.double]:
    """Predict P over dt, the gain for a measurement of omega with variance r, the
    Joseph-form update (I-KH) P (I-KH)' + K r K', then :func:`_clamp_covariance`.
    Returns ``(k0, k1, p00, p01, p11)``."""
    s: cython.double
    k0: cython.double
    k1: cython.double
    m: cython.double
    n00: cython.double
    n01: cython.double
    n11: cython.double
    p00, p01, p11 = _predict_covariance(dt, q00, q01, q11, p00, p01, p11)
    s = p00 + r
    k0 = p00 / s
    k1 = p01 / s
    m = 1.0 - k0
    n00 = m * m * p00 + r * k0 * k0
    n01 = m * (p01 - k1 * p00) + r * k0 * k1
    n11 = k1 * k1 * p00 - 2.0 * k1 * p01 + p11 + r * k1 * k1
    n00, n01, n11 = _clamp_covariance(n00, n01, n11, floor, ceil)
    return k0, k1, n00, n01, n11


def kalman_shared_update(dt: cython.double, q00: cython.double, q01: cython.double,
                         q11: cython.double, r: cython.double, p00: cython.double,
                         p01: cython.double, p11: cython.double, floor: cython.double,
                         ceil: cython.double, x: tuple, z0: cython.double, z1: cython.double,
                         z2: cython.double) -> tuple:
    """One step of three [omega, alpha] Kalman filters with a shared covariance.

    Constant-alpha model x' = [[1, dt], [0, 1]] x, process noise ``(q00, q01, q11)``
    of Q(dt), measurement omega with variance ``r`` [rad^2/s^2] on every axis;
    ``(p00, p01, p11)`` the shared posterior covariance, ``x = (omega x, y, z,
    alpha x, y, z)`` the states, ``z0, z1, z2`` the gyro [rad/s] (all finite).
    The covariance recursion does not depend on the data, so sharing it gives each axis
    exactly what :func:`kalman_axis_step` would.

    Returns ``(x_new, p_new, innovation)``: the 6-tuple of states, the covariance as
    the filter stores it ``(p00 x3, p01 x3, p11 x3)`` and the three innovations.
    """
    k0: cython.double
    k1: cython.double
    n00: cython.double
    n01: cython.double
    n11: cython.double
    wx: cython.double
    wy: cython.double
    wz: cython.double
    ax: cython.double
    ay: cython.double
    az: cython.double
    w: cython.double
    y0: cython.double
    y1: cython.double
    y2: cython.double
    k0, k1, n00, n01, n11 = _kalman_covariance(dt, q00, q01, q11, r, p00, p01, p11, floor, ceil)
    wx, wy, wz, ax, ay, az = x
    w = wx + dt * ax
    y0 = z0 - w
    wx = w + k0 * y0
    ax = ax + k1 * y0
    w = wy + dt * ay
    y1 = z1 - w
    wy = w + k0 * y1
    ay = ay + k1 * y1
    w = wz + dt * az
    y2 = z2 - w
    wz = w + k0 * y2
    az = az + k1 * y2
    return ((wx, wy, wz, ax, ay, az), (n00, n00, n00, n01, n01, n01, n11, n11, n11),
            (y0, y1, y2))


def kalman_axis_step(dt: cython.double, q00: cython.double, q01: cython.double,
                     q11: cython.double, r: cython.double, p00: cython.double,
                     p01: cython.double, p11: cython.double, floor: cython.double,
                     ceil: cython.double, w: cython.double, a: cython.double,
                     z: cython.double, update: cython.bint) -> tuple:
    """One [omega, alpha] filter (one axis): predict over dt, then, if ``update``, the
    Joseph-form update with the gyro ``z`` [rad/s] of variance ``r``; else the prior is the
    posterior (a saturated or non-finite channel). Arguments as in
    :func:`kalman_shared_update`. Returns ``(omega, alpha, p00, p01, p11, innovation)``
    (innovation 0 without an update)."""
    k0: cython.double
    k1: cython.double
    y: cython.double = 0.0
    if update:
        k0, k1, p00, p01, p11 = _kalman_covariance(dt, q00, q01, q11, r, p00, p01, p11,
                                                   floor, ceil)
        w = w + dt * a
        y = z - w
        w = w + k0 * y
        a = a + k1 * y
    else:
        w = w + dt * a
        p00, p01, p11 = _predict_covariance(dt, q00, q01, q11, p00, p01, p11)
        p00, p01, p11 = _clamp_covariance(p00, p01, p11, floor, ceil)
    return w, a, p00, p01, p11, y


def sdof_foh_coefficients(omega_n_rad_s: cython.double, zeta: cython.double,
                          h_s: cython.double) -> tuple:
    """Exact first-order-hold step of q'' + 2 zeta w q' + w^2 q = u, in closed form.

    Returns ``(p11, p12, p21, p22, g0a, g0b, g1a, g1b)`` such that::

        [q, q'][k+1] = P [q, q'][k] + [g0a, g0b] u[k] + [g1a, g1b] u[k+1]

    for u linear between the samples (0 < zeta < 1).  With s = zeta w,
    wd = w sqrt(1 - zeta^2), A = [[0, 1], [-w^2, -2 s]], B = [0, 1]':
    P = e^{A h} (damped cosine/sine), G_hold = A^-1 (P - I) B,
    G1 = (A^-1 G_hold) / h - A^-1 B, G0 = G_hold - G1 (same as
    :func:`foh_discretize`, which the tests compare it with).
    """
    w2: cython.double
    sg: cython.double
    wd: cython.double
    e: cython.double
    c: cython.double
    sn: cython.double
    p11: cython.double
    p12: cython.double
    p21: cython.double
    p22: cython.double
    ha: cython.double
    hb: cython.double
    g1a: cython.double
    g1b: cython.double
    w2 = omega_n_rad_s * omega_n_rad_s
    sg = zeta * omega_n_rad_s
    wd = omega_n_rad_s * sqrt(1.0 - zeta * zeta)
    e = exp(-sg * h_s)
    c = cos(wd * h_s)
    sn = sin(wd * h_s)
    p11 = e * (c + sg / wd * sn)
    p12 = e * sn / wd
    p21 = -e * w2 / wd * sn
    p22 = e * (c - sg / wd * sn)
    # A^-1 = [[-2 s / w^2, -1 / w^2], [1, 0]]
    ha = (-2.0 * sg * p12 - (p22 - 1.0)) / w2     # A^-1 (P - I) B
    hb = p12
    g1a = ((-2.0 * sg * ha - hb) / w2) / h_s + 1.0 / w2
    g1b = ha / h_s
    return p11, p12, p21, p22, ha - g1a, hb - g1b, g1a, g1b


def damage_foh_coefficients(w1: cython.double, z1: cython.double, w2: cython.double,
                            z2: cython.double, w3: cython.double, z3: cython.double,
                            h_s: cython.double) -> tuple:
    """The 24 coefficients of :func:`sdof_foh_coefficients` for the three DAMAGE modes
    (natural frequencies ``w*`` [rad/s], damping ratios ``z*``), mode after mode."""
    return (sdof_foh_coefficients(w1, z1, h_s) + sdof_foh_coefficients(w2, z2, h_s)
            + sdof_foh_coefficients(w3, z3, h_s))


@cython.cfunc
@cython.inline
def _modal_input(V: tuple, alpha_x: cython.double, alpha_y: cython.double,
                 alpha_z: cython.double) -> tuple[cython.double, cython.double, cython.double]:
    """V' alpha: the DAMAGE modal input of an angular acceleration (V row by row)."""
    v00: cython.double
    v01: cython.double
    v02: cython.double
    v10: cython.double
    v11: cython.double
    v12: cython.double
    v20: cython.double
    v21: cython.double
    v22: cython.double
    v00, v01, v02, v10, v11, v12, v20, v21, v22 = V
    return (v00 * alpha_x + v10 * alpha_y + v20 * alpha_z,
            v01 * alpha_x + v11 * alpha_y + v21 * alpha_z,
            v02 * alpha_x + v12 * alpha_y + v22 * alpha_z)


def damage_modal_input(V: tuple, alpha_x: cython.double, alpha_y: cython.double,
                       alpha_z: cython.double) -> tuple:
    """The modal input ``V' alpha`` [m/s^2] of :func:`damage_modal_step` (its first sample)."""
    return _modal_input(V, alpha_x, alpha_y, alpha_z)


def damage_modal_step(coef: tuple, q: tuple, u0: tuple, V: tuple, alpha_x: cython.double,
                      alpha_y: cython.double, alpha_z: cython.double) -> tuple:
    """One first-order-hold step of the three decoupled DAMAGE modes.

    ``coef``: the 24 per-mode coefficients of :func:`~brain_motion_node.core.risk.sdof_foh_coefficients`
    for this dt, mode after mode; ``q = (q1, q1', q2, q2', q3, q3')`` the modal state
    [m, m/s]; ``u0`` the modal input at the previous sample [m/s^2]; ``V`` the 3x3
    orthonormal mode matrix row by row (delta = V q); ``alpha_*`` the head angular
    acceleration at this sample [rad/s^2, used as m/s^2]. Returns
    ``(q_new, u_new, |q_new|^2)`` with ``u_new = V' alpha`` the modal input.
    """
    m1: cython.double
    m2: cython.double
    m3: cython.double
    a11: cython.double
    a12: cython.double
    a21: cython.double
    a22: cython.double
    a0a: cython.double
    a0b: cython.double
    a1a: cython.double
    a1b: cython.double
    b11: cython.double
    b12: cython.double
    b21: cython.double
    b22: cython.double
    b0a: cython.double
    b0b: cython.double
    b1a: cython.double
    b1b: cython.double
    c11: cython.double
    c12: cython.double
    c21: cython.double
    c22: cython.double
    c0a: cython.double
    c0b: cython.double
    c1a: cython.double
    c1b: cython.double
    q1: cython.double
    r1: cython.double
    q2: cython.double
    r2: cython.double
    q3: cython.double
    r3: cython.double
    u1: cython.double
    u2: cython.double
    u3: cython.double
    n1: cython.double
    n2: cython.double
    n3: cython.double
    (a11, a12, a21, a22, a0a, a0b, a1a, a1b,
     b11, b12, b21, b22, b0a, b0b, b1a, b1b,
     c11, c12, c21, c22, c0a, c0b, c1a, c1b) = coef
    m1, m2, m3 = _modal_input(V, alpha_x, alpha_y, alpha_z)
    q1, r1, q2, r2, q3, r3 = q
    u1, u2, u3 = u0
    n1 = a11 * q1 + a12 * r1 + a0a * u1 + a1a * m1
    r1 = a21 * q1 + a22 * r1 + a0b * u1 + a1b * m1
    n2 = b11 * q2 + b12 * r2 + b0a * u2 + b1a * m2
    r2 = b21 * q2 + b22 * r2 + b0b * u2 + b1b * m2
    n3 = c11 * q3 + c12 * r3 + c0a * u3 + c1a * m3
    r3 = c21 * q3 + c22 * r3 + c0b * u3 + c1b * m3
    return (n1, r1, n2, r2, n3, r3), (m1, m2, m3), n1 * n1 + n2 * n2 + n3 * n3


@cython.boundscheck(False)
@cython.wraparound(False)
def hic_best_start(tb: cython.double[:], Sb: cython.double[:], s0: cython.Py_ssize_t,
                   m: cython.Py_ssize_t, t2: cython.double, S2: cython.double) -> tuple:
    """Best HIC window start for the window end ``(t2 [s], S2 [g s])``.

    ``tb[s0:s0 + m]``, ``Sb[s0:s0 + m]``: stamps and cumulative integrals of a [g s] of
    the buffered window starts (caller guarantees the bounds). HIC of a window is
    ``dS^2.5 / w^1.5 = sqrt(dS^5 / w^3)`` with ``dS = max(S2 - S1, 0)``, ``w = t2 - t1``.
    Returns ``(hic [g^2.5 s], index)`` of the first maximum (``(0.0, -1)`` if m == 0).
    """
    best2: cython.double = -1.0
    ibest: cython.Py_ssize_t = -1
    j: cython.Py_ssize_t
    dS: cython.double
    w: cython.double
    h2: cython.double
    for j in range(s0, s0 + m):
        dS = S2 - Sb[j]
        if dS < 0.0:
            dS = 0.0
        w = t2 - tb[j]
        h2 = dS * dS
        h2 = h2 * h2
        h2 = h2 * dS
        h2 = h2 / (w * w * w)
        if h2 > best2:
            best2 = h2
            ibest = j - s0
    if ibest < 0:
        return 0.0, -1
    return sqrt(best2), ibest


@cython.boundscheck(False)
@cython.wraparound(False)
def iir2_run(x: cython.double[:], y: cython.double[:], b0: cython.double, b1: cython.double,
             b2: cython.double, a1: cython.double, a2: cython.double, z0: cython.double,
             z1: cython.double) -> tuple:
    """``y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2]`` over ``x`` (any
    unit), transposed direct form II from the delays ``(z0, z1)``, written into ``y`` (the
    same length). Returns the final delays. The operations and their order are those of
    ``scipy.signal.lfilter`` (its C loop, a[0] = 1), so the values are the same bit for bit
    (tests/test_signal.py)."""
    k: cython.Py_ssize_t
    n: cython.Py_ssize_t = x.shape[0]
    xn: cython.double
    yn: cython.double
    for k in range(n):
        xn = x[k]
        yn = z0 + b0 * xn
        y[k] = yn
        z0 = z1 + xn * b1 - yn * a1
        z1 = xn * b2 - yn * a2
    return z0, z1


# -- which build the package uses ---------------------------------------------------------

#: The Python build of each kernel (the reference the compiled one is tested against).
PURE = {name: globals()[name] for name in __all__}
#: True when the functions of this module are the compiled build.
COMPILED = bool(cython.compiled)
#: Why the Python build is in use ("" when compiled).
WHY_PURE = ""


def _use_compiled_build() -> str:
    """Rebind the kernels to ``_ckernels`` if it was compiled from this very file.

    Returns "" on success, else the reason the Python build stays.
    """
    import hashlib
    import importlib
    import os
    from pathlib import Path

    if os.environ.get("BRAIN_MOTION_PURE_PYTHON", "") not in ("", "0"):
        return "BRAIN_MOTION_PURE_PYTHON is set"
    try:
        ext = importlib.import_module(__name__.rpartition(".")[0] + "._ckernels")
    except ImportError:
        return "no compiled build (_ckernels) is installed"
    here = Path(__file__)
    try:
        built_from = (here.parent / "_ckernels.sha256").read_text().split()[0]
    except (OSError, IndexError):
        return "the compiled build has no _ckernels.sha256 beside it"
    if built_from != hashlib.sha256(here.read_bytes()).hexdigest():
        # an editable install whose kernels.py changed after the build: never run stale code
        return "the compiled build is stale (kernels.py changed since; rerun scripts/setup.sh)"
    g = globals()
    for name in __all__:
        g[name] = getattr(ext, name)
    return ""


if not COMPILED:
    WHY_PURE = _use_compiled_build()
    COMPILED = WHY_PURE == ""


def describe() -> str:
    """Which build is in use, for logs and reports: "compiled" or "python (<why>)"."""
    return "compiled" if COMPILED else f"python ({WHY_PURE})"
