"""ament_python package brain_motion_node (also pip-installable into a plain venv)."""

import hashlib
import os
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "brain_motion_node"


def compiled_kernels():
    """The Cython build of brain_motion_node/core/kernels.py, if Cython is there (optional).

    Without Cython (or with BRAIN_MOTION_PURE_PYTHON=1) the package is pure Python and
    gives the same numbers, slower (docs/performance.md). The source hash written beside
    the extension lets kernels.py refuse a build made from an older source.
    """
    if os.environ.get("BRAIN_MOTION_PURE_PYTHON", "") not in ("", "0"):
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        return []
    from setuptools import Extension

    here = Path(__file__).resolve().parent
    source = (here / package_name / "core" / "kernels.py").read_bytes()
    text = source.decode("utf-8")
    begin = text.index("# BEGIN python-imports")
    end = text.index("# END python-imports")
    # the compiled build: kernels.py with its imports swapped for Cython's and libm's
    build_src = here / "build" / "cython" / package_name / "core" / "_ckernels.py"
    build_src.parent.mkdir(parents=True, exist_ok=True)
    generated = (text[:begin] + "import cython\n"
                 "from cython.cimports.libc.math import ceil, cos, exp, sin, sqrt\n" + text[end:])
    if not build_src.exists() or build_src.read_text() != generated:
        build_src.write_text(generated)
    (here / package_name / "core" / "_ckernels.sha256").write_text(
        hashlib.sha256(source).hexdigest() + "  kernels.py\n")
    ext = Extension(
        package_name + ".core._ckernels",
        [os.path.relpath(build_src, here)],
        # no fused multiply-add: the compiled build must round exactly as Python does
        extra_compile_args=["-O2", "-ffp-contract=off"],
        optional=True,  # a failed compile leaves the Python build in use
    )
    return cythonize([ext], language_level=3, quiet=True)

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, package_name + ".*"]),
    package_data={package_name: ["msgdefs/*.msg", "params/*.yaml", "config/*.xml",
                                 "core/_ckernels.sha256"]},
    ext_modules=compiled_kernels(),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="brain_motion developers",
    maintainer_email="dev@brain-motion.local",
    description="Online brain-motion estimation and injury risk from a skull-mounted IMU.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "brain_motion_node = brain_motion_node.ros.node:main",
            "brain_motion_lifecycle_node = brain_motion_node.ros.lifecycle_node:main",
            "brain-motion = brain_motion_node.cli:main",
        ],
    },
)
