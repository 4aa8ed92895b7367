"""Symbolic derivation (sympy) of the brain-skull model of the seed appendix A.1-A.2.

Run ``.venv/bin/python -m brain_motion_node.model.derivation`` to print the derived
equations and the check of every printed seed equation (A.3, A.4, A.5, A.6,
A.7, A.10, A.11) against the derivation and by units; add ``--compare`` to
compare the Lagrangian and the substituted constrained models on a pulse.

Kinematics (seed frame N, planar x-z, rotations about +y, right-handed)::

    s_x = cos(th_s) n_x - sin(th_s) n_z,   s_z = sin(th_s) n_x + cos(th_s) n_z
    b_x, b_z: the same with phi = th_s + th_b
    r_cor = x_s n_x + z_s n_z + x_b s_x + z_b s_z        (brain CoR)
    r_cm  = r_cor - d_x b_x - d_z b_z                    ((d_x, d_z) = CoR w.r.t. CoM)
    T     = 1/2 m |r_cm'|^2 + 1/2 I phi'^2               (A.2-A.3)
    V     = -m g (u_x n_x + u_z n_z) . r_cm              (gravity at the CoM; seed: u = (1, 0))
    Q     = F_x, F_z (reaction at the CoR) on x_b, z_b;  -k th_b - c th_b' on th_b   (A.4)

Lagrange (A.1): ``d/dt dL/dq' - dL/dq = Q_q`` with ``L = T - V``.

This module is imported only by tests and by itself: sympy stays out of the
runtime import path.
"""

from __future__ import annotations

from functools import lru_cache

import sympy as sp

__all__ = [
    "symbols",
    "unconstrained_equations",
    "printed_equations",
    "constrained_equation",
    "constrained_accel",
    "linearized_coefficients",
    "check_seed",
    "trig_reduce",
    "compare_constraint_forms",
    "dimension_terms",
    "main",
]

t = sp.Symbol("t", real=True)
m, I, k, c = sp.symbols("m I k c", positive=True)
d_x, d_z, alpha, beta = sp.symbols("d_x d_z alpha beta", real=True)
g = sp.Symbol("g", nonnegative=True)
u_x, u_z = sp.symbols("u_x u_z", real=True)
F_x, F_z, lam = sp.symbols("F_x F_z lambda", real=True)
C = sp.Symbol("C", real=True)
omega, omega_n, zeta = sp.symbols("omega omega_n zeta", positive=True)

x_s, z_s, th_s = (sp.Function(n)(t) for n in ("x_s", "z_s", "theta_s"))
x_b, z_b, th_b = (sp.Function(n)(t) for n in ("x_b", "z_b", "theta_b"))

# Plain symbols for states and inputs (for lambdify and printing).
TH, THD, THDD = sp.symbols("theta theta_dot theta_ddot", real=True)
WS, AS = sp.symbols("theta_s_dot theta_s_ddot", real=True)
FX, FZ = sp.symbols("f_x f_z", real=True)


def symbols() -> dict[str, sp.Symbol]:
    """The sympy symbols used, by name."""
    return {
        "m": m, "I": I, "k": k, "c": c, "d_x": d_x, "d_z": d_z, "alpha": alpha, "beta": beta,
        "g": g, "u_x": u_x, "u_z": u_z, "C": C,
        "theta": TH, "theta_dot": THD, "theta_ddot": THDD,
        "theta_s_dot": WS, "theta_s_ddot": AS, "f_x": FX, "f_z": FZ,
    }


def _vec(x, z):
    return sp.Matrix([x, z])


def _frame(angle):
    return _vec(sp.cos(angle), -sp.sin(angle)), _vec(sp.sin(angle), sp.cos(angle))


def _D(f, n=1):
    return sp.diff(f, t, n)


s_x, s_z = _frame(th_s)
b_x, b_z = _frame(th_s + th_b)
r_cor = _vec(x_s, z_s) + x_b * s_x + z_b * s_z
r_cm = r_cor - d_x * b_x - d_z * b_z
v_cm = r_cm.diff(t)
phi_dot = _D(th_s) + _D(th_b)

T_expr = sp.Rational(1, 2) * m * (v_cm.T * v_cm)[0] + sp.Rational(1, 2) * I * phi_dot**2
V_expr = -m * g * (u_x * r_cm[0] + u_z * r_cm[1])


def _lagrange(L, q):
    qd = _D(q)
    return sp.diff(sp.diff(L, qd), t) - sp.diff(L, q)


def _to_symbols(expr):
    """Replace the time functions and their derivatives by plain symbols."""
    reps = {}
    for name, f in (("x_s", x_s), ("z_s", z_s), ("theta_s", th_s), ("x_b", x_b), ("z_b", z_b), ("theta_b", th_b)):
        reps[_D(f, 2)] = sp.Symbol(f"{name}_ddot", real=True)
        reps[_D(f, 1)] = sp.Symbol(f"{name}_dot", real=True)
    expr = expr.subs(reps)
    return expr.subs({f: sp.Symbol(n, real=True) for n, f in (
        ("x_s", x_s), ("z_s", z_s), ("theta_s", th_s), ("x_b", x_b), ("z_b", z_b), ("theta_b", th_b))})


def trig_reduce(expr):
    """Canonical form of a polynomial in sines and cosines: expand the trig
    functions of sums, then reduce modulo ``sin^2 + cos^2 - 1`` per angle."""
    e = sp.expand(sp.expand_trig(sp.expand(expr)))
    angles = sorted({a.args[0] for a in e.atoms(sp.sin, sp.cos)}, key=str)
    if not angles:
        return e
    reps, gens, rels = {}, [], []
    for i, x in enumerate(angles):
        s_i, c_i = sp.Symbol(f"_s{i}"), sp.Symbol(f"_c{i}")
        reps[sp.sin(x)] = s_i
        reps[sp.cos(x)] = c_i
        gens += [s_i, c_i]
        rels.append(s_i**2 + c_i**2 - 1)
    poly = sp.expand(e.xreplace(reps))
    if poly == 0:
        return sp.Integer(0)
    _, rem = sp.reduced(poly, rels, *gens)
    return sp.expand(rem).xreplace({v: k for k, v in reps.items()})


def _zero(expr) -> bool:
    return trig_reduce(expr) == 0


@lru_cache(maxsize=None)
def unconstrained_equations() -> dict[str, sp.Expr]:
    """Residuals ``E_q = d/dt dL/dq' - dL/dq - Q_q`` (= 0) for q = x_b, z_b, theta_b.

    Gravity is applied at the CoM (through V); the reaction force F at the CoR
    acts on x_b, z_b; the spring-damper on theta_b.
    """
    L = T_expr - V_expr
    return {
        "x_b": _to_symbols(_lagrange(L, x_b) - F_x),
        "z_b": _to_symbols(_lagrange(L, z_b) - F_z),
        "theta_b": _to_symbols(_lagrange(L, th_b) - (-k * th_b - c * _D(th_b))),
    }


def printed_equations() -> dict[str, sp.Expr]:
    """The seed's printed A.3 (kinetic energy) and A.5-A.7 (as residuals), transcribed."""
    S = lambda n: sp.Symbol(n, real=True)  # noqa: E731
    xsd, zsd, xsdd, zsdd = S("x_s_dot"), S("z_s_dot"), S("x_s_ddot"), S("z_s_ddot")
    ths, thsd, thsdd = S("theta_s"), S("theta_s_dot"), S("theta_s_ddot")
    xb, zb, xbd, zbd, xbdd, zbdd = S("x_b"), S("z_b"), S("x_b_dot"), S("z_b_dot"), S("x_b_ddot"), S("z_b_ddot")
    thb, thbd, thbdd = S("theta_b"), S("theta_b_dot"), S("theta_b_ddot")
    ph = ths + thb
    phd = thsd + thbd
    phdd = thsdd + thbdd
    cos, sin = sp.cos, sp.sin
    u = xbd + zb * thsd
    w = zbd - xb * thsd
    A3 = sp.Rational(1, 2) * I * phd**2 + sp.Rational(1, 2) * m * (
        xsd**2 + zsd**2 + u**2 + w**2 + phd**2 * (d_x**2 + d_z**2)
        + 2 * (xsd * cos(ths) - zsd * sin(ths)) * u
        + 2 * (xsd * sin(ths) + zsd * cos(ths)) * w
        + 2 * (d_x * sin(ph) - d_z * cos(ph)) * xsd * phd
        + 2 * (d_z * sin(ph) + d_x * cos(ph)) * zsd * phd
        + 2 * (d_x * sin(thb) - d_z * cos(thb)) * u * phd
        + 2 * (d_x * cos(thb) + d_z * sin(thb)) * w * phd
    )
    A5 = m * (
        xbdd + zb * thsdd + 2 * zbd * thsd + xsdd * cos(ths) - zsdd * sin(ths) - thsd**2 * xb
        + phdd * (d_x * sin(thb) - d_z * cos(thb))
        + phd**2 * (d_x * cos(thb) + d_z * sin(thb))
    ) - (F_x + m * g * cos(ths))
    A6 = m * (
        zbdd - xb * thsdd - 2 * xbd * thsd + xsdd * sin(ths) + zsdd * cos(ths) - thsd**2 * zb
        + phdd * (d_z * sin(thb) + d_x * cos(thb))
        + phd**2 * (d_z * cos(thb) - d_x * sin(thb))
    ) - (F_z + m * g * sin(ths))
    A7_lhs = (I + m * (d_x**2 + d_z**2)) * phdd + m * (
        xsdd * (-d_z * cos(ph) + d_x * sin(ph))
        + zsdd * (d_x * cos(ph) + d_z * sin(ph))
        + (xbdd + zb * thsdd + zbd * thsd) * (d_x * sin(thb) - d_z * cos(thb))
        + (zbdd - xb * thsdd - xbd * thsd) * (d_x * cos(thb) + d_z * sin(thb))
        + thsd * (xbd + zb * thsd) * (d_z * sin(thb) + d_x * cos(thb))
        + thsd * (zbd - xb * thsd) * (d_z * cos(thb) - d_x * sin(thb))
    )
    A7_rhs = (
        -k * thb - c * thbd
        + m * g * sin(ths) * (d_x * cos(thb) + d_z * sin(thb))
        + m * g * cos(ths) * (d_x * sin(thb) - d_z * cos(thb))
    )
    return {"A.3": A3, "A.5": A5, "A.6": A6, "A.7": A7_lhs - A7_rhs}


def _seed_gravity(expr):
    """Gravity along +n_x as in the seed."""
    return expr.subs({u_x: 1, u_z: 0})


def _constraint_subs(expr):
    S = lambda n: sp.Symbol(n, real=True)  # noqa: E731
    thb, thbd, thbdd = S("theta_b"), S("theta_b_dot"), S("theta_b_ddot")
    return expr.subs({
        S("x_b_ddot"): alpha * thbdd, S("z_b_ddot"): beta * thbdd,
        S("x_b_dot"): alpha * thbd, S("z_b_dot"): beta * thbd,
        S("x_b"): alpha * thb, S("z_b"): beta * thb,
    })


@lru_cache(maxsize=None)
def constrained_equation(form: str = "lagrangian") -> sp.Expr:
    """Residual (= 0) of the 1-DOF model in N-frame variables.

    ``form="lagrangian"``: A.8 imposed in the Lagrangian (ideal holonomic
    constraint). ``form="substituted"``: A.8 substituted into the theta_b
    equation (A.7) alone, which keeps the reaction forces' virtual work.
    """
    if form == "lagrangian":
        L = (T_expr - V_expr).subs({x_b: alpha * th_b, z_b: beta * th_b}).doit()
        return _to_symbols(_lagrange(L, th_b) + k * th_b + c * _D(th_b))
    if form == "substituted":
        return _constraint_subs(unconstrained_equations()["theta_b"])
    raise ValueError(f"unknown form {form!r}")


def _skull_frame(expr):
    """Express N-frame skull acceleration and gravity through the specific force f.

    ``a_s = f_x s_x + f_z s_z + g u``, i.e.
    ``x_s'' = f_x cos th_s + f_z sin th_s + g u_x``,
    ``z_s'' = -f_x sin th_s + f_z cos th_s + g u_z``.
    """
    S = lambda n: sp.Symbol(n, real=True)  # noqa: E731
    ths = S("theta_s")
    expr = expr.subs({
        S("x_s_ddot"): FX * sp.cos(ths) + FZ * sp.sin(ths) + g * u_x,
        S("z_s_ddot"): -FX * sp.sin(ths) + FZ * sp.cos(ths) + g * u_z,
    })
    return expr.subs({
        S("theta_b"): TH, S("theta_b_dot"): THD, S("theta_b_ddot"): THDD,
        S("theta_s_dot"): WS, S("theta_s_ddot"): AS,
    })


@lru_cache(maxsize=None)
def constrained_accel(form: str = "lagrangian") -> sp.Expr:
    """theta_b'' of the 1-DOF model in skull-frame inputs (theta, theta_dot, theta_s_dot, theta_s_ddot, f_x, f_z)."""
    E = sp.expand(sp.expand_trig(_skull_frame(constrained_equation(form))))
    # E is affine in theta_b'': E = M(theta) theta_b'' + E0.
    M = trig_reduce(sp.diff(E, THDD))
    E0 = sp.collect(trig_reduce(E.subs(THDD, 0)), [m])
    return -E0 / M


@lru_cache(maxsize=None)
def linearized_coefficients() -> dict[str, sp.Expr]:
    """Coefficients of the linearised Lagrangian model about rest.

    ``M0 theta'' + c theta' + k theta = b_theta theta_s'' + b_fx f_x + b_fz f_z``.
    """
    E = sp.expand(sp.expand_trig(_skull_frame(constrained_equation("lagrangian"))))
    zero = {TH: 0, THD: 0, THDD: 0, WS: 0, AS: 0, FX: 0, FZ: 0}
    coef = {v: trig_reduce(sp.diff(E, v).subs(zero)) for v in (THDD, THD, TH, AS, FX, FZ)}
    return {
        "I_cor": coef[THDD],
        "c": coef[THD],
        "k_total": coef[TH],
        "b_theta": -coef[AS],
        "b_fx": -coef[FX],
        "b_fz": -coef[FZ],
    }


# --- units ----------------------------------------------------------------
Mdim, Ldim, Tdim = sp.symbols("M L T", positive=True)
I_cor_s = sp.Symbol("I_CoR", positive=True)
_DIMS = {
    m: Mdim, I: Mdim * Ldim**2, I_cor_s: Mdim * Ldim**2, k: Mdim * Ldim**2 / Tdim**2,
    c: Mdim * Ldim**2 / Tdim, d_x: Ldim, d_z: Ldim, C: 1 / Ldim, omega: 1 / Tdim, omega_n: 1 / Tdim,
    zeta: sp.Integer(1), TH: sp.Integer(1), THD: 1 / Tdim, THDD: 1 / Tdim**2, AS: 1 / Tdim**2,
}


def dimension_terms(expr: sp.Expr) -> list[sp.Expr]:
    """Dimension (in M, L, T) of each additive term of ``expr`` (numbers -> 1)."""
    out = []
    for term in sp.Add.make_args(sp.expand(expr)):
        dim = term.subs(_DIMS)
        coeff, rest = dim.as_coeff_Mul()
        out.append(sp.simplify(rest if coeff != 0 else dim))
    return out


def _consistent(expr) -> tuple[bool, list]:
    uniq = list(dict.fromkeys(dimension_terms(expr)))
    return len(uniq) == 1, uniq


@lru_cache(maxsize=None)
def check_seed() -> dict[str, dict]:
    """Check each printed equation against the derivation and by units.

    Returns a dict ``name -> {"agrees": bool, "difference": expr, ...}``.
    """
    results: dict[str, dict] = {}
    pr = printed_equations()
    eq = {k_: _seed_gravity(v) for k_, v in unconstrained_equations().items()}

    T_sym = _to_symbols(T_expr)
    d3 = trig_reduce(T_sym - pr["A.3"])
    if d3 != 0:
        d3 = sp.factor(d3)
    results["A.3"] = {"agrees": d3 == 0, "difference": d3}

    # A.4: gravity applied at the CoR (as printed) has no theta_b component;
    # A.7's gravity terms are those of gravity at the CoM.
    phi = th_s + th_b
    Q_cor = sp.diff(m * g * r_cor[0], th_b)  # generalized force of m g n_x at the CoR
    Q_cm = sp.diff(m * g * r_cm[0], th_b)
    A7_gravity = m * g * sp.sin(th_s) * (d_x * sp.cos(th_b) + d_z * sp.sin(th_b)) + m * g * sp.cos(th_s) * (
        d_x * sp.sin(th_b) - d_z * sp.cos(th_b))
    results["A.4"] = {
        "agrees": False,
        "Q_theta_gravity_at_CoR": trig_reduce(Q_cor),
        "Q_theta_gravity_at_CoM": sp.factor(sp.expand(Q_cm)),
        "CoM_matches_A.7": _zero(Q_cm - A7_gravity) and _zero(Q_cm - m * g * (d_x * sp.sin(phi) - d_z * sp.cos(phi))),
    }

    for name, key in (("A.5", "x_b"), ("A.6", "z_b"), ("A.7", "theta_b")):
        diff = trig_reduce(pr[name] - eq[key])
        if diff != 0:
            diff = sp.factor(diff)
        results[name] = {"agrees": diff == 0, "difference": diff}

    # A.10 and A.11 by units (and against the linearised derivation).
    A10_printed = I_cor_s * THDD + c * THD + k * TH - (C * m * d_z - I_cor_s) * AS
    A10_fixed = I_cor_s * THDD + c * THD + k * TH - (m * d_z / C - I_cor_s) * AS
    ok_p, dims_p = _consistent(A10_printed)
    ok_f, dims_f = _consistent(A10_fixed)
    lin = linearized_coefficients()
    b_coupled = sp.expand((lin["b_theta"] + lin["b_fx"] / C).subs({alpha: 0, beta: 0}))
    results["A.10"] = {
        "agrees": ok_p,
        "printed_term_dims": dims_p,
        "corrected": A10_fixed,
        "corrected_consistent": ok_f,
        "corrected_term_dims": dims_f,
        "derived_forcing_alpha_beta_0": b_coupled,
        "derived_matches_corrected": _zero(b_coupled - (m * d_z / C - I - m * (d_x**2 + d_z**2))),
    }
    num_printed = C * m * d_z / I_cor_s - 1
    den_printed = (sp.sqrt(omega**2 - omega_n**2)) ** 2 + (2 * zeta * omega * omega_n) ** 2
    ok_n, dims_n = _consistent(num_printed)
    ok_d, dims_d = _consistent(den_printed)
    H_fixed = (m * d_z / (C * I_cor_s) - 1) / sp.sqrt((omega_n**2 - omega**2) ** 2 + (2 * zeta * omega * omega_n) ** 2)
    results["A.11"] = {
        "agrees": ok_n and ok_d,
        "numerator_term_dims": dims_n,
        "denominator_term_dims": dims_d,
        "corrected_abs_H": H_fixed,
    }

    # Constraint: Lagrangian form == Jacobian combination with an ideal reaction.
    E_c = constrained_equation("lagrangian")
    comb = _constraint_subs(unconstrained_equations()["theta_b"] + alpha * unconstrained_equations()["x_b"]
                            + beta * unconstrained_equations()["z_b"])
    comb = comb.subs({F_x: -beta * lam, F_z: alpha * lam})
    E_s = constrained_equation("substituted")
    S = sp.Symbol
    zero = {S("theta_b", real=True): 0, S("theta_b_dot", real=True): 0}
    results["A.8"] = {
        "lagrangian_equals_jacobian_combination": _zero(E_c - comb),
        "inertia_lagrangian": trig_reduce(sp.diff(E_c, S("theta_b_ddot", real=True)).subs(zero)),
        "inertia_substituted": trig_reduce(sp.diff(E_s, S("theta_b_ddot", real=True)).subs(zero)),
    }
    return results


def compare_constraint_forms(alphas=(0.003, 0.01, 0.02), set_name: str = "subject1") -> list[tuple[float, float, float]]:
    """Peak theta_b of the Lagrangian vs the substituted constrained model on a test pulse.

    Pulse: ``th_s'' = 2000 sin(pi t/T) cos(2 pi t/T)`` rad/s^2 and ``f_x = 196 sin(pi t/T)``
    m/s^2 for ``T = 10 ms``, ``f_z = 9.81`` m/s^2, 150 ms, from rest; DOP853 rtol 1e-11.
    Returns ``(alpha, peak_lagrangian, peak_substituted)`` per alpha [m/rad, rad, rad].
    """
    import math

    import numpy as np
    from scipy.integrate import solve_ivp

    from .params import load_params

    s = symbols()
    args = [s[n] for n in ("m", "I", "d_x", "d_z", "k", "c", "alpha", "beta",
                           "theta", "theta_dot", "theta_s_dot", "theta_s_ddot", "f_x", "f_z")]
    fns = [sp.lambdify(args, constrained_accel(form), "math") for form in ("lagrangian", "substituted")]
    T = 0.01
    out = []
    for al in alphas:
        d = load_params(set_name).as_dict()
        d.update(alpha=al, beta=0.0)
        p = load_params(d)
        peaks = []
        for fn in fns:
            def rhs(t, y, fn=fn):
                ps = math.sin(math.pi * t / T) if t < T else 0.0
                a = 2000.0 * ps * math.cos(2 * math.pi * t / T)
                return [y[1], fn(p.m, p.I, p.d_x, p.d_z, p.k, p.c, p.alpha, p.beta,
                                 y[0], y[1], y[2], a, 196.0 * ps, 9.81), a]

            sol = solve_ivp(rhs, (0.0, 0.15), [0.0, 0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-14,
                            max_step=1e-4, dense_output=True)
            peaks.append(float(np.max(np.abs(sol.sol(np.linspace(0.0, 0.15, 1501))[0]))))
        out.append((al, peaks[0], peaks[1]))
    return out


def main() -> int:
    import sys

    if "--compare" in sys.argv[1:]:
        print("alpha [m/rad]  peak theta_b Lagrangian [rad]  substituted [rad]  relative difference")
        for al, a, b in compare_constraint_forms():
            print(f"{al:13.3f}  {a:28.5f}  {b:17.5f}  {(b - a) / a:+.3%}")
        return 0
    sp.init_printing(use_unicode=False)
    pp = lambda e: sp.sstr(e)  # noqa: E731
    print("Kinetic energy T (A.2 + A.3, from the position vectors):")
    print("  T =", pp(sp.simplify(_to_symbols(T_expr))))
    print("\nUnconstrained Lagrange equations (residual = 0), gravity at the CoM, u = (u_x, u_z):")
    for q, e in unconstrained_equations().items():
        print(f"  E[{q}] =", pp(sp.collect(sp.expand(e), [m])))
    res = check_seed()
    print("\nChecks of the printed seed equations:")
    for name in ("A.3", "A.4", "A.5", "A.6", "A.7", "A.10", "A.11", "A.8"):
        r = res[name]
        print(f"  {name}:")
        for key, val in r.items():
            print(f"    {key}: {pp(val)}")
    print("\nConstrained 1-DOF model (A.8 in the Lagrangian), skull-frame inputs:")
    print("  theta_b'' =", pp(constrained_accel("lagrangian")))
    print("\nLinearised about rest: I_cor th'' + c th' + k th = b_theta th_s'' + b_fx f_x + b_fz f_z")
    for key, val in linearized_coefficients().items():
        print(f"  {key} = {pp(sp.factor(val))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
