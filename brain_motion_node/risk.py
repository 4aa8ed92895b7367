"""Injury metrics from head kinematics and the brain-rotation risk flag.

Pure module (no ROS). All vectors are in the REP-103 head frame (x anterior,
y left, z superior), SI units: rad/s, rad/s^2, m/s^2, s, rad.

Contents
--------
bric, bric_risk
    Brain Injury Criterion (Takhounts et al. 2013) and its AIS risk curves.
OnlineDamage, damage_offline, damage_risk
    DAMAGE (Gabler, Crandall, Panzer 2019): a 3-DOF mass-spring-damper driven
    by head angular acceleration, integrated sample by sample (exact
    discretisation) and, independently, with ``scipy.integrate.solve_ivp``.
OnlineHic15, hic
    HIC15 of the resultant linear acceleration, online (exact over all windows
    ending at each new sample) and offline (brute force).
RiskFlag
    The project's own criterion: ``at_risk`` when the peak |theta_b| of the
    brain-in-skull model over an impact exceeds ``theta_threshold_rad``; one
    event per impact, latched until the impact ends.  See ``docs/risk.md``
    for the criterion and the calibration of the threshold.
ImpactMetrics, ImpactSummary
    All of the above plus peak |omega|, |alpha|, |a| and the flag, per impact.

The per-sample methods (``OnlineDamage.step``, ``OnlineHic15.update``,
``RiskFlag.update``, ``ImpactMetrics.update``) use plain Python floats and coefficients precomputed
per sample interval (cached by dt rounded to 1 ns).
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
import scipy.linalg

from . import kernels
from .kernels import damage_modal_step as _damage_step
from .kernels import hic_best_start as _hic_best_start
from .kernels import COMPILED as _KERNELS_COMPILED

G0_M_S2 = 9.80665
"""Standard gravity (m/s^2), used to express HIC accelerations in g."""

# --------------------------------------------------------------------------
# BrIC
# --------------------------------------------------------------------------

BRIC_CRITICAL_RAD_S = (66.25, 56.45, 42.87)
"""BrIC critical angular velocities (x, y, z) in rad/s: the average of the
CSDM- and MPS-based values of Takhounts et al. 2013, Stapp Car Crash J 57:243.
Per-axis magnitudes, so the SAE-J211 to REP-103 sign flips do not matter."""

# Weibull scale s in P = 1 - exp(-(BrIC / s)^2.84), MPS-based curves of
# Takhounts et al. 2013 (as listed in the Elemance BrIC knowledge base, which
# cites that paper).  AIS4+ scale 1.204 gives 50% at BrIC 1.06 (matches the
# project reference digest).
BRIC_WEIBULL_SHAPE = 2.84
BRIC_WEIBULL_SCALE = {"AIS1+": 0.120, "AIS2+": 0.602, "AIS4+": 1.204}


def bric(peak_abs_omega_xyz_rad_s, critical_rad_s=BRIC_CRITICAL_RAD_S) -> float:
    """Brain Injury Criterion.

    BrIC = sqrt( sum_i (omega_i,max / omega_i,c)^2 ),  i = x, y, z

    Parameters
    ----------
    peak_abs_omega_xyz_rad_s : sequence of 3 floats
        Peak |angular velocity| per head axis over the impact (rad/s).
    critical_rad_s : sequence of 3 floats
        Critical angular velocities (rad/s), default Takhounts 2013
        (66.25, 56.45, 42.87).

    Returns
    -------
    float, dimensionless.
    """
    s = 0.0
    for w, wc in zip(peak_abs_omega_xyz_rad_s, critical_rad_s):
        s += (abs(float(w)) / wc) ** 2
    return math.sqrt(s)


def bric_risk(bric_value: float, level: str = "AIS2+") -> float:
    """Probability of brain injury at AIS ``level`` from BrIC.

    P = 1 - exp( -(BrIC / s)^2.84 ),  s = 0.120 (AIS1+), 0.602 (AIS2+),
    1.204 (AIS4+)  (MPS-based curves, Takhounts et al. 2013).
    50% risk at BrIC = s * ln(2)^(1/2.84): 0.105, 0.529, 1.058.
    """
    try:
        s = BRIC_WEIBULL_SCALE[level]
    except KeyError:
        raise ValueError(f"level must be one of {sorted(BRIC_WEIBULL_SCALE)}, got {level!r}") from None
    b = max(float(bric_value), 0.0)
    return 1.0 - math.exp(-((b / s) ** BRIC_WEIBULL_SHAPE))


# --------------------------------------------------------------------------
# DAMAGE
# --------------------------------------------------------------------------

DAMAGE_K_SAE_N_M = {"kxx": 32142.0, "kyy": 23493.0, "kzz": 16935.0,
                    "kxy": 0.0, "kyz": 0.0, "kxz": 1636.3}
"""DAMAGE spring constants (N/m, m = 1 kg per axis) of Gabler et al. 2019,
Ann Biomed Eng 47:1971, in the SAE J211 head axes of the paper."""
DAMAGE_A1_S = 5.9148e-3
"""Stiffness-proportional damping, C = a1 K (s)."""
DAMAGE_BETA_1_M = 2.9903
"""DAMAGE = beta * max_t |delta(t)|, beta in 1/m."""

# Weibull curves on DAMAGE (an MPS equivalent): P = 1 - exp(-(D/scale)^shape).
# The 50% points 0.36 / 0.42 / 0.62 (AIS1+ / 2+ / 4+) are those of the project
# reference digest (derived there from Gabler 2019); the shape 2.84 is an
# assumption borrowed from the Takhounts MPS/BrIC curves, NOT read from Gabler
# 2019.  The flag calibration only uses the 50% point, which does not depend
# on the shape.  Verify the tails against the paper before quoting them.
DAMAGE_RISK_SHAPE = 2.84
DAMAGE_RISK_50 = {"AIS1+": 0.36, "AIS2+": 0.42, "AIS4+": 0.62}


def damage_stiffness_matrix(frame: str = "REP103") -> np.ndarray:
    """DAMAGE stiffness matrix K (3x3, N/m), in the convention of the authors' code.

    As printed in the paper (its SAE J211 head axes)::

        K = [[kxx+kxy+kxz, -kxy,        -kxz       ],
             [-kxy,        kxy+kyy+kyz, -kyz       ],
             [-kxz,        -kyz,        kxz+kyz+kzz]]

    The authors' own implementation (UVA-CAB/DAMAGE ``damage.py``, version 2.0, April
    2025, git commit 85654aa) takes SAE J211 angular accelerations, **negates the z
    column** (``F = column_stack((X[:, 0:2], -X[:, 2]))``) and then applies this K.  So
    for SAE input the matrix that reproduces their numbers is
    ``diag(1, 1, -1) K diag(1, 1, -1)`` (x-z term ``+kxz``), and in REP-103 axes
    (SAE with y and z reversed, T = diag(1, -1, -1)) it is
    ``T diag(1, 1, -1) K diag(1, 1, -1) T`` = K as printed (x-z term ``-kxz``; the y
    sign does not matter, kxy = kyz = 0).  Single-axis impacts do not depend on the
    sign; an impact combining x and z rotation does (about 10 % on the test pulse of
    ``tests/test_risk.py``), and the project follows the authors' code
    (docs/risk.md, section 2).

    frame: "REP103" (the pipeline's axes) or "SAE" (for SAE J211 input).
    """
    k = DAMAGE_K_SAE_N_M
    K = np.array([
        [k["kxx"] + k["kxy"] + k["kxz"], -k["kxy"], -k["kxz"]],
        [-k["kxy"], k["kxy"] + k["kyy"] + k["kyz"], -k["kyz"]],
        [-k["kxz"], -k["kyz"], k["kxz"] + k["kyz"] + k["kzz"]],
    ])
    Z = np.diag([1.0, 1.0, -1.0])  # the authors' code: z column negated before K
    K_sae = Z @ K @ Z
    if frame == "SAE":
        return K_sae
    if frame == "REP103":
        T = np.diag([1.0, -1.0, -1.0])
        return T @ K_sae @ T
    raise ValueError(f"frame must be 'REP103' or 'SAE', got {frame!r}")


def damage_modes(K=None, a1_s: float = DAMAGE_A1_S):
    """Modal frequencies (Hz, ascending) and damping ratios of DAMAGE.

    With M = I and C = a1 K the modes are those of K: omega_n = sqrt(eig K),
    zeta_n = a1 omega_n / 2.
    """
    K = damage_stiffness_matrix() if K is None else np.asarray(K, float)
    w = np.sqrt(np.sort(np.linalg.eigvalsh(K)))
    return w / (2.0 * math.pi), 0.5 * a1_s * w


def _damage_state_matrices(K, a1_s):
    """Continuous state-space x' = A x + B u, x = [delta (3), delta' (3)]."""
    K = np.asarray(K, float)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = -K
    A[3:, 3:] = -a1_s * K
    B = np.zeros((6, 3))
    B[3:, :] = np.eye(3)
    return A, B


def foh_discretize(A, B, dt_s):
    """Exact discretisation with a first-order hold (u linear between samples).

    x[k+1] = Phi x[k] + G0 u[k] + G1 u[k+1]

    from expm([[A dt, B dt, 0], [0, 0, I], [0, 0, 0]]) = [[Phi, P1, P2], ...]
    with G1 = P2 and G0 = P1 - P2.
    """
    n, m = B.shape
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n] = A * dt_s
    Maug[:n, n:n + m] = B * dt_s
    Maug[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(Maug)
    Phi = E[:n, :n]
    P1 = E[:n, n:n + m]
    P2 = E[:n, n + m:]
    return Phi, P1 - P2, P2


# Exact first-order-hold step of one damped mode, in closed form (a kernel: compiled
# where the build is; a new dt, as jittered stamps give at every sample, costs ~0.2 us)
sdof_foh_coefficients = kernels.sdof_foh_coefficients


class OnlineDamage:
    """DAMAGE integrated online (Gabler et al. 2019).

    Model (m = 1 kg per axis, REP-103 axes)::

        delta'' + C delta' + K delta = u(t),   C = a1 K,
        DAMAGE = beta * max_t |delta(t)|,      beta = 2.9903 1/m

    u is the head angular acceleration (rad/s^2, numerically used as m/s^2 as
    in the paper).  The system starts at rest.

    Because M = I and C = a1 K (proportional damping), the modal coordinates
    q = V' delta (K = V diag(w_i^2) V', V orthonormal) decouple into three
    1-DOF oscillators with zeta_i = a1 w_i / 2, and |delta| = |q|.  Each step
    is exact for an input linear between samples (first-order hold): the
    per-mode coefficients come from closed-form damped sines
    (:func:`sdof_foh_coefficients`, checked against the matrix exponential of
    the full 6-state system in the tests), cached per dt (rounded to 1 ns, at
    most ``cache_size`` entries; a new dt costs a few microseconds, so
    jittered stamps are fine).  |delta| is evaluated at the samples.

    Parameters
    ----------
    K : (3, 3) array, optional
        Symmetric positive-definite stiffness (N/m) in REP-103 axes;
        default :func:`damage_stiffness_matrix`.
    a1_s : float
        Damping coefficient, C = a1 K (s); every mode must be under-damped.
    beta_1_m : float
        DAMAGE scale (1/m).
    """

    def __init__(self, K=None, a1_s: float = DAMAGE_A1_S,
                 beta_1_m: float = DAMAGE_BETA_1_M, cache_size: int = 64):
        K = damage_stiffness_matrix() if K is None else np.asarray(K, float)
        if K.shape != (3, 3) or not np.allclose(K, K.T):
            raise ValueError("K must be a symmetric 3x3 matrix")
        lam, V = np.linalg.eigh(K)
        if not np.all(lam > 0.0):
            raise ValueError("K must be positive definite")
        w = np.sqrt(lam)
        zeta = 0.5 * a1_s * w
        if not np.all(zeta < 1.0):
            raise ValueError("every DAMAGE mode must be under-damped (a1 w / 2 < 1)")
        self._modes = tuple((float(wi), float(zi)) for wi, zi in zip(w, zeta))
        self._V = tuple(tuple(float(v) for v in row) for row in V)  # delta = V q
        self._Vflat = tuple(v for row in self._V for v in row)
        self.beta_1_m = float(beta_1_m)
        self._cache = {}
        self._cache_size = int(cache_size)
        self._last_dt = None         # the last dt and its coefficients (they depend on the
        self._last_c = None          # dt rounded to 1 ns only, so reusing them is exact)
        self.reset()

    def reset(self) -> None:
        """Back to rest: delta = delta' = 0, no previous input, DAMAGE = 0."""
        self._q = (0.0,) * 6         # q1, q1', q2, q2', q3, q3'
        self._u0 = (0.0, 0.0, 0.0)   # modal input at the previous sample
        self._started = False
        self._peak2 = 0.0
        self.displacement_norm2 = 0.0
        """|delta|^2 at the last sample (m^2; = |q|^2, V is orthonormal)."""

    def _coeffs(self, dt_s):
        if dt_s == self._last_dt:
            return self._last_c
        key = round(dt_s * 1e9)
        c = self._cache.get(key)
        if c is None:
            if key <= 0:
                raise ValueError(f"dt must be positive, got {dt_s!r} s")
            h = key * 1e-9
            (w1, z1), (w2, z2), (w3, z3) = self._modes
            c = kernels.damage_foh_coefficients(w1, z1, w2, z2, w3, z3, h)
            if len(self._cache) >= self._cache_size:
                # jittered stamps: every dt is new, keep the dict small and cheap
                self._cache.clear()
            self._cache[key] = c
        self._last_dt = dt_s
        self._last_c = c
        return c

    def step(self, dt_s: float, alpha_x: float, alpha_y: float, alpha_z: float) -> None:
        """Advance by ``dt_s`` (s) to the new angular-acceleration sample (rad/s^2).

        The first call after :meth:`reset` only stores the sample (the system
        is at rest with that input at that instant); ``dt_s`` is then ignored.
        """
        if not self._started:
            self._u0 = kernels.damage_modal_input(self._Vflat, alpha_x, alpha_y, alpha_z)
            self._started = True
            return
        coef = self._last_c if dt_s == self._last_dt else self._coeffs(dt_s)
        self._q, self._u0, r2_ = _damage_step(coef, self._q, self._u0, self._Vflat,
                                              alpha_x, alpha_y, alpha_z)
        self.displacement_norm2 = r2_
        if r2_ > self._peak2:
            self._peak2 = r2_

    @property
    def peak_displacement_m(self) -> float:
        """max over the samples so far of |delta| (m)."""
        return math.sqrt(self._peak2)

    @property
    def value(self) -> float:
        """Running DAMAGE = beta * max |delta| (dimensionless)."""
        return self.beta_1_m * math.sqrt(self._peak2)

    @property
    def displacement_m(self):
        """Current delta (x, y, z) in m (= V q)."""
        q1, _, q2, _, q3, _ = self._q
        (v00, v01, v02), (v10, v11, v12), (v20, v21, v22) = self._V
        return (v00 * q1 + v01 * q2 + v02 * q3,
                v10 * q1 + v11 * q2 + v12 * q3,
                v20 * q1 + v21 * q2 + v22 * q3)


def damage_offline(t_s, alpha_xyz_rad_s2, K=None, a1_s: float = DAMAGE_A1_S,
                   beta_1_m: float = DAMAGE_BETA_1_M, rtol: float = 1e-10,
                   atol: float = 1e-13, return_trace: bool = False):
    """DAMAGE from a whole record, by adaptive ODE integration (reference).

    Integrates delta'' = u(t) - a1 K delta' - K delta from rest with
    ``scipy.integrate.solve_ivp`` (DOP853, tight tolerances, max step one
    sample interval), u linearly interpolated between samples, and takes the
    max of |delta| at the sample times.  Independent of :class:`OnlineDamage`
    (no matrix exponential).

    Parameters
    ----------
    t_s : (N,) array, s, increasing.
    alpha_xyz_rad_s2 : (N, 3) array, rad/s^2, REP-103 axes (or SAE with K in SAE).
    return_trace : if True also return delta at the samples, (N, 3) m.
    """
    from scipy.integrate import solve_ivp

    t = np.asarray(t_s, float)
    u = np.asarray(alpha_xyz_rad_s2, float)
    K = damage_stiffness_matrix() if K is None else np.asarray(K, float)
    C = a1_s * K

    def rhs(tt, x):
        ui = np.array([np.interp(tt, t, u[:, i]) for i in range(3)])
        d, v = x[:3], x[3:]
        return np.concatenate([v, ui - C @ v - K @ d])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.zeros(6), method="DOP853", t_eval=t,
                    rtol=rtol, atol=atol, max_step=float(np.min(np.diff(t))))
    if not sol.success:
        raise RuntimeError(sol.message)
    d = sol.y[:3].T
    val = beta_1_m * float(np.max(np.linalg.norm(d, axis=1)))
    return (val, d) if return_trace else val


def damage_risk(damage: float, level: str = "AIS2+") -> float:
    """Probability of brain injury at AIS ``level`` from DAMAGE.

    P = 1 - exp( -ln2 * (DAMAGE / D50)^2.84 ), i.e. a Weibull with
    scale D50 / ln(2)^(1/2.84), where D50 = 0.36 (AIS1+), 0.42 (AIS2+),
    0.62 (AIS4+) is the 50%-risk DAMAGE.  D50 from the project reference
    digest (derived from Gabler et al. 2019); the shape 2.84 is assumed (see
    the module constants): only P = 0.5 at D50 is relied on.
    """
    try:
        d50 = DAMAGE_RISK_50[level]
    except KeyError:
        raise ValueError(f"level must be one of {sorted(DAMAGE_RISK_50)}, got {level!r}") from None
    d = max(float(damage), 0.0)
    return 1.0 - math.exp(-math.log(2.0) * (d / d50) ** DAMAGE_RISK_SHAPE)


# --------------------------------------------------------------------------
# HIC15
# --------------------------------------------------------------------------

class OnlineHic15:
    """HIC of the resultant linear acceleration, updated at each sample.

    HIC = max_{t1 < t2, t2 - t1 <= T}  (t2 - t1) * [ 1/(t2 - t1) * int_t1^t2 a dt ]^2.5
        = max  S(t1, t2)^2.5 / (t2 - t1)^1.5,

    a in g (input in m/s^2, divided by 9.80665), T = 15 ms.  Window ends are
    sample instants; the integral is the trapezoid rule on the samples.  A
    ring buffer holds (t, cumulative integral) for the last T; each new
    sample is paired with every buffered start, so the result is exact over
    all sample-aligned windows.  Cost O(T fs) per sample, over a contiguous
    view of a doubled ring array: with the compiled kernels
    (:mod:`brain_motion_node.kernels`) one C loop (~1.5 us for 300 samples,
    20 kHz); in the Python build one vectorised numpy pass (~5-10 us).

    Parameters
    ----------
    max_window_s : float
        T, the longest window (s), 0.015 for HIC15, 0.036 for HIC36.
    capacity : int
        Most samples a window may hold (sample rate * T); more raises.
    """

    def __init__(self, max_window_s: float = 0.015, capacity: int = 8192):
        if not max_window_s > 0.0:
            raise ValueError("max_window_s must be positive")
        self.max_window_s = float(max_window_s)
        self._win = self.max_window_s + 1e-9  # stamps carry rounding
        self._cap = int(capacity)
        self._tb = np.zeros(2 * self._cap)
        self._Sb = np.zeros(2 * self._cap)
        self.reset()

    def reset(self) -> None:
        """Forget all samples; HIC = 0."""
        self._buf = deque()
        self._n = 0          # samples written
        self._t_last = None
        self._a_last = 0.0
        self._S = 0.0
        self.value = 0.0
        """Running HIC (g^2.5 s)."""
        self.window_s = (0.0, 0.0)
        """(t1, t2) of the maximising window (s)."""

    def update(self, t_s: float, a_resultant_m_s2: float) -> float:
        """Add a sample (time s, resultant acceleration m/s^2); return HIC so far."""
        a = a_resultant_m_s2 / G0_M_S2
        if self._t_last is not None:
            dt = t_s - self._t_last
            if not dt > 0.0:
                raise ValueError(f"stamps must increase (dt = {dt!r} s)")
            self._S += 0.5 * (a + self._a_last) * dt
        self._t_last = t_s
        self._a_last = a
        buf = self._buf
        t_min = t_s - self._win
        while buf and buf[0][0] < t_min:
            buf.popleft()
        S2 = self._S
        best = self.value
        best_t1 = None
        m = len(buf)
        if m:
            # the buffered samples are the m written before this one
            s0 = (self._n - m) % self._cap
            if _KERNELS_COMPILED:
                h, i = _hic_best_start(self._tb, self._Sb, s0, m, t_s, S2)
            else:
                # the same operations on arrays: HIC^2 = dS^5 / w^3 (no powers or roots),
                # one sqrt for the best, so both builds agree bit for bit
                dS = S2 - self._Sb[s0:s0 + m]
                np.maximum(dS, 0.0, out=dS)
                w = t_s - self._tb[s0:s0 + m]
                h2 = dS * dS
                h2 *= h2
                h2 *= dS
                h2 /= w * w * w
                i = int(h2.argmax())
                h = math.sqrt(float(h2[i]))
            if h > best:
                best = h
                best_t1 = float(self._tb[s0 + i])
        if best_t1 is not None:
            self.value = best
            self.window_s = (best_t1, t_s)
        if m + 1 > self._cap:
            raise ValueError("HIC window exceeds the buffer capacity; raise `capacity`")
        buf.append((t_s, S2))
        p = self._n % self._cap
        self._tb[p] = self._tb[p + self._cap] = t_s
        self._Sb[p] = self._Sb[p + self._cap] = S2
        self._n += 1
        return self.value


def hic(t_s, a_res_m_s2, max_window_s: float = 0.015) -> float:
    """HIC (offline, brute force over all sample-aligned windows <= max_window_s).

    Same definition as :class:`OnlineHic15`; vectorised over window starts for
    each lag.  a_res_m_s2: (N,) resultant linear acceleration (m/s^2); t_s: (N,) s.
    Returns HIC in g^2.5 s.
    """
    t = np.asarray(t_s, float)
    a = np.asarray(a_res_m_s2, float) / G0_M_S2
    S = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t))])
    best = 0.0
    n = len(t)
    for lag in range(1, n):
        w = t[lag:] - t[:-lag]
        ok = w <= max_window_s + 1e-9
        if not ok.any():
            break
        dS = np.clip(S[lag:] - S[:-lag], 0.0, None)[ok]
        h = dS ** 2.5 / w[ok] ** 1.5
        best = max(best, float(h.max()))
    return best


# --------------------------------------------------------------------------
# The project's flag on the model output
# --------------------------------------------------------------------------

THETA_THRESHOLD_RAD = 0.3336
"""Flag threshold on the impact's combined rotation of the three planes (rad, sagittal
equivalent; :class:`RiskFlag`), 334 mrad: the best-balanced-accuracy threshold against
"BrIC AIS2+ risk >= 50%" on the 126 measured impacts, for the ``default`` brain parameter
set (output of ``scripts/calibrate_risk.py``, docs/risk.md section 4; held out in
cross-validation it scores sensitivity 0.98 and specificity 0.95 there). Re-run the script
when the model or its parameters change."""
THETA_RISK_SHAPE = 2.511
"""Shape kappa of the theta risk curve (:meth:`RiskFlag.risk`): 2.84 p from
the fit BrIC = c theta^p (p = 0.884) of the same calibration run."""


class RiskFlag:
    """At-risk flag on the brain model output in the three planes, one event per impact.

    Combined rotation: each plane's running peak |theta| (sagittal about y, coronal about
    x, axial about z) times its weight ``w_i`` (``plane_weights``: the sagittal
    equivalent of that plane's rotation, :func:`brain_motion_node.model.planes.plane_weights`),
    combined as BrIC combines per-axis peak velocities::

        theta_combined = sqrt( sum_i (w_i max_t |theta_i(t)|)^2 )      [rad, sagittal equivalent]

    With only a sagittal input (or weights (1, 0, 0)) this is the peak |theta_b| of the
    seed's sagittal model, the criterion before the three planes.

    Criterion: ``at_risk`` becomes True at the first sample of an impact where
    theta_combined > ``theta_threshold_rad`` (it only grows during an impact), raises
    exactly one event, and stays True (latched) until :meth:`end_impact`.  Outside an
    impact (no segmenter, ``begin_impact`` never called) the flag uses hysteresis on the
    instantaneous combined rotation instead: it rises above the threshold and releases
    only when it falls below ``release_ratio * theta_threshold_rad``.

    Risk value: P = 1 - exp( -ln2 * (theta_combined / theta_threshold)^kappa ), a Weibull
    that equals 0.5 at the threshold (the threshold is calibrated to the 50% AIS2+ BrIC
    risk, docs/risk.md) with shape kappa = 2.84 p, p the exponent of the fit
    BrIC = c theta_combined^p, so that P follows the BrIC risk curve along that fit.

    Parameters
    ----------
    theta_threshold_rad : float, > 0
    release_ratio : float in (0, 1], hysteresis outside impacts
    risk_shape : float, kappa
    plane_weights : 3 floats >= 0 (sagittal, coronal, axial)
    """

    def __init__(self, theta_threshold_rad: float = THETA_THRESHOLD_RAD,
                 release_ratio: float = 0.8, risk_shape: float = THETA_RISK_SHAPE,
                 plane_weights=(1.0, 1.0, 1.0)):
        if not theta_threshold_rad > 0.0:
            raise ValueError(f"theta_threshold_rad must be > 0 (got {theta_threshold_rad!r}); "
                             "see docs/risk.md")
        if not 0.0 < release_ratio <= 1.0:
            raise ValueError("release_ratio must be in (0, 1]")
        if not risk_shape > 0.0:
            raise ValueError("risk_shape must be > 0")
        w = tuple(float(x) for x in plane_weights)
        if len(w) != 3 or not all(x >= 0.0 and math.isfinite(x) for x in w):
            raise ValueError("plane_weights must be 3 finite numbers >= 0")
        self.theta_threshold_rad = float(theta_threshold_rad)
        self.release_ratio = float(release_ratio)
        self.risk_shape = float(risk_shape)
        self.plane_weights = w
        self._release = self.release_ratio * self.theta_threshold_rad
        self.impact_id = 0
        self.at_risk = False
        self.events = 0
        """Number of at-risk events raised so far."""
        self._clear_peaks()

    def _clear_peaks(self):
        self.peak_theta_rad = 0.0
        """Running peak |theta| of the sagittal plane (rad)."""
        self.peak_theta_coronal_rad = 0.0
        self.peak_theta_axial_rad = 0.0
        self.peak_theta_combined_rad = 0.0
        """Running combined rotation (rad, sagittal equivalent)."""
        self.dominant_plane = ""
        """Plane with the largest weighted peak ("sagittal", "coronal", "axial"; "" none)."""

    def begin_impact(self, impact_id: int) -> None:
        """Start a new impact: clear the latch and the running peaks."""
        self.impact_id = int(impact_id)
        self.at_risk = False
        self._clear_peaks()

    def end_impact(self) -> None:
        """End the impact: release the latch (the peaks stay readable)."""
        self.impact_id = 0
        self.at_risk = False

    def update(self, theta_b_rad: float, theta_coronal_rad: float = 0.0,
               theta_axial_rad: float = 0.0) -> bool:
        """Feed one model sample per plane (rad); True when an event is raised now."""
        a = theta_b_rad if theta_b_rad >= 0.0 else -theta_b_rad
        b = theta_coronal_rad if theta_coronal_rad >= 0.0 else -theta_coronal_rad
        c = theta_axial_rad if theta_axial_rad >= 0.0 else -theta_axial_rad
        grew = False
        if a > self.peak_theta_rad:
            self.peak_theta_rad = a
            grew = True
        if b > self.peak_theta_coronal_rad:
            self.peak_theta_coronal_rad = b
            grew = True
        if c > self.peak_theta_axial_rad:
            self.peak_theta_axial_rad = c
            grew = True
        w0, w1, w2 = self.plane_weights
        if grew:
            x = w0 * self.peak_theta_rad
            y = w1 * self.peak_theta_coronal_rad
            z = w2 * self.peak_theta_axial_rad
            self.peak_theta_combined_rad = math.sqrt(x * x + y * y + z * z)
            self.dominant_plane = ("sagittal" if x >= y and x >= z else
                                   "coronal" if y >= z else "axial")
        if self.impact_id == 0:
            # no impact open: hysteresis on the instantaneous combined rotation
            a *= w0
            b *= w1
            c *= w2
            now = math.sqrt(a * a + b * b + c * c)
            if self.at_risk:
                if now < self._release:
                    self.at_risk = False
                return False
            if now > self.theta_threshold_rad:
                self.at_risk = True
                self.events += 1
                return True
            return False
        if self.at_risk:
            return False
        if self.peak_theta_combined_rad > self.theta_threshold_rad:
            self.at_risk = True
            self.events += 1
            return True
        return False

    @property
    def risk_value(self) -> float:
        """:meth:`risk` of the running combined rotation."""
        return self.risk(self.peak_theta_combined_rad)

    def risk(self, peak_theta_rad: float) -> float:
        """P = 1 - exp(-ln2 (|theta| / theta_threshold)^kappa), in [0, 1]."""
        x = abs(float(peak_theta_rad)) / self.theta_threshold_rad
        return 1.0 - math.exp(-math.log(2.0) * x ** self.risk_shape)


# --------------------------------------------------------------------------
# Everything per impact, in one object
# --------------------------------------------------------------------------

class ImpactSummary(NamedTuple):
    """Metrics of one impact (REP-103 head frame, SI units).

    peak_omega_xyz_rad_s : (3,) peak |omega| per axis, rad/s
    peak_omega_rad_s : peak |omega| (resultant), rad/s
    peak_alpha_rad_s2 : peak |alpha| (resultant), rad/s^2
    peak_lin_acc_m_s2 : peak |a| (resultant, as fed), m/s^2
    bric, bric_risk : BrIC and its AIS2+ risk
    damage, damage_risk : DAMAGE and its AIS2+ risk
    hic15 : g^2.5 s
    peak_theta_rad : peak |theta_b| of the brain model, rad
    theta_risk : RiskFlag.risk(peak_theta_rad)
    at_risk : whether the flag was raised during the impact
    """
    impact_id: int
    start_t_s: float
    end_t_s: float
    n_samples: int
    peak_omega_xyz_rad_s: tuple
    peak_omega_rad_s: float
    peak_alpha_rad_s2: float
    peak_lin_acc_m_s2: float
    bric: float
    bric_risk: float
    damage: float
    damage_risk: float
    hic15: float
    peak_theta_rad: float
    theta_risk: float
    at_risk: bool


class ImpactMetrics:
    """Running metrics and the flag over one impact, sample by sample.

    ``begin(impact_id)``, then ``update(...)`` for each sample of the impact
    (pre-trigger samples first), then ``end()`` -> :class:`ImpactSummary`.
    Live values (``damage``, ``hic15``, ``bric``, ``flag.at_risk``, ...) can be
    read at any time, e.g. for each published risk message.

    Parameters
    ----------
    flag : RiskFlag, optional (default: RiskFlag() with the calibrated threshold)
    hic_window_s : float, HIC window (0.015)
    """

    def __init__(self, flag: "RiskFlag | None" = None, hic_window_s: float = 0.015):
        self.flag = RiskFlag() if flag is None else flag
        self._damage = OnlineDamage()
        self._hic = OnlineHic15(hic_window_s)
        self.impact_id = 0
        self._reset_peaks()

    def _reset_peaks(self):
        self._wx = self._wy = self._wz = 0.0
        self._w2 = self._al2 = self._a = 0.0
        self._t0 = self._t_last = None
        self.n_samples = 0

    def begin(self, impact_id: int) -> None:
        """Start an impact: clear every metric and the flag latch."""
        self.impact_id = int(impact_id)
        self._damage.reset()
        self._hic.reset()
        self._reset_peaks()
        self.flag.begin_impact(impact_id)

    def update(self, t_s: float, omega_x: float, omega_y: float, omega_z: float,
               alpha_x: float, alpha_y: float, alpha_z: float,
               lin_acc_norm_m_s2: float, theta_b_rad: float) -> bool:
        """One sample: time (s), omega (rad/s), alpha (rad/s^2), |a| (m/s^2), theta_b (rad).

        |a| feeds HIC and the peak; give it without gravity if you can (the lab
        convention: accelerometers zeroed at rest).  Returns True when the flag
        raises its (single) event at this sample.
        """
        if self._t_last is None:
            self._t0 = t_s
            dt = 0.0
        else:
            dt = t_s - self._t_last
        self._t_last = t_s
        self.n_samples += 1
        self._damage.step(dt, alpha_x, alpha_y, alpha_z)
        self._hic.update(t_s, lin_acc_norm_m_s2)
        ax = omega_x if omega_x >= 0.0 else -omega_x
        ay = omega_y if omega_y >= 0.0 else -omega_y
        az = omega_z if omega_z >= 0.0 else -omega_z
        if ax > self._wx:
            self._wx = ax
        if ay > self._wy:
            self._wy = ay
        if az > self._wz:
            self._wz = az
        w2 = omega_x * omega_x + omega_y * omega_y + omega_z * omega_z
        if w2 > self._w2:
            self._w2 = w2
        al2 = alpha_x * alpha_x + alpha_y * alpha_y + alpha_z * alpha_z
        if al2 > self._al2:
            self._al2 = al2
        if lin_acc_norm_m_s2 > self._a:
            self._a = lin_acc_norm_m_s2
        return self.flag.update(theta_b_rad)

    @property
    def damage(self) -> float:
        return self._damage.value

    @property
    def hic15(self) -> float:
        return self._hic.value

    @property
    def bric(self) -> float:
        return bric((self._wx, self._wy, self._wz))

    def summary(self) -> ImpactSummary:
        """The metrics so far, as an :class:`ImpactSummary`."""
        b = self.bric
        d = self.damage
        return ImpactSummary(
            self.impact_id, self._t0 if self._t0 is not None else float("nan"),
            self._t_last if self._t_last is not None else float("nan"), self.n_samples,
            (self._wx, self._wy, self._wz), math.sqrt(self._w2), math.sqrt(self._al2), self._a,
            b, bric_risk(b), d, damage_risk(d), self.hic15,
            self.flag.peak_theta_rad, self.flag.risk_value, self.flag.at_risk)

    def end(self) -> ImpactSummary:
        """Close the impact: return its summary and release the flag."""
        s = self.summary()
        self.flag.end_impact()
        self.impact_id = 0
        return s
