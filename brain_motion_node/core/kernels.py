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
- :func:`hic_update`: one sample of the online HIC (its window scan over a ring buffer
  of window starts), its state in one array (:class:`~brain_motion_node.core.risk.OnlineHic15`).
- :func:`quiet_run`: the pipeline's common case (a valid sample on a steady timeline, no
  impact open or starting) over a run of samples, the state of the per-sample classes in
  C locals (:meth:`~brain_motion_node.core.pipeline.Pipeline.process_run`).
- :func:`brain_pec_run`: the nonlinear brain model of identification's brain layer over
  impacts and parameter sets (``identification/brain_layer.py``, ``_nonlinear_full``).
- :func:`iir2_run`: one pass of a second-order IIR section over a record (the offline CFC
  filters of :mod:`~brain_motion_node.core.signal`, in ``scipy.signal.lfilter``'s order of
  operations, so without importing scipy).
"""

from __future__ import annotations

# BEGIN python-imports (setup.py puts `import cython` and libc.math's ceil, cos, exp, log, sin,
# sqrt and round (as c_round) here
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

        inline = cclass = cfunc
        double = longlong = bint = None  # the C types of QuietState's fields

        @staticmethod
        def declare(*_args, **_kwargs):
            return None
from math import ceil, cos, exp, log, sin, sqrt
c_round = round  # the compiled build has libm's round (halves away from 0): see _round_even
# END python-imports

__all__ = ["brain_rk4_foh", "brain_rk4_foh3", "kalman_shared_update", "kalman_axis_step", "sdof_foh_coefficients",
           "damage_foh_coefficients", "damage_modal_input", "damage_modal_step",
           "hic_update", "iir2_run", "brain_pec_run", "QuietState", "quiet_load", "quiet_store", "quiet_run", "gaps_steady_run",
           "imu_burst_columns", "brain_state_batch_cdr", "sequence_run", "take_queued", "rows_view", "node_burst", "channel_burst", "wait_burst"]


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
    """:func:`_sdof_foh` (the docstring is there), as a tuple of 8 floats."""
    return _sdof_foh(omega_n_rad_s, zeta, h_s)


@cython.cfunc
@cython.inline
def _sdof_foh(omega_n_rad_s: cython.double, zeta: cython.double, h_s: cython.double
              ) -> tuple[cython.double, cython.double, cython.double, cython.double,
                         cython.double, cython.double, cython.double, cython.double]:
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
def hic_update(buf: cython.double[:], t_s: cython.double, a_g: cython.double) -> cython.int:
    """One sample of ``OnlineHic15.update`` (``risk/hic_criterion.py``, whose numpy pass does
    the same operations) on its state, all in the one array ``buf`` (one buffer to
    acquire per call): ``buf[0:11] = [t_last, a_last, S, hic, t1, t2, window, samples
    written, starts buffered (the last ones written), cap, has_last]`` (counts exact as
    doubles), then the doubled rings of the window starts' stamps ``buf[11:11 + 2 cap]``
    and cumulative integrals ``buf[11 + 2 cap:11 + 4 cap]``; the stamp ``t_s`` [s] and
    resultant acceleration ``a_g`` [g]. Returns 0, 1 (``t_s`` not after the last stamp:
    nothing changed) or 2 (more than ``cap`` starts in a window: nothing written to the
    rings)."""
    n: cython.Py_ssize_t = cython.cast(cython.Py_ssize_t, buf[7])
    m: cython.Py_ssize_t = cython.cast(cython.Py_ssize_t, buf[8])
    cap: cython.Py_ssize_t = cython.cast(cython.Py_ssize_t, buf[9])
    T: cython.Py_ssize_t = 11  # the stamps' ring
    A: cython.Py_ssize_t = 11 + 2 * cap  # the integrals' ring
    S: cython.double = buf[2]
    dt: cython.double
    if buf[10] != 0.0:
        dt = t_s - buf[0]
        if not dt > 0.0:
            return 1
        S = S + 0.5 * (a_g + buf[1]) * dt
    buf[0] = t_s
    buf[1] = a_g
    buf[2] = S
    buf[10] = 1.0
    t_min: cython.double = t_s - buf[6]
    while m > 0 and buf[T + (n - m) % cap] < t_min:
        m -= 1
    best: cython.double = buf[3]
    s0: cython.Py_ssize_t
    j: cython.Py_ssize_t
    ibest: cython.Py_ssize_t = -1
    best2: cython.double = -1.0
    dS: cython.double
    w: cython.double
    h2: cython.double
    h: cython.double
    if m > 0:
        s0 = (n - m) % cap
        for j in range(s0, s0 + m):
            dS = S - buf[A + j]
            if dS < 0.0:
                dS = 0.0
            w = t_s - buf[T + j]
            h2 = dS * dS
            h2 = h2 * h2
            h2 = h2 * dS
            h2 = h2 / (w * w * w)
            if h2 > best2:
                best2 = h2
                ibest = j
        if ibest >= 0:
            h = sqrt(best2)
            if h > best:
                buf[3] = h
                buf[4] = buf[T + ibest]
                buf[5] = t_s
    if m + 1 > cap:
        buf[8] = m
        return 2
    p: cython.Py_ssize_t = n % cap
    buf[T + p] = t_s
    buf[T + p + cap] = t_s
    buf[A + p] = S
    buf[A + p + cap] = S
    buf[7] = n + 1
    buf[8] = m + 1
    return 0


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


# -- the brain layer of identification (identification/brain_layer.py) -------------------

@cython.cfunc
@cython.inline
def _brain_accel_full(th: cython.double, om: cython.double, w: cython.double,
                      a: cython.double, fx: cython.double, fz: cython.double,
                      k: cython.double, c: cython.double, dx: cython.double,
                      dz: cython.double, k3: cython.double, c2: cython.double,
                      m: cython.double, inertia: cython.double, al: cython.double,
                      be: cython.double, d2: cython.double, ab2: cython.double,
                      has_nl: cython.bint) -> cython.double:
    """``brain_layer._accel_full`` of one parameter set and one sample (its expressions, in
    numpy's order of operations)."""
    sn: cython.double = sin(th)
    co: cython.double = cos(th)
    u: cython.double = dx * sn - dz * co
    v: cython.double = dx * co + dz * sn
    jx: cython.double = al + u
    jz: cython.double = be + v
    A: cython.double = al * u + be * v
    B: cython.double = be * u - al * v
    br: cython.double = (a * (A + th * B + d2) - B * om * om - w * w * (th * (ab2 + A) + B)
                         + jx * fx + jz * fz)
    rhs: cython.double = -k * th - c * om - inertia * a - m * br
    if has_nl:
        rhs = rhs - k3 * th * th * th - c2 * abs(om) * om
    return rhs / (inertia + m * (jx * jx + jz * jz))


@cython.boundscheck(False)
@cython.wraparound(False)
def brain_pec_run(out: cython.double[:, :, ::1], v: cython.double[:, :, ::1],
                  w: cython.double[:, ::1], a: cython.double[:, ::1],
                  fx: cython.double[:, ::1], fz: cython.double[:, ::1],
                  th_eq: cython.double[:, ::1], par: cython.double[:, ::1],
                  m: cython.double, inertia: cython.double, al: cython.double,
                  be: cython.double, has_nl: cython.bint) -> None:
    """``brain_layer._nonlinear_full`` without library terms: ``theta_b - theta_eq`` of the
    nonlinear constrained brain model (plus ``k3``, ``c2``) into ``out`` (S, M, N) [rad],
    the exact FOH step of the linearised model carrying the state and the remainder of the
    full equation of motion as its extra input, predictor-corrector (PEC).

    ``v`` (S, M, N): the linear model's input [rad/s^2]; ``w``, ``a``, ``fx``, ``fz``
    (M, N): skull sagittal angular velocity [rad/s] and acceleration [rad/s^2], specific
    force at the CG [m/s^2]; ``th_eq`` (S, M): the equilibria [rad]; ``par`` (S, 16) per
    parameter set: the FOH step ``e11 e12 e21 e22 b00 b01 b10 b11``, ``a0`` [1/s^2], ``a1``
    [1/s], ``k c d_x d_z k3 c2``; ``m`` [kg], ``inertia`` [kg m^2], ``al``, ``be`` [m]: the
    prior's; ``has_nl``: any set has ``k3`` or ``c2``. The numpy version loops over the N
    steps with (S, M) arrays: the same operations in the same order, per element."""
    S: cython.Py_ssize_t = out.shape[0]
    M: cython.Py_ssize_t = out.shape[1]
    N: cython.Py_ssize_t = out.shape[2]
    s: cython.Py_ssize_t
    j: cython.Py_ssize_t
    i: cython.Py_ssize_t
    e11: cython.double
    e12: cython.double
    e21: cython.double
    e22: cython.double
    b00: cython.double
    b01: cython.double
    b10: cython.double
    b11: cython.double
    a0: cython.double
    a1: cython.double
    k: cython.double
    c: cython.double
    dx: cython.double
    dz: cython.double
    k3: cython.double
    c2: cython.double
    d2: cython.double
    ab2: cython.double = al * al + be * be
    te: cython.double
    phi: cython.double
    om: cython.double
    r0: cython.double
    r1: cython.double
    u0: cython.double
    v1: cython.double
    base_p: cython.double
    base_o: cython.double
    p_phi: cython.double
    p_om: cython.double
    for s in range(S):
        e11 = par[s, 0]
        e12 = par[s, 1]
        e21 = par[s, 2]
        e22 = par[s, 3]
        b00 = par[s, 4]
        b01 = par[s, 5]
        b10 = par[s, 6]
        b11 = par[s, 7]
        a0 = par[s, 8]
        a1 = par[s, 9]
        k = par[s, 10]
        c = par[s, 11]
        dx = par[s, 12]
        dz = par[s, 13]
        k3 = par[s, 14]
        c2 = par[s, 15]
        d2 = dx * dx + dz * dz
        for j in range(M):
            te = th_eq[s, j]
            phi = 0.0
            om = 0.0
            out[s, j, 0] = 0.0
            r0 = _brain_accel_full(te + phi, om, w[j, 0], a[j, 0], fx[j, 0], fz[j, 0], k, c,
                                   dx, dz, k3, c2, m, inertia, al, be, d2, ab2, has_nl) \
                - (-a0 * phi - a1 * om + v[s, j, 0])
            for i in range(1, N):
                u0 = v[s, j, i - 1] + r0
                base_p = e11 * phi + e12 * om + b00 * u0
                base_o = e21 * phi + e22 * om + b01 * u0
                v1 = v[s, j, i]
                p_phi = base_p + b10 * (v1 + r0)
                p_om = base_o + b11 * (v1 + r0)
                r1 = _brain_accel_full(te + p_phi, p_om, w[j, i], a[j, i], fx[j, i], fz[j, i],
                                       k, c, dx, dz, k3, c2, m, inertia, al, be, d2, ab2,
                                       has_nl) - (-a0 * p_phi - a1 * p_om + v1)
                phi = base_p + b10 * (v1 + r1)
                om = base_o + b11 * (v1 + r1)
                r0 = r1
                out[s, j, i] = phi


# -- the quiet-sample fast path of the pipeline (core/pipeline.py, Pipeline.process_run) ------

_SEG_EPS = 1e-9  # core/impacts.py _EPS_S: stamp rounding of the segmenter's time tests


@cython.cfunc
@cython.inline
def _round_even(x: cython.double) -> cython.double:
    """Python's ``round(x)`` of a finite float (halves to even), as CPython computes it."""
    r: cython.double = c_round(x)
    if abs(x - r) == 0.5:
        r = 2.0 * c_round(x / 2.0)
    return r


@cython.cfunc
@cython.inline
def _fin(x: cython.double) -> cython.bint:
    """x is finite (x - x is 0.0 for a finite x, NaN for inf and NaN), in both builds."""
    return x - x == 0.0



@cython.cclass
class QuietState:
    """The state of :func:`quiet_run` between its calls: the pipeline's common-case state
    (``Pipeline._fast_args``'s ``st`` and the kernel's result) as C numbers in the compiled
    build, so a run of a few samples (the node's bursts) neither gathers ~20 attributes nor
    makes ~60 floats and a dozen tuples per call. :func:`quiet_load` fills it from the
    per-sample classes, :func:`quiet_store` gives back what they hold; between the two the
    pipeline keeps its classes and this in step (``Pipeline._sync``)."""

    last = cython.declare(cython.longlong, visibility="public")
    hold = cython.declare(cython.longlong, visibility="public")
    has_clips = cython.declare(cython.bint, visibility="public")
    d_new = cython.declare(cython.bint, visibility="public")
    vm_ok = cython.declare(cython.bint, visibility="public")
    d_c = cython.declare(object, visibility="public")
    q_c = cython.declare(object, visibility="public")
    memo = cython.declare(object, visibility="public")
    seg_t = cython.declare(cython.double, visibility="public")
    gb0 = cython.declare(cython.double, visibility="public")
    gb1 = cython.declare(cython.double, visibility="public")
    gb2 = cython.declare(cython.double, visibility="public")
    b0 = cython.declare(cython.double, visibility="public")
    b1 = cython.declare(cython.double, visibility="public")
    b2 = cython.declare(cython.double, visibility="public")
    wx = cython.declare(cython.double, visibility="public")
    wy = cython.declare(cython.double, visibility="public")
    wz = cython.declare(cython.double, visibility="public")
    ax = cython.declare(cython.double, visibility="public")
    ay = cython.declare(cython.double, visibility="public")
    az = cython.declare(cython.double, visibility="public")
    P00x = cython.declare(cython.double, visibility="public")
    P00y = cython.declare(cython.double, visibility="public")
    P00z = cython.declare(cython.double, visibility="public")
    P01x = cython.declare(cython.double, visibility="public")
    P01y = cython.declare(cython.double, visibility="public")
    P01z = cython.declare(cython.double, visibility="public")
    P11x = cython.declare(cython.double, visibility="public")
    P11y = cython.declare(cython.double, visibility="public")
    P11z = cython.declare(cython.double, visibility="public")
    i0x = cython.declare(cython.double, visibility="public")
    i0y = cython.declare(cython.double, visibility="public")
    i0z = cython.declare(cython.double, visibility="public")
    th0 = cython.declare(cython.double, visibility="public")
    om0 = cython.declare(cython.double, visibility="public")
    th1 = cython.declare(cython.double, visibility="public")
    om1 = cython.declare(cython.double, visibility="public")
    th2 = cython.declare(cython.double, visibility="public")
    om2 = cython.declare(cython.double, visibility="public")
    pu0 = cython.declare(cython.double, visibility="public")
    pu1 = cython.declare(cython.double, visibility="public")
    pu2 = cython.declare(cython.double, visibility="public")
    pu3 = cython.declare(cython.double, visibility="public")
    pu4 = cython.declare(cython.double, visibility="public")
    pu5 = cython.declare(cython.double, visibility="public")
    pu6 = cython.declare(cython.double, visibility="public")
    pu7 = cython.declare(cython.double, visibility="public")
    pu8 = cython.declare(cython.double, visibility="public")
    pu9 = cython.declare(cython.double, visibility="public")
    pu10 = cython.declare(cython.double, visibility="public")
    pu11 = cython.declare(cython.double, visibility="public")
    q1 = cython.declare(cython.double, visibility="public")
    r1 = cython.declare(cython.double, visibility="public")
    q2 = cython.declare(cython.double, visibility="public")
    r2 = cython.declare(cython.double, visibility="public")
    q3 = cython.declare(cython.double, visibility="public")
    r3 = cython.declare(cython.double, visibility="public")
    mu1 = cython.declare(cython.double, visibility="public")
    mu2 = cython.declare(cython.double, visibility="public")
    mu3 = cython.declare(cython.double, visibility="public")
    d2 = cython.declare(cython.double, visibility="public")
    pk2 = cython.declare(cython.double, visibility="public")
    dd_dt = cython.declare(cython.double, visibility="public")
    a11 = cython.declare(cython.double, visibility="public")
    a12 = cython.declare(cython.double, visibility="public")
    a21 = cython.declare(cython.double, visibility="public")
    a22 = cython.declare(cython.double, visibility="public")
    a0a = cython.declare(cython.double, visibility="public")
    a0b = cython.declare(cython.double, visibility="public")
    a1a = cython.declare(cython.double, visibility="public")
    a1b = cython.declare(cython.double, visibility="public")
    e11 = cython.declare(cython.double, visibility="public")
    e12 = cython.declare(cython.double, visibility="public")
    e21 = cython.declare(cython.double, visibility="public")
    e22 = cython.declare(cython.double, visibility="public")
    e0a = cython.declare(cython.double, visibility="public")
    e0b = cython.declare(cython.double, visibility="public")
    e1a = cython.declare(cython.double, visibility="public")
    e1b = cython.declare(cython.double, visibility="public")
    c11 = cython.declare(cython.double, visibility="public")
    c12 = cython.declare(cython.double, visibility="public")
    c21 = cython.declare(cython.double, visibility="public")
    c22 = cython.declare(cython.double, visibility="public")
    c0a = cython.declare(cython.double, visibility="public")
    c0b = cython.declare(cython.double, visibility="public")
    c1a = cython.declare(cython.double, visibility="public")
    c1b = cython.declare(cython.double, visibility="public")
    qq_dt = cython.declare(cython.double, visibility="public")
    q00 = cython.declare(cython.double, visibility="public")
    q01 = cython.declare(cython.double, visibility="public")
    q11 = cython.declare(cython.double, visibility="public")
    vm_dt = cython.declare(cython.double, visibility="public")
    vm_r0 = cython.declare(cython.double, visibility="public")
    vm_r1 = cython.declare(cython.double, visibility="public")
    vm_r2 = cython.declare(cython.double, visibility="public")
    ra = cython.declare(cython.double, visibility="public")
    ra_c = cython.declare(cython.double, visibility="public")
    ra_a = cython.declare(cython.double, visibility="public")
    pv = cython.declare(cython.double, visibility="public")
    pv_c = cython.declare(cython.double, visibility="public")
    pv_a = cython.declare(cython.double, visibility="public")
    hw0 = cython.declare(cython.double, visibility="public")
    hw1 = cython.declare(cython.double, visibility="public")
    hw2 = cython.declare(cython.double, visibility="public")
    la0 = cython.declare(cython.double, visibility="public")
    la1 = cython.declare(cython.double, visibility="public")
    la2 = cython.declare(cython.double, visibility="public")
    et = cython.declare(cython.double, visibility="public")

    def __init__(self):
        self.last = 0
        self.hold = 0
        self.has_clips = False
        self.d_new = False
        self.vm_ok = False
        self.d_c = None
        self.q_c = None
        self.memo = None
        self.seg_t = self.gb0 = self.gb1 = self.gb2 = self.b0 = self.b1 = self.b2 = self.wx = 0.0
        self.wy = self.wz = self.ax = self.ay = self.az = self.P00x = self.P00y = self.P00z = 0.0
        self.P01x = self.P01y = self.P01z = self.P11x = self.P11y = self.P11z = self.i0x = self.i0y = 0.0
        self.i0z = self.th0 = self.om0 = self.th1 = self.om1 = self.th2 = self.om2 = self.pu0 = 0.0
        self.pu1 = self.pu2 = self.pu3 = self.pu4 = self.pu5 = self.pu6 = self.pu7 = self.pu8 = 0.0
        self.pu9 = self.pu10 = self.pu11 = self.q1 = self.r1 = self.q2 = self.r2 = self.q3 = 0.0
        self.r3 = self.mu1 = self.mu2 = self.mu3 = self.d2 = self.pk2 = self.dd_dt = self.a11 = 0.0
        self.a12 = self.a21 = self.a22 = self.a0a = self.a0b = self.a1a = self.a1b = self.e11 = 0.0
        self.e12 = self.e21 = self.e22 = self.e0a = self.e0b = self.e1a = self.e1b = self.c11 = 0.0
        self.c12 = self.c21 = self.c22 = self.c0a = self.c0b = self.c1a = self.c1b = self.qq_dt = 0.0
        self.q00 = self.q01 = self.q11 = self.vm_dt = self.vm_r0 = self.vm_r1 = self.vm_r2 = self.ra = 0.0
        self.ra_c = self.ra_a = self.pv = self.pv_c = self.pv_a = self.hw0 = self.hw1 = self.hw2 = 0.0
        self.la0 = self.la1 = self.la2 = self.et = 0.0


def quiet_load(qs: QuietState, st: tuple) -> None:
    """Fill ``qs`` from the per-sample classes' state ``st`` = ``(last, hold, seg_t, gbias,
    base, x, p, s, prev, q, u0, peak2, d_dt, d_c, q_dt, q_c, memo, clip_t)`` (as
    ``Pipeline._run_ready`` gathers it)."""
    (last, hold, seg_t, gbias, base, x, p, s, prev, q, u0, peak2, d_dt, d_c, q_dt, q_c, memo,
     clip_t) = st
    qs.last = last
    qs.hold = hold
    qs.seg_t = seg_t
    qs.gb0, qs.gb1, qs.gb2 = gbias
    qs.b0, qs.b1, qs.b2 = base
    qs.wx, qs.wy, qs.wz, qs.ax, qs.ay, qs.az = x
    qs.P00x, qs.P00y, qs.P00z, qs.P01x, qs.P01y, qs.P01z, qs.P11x, qs.P11y, qs.P11z = p
    qs.th0, qs.om0, qs.th1, qs.om1, qs.th2, qs.om2 = s
    (qs.pu0, qs.pu1, qs.pu2, qs.pu3, qs.pu4, qs.pu5, qs.pu6, qs.pu7, qs.pu8, qs.pu9, qs.pu10,
     qs.pu11) = prev
    qs.q1, qs.r1, qs.q2, qs.r2, qs.q3, qs.r3 = q
    qs.mu1, qs.mu2, qs.mu3 = u0
    qs.pk2 = peak2
    qs.d_c = d_c
    qs.d_new = False
    if d_dt is None:
        qs.dd_dt = -1.0
    else:
        qs.dd_dt = d_dt
        (qs.a11, qs.a12, qs.a21, qs.a22, qs.a0a, qs.a0b, qs.a1a, qs.a1b, qs.e11, qs.e12,
         qs.e21, qs.e22, qs.e0a, qs.e0b, qs.e1a, qs.e1b, qs.c11, qs.c12, qs.c21, qs.c22,
         qs.c0a, qs.c0b, qs.c1a, qs.c1b) = d_c
    qs.q_c = q_c
    if q_dt is None:
        qs.qq_dt = -1.0
    else:
        qs.qq_dt = q_dt
        qs.q00, qs.q01, qs.q11 = q_c
    qs.memo = memo
    qs.vm_ok = memo is not None
    if memo is not None:
        qs.vm_dt, qs.vm_r0, qs.vm_r1, qs.vm_r2, rr = memo
        qs.ra, qs.ra_c, qs.ra_a = rr
    qs.has_clips = clip_t is not None
    qs.et = clip_t if clip_t is not None else 0.0


def quiet_store(qs: QuietState) -> tuple:
    """The per-sample classes' state after the runs since :func:`quiet_load`: ``(last, hold,
    seg_t, x, p, innov, s, prev, q, u0, displacement_norm2, peak2, d_dt, d_c, memo, p00s,
    gyro_head, last_accel, et, q_dt, q_c)`` (``Pipeline._sync`` puts each back)."""
    if qs.d_new:
        qs.d_c = (qs.a11, qs.a12, qs.a21, qs.a22, qs.a0a, qs.a0b, qs.a1a, qs.a1b, qs.e11,
                  qs.e12, qs.e21, qs.e22, qs.e0a, qs.e0b, qs.e1a, qs.e1b, qs.c11, qs.c12,
                  qs.c21, qs.c22, qs.c0a, qs.c0b, qs.c1a, qs.c1b)
        qs.d_new = False
    if qs.qq_dt >= 0.0:
        qs.q_c = (qs.q00, qs.q01, qs.q11)
    return (qs.last, qs.hold, qs.seg_t, (qs.wx, qs.wy, qs.wz, qs.ax, qs.ay, qs.az),
            (qs.P00x, qs.P00y, qs.P00z, qs.P01x, qs.P01y, qs.P01z, qs.P11x, qs.P11y, qs.P11z),
            (qs.i0x, qs.i0y, qs.i0z), (qs.th0, qs.om0, qs.th1, qs.om1, qs.th2, qs.om2),
            (qs.pu0, qs.pu1, qs.pu2, qs.pu3, qs.pu4, qs.pu5, qs.pu6, qs.pu7, qs.pu8, qs.pu9,
             qs.pu10, qs.pu11),
            (qs.q1, qs.r1, qs.q2, qs.r2, qs.q3, qs.r3), (qs.mu1, qs.mu2, qs.mu3), qs.d2, qs.pk2,
            qs.dd_dt if qs.dd_dt >= 0.0 else None, qs.d_c, qs.memo, (qs.pv, qs.pv_c, qs.pv_a),
            (qs.hw0, qs.hw1, qs.hw2), (qs.la0, qs.la1, qs.la2), qs.et,
            qs.qq_dt if qs.qq_dt >= 0.0 else None, qs.q_c)


@cython.boundscheck(False)
@cython.wraparound(False)
def quiet_run(stamps: list, frames: list, gyros: list, accels: list, gcovs: list,
              i0: cython.Py_ssize_t, i1: cython.Py_ssize_t, out: list, cfg: tuple,
              qs: QuietState, frame: object, alien_at: object, pay: cython.double[:, :],
              calls: tuple, lts: object, next_log: cython.longlong, direct: object,
              flat: cython.bint = False) -> cython.Py_ssize_t:
    """The pipeline's common case over the samples ``i0 .. i1 - 1`` of a piece of columns:
    valid, on the locked timeline with steady stamps, gyro and accelerometer within full
    scale, covariance absent or usable, filters running, gravity baseline ready, no impact
    open and no sample that triggers one (``Pipeline.process_run`` has the contract).

    Each sample is computed with the same operations, in the same order, as
    ``Pipeline.process`` / ``_process_valid`` and the classes they call (estimator,
    Kalman filter, plane models, DAMAGE, theta variance, segmenter), on local copies of
    their state; a sample that would leave the common case anywhere is not committed:
    the run stops before it (the caller hands it to ``Pipeline.process``). ``calls =
    (theta_ratios, new_tuple, StateRecord)``: the theta variance's ratios for a new
    (dt, R) bin (its caches stay its own) and how the state records are made.

    ``cfg``: constants as ``Pipeline._fast_constants`` packs them; ``qs``: the state
    (:class:`QuietState`, updated in place when samples are run); ``frame``: the locked
    frame id, ``alien_at``: the last stamp of a second clock or None. Appends
    ``(StateRecord,)`` per sample to ``out`` (with ``flat``: the StateRecord itself); writes each sample's segmenter payload and
    offline-series values into the rows of ``pay`` (16 columns; 20 with the clip tracker's
    history: its clock and the raw gyro). ``lts``: the log times
    [ns] of the samples or None; with a list, the run stops before the first sample whose
    log time reaches ``next_log`` (a ``/diagnostics`` status is due there).
    ``direct``: None, or for a short run ``(buf, series, hist, pre_s, keep_s)``: then
    the segmenter's pre-trigger buffer ``buf``, the offline series (or None) and the clip
    tracker's history (or None) get each sample's entry here, as the per-sample code
    appends and trims them, instead of the rows of ``pay``.
    Returns the number of samples run.
    """
    # constants
    lg: cython.double
    la: cython.double
    gap_ns: cython.longlong
    gsat: cython.double
    asat: cython.double
    identity: cython.bint
    r_zero: cython.bint
    r_default: cython.double
    max_gap: cython.double
    floor: cython.double
    ceil_: cython.double
    var_default: cython.double
    hmax: cython.double
    seg_gap: cython.double
    lin_thr: cython.double
    ang_thr: cython.double
    has_alien: cython.bint
    alien: cython.longlong = 0
    qc00: cython.double
    qc01: cython.double
    qc11: cython.double
    inv_bin: cython.double
    (lg, la, gap_ns, gsat, asat, identity, rot, rot2, r_zero, lever, r_default, max_gap,
     floor, ceil_, var_default, hmax, c0, c1, c2, Vflat, modes, seg_gap, lin_thr,
     ang_thr, q_unit, inv_bin) = cfg
    qc00, qc01, qc11 = q_unit
    R00: cython.double
    R01: cython.double
    R02: cython.double
    R10: cython.double
    R11: cython.double
    R12: cython.double
    R20: cython.double
    R21: cython.double
    R22: cython.double
    S00: cython.double
    S01: cython.double
    S02: cython.double
    S10: cython.double
    S11: cython.double
    S12: cython.double
    S20: cython.double
    S21: cython.double
    S22: cython.double
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = rot
    S00, S01, S02, S10, S11, S12, S20, S21, S22 = rot2
    rx: cython.double
    ry: cython.double
    rz: cython.double
    rx, ry, rz = lever
    mw1: cython.double
    mz1: cython.double
    mw2: cython.double
    mz2: cython.double
    mw3: cython.double
    mz3: cython.double
    mw1, mz1, mw2, mz2, mw3, mz3 = modes
    theta_ratios, new_tuple, record = calls
    # state
    last: cython.longlong
    hold: cython.longlong
    seg_t: cython.double
    gb0: cython.double
    gb1: cython.double
    gb2: cython.double
    b0: cython.double
    b1: cython.double
    b2: cython.double
    last = qs.last
    hold = qs.hold
    seg_t = qs.seg_t
    has_clips: cython.bint = qs.has_clips
    et: cython.double = qs.et  # the estimator's clock since its reset (the clip tracker's)
    has_alien = alien_at is not None
    if has_alien:
        alien = alien_at
    gb0 = qs.gb0
    gb1 = qs.gb1
    gb2 = qs.gb2
    b0 = qs.b0
    b1 = qs.b1
    b2 = qs.b2
    # Kalman state
    wx: cython.double
    wy: cython.double
    wz: cython.double
    ax: cython.double
    ay: cython.double
    az: cython.double
    wx = qs.wx
    wy = qs.wy
    wz = qs.wz
    ax = qs.ax
    ay = qs.ay
    az = qs.az
    P00x: cython.double
    P00y: cython.double
    P00z: cython.double
    P01x: cython.double
    P01y: cython.double
    P01z: cython.double
    P11x: cython.double
    P11y: cython.double
    P11z: cython.double
    P00x = qs.P00x
    P00y = qs.P00y
    P00z = qs.P00z
    P01x = qs.P01x
    P01y = qs.P01y
    P01z = qs.P01z
    P11x = qs.P11x
    P11y = qs.P11y
    P11z = qs.P11z
    i0x: cython.double = 0.0
    i0y: cython.double = 0.0
    i0z: cython.double = 0.0
    # planes
    th0: cython.double
    om0: cython.double
    th1: cython.double
    om1: cython.double
    th2: cython.double
    om2: cython.double
    th0 = qs.th0
    om0 = qs.om0
    th1 = qs.th1
    om1 = qs.om1
    th2 = qs.th2
    om2 = qs.om2
    pu0: cython.double
    pu1: cython.double
    pu2: cython.double
    pu3: cython.double
    pu4: cython.double
    pu5: cython.double
    pu6: cython.double
    pu7: cython.double
    pu8: cython.double
    pu9: cython.double
    pu10: cython.double
    pu11: cython.double
    pu0 = qs.pu0
    pu1 = qs.pu1
    pu2 = qs.pu2
    pu3 = qs.pu3
    pu4 = qs.pu4
    pu5 = qs.pu5
    pu6 = qs.pu6
    pu7 = qs.pu7
    pu8 = qs.pu8
    pu9 = qs.pu9
    pu10 = qs.pu10
    pu11 = qs.pu11
    # DAMAGE
    q1: cython.double
    r1: cython.double
    q2: cython.double
    r2: cython.double
    q3: cython.double
    r3: cython.double
    q1 = qs.q1
    r1 = qs.r1
    q2 = qs.q2
    r2 = qs.r2
    q3 = qs.q3
    r3 = qs.r3
    mu1: cython.double
    mu2: cython.double
    mu3: cython.double
    mu1 = qs.mu1
    mu2 = qs.mu2
    mu3 = qs.mu3
    v00: cython.double
    v01: cython.double
    v02: cython.double
    v10: cython.double
    v11: cython.double
    v12: cython.double
    v20: cython.double
    v21: cython.double
    v22: cython.double
    v00, v01, v02, v10, v11, v12, v20, v21, v22 = Vflat
    dd_dt: cython.double = qs.dd_dt  # dt of the coefficients below (-1: none yet)
    a11: cython.double = qs.a11
    a12: cython.double = qs.a12
    a21: cython.double = qs.a21
    a22: cython.double = qs.a22
    a0a: cython.double = qs.a0a
    a0b: cython.double = qs.a0b
    a1a: cython.double = qs.a1a
    a1b: cython.double = qs.a1b
    e11: cython.double = qs.e11
    e12: cython.double = qs.e12
    e21: cython.double = qs.e21
    e22: cython.double = qs.e22
    e0a: cython.double = qs.e0a
    e0b: cython.double = qs.e0b
    e1a: cython.double = qs.e1a
    e1b: cython.double = qs.e1b
    c11: cython.double = qs.c11
    c12: cython.double = qs.c12
    c21: cython.double = qs.c21
    c22: cython.double = qs.c22
    c0a: cython.double = qs.c0a
    c0b: cython.double = qs.c0b
    c1a: cython.double = qs.c1a
    c1b: cython.double = qs.c1b
    d2: cython.double = 0.0
    pk2: cython.double = qs.pk2
    d_new: cython.bint = False  # coefficients of a new dt (quiet_store makes their tuple)
    # process noise of the last dt (the filter's own memo)
    qq_dt: cython.double = qs.qq_dt
    q00: cython.double = qs.q00
    q01: cython.double = qs.q01
    q11: cython.double = qs.q11
    # the pipeline's memo of the theta variance ratios
    memo = qs.memo
    vm_ok: cython.bint = qs.vm_ok
    vm_dt: cython.double = qs.vm_dt
    vm_r0: cython.double = qs.vm_r0
    vm_r1: cython.double = qs.vm_r1
    vm_r2: cython.double = qs.vm_r2
    ra: cython.double = qs.ra
    ra_c: cython.double = qs.ra_c
    ra_a: cython.double = qs.ra_a
    vb_ok: cython.bint = False  # the (dt, R) bin of the last ratios call
    vb_kd: cython.double = 0.0
    vb_kr: cython.double = 0.0
    kd: cython.double
    kr: cython.double
    rb: cython.double
    vb_rr = None
    pv: cython.double = 0.0
    pv_c: cython.double = 0.0
    pv_a: cython.double = 0.0
    # last accepted inputs (estimator.gyro_head, _last_accel)
    hw0: cython.double = 0.0
    hw1: cython.double = 0.0
    hw2: cython.double = 0.0
    la0: cython.double = 0.0
    la1: cython.double = 0.0
    la2: cython.double = 0.0
    # per-sample temporaries
    stamp: cython.longlong
    d: cython.longlong
    dt: cython.double
    t: cython.double
    gx: cython.double
    gy: cython.double
    gz: cython.double
    fx_: cython.double
    fy_: cython.double
    fz_: cython.double
    cv0: cython.double = 0.0
    cv4: cython.double = 0.0
    cv8: cython.double = 0.0
    has_cov: cython.bint = False
    last_co: object = None
    w0: cython.double
    w1: cython.double
    w2: cython.double
    v0: cython.double
    v1: cython.double
    v2: cython.double
    vr0: cython.double
    vr1: cython.double
    vr2: cython.double
    k0: cython.double
    k1: cython.double
    n00: cython.double
    n01: cython.double
    n11: cython.double
    ww: cython.double
    y0: cython.double
    y1: cython.double
    y2: cython.double
    nwx: cython.double
    nwy: cython.double
    nwz: cython.double
    nax: cython.double
    nay: cython.double
    naz: cython.double
    N00x: cython.double
    N00y: cython.double
    N00z: cython.double
    N01x: cython.double
    N01y: cython.double
    N01z: cython.double
    N11x: cython.double
    N11y: cython.double
    N11z: cython.double
    f0: cython.double
    f1: cython.double
    f2: cython.double
    sfx: cython.double
    sfy: cython.double
    sfz: cython.double
    cx: cython.double
    cy: cython.double
    cz: cython.double
    lx: cython.double
    ly: cython.double
    lz: cython.double
    lin: cython.double
    an: cython.double
    nsub: cython.Py_ssize_t
    h: cython.double
    u0_: cython.double
    u1_: cython.double
    u2_: cython.double
    u3_: cython.double
    u4_: cython.double
    u5_: cython.double
    u6_: cython.double
    u7_: cython.double
    u8_: cython.double
    u9_: cython.double
    u10_: cython.double
    u11_: cython.double
    nth0: cython.double
    nom0: cython.double
    nth1: cython.double
    nom1: cython.double
    nth2: cython.double
    nom2: cython.double
    m1: cython.double
    m2: cython.double
    m3: cython.double
    n1: cython.double
    nr1: cython.double
    n2: cython.double
    nr2: cython.double
    n3: cython.double
    nr3: cython.double
    nd2: cython.double
    npv: cython.double
    npv_c: cython.double
    npv_a: cython.double
    th_abs: cython.double
    abs_c: cython.double
    abs_a: cython.double
    lt_i: cython.longlong
    pre_s: cython.double = 0.0
    keep_s: cython.double = 0.0
    t_min: cython.double
    t_o: object
    wy_o: object
    has_direct: cython.bint = direct is not None
    buf = series = hist = None
    if has_direct:
        buf, series, hist, pre_s, keep_s = direct
    k: cython.Py_ssize_t = 0
    i: cython.Py_ssize_t
    for i in range(i0, i1):
        so = stamps[i]
        if type(so) is not int:
            break
        try:
            stamp = so
        except OverflowError:
            break
        fr = frames[i]
        if fr is not frame and fr != frame:
            break
        if lts is not None:
            lt_i = lts[i]
            if lt_i >= next_log:
                break
        g = gyros[i]
        a = accels[i]
        if (type(g) is not list and type(g) is not tuple) or len(g) != 3 or (
                type(a) is not list and type(a) is not tuple) or len(a) != 3:
            break
        o0 = g[0]
        o1 = g[1]
        o2 = g[2]
        o3 = a[0]
        o4 = a[1]
        o5 = a[2]
        if (type(o0) is not float or type(o1) is not float or type(o2) is not float
                or type(o3) is not float or type(o4) is not float or type(o5) is not float):
            break
        gx = o0
        gy = o1
        gz = o2
        fx_ = o3
        fy_ = o4
        fz_ = o5
        # Pipeline.process: plausible values, steady forward stamps on this timeline
        if not (-lg <= gx <= lg and -lg <= gy <= lg and -lg <= gz <= lg and -la <= fx_ <= la
                and -la <= fy_ <= la and -la <= fz_ <= la):
            break
        if has_alien and 0 < stamp - alien < gap_ns:
            break
        if stamp <= last:
            break
        d = stamp - last
        if d >= gap_ns or d > hold:
            break
        dt = d * 1e-9
        t = stamp * 1e-9
        # the message's gyro covariance (diagonal; ROS markers mean "not given")
        co = gcovs[i]
        if co is None:
            has_cov = False
            last_co = None
        elif co is not last_co:
            if (type(co) is not list and type(co) is not tuple) or len(co) != 9:
                break
            o0 = co[0]
            o1 = co[4]
            o2 = co[8]
            if type(o0) is not float or type(o1) is not float or type(o2) is not float:
                break
            cv0 = o0
            cv4 = o1
            cv8 = o2
            has_cov = (cv0 != 0.0 or cv4 != 0.0 or cv8 != 0.0) and cv0 != -1.0
            if has_cov and not (cv0 > 0.0 and cv4 > 0.0 and cv8 > 0.0 and _fin(cv0 + cv4 + cv8)):
                break  # counted as bad_covariance by the estimator
            last_co = co
        # SkullKinematicsEstimator.step_values: gyro within full scale, head axes
        if not (-gsat < gx < gsat and -gsat < gy < gsat and -gsat < gz < gsat):
            break
        if identity:
            w0 = gx - gb0
            w1 = gy - gb1
            w2 = gz - gb2
        else:
            w0 = R00 * gx + R01 * gy + R02 * gz - gb0
            w1 = R10 * gx + R11 * gy + R12 * gz - gb1
            w2 = R20 * gx + R21 * gy + R22 * gz - gb2
        v0 = v1 = v2 = r_default
        vr0 = vr1 = vr2 = var_default
        if has_cov:
            if identity:
                v0 = cv0
                v1 = cv4
                v2 = cv8
            else:
                v0 = S00 * cv0 + S01 * cv4 + S02 * cv8
                v1 = S10 * cv0 + S11 * cv4 + S12 * cv8
                v2 = S20 * cv0 + S21 * cv4 + S22 * cv8
            # Pipeline._propagate_variance weighs them the same way, identity or not
            vr0 = S00 * cv0 + S01 * cv4 + S02 * cv8
            vr1 = S10 * cv0 + S11 * cv4 + S12 * cv8
            vr2 = S20 * cv0 + S21 * cv4 + S22 * cv8
        # SkullKinematicsFilter._step3 (initialized, no gap reset, every axis measured)
        if not dt <= max_gap:
            break
        if dt != qq_dt:
            # SkullKinematicsFilter.process_noise: its cache holds Q of the filter's own
            # dts (a stamp difference in ns, so one dt per key), the same numbers
            q00 = qc00 * dt * dt * dt
            q01 = qc01 * dt * dt
            q11 = qc11 * dt
            qq_dt = dt
        if (v0 == v1 == v2 and P00x == P00y == P00z and P01x == P01y == P01z
                and P11x == P11y == P11z and _fin(w0 + w1 + w2)):
            k0, k1, n00, n01, n11 = _kalman_covariance(dt, q00, q01, q11, v0, P00x, P01x, P11x,
                                                       floor, ceil_)
            ww = wx + dt * ax
            y0 = w0 - ww
            nwx = ww + k0 * y0
            nax = ax + k1 * y0
            ww = wy + dt * ay
            y1 = w1 - ww
            nwy = ww + k0 * y1
            nay = ay + k1 * y1
            ww = wz + dt * az
            y2 = w2 - ww
            nwz = ww + k0 * y2
            naz = az + k1 * y2
            N00x = N00y = N00z = n00
            N01x = N01y = N01z = n01
            N11x = N11y = N11z = n11
        else:
            if not (_fin(w0) and _fin(w1) and _fin(w2)):
                break
            k0, k1, N00x, N01x, N11x = _kalman_covariance(dt, q00, q01, q11, v0, P00x, P01x,
                                                          P11x, floor, ceil_)
            ww = wx + dt * ax
            y0 = w0 - ww
            nwx = ww + k0 * y0
            nax = ax + k1 * y0
            k0, k1, N00y, N01y, N11y = _kalman_covariance(dt, q00, q01, q11, v1, P00y, P01y,
                                                          P11y, floor, ceil_)
            ww = wy + dt * ay
            y1 = w1 - ww
            nwy = ww + k0 * y1
            nay = ay + k1 * y1
            k0, k1, N00z, N01z, N11z = _kalman_covariance(dt, q00, q01, q11, v2, P00z, P01z,
                                                          P11z, floor, ceil_)
            ww = wz + dt * az
            y2 = w2 - ww
            nwz = ww + k0 * y2
            naz = az + k1 * y2
        # accelerometer within full scale, head axes, transferred to the CG
        if not (-asat < fx_ < asat and -asat < fy_ < asat and -asat < fz_ < asat):
            break
        if identity:
            f0 = fx_
            f1 = fy_
            f2 = fz_
        else:
            f0 = R00 * fx_ + R01 * fy_ + R02 * fz_
            f1 = R10 * fx_ + R11 * fy_ + R12 * fz_
            f2 = R20 * fx_ + R21 * fy_ + R22 * fz_
        if r_zero:
            sfx = f0
            sfy = f1
            sfz = f2
        else:
            cx = nwy * rz - nwz * ry
            cy = nwz * rx - nwx * rz
            cz = nwx * ry - nwy * rx
            sfx = f0 - (nay * rz - naz * ry) - (nwy * cz - nwz * cy)
            sfy = f1 - (naz * rx - nax * rz) - (nwz * cx - nwx * cz)
            sfz = f2 - (nax * ry - nay * rx) - (nwx * cy - nwy * cx)
        lx = sfx - b0
        ly = sfy - b1
        lz = sfz - b2
        lin = sqrt(lx * lx + ly * ly + lz * lz)
        an = sqrt(nax * nax + nay * nay + naz * naz)
        # ImpactSegmenter.update: no gap, nothing triggers
        if t - seg_t >= seg_gap:
            break
        if lin >= lin_thr or an >= ang_thr:
            break
        # PlaneModels.step (nonlinear): inputs (oy, ay, fx, fz, ox, ax, fz, fy, oz, az, fy, fx)
        if dt <= hmax:
            nsub = 1
            h = dt
            u0_ = nwy - pu0
            u1_ = nay - pu1
            u2_ = sfx - pu2
            u3_ = sfz - pu3
            u4_ = nwx - pu4
            u5_ = nax - pu5
            u6_ = sfz - pu6
            u7_ = sfy - pu7
            u8_ = nwz - pu8
            u9_ = naz - pu9
            u10_ = sfy - pu10
            u11_ = sfx - pu11
        else:
            nsub = int(ceil(dt / hmax))
            h = dt / nsub
            u0_ = (nwy - pu0) / nsub
            u1_ = (nay - pu1) / nsub
            u2_ = (sfx - pu2) / nsub
            u3_ = (sfz - pu3) / nsub
            u4_ = (nwx - pu4) / nsub
            u5_ = (nax - pu5) / nsub
            u6_ = (sfz - pu6) / nsub
            u7_ = (sfy - pu7) / nsub
            u8_ = (nwz - pu8) / nsub
            u9_ = (naz - pu9) / nsub
            u10_ = (sfy - pu10) / nsub
            u11_ = (sfx - pu11) / nsub
        nth0, nom0 = _rk4_plane(th0, om0, nsub, h, pu0, pu1, pu2, pu3, u0_, u1_, u2_, u3_, c0)
        nth1, nom1 = _rk4_plane(th1, om1, nsub, h, pu4, pu5, pu6, pu7, u4_, u5_, u6_, u7_, c1)
        nth2, nom2 = _rk4_plane(th2, om2, nsub, h, pu8, pu9, pu10, pu11, u8_, u9_, u10_, u11_, c2)
        # OnlineDamage.step: the coefficients of this dt (its cache holds the same numbers:
        # they depend on dt rounded to 1 ns, which is dt itself for a stamp difference)
        if dt != dd_dt:
            a11, a12, a21, a22, a0a, a0b, a1a, a1b = _sdof_foh(mw1, mz1, dt)
            e11, e12, e21, e22, e0a, e0b, e1a, e1b = _sdof_foh(mw2, mz2, dt)
            c11, c12, c21, c22, c0a, c0b, c1a, c1b = _sdof_foh(mw3, mz3, dt)
            dd_dt = dt
            d_new = True
        m1 = v00 * nax + v10 * nay + v20 * naz
        m2 = v01 * nax + v11 * nay + v21 * naz
        m3 = v02 * nax + v12 * nay + v22 * naz
        n1 = a11 * q1 + a12 * r1 + a0a * mu1 + a1a * m1
        nr1 = a21 * q1 + a22 * r1 + a0b * mu1 + a1b * m1
        n2 = e11 * q2 + e12 * r2 + e0a * mu2 + e1a * m2
        nr2 = e21 * q2 + e22 * r2 + e0b * mu2 + e1b * m2
        n3 = c11 * q3 + c12 * r3 + c0a * mu3 + c1a * m3
        nr3 = c21 * q3 + c22 * r3 + c0b * mu3 + c1b * m3
        nd2 = n1 * n1 + n2 * n2 + n3 * n3
        # Pipeline._propagate_variance (its memo of the last (dt, r))
        if not (vm_ok and vm_dt == dt and vm_r0 == vr0 and vm_r1 == vr1 and vm_r2 == vr2):
            # PlanesThetaVariance.ratios with one variance: a function of its (dt, R) bin
            # only; the bin of the last call is asked again without the call (a hit in its
            # cache, which a hit leaves as it is)
            rr = None
            if vr0 == vr1 and vr1 == vr2:
                rb = vr1
                if rb < 1e-12:
                    rb = 1e-12
                if rb > 1e6:
                    rb = 1e6
                kd = _round_even(log(dt) * inv_bin)
                kr = _round_even(log(rb) * inv_bin)
                if vb_ok and kd == vb_kd and kr == vb_kr:
                    rr = vb_rr
                else:
                    rr = vb_rr = theta_ratios(dt, vr0, vr1, vr2)
                    vb_ok = True
                    vb_kd = kd
                    vb_kr = kr
            else:
                rr = theta_ratios(dt, vr0, vr1, vr2)
            ra, ra_c, ra_a = rr
            vm_ok = True
            vm_dt = dt
            vm_r0 = vr0
            vm_r1 = vr1
            vm_r2 = vr2
            memo = (dt, vr0, vr1, vr2, rr)
        npv = ra * N11y
        npv_c = ra_c * N11x
        npv_a = ra_a * N11z
        if not (_fin(nth0) and _fin(nom0) and _fin(npv) and _fin(nth1) and _fin(nom1)
                and _fin(nth2) and _fin(nom2) and _fin(npv_c) and _fin(npv_a)):
            break  # the pipeline resets the models: not the common case
        # commit the sample
        last = stamp
        hold = d * 4
        seg_t = t
        wx = nwx
        wy = nwy
        wz = nwz
        ax = nax
        ay = nay
        az = naz
        P00x = N00x
        P00y = N00y
        P00z = N00z
        P01x = N01x
        P01y = N01y
        P01z = N01z
        P11x = N11x
        P11y = N11y
        P11z = N11z
        i0x = y0
        i0y = y1
        i0z = y2
        th0 = nth0
        om0 = nom0
        th1 = nth1
        om1 = nom1
        th2 = nth2
        om2 = nom2
        pu0 = nwy
        pu1 = nay
        pu2 = sfx
        pu3 = sfz
        pu4 = nwx
        pu5 = nax
        pu6 = sfz
        pu7 = sfy
        pu8 = nwz
        pu9 = naz
        pu10 = sfy
        pu11 = sfx
        q1 = n1
        r1 = nr1
        q2 = n2
        r2 = nr2
        q3 = n3
        r3 = nr3
        mu1 = m1
        mu2 = m2
        mu3 = m3
        d2 = nd2
        if nd2 > pk2:
            pk2 = nd2
        pv = npv
        pv_c = npv_c
        pv_a = npv_a
        hw0 = w0
        hw1 = w1
        hw2 = w2
        la0 = fx_
        la1 = fy_
        la2 = fz_
        th_abs = th0 if th0 >= 0.0 else -th0
        abs_c = th1 if th1 >= 0.0 else -th1
        abs_a = th2 if th2 >= 0.0 else -th2
        if has_direct:
            # ImpactSegmenter.update's buffer, the pipeline's series, ClipTracker's history
            # one float object for a value used twice (the same bits, fewer allocations)
            t_o = t
            wy_o = wy
            buf.append((t_o, (t_o, th_abs, wx, wy_o, wz, an, lin, d2, abs_c, abs_a)))
            t_min = t - pre_s - _SEG_EPS
            while buf[0][0] < t_min:
                buf.popleft()
            if series is not None:
                series.append((t, w0, w1, w2, lx, ly, lz))
                t_min = t - keep_s
                while series[0][0] < t_min:
                    series.popleft()
            if has_clips:
                et = et + dt
                hist.append((et, gx, gy, gz))
            rec = new_tuple(record, (so, th0, om0, pv, wy_o, ay, sfx, sfz, 0, th1, th2, om1,
                                     om2, pv_c, pv_a))
            out.append(rec if flat else (rec,))
            k += 1
            continue
        pay[k, 0] = t
        pay[k, 1] = th_abs
        pay[k, 2] = wx
        pay[k, 3] = wy
        pay[k, 4] = wz
        pay[k, 5] = an
        pay[k, 6] = lin
        pay[k, 7] = d2
        pay[k, 8] = abs_c
        pay[k, 9] = abs_a
        pay[k, 10] = w0
        pay[k, 11] = w1
        pay[k, 12] = w2
        pay[k, 13] = lx
        pay[k, 14] = ly
        pay[k, 15] = lz
        if has_clips:
            et = et + dt
            pay[k, 16] = et
            pay[k, 17] = gx
            pay[k, 18] = gy
            pay[k, 19] = gz
        rec = new_tuple(record, (so, th0, om0, pv, wy, ay, sfx, sfz, 0, th1, th2, om1, om2,
                                 pv_c, pv_a))
        out.append(rec if flat else (rec,))
        k += 1
    if k == 0:
        return 0
    qs.last = last
    qs.hold = hold
    qs.seg_t = seg_t
    qs.wx = wx
    qs.wy = wy
    qs.wz = wz
    qs.ax = ax
    qs.ay = ay
    qs.az = az
    qs.P00x = P00x
    qs.P00y = P00y
    qs.P00z = P00z
    qs.P01x = P01x
    qs.P01y = P01y
    qs.P01z = P01z
    qs.P11x = P11x
    qs.P11y = P11y
    qs.P11z = P11z
    qs.i0x = i0x
    qs.i0y = i0y
    qs.i0z = i0z
    qs.th0 = th0
    qs.om0 = om0
    qs.th1 = th1
    qs.om1 = om1
    qs.th2 = th2
    qs.om2 = om2
    qs.pu0 = pu0
    qs.pu1 = pu1
    qs.pu2 = pu2
    qs.pu3 = pu3
    qs.pu4 = pu4
    qs.pu5 = pu5
    qs.pu6 = pu6
    qs.pu7 = pu7
    qs.pu8 = pu8
    qs.pu9 = pu9
    qs.pu10 = pu10
    qs.pu11 = pu11
    qs.q1 = q1
    qs.r1 = r1
    qs.q2 = q2
    qs.r2 = r2
    qs.q3 = q3
    qs.r3 = r3
    qs.mu1 = mu1
    qs.mu2 = mu2
    qs.mu3 = mu3
    qs.d2 = d2
    qs.pk2 = pk2
    qs.dd_dt = dd_dt
    qs.a11 = a11
    qs.a12 = a12
    qs.a21 = a21
    qs.a22 = a22
    qs.a0a = a0a
    qs.a0b = a0b
    qs.a1a = a1a
    qs.a1b = a1b
    qs.e11 = e11
    qs.e12 = e12
    qs.e21 = e21
    qs.e22 = e22
    qs.e0a = e0a
    qs.e0b = e0b
    qs.e1a = e1a
    qs.e1b = e1b
    qs.c11 = c11
    qs.c12 = c12
    qs.c21 = c21
    qs.c22 = c22
    qs.c0a = c0a
    qs.c0b = c0b
    qs.c1a = c1a
    qs.c1b = c1b
    qs.qq_dt = qq_dt
    qs.q00 = q00
    qs.q01 = q01
    qs.q11 = q11
    qs.memo = memo
    qs.vm_ok = vm_ok
    qs.vm_dt = vm_dt
    qs.vm_r0 = vm_r0
    qs.vm_r1 = vm_r1
    qs.vm_r2 = vm_r2
    qs.ra = ra
    qs.ra_c = ra_c
    qs.ra_a = ra_a
    qs.pv = pv
    qs.pv_c = pv_c
    qs.pv_a = pv_a
    qs.hw0 = hw0
    qs.hw1 = hw1
    qs.hw2 = hw2
    qs.la0 = la0
    qs.la1 = la1
    qs.la2 = la2
    qs.et = et
    if d_new:
        qs.d_new = True
    return k


@cython.boundscheck(False)
@cython.wraparound(False)
def gaps_steady_run(stamps: list, i0: cython.Py_ssize_t, i1: cython.Py_ssize_t,
                    last: cython.longlong, period: cython.double) -> tuple:
    """``diagnostics.TransportGaps.add`` over the stamps (int ns) ``i0 .. i1 - 1`` while each
    step is steady (not beyond 1.5 periods) or not forward; stops before the first other
    one. Returns ``(index reached, last stamp, period [ns])``."""
    i: cython.Py_ssize_t
    s: cython.longlong
    d: cython.longlong
    for i in range(i0, i1):
        s = stamps[i]
        if s <= last:
            last = s
            continue
        d = s - last
        if not d < 1.5 * period:
            return i, last, period
        period = period + 0.01 * (d - period)
        last = s
    return i1, last, period


# -- the node's bursts: CDR in and out ---------------------------------------------------------
# The Python build of these two is the CDR module's own code (brain_motion_node.io.cdr); the
# compiled build reads and writes the bytes in C for the common case only.

#: a lag (the node's clock, CLOCK_MONOTONIC, - stamp) this far from the floor restarts it: a new timeline [ns]
#: (the node's load shedding, ros/node.py, and imu_burst_columns)
LAG_RESTART_NS = 3_600_000_000_000


@cython.cfunc
@cython.inline
def _al(off: cython.Py_ssize_t, a: cython.Py_ssize_t) -> cython.Py_ssize_t:
    """``off`` rounded up to a multiple of ``a`` (CDR alignment)."""
    return off + (a - off % a) % a

@cython.cfunc
@cython.inline
def _rd_f64(p: cython.p_char, off: cython.Py_ssize_t) -> cython.double:
    x: cython.double
    memcpy(cython.address(x), p + off, 8)
    return x


@cython.cfunc
@cython.inline
def _rd_9f64(p: cython.p_char, off: cython.Py_ssize_t) -> tuple:
    """The 9 doubles at ``off`` (a row-major 3x3 covariance) as a tuple of floats."""
    return (_rd_f64(p, off), _rd_f64(p, off + 8), _rd_f64(p, off + 16), _rd_f64(p, off + 24),
            _rd_f64(p, off + 32), _rd_f64(p, off + 40), _rd_f64(p, off + 48),
            _rd_f64(p, off + 56), _rd_f64(p, off + 64))


@cython.cfunc
@cython.inline
def _wr_f64(p: cython.p_char, off: cython.Py_ssize_t, x: cython.double) -> cython.void:
    memcpy(p + off, cython.address(x), 8)


@cython.cfunc
@cython.inline
def _wr_u32(p: cython.p_char, off: cython.Py_ssize_t, x: cython.uint) -> cython.void:
    memcpy(p + off, cython.address(x), 4)


@cython.boundscheck(False)
@cython.wraparound(False)
def imu_burst_columns(datas: list, frames_cache: dict, cols: list, now_ns: cython.longlong,
                      lag0: cython.longlong, cov_cache: list = None) -> tuple:
    """Decode the ``sensor_msgs/msg/Imu`` CDR messages ``datas`` (bytes) in order, as
    ``cdr.decode_imu_fields`` does, appending each one's fields to the six lists of
    ``cols`` (stamps, frames, angular velocities, linear accelerations and their
    covariances), and follow the node's lag floor over them (``lag0``: the smallest
    ``now_ns - stamp`` seen, restarted by a jump of over an hour). Stops before the first
    message it does not decode; the compiled build also stops at a frame_id that is not
    yet in ``frames_cache`` (``cdr``'s cache of decoded frame_ids) or a message that is not
    bytes, where the Python build goes on. Returns ``(messages decoded, lag0)``.

    ``cov_cache``: None, or a list ``[gyro covariance bytes, its tuple, acceleration
    covariance bytes, its tuple]`` (initially four Nones) that the compiled build keeps
    across calls: a message whose covariance has the same 72 bytes as the last one gets
    the same tuple object (equal values, bit for bit) instead of nine new floats. Sensors
    send one constant covariance, so most messages then make 6 floats, not 24."""
    i: cython.Py_ssize_t
    n: cython.Py_ssize_t = len(datas)
    lag: cython.longlong
    stamp: cython.longlong
    if not cython.compiled:
        from ..io import cdr
        decode = cdr.decode_imu_fields
        for i in range(n):
            try:
                fields = decode(datas[i])
            except cdr.CdrError:
                return i, lag0
            for col, v in zip(cols, fields):
                col.append(v)
            lag = now_ns - fields[0]
            if lag < lag0 or abs(lag - lag0) > LAG_RESTART_NS:
                lag0 = lag
        return n, lag0
    stamps, frames, gyros, accels, gcovs, acovs = cols
    restart: cython.longlong = LAG_RESTART_NS
    p: cython.p_char
    size: cython.Py_ssize_t
    nf: cython.uint
    sec: cython.int
    nsec: cython.uint
    dbl: cython.Py_ssize_t
    frame_id: object = None
    prev_fb: bytes = None
    q: cython.p_char = cython.NULL  # the bytes of prev_fb
    # the last covariances (bytes, tuple): an equal one shares the tuple
    has_cache: cython.bint = cov_cache is not None
    gb: bytes = None
    ab: bytes = None
    gco: object = None
    aco: object = None
    gq: cython.p_char = cython.NULL  # the bytes of gb (NULL: none yet)
    aq: cython.p_char = cython.NULL
    if has_cache:
        gb, gco, ab, aco = cov_cache
        if gb is not None and len(gb) == 72 and type(gco) is tuple:
            gq = gb
        if ab is not None and len(ab) == 72 and type(aco) is tuple:
            aq = ab
    k: cython.Py_ssize_t = 0  # messages decoded
    for i in range(n):
        data = datas[i]
        if type(data) is not bytes:
            break
        size = len(data)
        if size < 16:
            break
        p = data
        if p[0] != 0 or p[1] != 1:
            break
        memcpy(cython.address(nf), p + 12, 4)
        if nf < 1 or 16 + nf > size:
            break
        dbl = 4 + _al(12 + nf, 8)  # the 37 doubles start 8-aligned past the encapsulation
        if dbl + 296 > size:
            break
        if prev_fb is None or len(prev_fb) != nf or memcmp(q, p + 16, nf) != 0:
            prev_fb = data[16:16 + nf]
            q = prev_fb
            frame_id = frames_cache.get(prev_fb)
            if frame_id is None:
                break
        memcpy(cython.address(sec), p + 4, 4)
        memcpy(cython.address(nsec), p + 8, 4)
        stamp = cython.cast(cython.longlong, sec) * 1000000000 + nsec
        stamps.append(stamp)
        frames.append(frame_id)
        gyros.append((_rd_f64(p, dbl + 104), _rd_f64(p, dbl + 112), _rd_f64(p, dbl + 120)))
        if gq == cython.NULL or memcmp(gq, p + dbl + 128, 72) != 0:
            gco = _rd_9f64(p, dbl + 128)
            if has_cache:
                gb = data[dbl + 128:dbl + 200]
                gq = gb
        gcovs.append(gco)
        accels.append((_rd_f64(p, dbl + 200), _rd_f64(p, dbl + 208), _rd_f64(p, dbl + 216)))
        if aq == cython.NULL or memcmp(aq, p + dbl + 224, 72) != 0:
            aco = _rd_9f64(p, dbl + 224)
            if has_cache:
                ab = data[dbl + 224:dbl + 296]
                aq = ab
        acovs.append(aco)
        lag = now_ns - stamp
        if lag < lag0 or (lag - lag0 if lag > lag0 else lag0 - lag) > restart:
            lag0 = lag
        k += 1
    if has_cache:
        cov_cache[0] = gb
        cov_cache[1] = gco
        cov_cache[2] = ab
        cov_cache[3] = aco
    return k, lag0


def rows_view(a: cython.double[:, :]) -> object:
    """``a`` (a 2-D float64 array) as the compiled build's own view of it: passed to
    :func:`quiet_run` as ``pay`` it needs no buffer request per call (numpy formats the
    buffer's type string each time): the typed argument is that view. The Python build
    returns ``a`` itself."""
    return a


def _max_behind(stamps: list, now_ns: cython.longlong, lag0: cython.longlong) -> cython.longlong:
    """The most any of ``stamps`` (int ns) is behind the sensor at ``now_ns``: its lag over
    the lag floor as ``SensorChannel._overloaded`` follows it sample by sample (from
    ``lag0``)."""
    worst: cython.longlong = 0
    restart: cython.longlong = LAG_RESTART_NS
    lag: cython.longlong
    i: cython.Py_ssize_t
    for i in range(len(stamps)):
        lag = now_ns - stamps[i]
        if lag < lag0 or (lag - lag0 if lag > lag0 else lag0 - lag) > restart:
            lag0 = lag
        if lag - lag0 > worst:
            worst = lag - lag0
    return worst


def _burst_part(ctx: tuple, datas: list, seqs: list, shedding: cython.bint,
                shed_limit_ns: cython.longlong, lag0: cython.longlong, out: list) -> tuple:
    """:func:`node_burst` between its take and its publish, on the messages taken into
    ``datas`` (at least one) with their sequence numbers ``seqs``: ``(status, j, lag0,
    cols)`` with status 1 or 2 as :func:`node_burst` gives them, or 3: every sample
    processed and its gaps counted, the states appended to ``out``."""
    _take, _type, _limit, seqc, frames_cache, clock, cov_cache, p, gaps, _frame, _model = ctx
    n: cython.Py_ssize_t = len(datas)
    seqc.seen_all(seqs)
    if shedding:
        return 1, -1, lag0, None
    cols = [[], [], [], [], [], []]
    now_ns: cython.longlong = clock()
    k, lag1 = imu_burst_columns(datas, frames_cache, cols, now_ns, lag0, cov_cache)
    if k != n:
        return 1, -1, lag0, None
    if shed_limit_ns >= 0 and _max_behind(cols[0], now_ns, lag0) > shed_limit_ns:
        return 1, -1, lag0, None
    args = p._burst_args
    if p._fast_live != 2 or p._fast_skip != 0 or n > p._FAST_DIRECT or args is None:
        return 2, -1, lag1, cols
    stamps = cols[0]
    j: cython.Py_ssize_t = args[0](stamps, cols[1], cols[2], cols[3], cols[4], 0, n, out,
                                   args[1], args[2], args[3], args[4], args[5], args[6], None,
                                   0, args[7], True)
    if j == 0:
        return 2, -1, lag1, cols
    p.samples_in += j
    p.processed += j
    p._fast_backoff = 1
    if j < n:
        return 2, j, lag1, cols
    gaps.add_run(stamps, 0, n)
    return 3, n, lag1, None


def node_burst(ctx: tuple, datas: list, seqs: list, shedding: cython.bint,
               shed_limit_ns: cython.longlong, lag0: cython.longlong, send: object,
               out: list) -> tuple:
    """The node's burst in its common case in one call (``ros/node.py``
    ``SensorChannel._burst_fast``, whose Python steps these are, in the same order): the
    burst taken (:func:`take_queued`; ``datas``, ``seqs``: what was taken already, if any),
    its sequence numbers counted, decoded (:func:`imu_burst_columns`), run through the
    pipeline's kernel on the arguments of its last short run (``Pipeline._burst_args``)
    with the StateRecords appended to ``out``, the stamps counted in the channel's
    ``TransportGaps`` and, with ``send``, the batch's CDR published (``send(bytes)``).
    Before that publish, what arrived while the burst was processed (the rest of a
    sensor's FIFO read, published one message after the other) is taken and processed
    the same way, into the same batch, while it is the common case and the burst holds
    fewer than ``limit`` messages: one wake-up, one publish and one wake-up of each
    subscriber instead of two or three per FIFO read (docs/realtime.md, round 12).

    ``ctx = (take, msg_type, limit, seqc, frames_cache, clock, cov_cache, p, gaps,
    frame_id, model)``: the subscription's ``take_message``, the message type, the most
    messages in a burst, the channel's ``SequenceLossCounter``, decode caches, the clock
    (``time.time_ns``, read once after the takes: the lags of the burst), the pipeline,
    its ``TransportGaps``, and the output frame and model name. ``shedding``: the
    channel's load guard is shedding samples (each is judged in Python);
    ``shed_limit_ns``: below 0 the guard cannot start shedding in this burst (not
    saturated), else it starts for a sample more than this far behind the sensor (the
    lag over the smallest lag seen): a burst with one such sample is judged in Python.
    Returns ``(status, j, lag0, cols)``; the caller goes on from where this stopped:

    - -1: nothing was queued (nothing taken);
    - 1: taken and counted, not decoded here (shedding, a sample that may start it, or a
      message that is not of the common kind): decode each message;
    - 2: decoded into ``cols`` (``lag0`` is the new lag), ``j`` samples taken by the kernel
      (-1: not offered; offer them to ``Pipeline.process_common``);
    - 3: every sample processed and its gaps counted: publish ``out``;
    - 4: as 3, and the batch published;
    - 5: ``(5, rest, lag0, (datas, seqs))``: the messages of ``datas`` (the lists given)
      were processed as in 3, and more were taken after them: ``datas``, ``seqs`` of the
      pair, with ``rest`` the status tuple (1 or 2, as above) of those, their states to
      go after ``out``'s in the same publish.
    """
    take, msg_type, limit_, _seqc, _frames, _clock, _covs, _p, _gaps, frame_id, model = ctx
    limit: cython.Py_ssize_t = limit_
    take_queued(take, msg_type, datas, seqs, limit)
    if len(datas) == 0:
        return -1, 0, lag0, None
    part = _burst_part(ctx, datas, seqs, shedding, shed_limit_ns, lag0, out)
    if part[0] != 3 or send is None:
        return part
    lag0 = part[2]
    while len(datas) < limit:
        more = []
        more_seqs = []
        if take_queued(take, msg_type, more, more_seqs, limit - len(datas)) == 0:
            break
        rest = _burst_part(ctx, more, more_seqs, shedding, shed_limit_ns, lag0, out)
        if rest[0] != 3:
            return 5, rest, lag0, (more, more_seqs)
        datas.extend(more)
        seqs.extend(more_seqs)
        lag0 = rest[2]
    send(brain_state_batch_cdr(out[len(out) - 1][0], frame_id, out, model))
    return 4, len(datas), lag0, None


def channel_burst(ch: object, datas: list, seqs: list, now: object) -> cython.Py_ssize_t:
    """``SensorChannel._burst_fast`` (``ros/node.py``): the channel ``ch``'s burst through
    :func:`node_burst` (``datas``, ``seqs``: the messages taken already, if any; ``now``:
    the wake-up's ``time.monotonic()``), its bookkeeping done here when the burst was the
    common case, the rest handed to ``ch._burst_rest``. Returns the number of samples (0:
    none was queued)."""
    states = []
    send = ch._send_batch if ch._batch_only and not ch._pending_resume else None
    # shedding starts only when saturated (busy) and behind: unsaturated, no sample can
    # start it; saturated, only one further behind than the limit
    shedding = ch._shedding
    limit_ns: cython.longlong = -1
    if not shedding and ch._busy > 0.25:
        limit_ns = int(ch._shed_limit_s() * 1e9)
    taken = node_burst(ch._burst_ctx, datas, seqs, shedding, limit_ns, ch._lag0, send,
                       states)
    status = taken[0]
    if status == 4:
        ch.last_rx = now
        ch.bursts += 1
        ch._lag0 = taken[2]
        ch._load(now)
        return len(datas)
    if status < 0:
        return 0
    if status == 5:  # the messages taken after the first ones: the rest in Python
        ch._lag0 = taken[2]
        more, more_seqs = taken[3]
        return len(datas) + ch._burst_rest(taken[1], more, more_seqs, states, now)
    return ch._burst_rest(taken, datas, seqs, states, now)


def wait_burst(ws: object, handles: tuple, timeout_ns: object, ch: object) -> cython.Py_ssize_t:
    """One wait of the node's receive loop on its one subscription (``burst_loop.BurstLoop``
    with a single sensor): the rcl wait set ``ws`` made anew with ``handles`` and waited on
    up to ``timeout_ns``; when it is ready, ``ch.take_burst()`` (which goes on to
    :func:`channel_burst` on the compiled path). Returns -1 when nothing was ready, else the
    number of samples taken (0: none was queued)."""
    ws.clear_entities()
    for h in handles:
        ws.add_subscription(h)
    ws.wait(timeout_ns)
    if not ws.get_ready_entities("subscription"):
        return -1
    return ch.take_burst()


def take_queued(take: object, msg_type: object, datas: list, seqs: list,
                limit: cython.Py_ssize_t) -> cython.Py_ssize_t:
    """What the subscription has queued, taken until ``take(msg_type, True)`` (rclpy's
    ``take_message``, raw) gives None or ``datas`` holds ``limit`` messages: each one's
    bytes appended to ``datas``, its DDS publication sequence number (or None) to
    ``seqs``. Returns the number taken (the node's burst loop, without a Python loop)."""
    n: cython.Py_ssize_t = 0
    while len(datas) < limit:
        got = take(msg_type, True)
        if got is None:
            break
        datas.append(got[0])
        seqs.append(got[1].get("publication_sequence_number"))
        n += 1
    return n


@cython.boundscheck(False)
@cython.wraparound(False)
def sequence_run(seqs: list, last: object) -> cython.bint:
    """True when ``seqs`` are the ints ``last + 1, last + 2, ...`` in order (a burst of one
    DDS writer that follows on from the last sequence number; ``ros/sensors.py``). The
    compiled build also says False for numbers beyond int64, where the caller counts them
    one by one."""
    if not cython.compiled:
        return last is not None and seqs == list(range(last + 1, last + len(seqs) + 1))
    if type(last) is not int:
        return False
    i: cython.Py_ssize_t
    n: cython.Py_ssize_t = len(seqs)
    lv: cython.longlong
    x: cython.longlong
    try:
        lv = last
    except OverflowError:
        return False
    if lv > 9223372036854775807 - n:
        return False
    for i in range(n):
        v = seqs[i]
        if type(v) is not int:
            return False
        try:
            x = v
        except OverflowError:
            return False
        if x != lv + 1 + i:
            return False
    return True


def _cdr_state_batch(stamp_ns, frame_id: str, states, model: str) -> bytes:
    from ..io import cdr
    return cdr.encode_brain_state_batch(stamp_ns, frame_id, states, model)


@cython.boundscheck(False)
@cython.wraparound(False)
def brain_state_batch_cdr(stamp_ns: object, frame_id: str, states: list, model: str) -> bytes:
    """``cdr.encode_brain_state_batch(stamp_ns, frame_id, states, model)``: the same bytes.
    The compiled build writes them in C for states of the common kind (tuples of 15: an
    int stamp in ns within int32 seconds, floats, an int impact_id within uint32) and
    hands anything else to ``cdr`` (which raises where it raises)."""
    if not cython.compiled:
        return _cdr_state_batch(stamp_ns, frame_id, states, model)
    fid: bytes = frame_id.encode("utf-8") + b"\x00"
    mod: bytes = model.encode("utf-8") + b"\x00"
    nf: cython.Py_ssize_t = len(fid)
    nm: cython.Py_ssize_t = len(mod)
    k: cython.Py_ssize_t = len(states)
    j: cython.Py_ssize_t
    m: cython.Py_ssize_t
    off: cython.Py_ssize_t
    t: cython.longlong
    sec: cython.longlong
    iid: cython.longlong
    if type(stamp_ns) is not int:
        return _cdr_state_batch(stamp_ns, frame_id, states, model)
    t = stamp_ns
    if not -2147483648 <= t // 1000000000 <= 2147483647:
        return _cdr_state_batch(stamp_ns, frame_id, states, model)
    # the size, and every state checked before a byte is written; offsets are relative to
    # the end of the 4-byte encapsulation, aligned as cdr aligns them
    off = _al(8 + 4 + nf, 4) + 4
    for j in range(k):
        st = states[j]
        if not isinstance(st, tuple) or len(st) != 15 or type(st[0]) is not int \
                or type(st[8]) is not int:
            return _cdr_state_batch(stamp_ns, frame_id, states, model)
        t = st[0]
        iid = st[8]
        if not -2147483648 <= t // 1000000000 <= 2147483647 or not 0 <= iid <= 4294967295:
            return _cdr_state_batch(stamp_ns, frame_id, states, model)
        off = _al(_al(_al(_al(off, 4) + 12 + nf, 8) + 60, 4) + 4 + nm, 8) + 48
    out: bytes = bytes(4 + off)
    p: cython.p_char = out
    fp: cython.p_char = fid
    mp: cython.p_char = mod
    p[1] = 1  # little-endian CDR
    t = stamp_ns
    sec = t // 1000000000
    x: cython.int = cython.cast(cython.int, sec)
    memcpy(p + 4, cython.address(x), 4)
    _wr_u32(p, 8, cython.cast(cython.uint, t - sec * 1000000000))
    _wr_u32(p, 12, cython.cast(cython.uint, nf))
    memcpy(p + 16, fp, nf)
    off = _al(8 + 4 + nf, 4)
    _wr_u32(p, 4 + off, cython.cast(cython.uint, k))
    off += 4
    for j in range(k):
        st = states[j]
        t = st[0]
        sec = t // 1000000000
        iid = st[8]
        off = _al(off, 4)
        x = cython.cast(cython.int, sec)
        memcpy(p + 4 + off, cython.address(x), 4)
        _wr_u32(p, 4 + off + 4, cython.cast(cython.uint, t - sec * 1000000000))
        _wr_u32(p, 4 + off + 8, cython.cast(cython.uint, nf))
        memcpy(p + 4 + off + 12, fp, nf)
        off = _al(off + 12 + nf, 8)
        for m in range(7):
            _wr_f64(p, 4 + off + 8 * m, st[1 + m])
        _wr_u32(p, 4 + off + 56, cython.cast(cython.uint, iid))
        off = _al(off + 60, 4)
        _wr_u32(p, 4 + off, cython.cast(cython.uint, nm))
        memcpy(p + 4 + off + 4, mp, nm)
        off = _al(off + 4 + nm, 8)
        for m in range(6):
            _wr_f64(p, 4 + off + 8 * m, st[9 + m])
        off += 48
    return out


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
