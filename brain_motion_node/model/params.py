"""Physical parameters of the constrained brain-in-skull model and their loader.

The model (Laksari et al. 2015, appendix A; see ``docs/model.md``) is a rigid
brain of mass ``m`` [kg] and sagittal moment of inertia ``I`` [kg m^2] about
its centre of mass (CoM), joined to the skull by a torsional spring ``k``
[N m/rad] and damper ``c`` [N m s/rad] at its centre of rotation (CoR).
``(d_x, d_z)`` [m] is the position of the CoR relative to the CoM in the
brain frame, and the CoR translates in the skull frame by
``x_b = alpha * theta_b``, ``z_b = beta * theta_b`` (A.8; ``alpha``, ``beta``
in m/rad).

Linearised about rest (``theta_b = 0``) the constrained 1-DOF model reads::

    I_cor theta_b'' + c theta_b' + k theta_b
        = b_theta * theta_s'' + b_fx * f_x + b_fz * f_z

    I_cor   = I + m [(alpha - d_z)^2 + (beta + d_x)^2]      [kg m^2]
    b_theta = -(I + m (d_x^2 + d_z^2 - alpha d_z + beta d_x))  [kg m^2]
    b_fx    = -m (alpha - d_z)                              [kg m]
    b_fz    = -m (beta + d_x)                               [kg m]

with ``f = (f_x, f_z)`` [m/s^2] the specific force (acceleration minus the
gravity acceleration vector) of the skull reference point in the skull frame.
For ``alpha = beta = 0``, ``I_cor = I + m (d_x^2 + d_z^2)`` as in A.10.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

__all__ = [
    "BrainParams",
    "load_params",
    "PARAMETER_SETS",
    "DEFAULT_SET",
    "bundled_params_dir",
]

#: Names accepted by :func:`load_params` besides a YAML path.
PARAMETER_SETS: tuple[str, ...] = ("subject1", "subject2", "subject3", "pmhs", "default")

#: Set the ``default`` alias resolves to when ``default.yaml`` is absent.
DEFAULT_SET = "subject1"

_REQUIRED = ("m", "I", "d_x", "d_z", "k", "c", "alpha", "beta", "g")
_OPTIONAL = ("name", "description", "C", "gravity_n")


@functools.lru_cache(maxsize=1)
def bundled_params_dir() -> Path:
    """Directory of the bundled parameter YAML files (``brain_motion_node/params``)."""
    return Path(__file__).resolve().parent.parent / "params"  # resolved once: it does not move


@dataclass(frozen=True)
class BrainParams:
    """Parameters of the brain-skull model, SI units.

    Attributes
    ----------
    m : float
        Brain mass [kg].
    I : float
        Sagittal moment of inertia of the brain about its CoM [kg m^2].
    d_x, d_z : float
        Position of the CoR relative to the CoM, brain frame [m] (seed A.1).
    k : float
        Torsional stiffness [N m/rad].
    c : float
        Torsional damping [N m s/rad].
    alpha, beta : float
        CoR translation per unit relative rotation, A.8 [m/rad].
    g : float
        Gravity magnitude [m/s^2] used only when converting N-frame
        kinematics to specific force (``simulate``); ``g = 0`` allowed.
    gravity_n : tuple[float, float]
        Unit direction of gravity in the seed's N frame (n_x, n_z)
        components; the seed has ``(1, 0)`` (gravity along n_x).
    C : float or None
        A.9 coupling ``theta_s'' = C x_s''`` [1/m] for the coupled
        transmissibility; ``None`` when not known.
    name : str
        Label of the set.
    """

    m: float
    I: float
    d_x: float
    d_z: float
    k: float
    c: float
    alpha: float
    beta: float
    g: float
    name: str = "custom"
    gravity_n: tuple[float, float] = (1.0, 0.0)
    C: float | None = None
    description: str = field(default="", compare=False)

    # --- linearised (theta_b = 0) quantities -------------------------------
    @property
    def I_cor(self) -> float:
        """Inertia about the CoR of the constrained model at rest [kg m^2]."""
        return self.I + self.m * ((self.alpha - self.d_z) ** 2 + (self.beta + self.d_x) ** 2)

    @property
    def I_cor_unconstrained(self) -> float:
        """``I + m (d_x^2 + d_z^2)`` [kg m^2], the CoR inertia of A.7/A.10."""
        return self.I + self.m * (self.d_x**2 + self.d_z**2)

    @property
    def omega_n(self) -> float:
        """Undamped natural frequency ``sqrt(k / I_cor)`` [rad/s]."""
        return math.sqrt(self.k / self.I_cor)

    @property
    def f_n_hz(self) -> float:
        """Undamped natural frequency [Hz]."""
        return self.omega_n / (2.0 * math.pi)

    @property
    def zeta(self) -> float:
        """Damping ratio ``c / (2 sqrt(k I_cor))`` [-]."""
        return self.c / (2.0 * math.sqrt(self.k * self.I_cor))

    @property
    def omega_d(self) -> float:
        """Damped natural frequency ``omega_n sqrt(1 - zeta^2)`` [rad/s] (0 if not under-damped)."""
        z = self.zeta
        return self.omega_n * math.sqrt(1.0 - z * z) if z < 1.0 else 0.0

    @property
    def f_peak_hz(self) -> float:
        """Frequency of the peak of ``|theta_b / theta_s''|``, ``f_n sqrt(1 - 2 zeta^2)`` [Hz]."""
        z = self.zeta
        return self.f_n_hz * math.sqrt(1.0 - 2.0 * z * z) if z < math.sqrt(0.5) else 0.0

    @property
    def b_theta(self) -> float:
        """Rotational forcing coefficient of the linear model [kg m^2]."""
        return -(self.I + self.m * (self.d_x**2 + self.d_z**2 - self.alpha * self.d_z + self.beta * self.d_x))

    @property
    def b_fx(self) -> float:
        """Forcing coefficient of the skull-frame specific force f_x [kg m]."""
        return -self.m * (self.alpha - self.d_z)

    @property
    def b_fz(self) -> float:
        """Forcing coefficient of the skull-frame specific force f_z [kg m]."""
        return -self.m * (self.beta + self.d_x)

    @property
    def gain_rotation(self) -> float:
        """``b_theta / I_cor`` [-]: theta_b'' per unit theta_s'' at theta_b = 0 (rotation only)."""
        return self.b_theta / self.I_cor

    def gain_coupled(self, C: float | None = None) -> float:
        """A.11 numerator ``(b_theta + b_fx / C) / I_cor`` [-] with f_x = theta_s''/C.

        For ``alpha = beta = 0`` this is ``m d_z / (C I_cor) - 1``.
        """
        C = self.C if C is None else C
        if C is None or C == 0.0:
            raise ValueError(f"parameter set {self.name!r}: coupling C is not set (or zero)")
        return (self.b_theta + self.b_fx / C) / self.I_cor

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the parameters (YAML-serialisable)."""
        out: dict[str, Any] = {key: getattr(self, key) for key in _REQUIRED}
        out["name"] = self.name
        out["gravity_n"] = [float(self.gravity_n[0]), float(self.gravity_n[1])]
        if self.C is not None:
            out["C"] = self.C
        return out


def _number(data: Mapping[str, Any], key: str, where: str) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: {key} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{where}: {key} must be finite, got {value!r}")
    return value


def _from_mapping(data: Mapping[str, Any], where: str, default_name: str) -> BrainParams:
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a mapping of parameters, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(str, unknown))}")
    missing = [key for key in _REQUIRED if key not in data]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
    values = {key: _number(data, key, where) for key in _REQUIRED}
    if values["m"] <= 0.0:
        raise ValueError(f"{where}: m must be > 0 kg, got {values['m']}")
    if values["I"] <= 0.0:
        raise ValueError(f"{where}: I must be > 0 kg m^2, got {values['I']}")
    if values["k"] <= 0.0:
        raise ValueError(f"{where}: k must be > 0 N m/rad, got {values['k']}")
    if values["c"] < 0.0:
        raise ValueError(f"{where}: c must be >= 0 N m s/rad, got {values['c']}")
    if values["g"] < 0.0:
        raise ValueError(f"{where}: g is a magnitude and must be >= 0 m/s^2, got {values['g']}")
    gravity_n = data.get("gravity_n", (1.0, 0.0))
    if (
        not isinstance(gravity_n, (list, tuple))
        or len(gravity_n) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in gravity_n)
    ):
        raise ValueError(f"{where}: gravity_n must be a list of two numbers [n_x, n_z]")
    gx, gz = float(gravity_n[0]), float(gravity_n[1])
    norm = math.hypot(gx, gz)
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-6:
        raise ValueError(f"{where}: gravity_n must be a unit vector, got {list(gravity_n)}")
    C = data.get("C")
    if C is not None:
        C = _number(data, "C", where)
    name = data.get("name", default_name)
    description = data.get("description", "")
    return BrainParams(
        **values,
        name=str(name),
        gravity_n=(gx, gz),
        C=C,
        description=str(description),
    )


def _read_yaml(path: Path) -> Any:
    try:
        st = path.stat()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    # evaluate builds a pipeline per bag: parse a file once per (name, size, mtime), not
    # per bag (PyYAML takes ~3 ms a file); a copy, so that callers cannot edit the cache
    return copy.deepcopy(_parse_yaml(str(path), st.st_size, st.st_mtime_ns))


@functools.lru_cache(maxsize=64)
def _parse_yaml(path: str, _size: int, _mtime_ns: int) -> Any:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid YAML"
        raise ValueError(f"{path}: invalid YAML ({first})") from None


def load_params(name_or_path: str | Path | Mapping[str, Any] | BrainParams) -> BrainParams:
    """Load and validate a parameter set.

    Parameters
    ----------
    name_or_path : str, Path, mapping or BrainParams
        A bundled set name (see :data:`PARAMETER_SETS`), a YAML file path, a
        mapping with the keys ``m, I, d_x, d_z, k, c, alpha, beta, g`` (SI;
        optional ``name, description, C, gravity_n``), or a ``BrainParams``
        (returned unchanged).

    Returns
    -------
    BrainParams

    Raises
    ------
    ValueError
        One-line reason: unreadable file, bad YAML, unknown/missing key,
        non-finite value, ``m <= 0``, ``I <= 0``, ``k <= 0``, ``c < 0``,
        ``g < 0`` or ``gravity_n`` not a unit vector.
    """
    if isinstance(name_or_path, BrainParams):
        return name_or_path
    if isinstance(name_or_path, Mapping):
        return _from_mapping(name_or_path, "parameters", "custom")
    if isinstance(name_or_path, str) and name_or_path in PARAMETER_SETS:
        path = bundled_params_dir() / f"{name_or_path}.yaml"
        if name_or_path == "default":
            data = _read_yaml(path) if path.exists() else {"alias": DEFAULT_SET}
            if isinstance(data, Mapping) and set(data) == {"alias"}:
                target = data["alias"]
                if target not in PARAMETER_SETS or target == "default":
                    raise ValueError(f"{path}: alias must name a bundled set, got {target!r}")
                return load_params(target)
            return _from_mapping(data, str(path), "default")
        return _from_mapping(_read_yaml(path), str(path), name_or_path)
    if not isinstance(name_or_path, (str, Path)):
        raise ValueError(f"cannot load parameters from {type(name_or_path).__name__}")
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(
            f"{path}: no such file (and not a bundled set: {', '.join(PARAMETER_SETS)})"
        )
    return _from_mapping(_read_yaml(path), str(path), path.stem)
