"""DAMAGE (Gabler et al. 2019): the three-mass model, online (exact first-order hold per mode)
and offline, and its risk curve.
"""

from __future__ import annotations

import math
import numpy as np
from .. import kernels
from ..kernels import damage_modal_step as _damage_step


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
    import scipy.linalg  # here, not at import: scipy costs ~0.2 s of every command's start-up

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
