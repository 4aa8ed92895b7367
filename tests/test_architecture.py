"""The package layout is the architecture (README, "Layout"): checked on the source.

- Only the ROS shell (``brain_motion_node/ros/``) imports rclpy or the ROS message packages;
  the core, bag I/O, offline tools, model, identification and importers run without ROS.
- The per-sample core does not depend on the offline tools or the ROS shell.
- No import cycle between packages of the CLI (the tool's ``cli.py`` registers the
  subcommands of the packages; they never import it back).
"""

import ast
from pathlib import Path

from rosenv import REPO

PKG = REPO / "brain_motion_node"
ROS_MODULES = ("rclpy", "brain_motion_msgs", "sensor_msgs", "diagnostic_msgs", "std_msgs",
               "geometry_msgs", "builtin_interfaces", "rosidl_runtime_py", "launch", "launch_ros")


def _imports(path: Path):
    """Absolute module names imported by ``path`` (relative imports resolved)."""
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    pkg = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    if parts[-1] == "__init__":
        pkg = parts[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else pkg
                mod = ".".join(base + ([node.module] if node.module else []))
                if node.module is None:
                    out += [mod + "." + a.name for a in node.names]
                else:
                    out.append(mod)
            else:
                out.append(node.module)
    return out


def _modules():
    return sorted(p for p in PKG.rglob("*.py") if "_ckernels" not in p.name)


def test_only_the_ros_shell_imports_ros():
    offenders = []
    for p in _modules():
        if p.relative_to(PKG).parts[0] == "ros":
            continue
        for m in _imports(p):
            if m.split(".")[0] in ROS_MODULES:
                offenders.append(f"{p.relative_to(REPO)}: {m}")
    assert not offenders, "ROS imports outside brain_motion_node/ros/:\n" + "\n".join(offenders)


def test_the_core_depends_on_no_offline_tool_and_no_ros_shell():
    bad = []
    for p in (PKG / "core").rglob("*.py"):
        for m in _imports(p):
            if m.startswith(("brain_motion_node.evaluation", "brain_motion_node.ros",
                             "brain_motion_node.identification", "brain_motion_node.importers",
                             "brain_motion_node.cli")):
                bad.append(f"{p.relative_to(REPO)}: {m}")
    assert not bad, "\n".join(bad)


def test_subcommand_packages_do_not_import_the_cli_back():
    bad = []
    for p in _modules():
        if p == PKG / "cli.py":
            continue
        for m in _imports(p):
            if m == "brain_motion_node.cli" or m.startswith("brain_motion_node.cli."):
                bad.append(f"{p.relative_to(REPO)}: {m}")
    assert not bad, "\n".join(bad)


def test_the_layout_has_its_subpackages():
    for sub in ("core", "core/risk", "core/estimation", "io", "ros", "evaluation", "model",
                "identification", "importers"):
        assert (PKG / sub / "__init__.py").is_file(), sub
    # no module left at the package root but the tool's entry point
    assert sorted(p.name for p in PKG.glob("*.py")) == ["__init__.py", "cli.py"]
