"""One reader and one validator of brain_motion parameters, for every front end.

The live node (``node.py`` and any other node variant), ``brain-motion evaluate``,
``live`` and ``fit`` / ``diagnose`` call these plain functions (no rclpy here), so one
params file means the same thing everywhere:

- :func:`read_params_file`: which part of a YAML file applies, by the rules of ROS 2
  params files (rcl): top-level keys are node names, ``/**`` matches every node, ``*``
  one name token, ``**`` any number; ``brain_motion`` and ``/brain_motion`` are the same
  node; every matching section's ``ros__parameters`` applies, later ones over earlier
  ones; nested mappings are groups joined by ``.``. A file with no ``ros__parameters``
  at all is read as a plain mapping of parameters (evaluate's shorter form).
- :func:`validate`: types from the code's defaults (a float parameter takes an int or a
  float, never a bool; an int parameter an int; a bool a bool; a string a string; a
  list its length of numbers, or strings if its default holds strings), ranges
  (:data:`RANGES`), unknown names refused, old names read by their new meaning
  (:data:`ALIASES`: ``imu_topic: X`` is ``imu_topics: [X]``), the model parameter set
  loaded (so ``k <= 0`` in a params YAML is caught at start).

Every refusal is a :class:`ParamError` whose text is one line naming the parameter:
``parameter segmenter.gap_s: must be > 0, got 0.0``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

NODE_NAME = "brain_motion"
NODE_FQN = "/" + NODE_NAME

#: the old name of a parameter -> its name now; ``imu_topic: X`` means ``imu_topics: [X]``
#: (params files and launch files of earlier versions keep working)
ALIASES = {"imu_topic": "imu_topics"}

#: parameters every ROS 2 node has; accepted, and not used by the offline commands
ROS_OWN = frozenset({"use_sim_time", "start_type_description_service"})
ROS_OWN_PREFIXES = ("qos_overrides.",)


class ParamError(ValueError):
    """A parameter (or params file) that cannot be used; the text is one line."""


# -- reading a params file ---------------------------------------------------------------
def _pattern_regex(pattern: str) -> re.Pattern:
    """rcl's node-name wildcards: '*' one token, '**' zero or more tokens."""
    p = pattern if pattern.startswith("/") else "/" + pattern
    out = ""
    for tok in p.strip("/").split("/"):
        if tok == "**":
            out += r"(/[^/]+)*"
        elif tok == "*":
            out += r"/[^/]+"
        else:
            out += "/" + re.escape(tok)
    return re.compile(out + r"/?\Z" if out else r"/\Z")


def section_applies(pattern: str, node_fqn: str = NODE_FQN) -> bool:
    return bool(_pattern_regex(str(pattern)).match(node_fqn))


def _flatten(d: dict, prefix: str = "", out: dict | None = None) -> dict:
    out = {} if out is None else out
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            _flatten(v, key + ".", out)
        else:
            out[key] = v
    return out


def params_from_mapping(data, where: str, node_fqn: str = NODE_FQN) -> dict:
    """The flat parameters of ``node_fqn`` in a loaded params mapping (see module doc)."""
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ParamError(f"{where}: expected a mapping of parameters")
    sections = [k for k, v in data.items() if isinstance(v, dict) and "ros__parameters" in v]
    if not sections:
        return _flatten(data)  # the plain form: {name: value, group: {name: value}}
    flat: dict = {}
    for k in sections:
        if section_applies(k, node_fqn):
            body = data[k]["ros__parameters"]
            if body is None:
                continue
            if not isinstance(body, dict):
                raise ParamError(f"{where}: {k}.ros__parameters is not a mapping")
            _flatten(body, "", flat)
    return flat


def read_params_file(path, node_fqn: str = NODE_FQN) -> dict:
    """The raw flat parameters that ``path`` gives the node ``node_fqn`` (no validation)."""
    if not path:
        return {}
    import yaml
    p = Path(path)
    if not p.is_file():
        raise ParamError(f"{path}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ParamError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    return params_from_mapping(data, str(path), node_fqn)


# -- validation -----------------------------------------------------------------------------
def _gt0(v):
    return v > 0 and math.isfinite(v), "must be > 0 and finite"


def _ge0(v):
    return v >= 0 and math.isfinite(v), "must be >= 0 and finite"


def _ge1(v):
    return v >= 1, "must be >= 1"


def _fraction(v):
    return 0 < v <= 1, "must be in (0, 1]"


def _nonempty(v):
    return bool(v.strip()), "must not be empty"


def _finite_list(v):
    return all(math.isfinite(x) for x in v), "must be finite numbers"


def _imu_topics(v):
    from .sensors import plan_sensors  # the node's own rule (names, one namespace each)
    try:
        plan_sensors(v)
    except ValueError as exc:
        return False, str(exc).split(": ", 1)[-1]
    return True, ""


#: range rules by parameter name (types come from the defaults)
RANGES = {
    "qos_depth": _ge1, "output_depth": _ge1, "state_decimation": _ge1,
    "state_batch_depth": _ge1, "state_batch_period_s": _ge0,
    "receive_period_s": _ge0,
    "diagnostics_period_s": _gt0, "no_data_warning_s": _gt0, "overload_max_lag_s": _gt0,
    "imu_topics": _imu_topics,
    "model_params": _nonempty,
    "model": lambda v: (v in ("nonlinear", "linear"), "must be 'nonlinear' or 'linear'"),
    "risk_period_s": _gt0, "theta_threshold_rad": _gt0, "clock_reset_s": _gt0,
    "estimator.gyro_noise_rad_s": _gt0, "estimator.jerk_psd_rad2_s5": _gt0,
    "estimator.smoother_jerk_psd_rad2_s5": _gt0, "estimator.initial_alpha_std_rad_s2": _gt0,
    "estimator.gyro_full_scale_rad_s": _ge0,  # 0: not declared (docs/estimation.md)
     "estimator.accel_full_scale_m_s2": _gt0,
    "estimator.saturation_fraction": _fraction,
    "estimator.sensor_to_head_rotation": _finite_list, "estimator.lever_arm_m": _finite_list,
    "estimator.baseline_duration_s": _gt0, "estimator.baseline_quiet_gyro_rad_s": _gt0,
    "estimator.baseline_quiet_accel_std_m_s2": _gt0, "estimator.max_gap_s": _gt0,
    "estimator.variance_floor": _gt0, "estimator.dt_cache_size": _ge1,
    "segmenter.lin_threshold_m_s2": _gt0, "segmenter.ang_threshold_rad_s2": _gt0,
    "segmenter.pre_trigger_s": _ge0, "segmenter.quiet_time_s": _gt0, "segmenter.gap_s": _gt0,
    "segmenter.max_duration_s": _gt0,
}


def defaults() -> tuple[dict, dict]:
    """``(pipeline, node)`` default values, flat."""
    from .node_params import NODE_PARAMS
    from ..core.pipeline import PipelineConfig
    return PipelineConfig().flat(), {k: v for k, (v, _d) in NODE_PARAMS.items()}


def _typed(name: str, value, default):
    """``value`` in the type of ``default``, or ParamError."""
    def bad(what):
        return ParamError(f"parameter {name}: expected {what}, got {value!r} "
                          f"({type(value).__name__})")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            raise bad("a list")
        if default and all(isinstance(x, str) for x in default) or \
                not default and all(isinstance(x, str) for x in value):
            if not all(isinstance(x, str) for x in value):
                raise bad("a list of strings")
            return list(value)
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in value):
            raise bad("a list of numbers")
        if default and len(value) != len(default):
            raise bad(f"{len(default)} numbers")
        return [float(x) for x in value]
    return value


def validate(raw: dict, node: bool = True) -> tuple[dict, dict]:
    """Check ``raw`` (flat name -> value) and return ``(pipeline, node)`` typed flat values,
    defaults filled in. ``node=False``: the node-only parameters are still checked (one
    file serves both) but not needed. Raises ParamError (one line) on the first problem."""
    pipe_d, node_d = defaults()
    pipe, nodep = dict(pipe_d), dict(node_d)
    raw = _resolve_aliases(raw)
    unknown = []
    for name in sorted(raw):
        value = raw[name]
        if name in ROS_OWN or name.startswith(ROS_OWN_PREFIXES):
            continue
        if name in pipe_d:
            target, default = pipe, pipe_d[name]
        elif name in node_d:
            target, default = nodep, node_d[name]
        else:
            unknown.append(name)
            continue
        if name == "imu_topics" and isinstance(value, str):
            value = [value]  # one sensor given as a plain string
        v = _typed(name, value, default)
        rule = RANGES.get(name)
        if rule is not None:
            ok, why = rule(v)
            if not ok:
                raise ParamError(f"parameter {name}: {why}, got {value!r}")
        target[name] = v
    if unknown:
        close = _closest(unknown[0], list(pipe_d) + list(node_d))
        raise ParamError(f"parameter {unknown[0]}: unknown"
                         + (f" (did you mean {close}?)" if close else "")
                         + (f"; also unknown: {', '.join(unknown[1:])}" if unknown[1:] else ""))
    # whole-config rules (rotation proper, model parameter set readable and physical)
    from ..core.pipeline import PipelineConfig
    try:
        PipelineConfig.from_flat(pipe)
    except (ValueError, TypeError) as exc:
        msg = str(exc).splitlines()[0]
        m = re.match(r"EstimatorConfig\.(\w+)", msg)
        raise ParamError(f"parameter estimator.{m.group(1)}: {msg.split(' ', 1)[1]}" if m
                         else f"parameters: {msg}") from None
    from ..model import load_params
    try:
        load_params(pipe["model_params"])
    except (ValueError, OSError) as exc:
        raise ParamError(f"parameter model_params: {str(exc).splitlines()[0]}") from None
    return pipe, (nodep if node else {})


def _resolve_aliases(raw: dict) -> dict:
    """``raw`` with old parameter names (:data:`ALIASES`) given their new meaning; both
    the old and the new name given is refused (which one would win is not obvious)."""
    if not any(k in raw for k in ALIASES):
        return raw
    out = dict(raw)
    for old, new in ALIASES.items():
        if old not in out:
            continue
        value = out.pop(old)
        if new in raw:
            raise ParamError(f"parameter {old}: the old name of {new}, and {new} is given too; "
                             f"give only {new} (a list of topics)")
        if not isinstance(value, str):
            raise ParamError(f"parameter {old}: expected a string, got {value!r} "
                             f"({type(value).__name__})")
        ok, why = _imu_topics([value])
        if not ok:
            raise ParamError(f"parameter {old}: {why}")
        out[new] = [value]
    return out


def _closest(name: str, names: list[str]) -> str | None:
    import difflib
    hit = difflib.get_close_matches(name, names, n=1, cutoff=0.75)
    return hit[0] if hit else None


def pipeline_config(raw: dict):
    """A validated ``PipelineConfig`` from raw flat values (see :func:`validate`)."""
    from ..core.pipeline import PipelineConfig
    pipe, _ = validate(raw, node=False)
    return PipelineConfig.from_flat(pipe)


def config_from_file(path, node_fqn: str = NODE_FQN):
    """``evaluate`` / ``live`` / ``fit``: the validated PipelineConfig of a params file."""
    return pipeline_config(read_params_file(path, node_fqn))


def load_pipeline_params(path) -> dict:
    """Validated flat pipeline parameters of a params file (``{}`` without one): the ROS
    params-file form (sections, ``/**`` wildcards, nested groups) or a plain mapping, read
    and checked exactly as the node reads and checks it (node-only parameters are checked
    too, then left out). Used by every command that takes ``--params``."""
    if not path:
        return {}
    pipe, _node = validate(read_params_file(path), node=False)
    return pipe
