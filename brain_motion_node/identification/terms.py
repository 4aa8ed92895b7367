"""The open library of candidate terms that :mod:`.discovery` searches (beyond the named list).

Brain layer: a term is an extra **moment** on the left of the equation of motion,
``I_cor theta'' + c theta' + k theta + ... + xi phi(t) = (inputs)``, with ``phi`` a
function of the state relative to the pre-impact equilibrium (``th`` [rad], ``om`` =
theta_b' [rad/s]), of a memory of the state, or of the skull inputs (theta_s'' [rad/s^2],
theta_s' [rad/s], the specific force change df_x, df_z [m/s^2]). ``xi`` is the term's
coefficient [N m per unit of phi]. Some kinds have a shape parameter ``sh`` (a knee
angle, a time constant, a corner frequency, a delay) that the library samples on a grid
and the refit adjusts.

Sensing layer: a term is an **additive** correction to one reference channel,
``pred_c += xi s(t)``, with ``s`` built from the estimator's channels (cross-axis
coupling, products of rates, the channel's own low-passed or delayed copy minus itself).

Parameter names in a model's dict: brain ``xi:<kind>#<k>`` (coefficient) and
``sh:<kind>#<k>`` (shape); sensing ``xi:<channel>:<term id>``. :func:`brain_moment`
and :func:`sensing_terms` evaluate them for :mod:`.brain_layer` / :mod:`.sensing_layer`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
from scipy import signal

__all__ = ["BrainKind", "BRAIN_KINDS", "brain_terms_in", "BrainMoment", "lowpass2", "lowpass1", "zero_phase_lowpass2",
           "delay", "SENSING_SOURCES", "sensing_term_signal", "sensing_terms_in", "sensing_formula"]


@functools.lru_cache(maxsize=4096)
def butter2(fc_hz: float, dt: float) -> tuple:
    """``signal.butter(2, min(fc_hz, 0.45 / dt), fs=1 / dt)`` as read-only arrays, cached:
    a fit asks for the same corners thousands of times (the design took ~6 % of a
    sensing diagnosis)."""
    b, a = signal.butter(2, min(float(fc_hz), 0.45 / dt), fs=1.0 / dt)
    b.setflags(write=False)
    a.setflags(write=False)
    return b, a


@functools.lru_cache(maxsize=4096)
def _butter2_zi(fc_hz: float, dt: float) -> np.ndarray:
    """``signal.lfilter_zi`` of :func:`butter2` (read-only, cached: filtfilt computes it on
    every call, a third of its time here)."""
    zi = signal.lfilter_zi(*butter2(fc_hz, dt))
    zi.setflags(write=False)
    return zi


def zero_phase_lowpass2(x: np.ndarray, fc_hz, dt: float) -> np.ndarray:
    """``signal.filtfilt(b, a, x, axis=1, padtype="constant")`` of :func:`butter2` on an
    array of at least two dimensions with more than 9 samples along axis 1: scipy's
    steps (constant extension of 9 samples, forward pass from the steady state of the
    first value, backward pass from that of the last), with the filter's steady state
    cached, so the same values bit for bit (tests/test_identification_units.py)."""
    fc_hz, dt = float(fc_hz), float(dt)
    b, a = butter2(fc_hz, dt)
    edge = 3 * max(len(a), len(b))
    shape = [1] * x.ndim
    shape[1] = 2
    zi = _butter2_zi(fc_hz, dt).reshape(shape)
    ext = np.concatenate([np.repeat(x[:, :1], edge, axis=1), x, np.repeat(x[:, -1:], edge, axis=1)],
                         axis=1)
    y, _ = signal.lfilter(b, a, ext, axis=1, zi=zi * ext[:, :1])
    y, _ = signal.lfilter(b, a, y[:, ::-1], axis=1, zi=zi * y[:, -1:])
    return y[:, ::-1][:, edge:-edge]


def lowpass2(x: np.ndarray, fc_hz, dt: float, axis: int = -1) -> np.ndarray:
    """2nd-order Butterworth low-pass (bilinear, prewarped) along ``axis``, from rest."""
    b, a = butter2(float(fc_hz), float(dt))
    return signal.lfilter(b, a, x, axis=axis)


def lowpass1(x: np.ndarray, tau_s, dt: float, axis: int = -1) -> np.ndarray:
    """First-order lag ``q' = (x - q) / tau`` sampled exactly for x held over a step."""
    e = math.exp(-dt / float(tau_s))
    return signal.lfilter([1.0 - e], [1.0, -e], x, axis=axis)


def delay(x: np.ndarray, tau_s, dt: float) -> np.ndarray:
    """``x(t - tau)`` along the last axis (linear interpolation, rest before the start)."""
    from .brain_layer import shift
    return shift(x, float(tau_s), dt)


@dataclass(frozen=True)
class BrainKind:
    """One kind of brain-layer term.

    ``where``: "state" (``f(th, om, sh)``, evaluated inside the integrator), "memory"
    (``th - q``, ``q`` a first-order lag of th with time constant ``sh``: a state of its
    own) or "input" (``g(data, sh) -> (M, N)``, precomputed from the inputs).
    ``formula``: with ``{sh}`` where the shape value goes; ``shape``: (name, unit, grid,
    lo, hi) or None; ``unit``: of the coefficient.
    """

    name: str
    where: str
    formula: str
    unit: str
    physics: str
    f: Optional[Callable] = None
    g: Optional[Callable] = None
    shape: Optional[tuple] = None

    def text(self, sh=None) -> str:
        if self.shape is None:
            return self.formula
        unit = self.shape[1]
        v = float(sh)
        shown = f"{v * 1e3:.3g} m{unit}" if unit == "s" else (f"{v:.3g} {unit}" if unit else f"{v:.3g}")
        return self.formula.replace("{sh}", shown)


def _pw(th, om, sh):
    return np.sign(th) * np.maximum(np.abs(th) - sh, 0.0)


def _coulomb(th, om, sh):
    return np.tanh(om / sh)


def _input_delay(attr):
    def g(data, sh):
        x = getattr(data, attr)
        return delay(x, sh, data.dt_s) - x
    return g


def _input_lp(attr):
    def g(data, sh):
        x = getattr(data, attr)
        return lowpass2(x, sh, data.dt_s) - x
    return g


#: The brain library. Shape grids are in the shape's unit; the knee angle of the
#: piecewise spring is a fraction of the largest predicted abs(theta_b) on train
#: (``sh`` grid in units of that peak, converted in :func:`.discovery.brain_library`).
BRAIN_KINDS = {k.name: k for k in (
    BrainKind("stiffness_cubic", "state", "theta^3", "N m/rad^3",
              "stiffening interface (hardening spring)", f=lambda th, om, sh: th * th * th),
    BrainKind("stiffness_quadratic", "state", "abs(theta) theta", "N m/rad^2",
              "stiffening interface, softer onset than cubic", f=lambda th, om, sh: np.abs(th) * th),
    BrainKind("stiffness_piecewise", "state", "sign(theta) max(abs(theta) - {sh}, 0)", "N m/rad",
              "a tether that engages beyond a knee angle (bridging veins, falx/tentorium contact)",
              f=_pw, shape=("theta_knee", "rad", (0.2, 0.35, 0.5, 0.65, 0.8), 0.0, 1.0)),
    BrainKind("damping_coulomb", "state", "tanh(theta' / {sh})", "N m",
              "dry (Coulomb) friction at the interface: a moment of constant size opposing the motion",
              f=_coulomb, shape=("omega_eps", "rad/s", (0.02,), 1e-3, 10.0)),
    BrainKind("damping_quadratic", "state", "abs(theta') theta'", "N m s^2/rad^2",
              "flow-type (turbulent) CSF damping", f=lambda th, om, sh: np.abs(om) * om),
    BrainKind("damping_cubic", "state", "theta'^3", "N m s^3/rad^3",
              "rate-hardening damping", f=lambda th, om, sh: om * om * om),
    BrainKind("damping_amplitude", "state", "theta^2 theta'", "N m s/rad^3",
              "damping that grows with the displacement (squeeze film)",
              f=lambda th, om, sh: th * th * om),
    BrainKind("maxwell_branch", "memory", "theta - LP1_{sh}(theta)", "N m/rad",
              "viscoelastic (Maxwell) branch: a spring in series with a dashpot, relaxation time sh",
              shape=("tau_v", "s", (0.003, 0.006, 0.012, 0.025, 0.05), 5e-4, 0.2)),
    BrainKind("accel_delay", "input", "theta_s''(t - {sh}) - theta_s''", "kg m^2",
              "the skull's rotational acceleration reaches the brain late (compliant coupling)",
              g=_input_delay("a"), shape=("tau_in", "s", (0.002, 0.005, 0.01), 1e-4, 0.03)),
    BrainKind("accel_lowpass", "input", "LP2_{sh}(theta_s'') - theta_s''", "kg m^2",
              "the skull's rotational acceleration reaches the brain low-passed (a compliant skull-brain "
              "coupling or a filter on the skull signal)",
              g=_input_lp("a"), shape=("fc_in", "Hz", (25.0, 50.0, 100.0), 5.0, 400.0)),
    BrainKind("fx_lowpass", "input", "LP2_{sh}(df_x) - df_x", "kg m",
              "the linear acceleration (x) reaches the brain low-passed",
              g=_input_lp("df_x"), shape=("fc_in", "Hz", (25.0, 50.0, 100.0), 5.0, 400.0)),
    BrainKind("fz_lowpass", "input", "LP2_{sh}(df_z) - df_z", "kg m",
              "the linear acceleration (z) reaches the brain low-passed",
              g=_input_lp("df_z"), shape=("fc_in", "Hz", (25.0, 50.0, 100.0), 5.0, 400.0)),
    BrainKind("fx_delay", "input", "df_x(t - {sh}) - df_x", "kg m",
              "the linear acceleration (x) reaches the brain late",
              g=_input_delay("df_x"), shape=("tau_in", "s", (0.002, 0.005, 0.01), 1e-4, 0.03)),
    BrainKind("fz_delay", "input", "df_z(t - {sh}) - df_z", "kg m",
              "the linear acceleration (z) reaches the brain late",
              g=_input_delay("df_z"), shape=("tau_in", "s", (0.002, 0.005, 0.01), 1e-4, 0.03)),
    BrainKind("centripetal", "input", "theta_s'^2", "kg m^2",
              "a moment from the skull's centripetal acceleration (an offset CoM not in the model)",
              g=lambda data, sh: data.w * data.w),
    BrainKind("parametric_accel", "state_input", "theta theta_s''", "kg m^2/rad",
              "inertia coupling that changes with the brain's rotation"),
)}


def brain_terms_in(params: dict) -> list[str]:
    """Term keys ``<kind>#<k>`` present in a parameter dict (``xi:`` entries)."""
    return sorted(k[3:] for k in params if k.startswith("xi:") and "#" in k)


class BrainMoment:
    """Evaluator of the extra moment of the terms in S parameter sets, step by step.

    ``keys``: term keys; ``cols``: {param name: (S,) array}. ``__call__(i, th, om)`` returns
    the moment (S, M) at step ``i`` for the state ``th, om`` (relative to equilibrium);
    it must be called once per step, in order (memory terms update their state there).
    """

    def __init__(self, data, keys: list, cols: dict, S: int):
        self.dt = data.dt_s
        M, N = data.a.shape
        self.items = []
        for key in keys:
            kind = BRAIN_KINDS[key.split("#")[0]]
            xi = cols["xi:" + key][:, None]
            sh = cols.get("sh:" + key, np.full(S, np.nan))[:, None]
            if kind.where == "input":
                arr = np.stack([kind.g(data, s) if kind.shape else kind.g(data, None)
                                for s in sh[:, 0]])  # (S, M, N)
                self.items.append(("input", kind, xi, np.ascontiguousarray(np.moveaxis(arr, 2, 0))))
            elif kind.where == "memory":
                e = np.exp(-self.dt / sh)
                self.items.append(("memory", kind, xi, [np.zeros((S, M)), e]))
            elif kind.where == "state_input":
                self.items.append(("state_input", kind, xi, np.ascontiguousarray(data.a.T)))
            else:
                self.items.append(("state", kind, xi, sh))

    def __call__(self, i, th, om):
        out = 0.0
        for where, kind, xi, aux in self.items:
            if where == "input":
                out = out + xi * aux[i]
            elif where == "memory":
                q, e = aux
                q = e * q + (1.0 - e) * th if i > 0 else q
                aux[0] = q
                out = out + xi * (th - q)
            elif where == "state_input":
                out = out + xi * th * aux[i][None]
            else:
                out = out + xi * kind.f(th, om, aux)
        return out


# ---------------------------------------------------------------- sensing layer

#: Source signals of the sensing library: est channel index and name.
SENSING_SOURCES = (("omega_x", 0), ("omega_y", 1), ("omega_z", 2), ("alpha_x", 3), ("alpha_y", 4),
                   ("alpha_z", 5), ("f_x", 6), ("f_y", 7), ("f_z", 8))
_SRC = dict(SENSING_SOURCES)
_OWN = {"omega_x": 0, "omega_y": 1, "omega_z": 2, "f_x": 6, "f_y": 7, "f_z": 8}


def sensing_term_signal(est: np.ndarray, term: str, dt: float) -> np.ndarray:
    """Signal (M, N) of a sensing term id on the estimator's channels ``est`` (M, N, 12).

    Ids: ``<src>`` (a channel), ``<a>*<b>`` (product), ``lp<fc>(<ch>)`` (2nd-order
    Butterworth low-pass at fc Hz minus the channel), ``dl<ms>(<ch>)`` (delayed by ms
    minus the channel), ``cube(<ch>)``.
    """
    if "*" in term:
        a, b = term.split("*")
        return est[..., _SRC[a]] * est[..., _SRC[b]]
    if term.startswith("lp"):
        fc, ch = term[2:].split("(")
        x = est[..., _OWN[ch[:-1]]]
        return lowpass2(x, float(fc), dt, axis=1) - x
    if term.startswith("dl"):
        ms, ch = term[2:].split("(")
        x = est[..., _OWN[ch[:-1]]]
        return delay(x, float(ms) * 1e-3, dt) - x
    if term.startswith("cube("):
        x = est[..., _OWN[term[5:-1]]]
        return x * x * x
    return est[..., _SRC[term]]


def sensing_formula(term: str) -> str:
    if term.startswith("lp"):
        fc, ch = term[2:].split("(")
        return f"LP2_{fc}Hz({ch[:-1]}) - {ch[:-1]}"
    if term.startswith("dl"):
        ms, ch = term[2:].split("(")
        return f"{ch[:-1]}(t - {ms} ms) - {ch[:-1]}"
    if term.startswith("cube("):
        return f"{term[5:-1]}^3"
    return term.replace("*", " ")


def sensing_terms_in(params: dict) -> list[tuple[int, str, str]]:
    """(channel index, term id, param name) of the ``xi:<channel>:<term>`` entries."""
    from .sensing_layer import CHANNELS
    out = []
    for k in params:
        if k.startswith("xi:") and k.count(":") >= 2:
            _x, ch, term = k.split(":", 2)
            if ch in CHANNELS:
                out.append((CHANNELS.index(ch), term, k))
    return sorted(out)
