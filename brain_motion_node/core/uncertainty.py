"""Variance of theta_b propagated from the skull-kinematics Kalman filter.

The brain model is driven by the filter's estimate of the sagittal skull rotation, so the
error of theta_b is the brain model's response to the filter's error. Per axis the filter
error e = [omega, alpha] error evolves, with the gain K of the steady-state filter, as

    e_k = M e_{k-1} + n_k,   M = (I - K H) F,   cov(n) = (I - K H) Q (I - K H)' + K R K'

and the (linearized, exactly discretized) brain model with first-order hold gives

    eth_k = Ad eth_{k-1} + B0 e_{k-1} + B1 e_k,

eth = [theta_b, theta_b_dot] error, B0/B1 the columns of the model's input matrices for
theta_s_dot and theta_s_ddot. The joint state s = [e, eth] is linear time-invariant for a
given sample interval dt and gyro noise R; its stationary covariance (discrete Lyapunov
equation) gives var(theta_b) and var(alpha). The per-sample value is

    theta_variance = [var(theta_b) / var(alpha)]_stationary * alpha_variance_now,

exact in steady state and scaled with the filter's own alpha variance in transients (start,
saturated samples, gaps), when the filter's uncertainty is larger. The stationary ratio is
computed once per (dt, R) bin (0.5 % wide, so jittered stamps hit the cache) and cached. Why not the cheaper "alpha error as white input":
the filter's alpha error is strongly correlated in time, and treating it as white
overstated the standard deviation 10-25x in a Monte Carlo check (tests/test_uncertainty.py).

Pure module (numpy at cache fill only: the two equations are solved by the small numpy
routines below, checked against scipy.linalg's solvers in tests/test_uncertainty.py;
importing scipy.linalg cost ~0.2 s of every evaluate's and node's start-up); no rclpy.
"""

from __future__ import annotations

import math

import numpy as np


def solve_discrete_are(a, b, q, r, max_iter: int = 64):
    """X of ``X = a' X a - a' X b (r + b' X b)^-1 b' X a + q`` (``scipy.linalg.
    solve_discrete_are``'s equation and argument order) by the structure-preserving
    doubling algorithm (Chu, Fan, Lin & Wang 2004): quadratic convergence, a few 2x2 numpy
    products per iteration. Raises ``numpy.linalg.LinAlgError`` if it does not converge to
    a finite symmetric solution (the caller then iterates the Riccati map)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ak = a.copy()
    gk = b @ np.linalg.solve(np.atleast_2d(np.asarray(r, float)), b.T)
    hk = np.asarray(q, float).copy()
    eye = np.eye(a.shape[0])
    for _ in range(max_iter):
        w = eye + gk @ hk
        w_a = np.linalg.solve(w, ak)             # W^-1 A
        w_g = np.linalg.solve(w, gk)             # W^-1 G
        h_next = hk + ak.T @ hk @ w_a
        gk = gk + ak @ w_g @ ak.T
        ak = ak @ w_a
        done = np.max(np.abs(h_next - hk)) <= 1e-15 * np.max(np.abs(h_next))
        hk = h_next
        if not np.all(np.isfinite(hk)):
            break
        if done:
            return 0.5 * (hk + hk.T)
    raise np.linalg.LinAlgError("discrete Riccati equation: the doubling did not converge")


def solve_discrete_lyapunov(a, q):
    """X of ``a X a' - X + q = 0`` by the Kronecker form ``(I - a (x) a) vec X = vec q``
    (what ``scipy.linalg.solve_discrete_lyapunov`` does for n < 10, its "direct" method)."""
    a = np.asarray(a, float)
    q = np.asarray(q, float)
    lhs = np.eye(a.shape[0] ** 2) - np.kron(a, a)
    return np.linalg.solve(lhs, q.reshape(-1)).reshape(q.shape)


_LOG_BIN = math.log(1.005)
_INV_LOG_BIN = 1.0 / _LOG_BIN

# (jerk density, model parameters, dt bin, R bin) -> the solved ratio (NaN: no solution)
_SHARED: dict = {}
_SHARED_SIZE = 4096


class ThetaVariance:
    """Stationary ratio var(theta_b)/var(alpha) per (dt, gyro variance), cached.

    filter_: the estimator's ``SkullKinematicsFilter`` (for its Q(dt));
    linear_model: a ``LinearBrainModel`` (for ``discrete_matrices(dt)``).
    """

    def __init__(self, filter_, linear_model, cache_size: int = 256):
        self._filter = filter_
        self._linear = linear_model
        self._cache: dict = {}
        self._cache_size = cache_size
        self.failures = 0
        """Number of (dt, R) for which no stationary solution was found (variance 0)."""
        # the ratio depends only on the filter's jerk density, the model's parameters and
        # the (dt, R) bin: instances with the same ones (evaluate makes one per bag) share
        # the solves through a process-wide table
        try:
            self._shared_key = (float(filter_.q), linear_model.params)
            hash(self._shared_key)
        except (AttributeError, TypeError):
            self._shared_key = None

    def ratio(self, dt_s: float, gyro_var: float, filter_parts: dict | None = None) -> float:
        """The stationary ratio for this (dt, R) bin. ``filter_parts``: a dict shared by
        callers that solve the same filter for several models (PlanesThetaVariance): the
        filter's error model of a bin is solved once and reused (the same numbers)."""
        # garbage covariances (subnormal, 1e300) must not break the numerics
        gyro_var = min(max(gyro_var, 1e-12), 1e6)
        # stamps jitter: bin dt (and R) on a 0.5 % log grid, so a jittered stream hits the
        # cache instead of solving a Riccati and a Lyapunov equation per sample; the ratio
        # is smooth in dt, and the bin centre is used, so node and evaluate agree exactly
        if not dt_s > 0.0:
            return 0.0
        kd = round(math.log(dt_s) * _INV_LOG_BIN)
        kr = round(math.log(gyro_var) * _INV_LOG_BIN)
        key = (kd, kr)
        r = self._cache.get(key)
        if r is None:
            shared = None if self._shared_key is None else self._shared_key + key
            r = _SHARED.get(shared) if shared is not None else None
            if r is None:
                dt_c, r_c = math.exp(kd * _LOG_BIN), math.exp(kr * _LOG_BIN)
                try:
                    if filter_parts is None:
                        r = self._stationary_ratio(dt_c, r_c)
                    else:
                        fp = filter_parts.get(key)
                        if fp is None:
                            fp = filter_parts[key] = self._filter_error_model(dt_c, r_c)
                        r = self._ratio_from(dt_c, *fp)
                except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                    r = float("nan")
                if shared is not None:
                    if len(_SHARED) >= _SHARED_SIZE:
                        _SHARED.clear()
                    _SHARED[shared] = r
            if not (r >= 0.0 and np.isfinite(r)):
                self.failures += 1
                r = 0.0  # reported as zero variance rather than a non-finite number
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = r
        return r

    def _stationary_ratio(self, dt: float, r: float) -> float:
        return self._ratio_from(dt, *self._filter_error_model(dt, r))

    def _filter_error_model(self, dt: float, r: float):
        """(M, N) of the steady-state filter's error recursion e_k = M e_{k-1} + n_k."""
        # not process_noise(dt): its cache must hold the filter's own dts only
        q00, q01, q11 = self._filter.process_noise_at(dt)
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = np.array([[q00, q01], [q01, q11]])
        H = np.array([[1.0, 0.0]])
        R = np.array([[r]])
        try:
            P = solve_discrete_are(F.T, H.T, Q, R)  # prior covariance of the steady-state filter
        except (np.linalg.LinAlgError, ValueError):
            P = Q.copy()  # ill-conditioned pencil (extreme dt or R): iterate the Riccati map
            for _ in range(2000):
                S = H @ P @ H.T + R
                P = F @ (P - P @ H.T @ H @ P / S) @ F.T + Q
        K = P @ H.T / (H @ P @ H.T + R)
        IKH = np.eye(2) - K @ H
        M = IKH @ F
        N = IKH @ Q @ IKH.T + K @ R @ K.T
        return M, N

    def _ratio_from(self, dt: float, M, N) -> float:
        """var(theta_b) / var(alpha) of the joint stationary covariance."""
        Ad, B0, B1 = (np.asarray(x, float) for x in self._linear.discrete_matrices(dt))
        B0 = B0[:, 0:2]  # inputs theta_s_dot, theta_s_ddot: the filter's omega and alpha
        B1 = B1[:, 0:2]
        A = np.block([[M, np.zeros((2, 2))], [B0 + B1 @ M, Ad]])
        G = np.vstack([np.eye(2), B1])
        S = solve_discrete_lyapunov(A, G @ N @ G.T)
        return float(S[2, 2] / S[1, 1])


class PlanesThetaVariance:
    """:class:`ThetaVariance` of the sagittal, coronal and axial models at once.

    ``ratios(dt, r_x, r_y, r_z)`` -> the three stationary ratios (sagittal from the gyro
    variance about y, coronal about x, axial about z), each exactly what its own
    ``ThetaVariance.ratio`` gives; when the three variances are equal (the usual case) the
    bin of (dt, r) is computed once and the three ratios are cached together.
    """

    def __init__(self, filter_, linear_models, cache_size: int = 256):
        self.planes = tuple(ThetaVariance(filter_, m, cache_size) for m in linear_models)
        self._cache: dict = {}
        self._cache_size = cache_size

    @property
    def failures(self) -> int:
        return sum(tv.failures for tv in self.planes)

    def ratios(self, dt_s: float, r_x: float, r_y: float, r_z: float) -> tuple:
        s, c, a = self.planes
        if not (r_x == r_y == r_z) or not dt_s > 0.0:
            return s.ratio(dt_s, r_y), c.ratio(dt_s, r_x), a.ratio(dt_s, r_z)
        # a new bin: the filter's Riccati equation (the costly part) is solved once for the
        # three planes, only the joint Lyapunov equation per plane
        r = min(max(r_y, 1e-12), 1e6)   # the same bins as ThetaVariance.ratio
        key = (round(math.log(dt_s) * _INV_LOG_BIN), round(math.log(r) * _INV_LOG_BIN))
        out = self._cache.get(key)
        if out is None:
            parts: dict = {}
            out = (s.ratio(dt_s, r_y, parts), c.ratio(dt_s, r_x, parts), a.ratio(dt_s, r_z, parts))
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = out
        return out
